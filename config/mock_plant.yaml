# Parameters of the mock_plant node, each at its default (generated from
# orientation_controller/parameters.py). `ros2 param set` changes any of them
# while the node runs, except those marked read-only. Integers are accepted
# where a double is declared (500 means 500.0).
/**:
  ros__parameters:
    # quaternion (x, y, z, w) of the body at start and after ~/reset; normalised (4 finite
    # numbers of norm >= 1e-6)
    initial_orientation: [0.0, 0.0, 0.0, 1.0]
    # Hz at which actual_pose is published (1.0 to 5000.0; read-only)
    rate: 200.0
    # frame of the commanded w: body (R <- R exp(S(w dt)), how ROS reads a cmd_vel) or world (R
    # <- exp(S(w dt)) R) (body or world)
    command_frame: 'body'
    # s; with no command for this long the body stops (w = 0); 0 = never (0.0 to 3600.0)
    command_timeout: 0.5
    # rad/s, the actuator's limit on the norm of w, direction kept; 0 = none (0.0 to 1000.0)
    max_angular_velocity: 0.0
    # rad, standard deviation of each component of a random rotation vector applied to the
    # published orientation only (0.0 to pi)
    orientation_noise: 0.0
    # seed of the noise generator (0 to 2147483647; read-only)
    seed: 0
    # message type of actual_pose: PoseStamped, Odometry (with the body-frame angular velocity)
    # or Imu (REP-145) (pose_stamped, odometry, imu; read-only)
    actual_pose_type: 'pose_stamped'
    # header.frame_id of actual_pose, the frame of its orientation; not used by imu
    frame_id: 'world'
    # the body's frame: child_frame_id of an odometry actual_pose, header.frame_id of an imu one
    child_frame_id: 'base_link'
    # subscribe to geometry_msgs/TwistStamped instead of Twist on cmd_vel (read-only)
    stamped_command: false
    # rclpy executor: events (rclpy.experimental.EventsExecutor), single_threaded
    # (SingleThreadedExecutor) or auto (events, but single_threaded with use_sim_time) (auto,
    # events, single_threaded; read-only)
    executor: 'auto'
