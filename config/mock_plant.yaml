# Parameters of the mock_plant node, each at its default (generated from
# orientation_controller/parameters.py). `ros2 param set` changes any of them
# while the node runs, except those marked read-only. Integers are accepted
# where a double is declared (500 means 500.0).
/**:
  ros__parameters:
    # quaternion (x, y, z, w) at start and after ~/reset (norm >= 1e-6)
    initial_orientation: [0.0, 0.0, 0.0, 1.0]
    # Hz of actual_pose (1.0 to 5000.0; read-only)
    rate: 200.0
    # frame of w: body (as ROS reads cmd_vel) or world (body or world)
    command_frame: 'body'
    # sign applied to each axis of w: [1, -1, -1] is FRD under FLU (each 1 or -1)
    command_signs: [1.0, 1.0, 1.0]
    # s until a command is zero; 0 = never (0.0 to 3600.0)
    command_timeout: 0.5
    # rad/s limit on the norm of w; 0 = none (0.0 to 1000.0)
    max_angular_velocity: 0.0
    # s, first-order rate loop; 0 = none (0.0 to 10.0)
    rate_loop_lag: 0.0
    # rad/s^2 limit on dw/dt; 0 = none (0.0 to 10000.0)
    max_angular_acceleration: 0.0
    # rad/s added to w, body frame (finite)
    body_rate_bias: [0.0, 0.0, 0.0]
    # rad per axis, on published poses only (0.0 to pi)
    orientation_noise: 0.0
    # of the noise (0 to 2147483647; read-only)
    seed: 0
    # s from a pose's stamp to its publication (0.0 to 10.0)
    pose_latency: 0.0
    # pose intervals in periods, cycled (entries > 0)
    publish_pattern: [1.0]
    # quaternion body -> sensor; poses are the sensor's (4 entries, norm >= 1e-6)
    sensor_mounting: [0.0, 0.0, 0.0, 1.0]
    # odometry and imu carry w too (pose_stamped, odometry, imu; read-only)
    actual_pose_type: 'pose_stamped'
    # header.frame_id (not imu)
    frame_id: 'world'
    # body frame: odometry child_frame_id, imu header.frame_id
    child_frame_id: 'base_link'
    # cmd_vel is TwistStamped (read-only)
    stamped_command: false
    # rclpy executor: events (rclpy.experimental.EventsExecutor), single_threaded
    # (SingleThreadedExecutor) or auto (events, but single_threaded with use_sim_time) (auto,
    # events, single_threaded; read-only)
    executor: 'auto'
