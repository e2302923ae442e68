# Parameters of the mock_plant node, the simulated body that closes the loop. Every
# parameter is set here, with its default. Doubles must be written as doubles.
/**:
  ros__parameters:
    # Quaternion (x, y, z, w) of the body at start and after the ~/reset service;
    # normalised.
    initial_orientation: [0.0, 0.0, 0.0, 1.0]
    # Hz at which actual_pose is published (read-only).
    rate: 200.0
    # Frame of the commanded angular velocity: world (R <- exp(S(w dt)) R) or body
    # (R <- R exp(S(w dt))). Must match the controller's command_frame.
    command_frame: world
    # s; with no command for this long the body stops. 0.0 = never.
    command_timeout: 0.5
    # rad/s, the actuator's limit on the norm of w (direction kept); 0.0 = none.
    max_angular_velocity: 0.0
    # rad, standard deviation of each component of a random rotation vector applied to
    # the published orientation only (measurement noise, never the state).
    orientation_noise: 0.0
    # Seed of the noise generator (read-only).
    seed: 0
    # header.frame_id of actual_pose.
    frame_id: world
    # Subscribe to geometry_msgs/TwistStamped instead of Twist on cmd_vel (read-only).
    stamped_command: false
