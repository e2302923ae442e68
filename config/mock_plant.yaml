# Parameters of the mock_plant node, the simulated body that closes the loop. Every
# parameter is set here, with its default. A double also takes an integer (2 for 2.0).
/**:
  ros__parameters:
    # Quaternion (x, y, z, w) of the body at start and after the ~/reset service;
    # normalised.
    initial_orientation: [0.0, 0.0, 0.0, 1.0]
    # Hz at which actual_pose is published (read-only).
    rate: 200.0
    # Frame of the commanded angular velocity: body (R <- R exp(S(w dt)), the ROS reading
    # of a cmd_vel) or world (R <- exp(S(w dt)) R). Must match the controller's
    # command_frame.
    command_frame: body
    # s; with no command for this long the body stops. 0.0 = never.
    command_timeout: 0.5
    # rad/s, the actuator's limit on the norm of w (direction kept); 0.0 = none.
    max_angular_velocity: 0.0
    # rad, standard deviation of each component of a random rotation vector applied to
    # the published orientation only (measurement noise, never the state).
    orientation_noise: 0.0
    # Seed of the noise generator (read-only).
    seed: 0
    # Message type of actual_pose (read-only): pose_stamped (geometry_msgs/PoseStamped),
    # odometry (nav_msgs/Odometry, with the body-frame angular velocity) or imu
    # (sensor_msgs/Imu in the body frame, REP-145).
    actual_pose_type: pose_stamped
    # header.frame_id of actual_pose, the frame its orientation is expressed in; not used
    # by imu, whose header names the body frame.
    frame_id: world
    # The body's frame: child_frame_id of an odometry actual_pose, header.frame_id of an
    # imu one; not used by pose_stamped.
    child_frame_id: base_link
    # Subscribe to geometry_msgs/TwistStamped instead of Twist on cmd_vel (read-only).
    stamped_command: false
    # rclpy executor that spins the node (read-only): auto (events on the wall clock,
    # single_threaded with use_sim_time), events (rclpy.experimental.EventsExecutor, about
    # half the CPU per command) or single_threaded (rclpy's default SingleThreadedExecutor).
    executor: auto
