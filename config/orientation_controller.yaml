# Parameters of the orientation_controller node, each at its default (generated from
# orientation_controller/parameters.py). `ros2 param set` changes any of them
# while the node runs, except those marked read-only. Integers are accepted
# where a double is declared (500 means 500.0).
/**:
  ros__parameters:
    # K of w = w_d + K eps, in 1/s: a diagonal (3 numbers) or a row-major matrix (9) (3 entries >
    # 0, or 9 of a symmetric positive definite matrix)
    gains: [1.0, 1.0, 1.0]
    # axes K acts in: world (K eps) or body (R K R^T eps, gains meant for the body axes) (world
    # or body)
    gain_frame: 'world'
    # Gamma of the body-frame integral dxi/dt = Gamma R^T eps, w += R xi, in 1/s^2, as gains; all
    # 0 = off (all 0, or as gains)
    integral_gains: [0.0, 0.0, 0.0]
    # rad/s limit on the norm of the integral term (0.0 to 1000.0, > 0)
    max_integral: 0.5
    # Hz of the control step; 0 = one step per actual_pose (lowest latency); the node warns when
    # K is too high for the sampled loop (0.0 to 5000.0)
    control_rate: 100.0
    # rad/s limit on the norm of the command, met by projecting w_d + K eps onto it in the K^-1
    # metric; 0 = none (0.0 to 1000.0)
    max_angular_velocity: 0.0
    # rad/s limits on the body-frame command per axis, met by scaling the feedback; 0 = none on
    # that axis (3 entries >= 0)
    max_body_rates: [0.0, 0.0, 0.0]
    # rad/s^2; a new target is approached along a reference whose rate changes by at most this; 0
    # = none (0.0 to 10000.0)
    max_angular_acceleration: 0.0
    # rad; below this error angle the feedback K eps is zero (w_d still applies); below pi - 3
    # pi_hysteresis (0.0 to pi)
    error_deadband: 0.0
    # rad; the error axis takes a side above pi - pi_hysteresis and keeps it down to pi - 3
    # pi_hysteresis (0.0 to 0.15)
    pi_hysteresis: 0.05
    # s; an actual_pose older than this stops the controller with one zero command; 0 = never
    # (0.0 to 3600.0)
    pose_timeout: 0.5
    # s; a desired_pose older than this stops the controller too; 0 = held until replaced (0.0 to
    # 3600.0)
    desired_pose_timeout: 0.0
    # s; a desired_twist older than this is ignored (w_d = 0); 0 = never (0.0 to 3600.0)
    twist_timeout: 0.5
    # s the error may grow by divergence_tolerance while the body turns against the commands
    # before the node halts in FAULT; 0 = never (0.0 to 3600.0)
    divergence_time: 1.0
    # rad of growth of the error and of commanded rotation the divergence test needs (0.0 to pi,
    # > 0)
    divergence_tolerance: 0.1
    # rad; ~/goal_reached is true once the error has stayed below this for goal_hold_time; 0 =
    # never (0.0 to pi)
    goal_tolerance: 0.0
    # s the error must stay below goal_tolerance (0.0 to 3600.0)
    goal_hold_time: 0.5
    # body-frame axis b to aim at the target direction (R_d b, desired_direction, or the line to
    # desired_point); all 0 = full attitude control (3 numbers, all 0 or not)
    pointing_axis: [0.0, 0.0, 0.0]
    # with a pointing_axis and a desired orientation, the weight of the rotation about the axis:
    # 0 = free, 1 = the full-attitude law (0.0 to 1.0)
    twist_weight: 0.0
    # a desired_trajectory with more points is refused (1 to 1000000)
    max_trajectory_points: 1000
    # rad; a desired_trajectory whose tracking error exceeds this is aborted, with one zero
    # command, until a new target; 0 = never (0.0 to pi)
    path_tolerance: 0.0
    # where an input's age counts from: receive (its arrival) or stamp (header.stamp, a zero
    # stamp counting as its arrival) (receive, stamp)
    input_age_source: 'receive'
    # s; with input_age_source stamp, an input stamped further ahead of the node clock is
    # rejected (0.0 to 10.0)
    future_stamp_tolerance: 0.05
    # predict actual_pose to each command instant from its age and the commands sent since; the
    # loop stays closed through a dropout until pose_timeout
    pose_prediction: false
    # s; time constant of the robot's own rate loop, for the stability hint; 0 = none (0.0 to
    # 10.0)
    rate_loop_lag: 0.0
    # quaternion (x, y, z, w) from the body to the frame actual_pose measures, as a static
    # transform gives it (4 entries, norm >= 1e-6)
    sensor_mounting: [0.0, 0.0, 0.0, 1.0]
    # inputs whose non-empty header.frame_id differs are rejected; when empty, actual_pose and
    # desired_pose must agree
    frame_id: ''
    # frame of the published command: body (R^T w, what a cmd_vel consumer reads) or world (world
    # or body)
    command_frame: 'body'
    # header.frame_id of a stamped body-frame command, unless an Odometry child_frame_id or an
    # Imu header.frame_id names the body
    body_frame_id: 'base_link'
    # frame of w_d on desired_twist: world, or body (the desired frame) (world or body)
    desired_twist_frame: 'world'
    # publish geometry_msgs/TwistStamped instead of Twist; cmd_vel subscribers of the other type
    # are warned about
    stamped_command: false
    # message type of actual_pose: geometry_msgs/PoseStamped, nav_msgs/Odometry or
    # sensor_msgs/Imu (pose_stamped, odometry, imu; read-only)
    actual_pose_type: 'pose_stamped'
    # rclpy executor: events (rclpy.experimental.EventsExecutor), single_threaded
    # (SingleThreadedExecutor) or auto (events, but single_threaded with use_sim_time) (auto,
    # events, single_threaded; read-only)
    executor: 'auto'
