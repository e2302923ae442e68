# Parameters of the orientation_controller node. Every parameter is set here, with its
# default; `ros2 param set` changes any of them while the node runs, except the read-only
# actual_pose_type. Integers are accepted where a double is declared (500 means 500.0).
/**:
  ros__parameters:
    # K of w = w_d + K eps, in 1/s: 3 numbers (a positive diagonal) or 9 (a row-major
    # symmetric positive definite matrix). For K = k I the error decays as exp(-k t).
    gains: [1.0, 1.0, 1.0]
    # Hz, 0.0 to 5000.0. 0.0 computes once per actual_pose message (lowest latency).
    # With poses at this rate or faster, keep lambda_max(K) / control_rate below 0.25: the
    # node warns (and says what would help) when the sampled loop, judged on the measured
    # actual_pose interval, would overshoot or diverge.
    control_rate: 100.0
    # rad/s, limit on the norm of the command; the feedback K eps is scaled down to meet
    # it, so the error keeps decreasing while |w_d| is below it. 0.0 = none.
    max_angular_velocity: 0.0
    # rad; below this error angle the feedback K eps is zero (w_d still applies). Must stay
    # below pi - pi_hysteresis.
    error_deadband: 0.0
    # rad, 0.0 to 0.5; above pi - pi_hysteresis the error axis keeps its previous side,
    # so measurement noise at 180 degrees cannot flip the command.
    pi_hysteresis: 0.05
    # s; an actual_pose older than this (receive time) stops the controller with one
    # zero command. 0.0 = never stale.
    pose_timeout: 0.5
    # s; a desired_pose older than this stops the controller the same way, for systems
    # that stream setpoints and want a stop on link loss. 0.0 = a target is held until a
    # new one replaces it (ros2 topic pub --once is enough).
    desired_pose_timeout: 0.0
    # s; a desired_twist older than this is ignored (w_d = 0). 0.0 = never stale.
    twist_timeout: 0.5
    # When set, inputs whose non-empty header.frame_id differs are rejected. When empty,
    # actual_pose and desired_pose must still agree with each other.
    frame_id: ''
    # Frame of the published command: body (R^T w, what every cmd_vel consumer reads by
    # ROS convention) or world (w).
    command_frame: body
    # header.frame_id of a stamped body-frame command. An Odometry child_frame_id or an
    # Imu header.frame_id, when set, takes its place.
    body_frame_id: base_link
    # Frame of w_d on desired_twist: world, or body (the desired frame; becomes R_d w_d).
    desired_twist_frame: world
    # Publish geometry_msgs/TwistStamped instead of geometry_msgs/Twist on cmd_vel.
    stamped_command: false
    # Message type of actual_pose (read-only): pose_stamped (geometry_msgs/PoseStamped),
    # odometry (nav_msgs/Odometry: pose.pose.orientation) or imu (sensor_msgs/Imu:
    # orientation). Remap the topic to connect a driver: -r actual_pose:=/imu/data.
    actual_pose_type: pose_stamped
    # rclpy executor that spins the node (read-only): auto (events on the wall clock,
    # single_threaded with use_sim_time), events (rclpy.experimental.EventsExecutor, about
    # half the CPU per command) or single_threaded (rclpy's default SingleThreadedExecutor).
    executor: auto
