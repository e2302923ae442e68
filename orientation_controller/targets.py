"""
What the controller aims at: a desired_pose, a direction, a point, or a trajectory.

The latest target of any kind replaces the one before. ``TargetTracker.aim`` turns it into
what one control step needs: the desired orientation (None for a direction or a point), the
feed-forward w_d in the world frame and, for a pointed axis, the direction to aim it at. A
trajectory is sampled at the step's instant (trajectory); its progress and path error are
kept for diagnostics. No rclpy.
"""

from orientation_controller import control_law, conversions, pointing, so3, trajectory

ZERO = control_law.ZERO
POSE, DIRECTION, POINT, TRAJECTORY = 'pose', 'direction', 'point', 'trajectory'
KIND_OF_TOPIC = {'desired_pose': POSE, 'desired_direction': DIRECTION,
                 'desired_point': POINT, 'desired_trajectory': TRAJECTORY}
# What a trajectory is doing, for the code that sequences motions (diagnostics).
NO_TRAJECTORY, ABORTED = 'none', 'aborted'

NO_POINTING_AXIS = 'no_pointing_axis'
NO_POSITION = 'no_position'
NOT_ONE_JOINT = 'not_one_joint'


def rejection_reasons(topic, actual_pose_type=conversions.POSE_STAMPED, stamped=False):
    """
    Return the reasons a message on one of conversions.TARGET_TOPICS can be refused for.

    A trajectory's stamp is its start, so only a direction's or a point's can be in the
    future (stamped: ages count from stamps); only an Imu gives no position to look from.
    """
    future = (conversions.FUTURE_STAMP,) if stamped else ()
    if topic == 'desired_direction':
        return (conversions.NON_FINITE, conversions.ZERO_NORM_VECTOR,
                conversions.FRAME_MISMATCH, NO_POINTING_AXIS, *future)
    if topic == 'desired_point':
        reasons = (conversions.NON_FINITE, conversions.FRAME_MISMATCH, NO_POINTING_AXIS, *future)
        return reasons + ((NO_POSITION,) if actual_pose_type == conversions.IMU else ())
    return (conversions.NON_FINITE, conversions.FRAME_MISMATCH, NOT_ONE_JOINT,
            *trajectory.TRAJECTORY_REASONS)


class TargetTracker:
    """
    The kind of the latest target and what it holds beyond InputTracker's desired pose.

    kind: None before any target, else POSE, DIRECTION, POINT or TRAJECTORY. direction: the
    unit world direction of a DIRECTION target, or the last one a POINT gave. point: the
    world point of a POINT target. trajectory: the trajectory.Trajectory being followed.
    progress: NO_TRAJECTORY, the trajectory's state at the last step, or ABORTED after
    path_tolerance was exceeded; time_left and path_error: s and rad at the last step.
    """

    def __init__(self):
        """Start with no target."""
        self.kind = self.direction = self.point = self.trajectory = None
        self.progress, self.time_left, self.path_error = NO_TRAJECTORY, 0.0, 0.0

    def replace(self, kind, value=None):
        """Make a target of kind the current one; value: its direction, point or trajectory."""
        self.kind = kind
        self.direction = value if kind == DIRECTION else None
        self.point = value if kind == POINT else None
        self.trajectory = value if kind == TRAJECTORY else None
        self.progress = trajectory.TrajectoryState.WAITING if kind == TRAJECTORY else NO_TRAJECTORY
        self.time_left = self.path_error = 0.0

    def accept(self, topic, value, frame, config, inputs, now, taken_at):
        """
        Check and store a direction, a point or a trajectory (topic) as the target.

        value: the unit direction, the point, or the trajectory.Trajectory; frame: the frame
        its message names, checked as a desired_pose's is; taken_at(): the ns its age counts
        from (InputTracker.taken_at), not asked of a trajectory, whose stamp is its start
        and which does not go stale. Raises conversions.RejectedMessage.
        """
        kind = KIND_OF_TOPIC[topic]
        self.check(kind, config)
        inputs.check_frame('desired_pose', frame, config.frame_id)
        taken = now if kind == TRAJECTORY else taken_at()
        inputs.received['desired_pose'], inputs.taken['desired_pose'] = now, taken
        inputs.target_topic = topic
        self.replace(kind, value)

    def check(self, kind, config):
        """Raise conversions.RejectedMessage when a target of kind cannot be used under config."""
        if kind in (DIRECTION, POINT) and config.pointing_axis is None:
            raise conversions.RejectedMessage(
                NO_POINTING_AXIS, 'a direction or a point needs a pointing_axis: it is [0, 0, 0]')
        if kind == POINT and config.actual_pose_type == conversions.IMU:
            raise conversions.RejectedMessage(
                NO_POSITION, 'actual_pose_type imu carries no position to look at a point from')

    def configure(self, config, inputs):
        """Drop a direction or a point target that pointing_axis no longer allows: WAITING."""
        if self.kind in (DIRECTION, POINT) and config.pointing_axis is None:
            self.replace(None)
            inputs.desired = inputs.received['desired_pose'] = inputs.taken['desired_pose'] = None
            inputs.target_topic = 'desired_pose'

    def aim(self, config, inputs, actual, now):
        """
        Return (desired orientation or None, w_d in the world frame, direction or None) at now.

        A desired_pose brings its desired_twist while fresh (rotated into the world frame with
        desired_twist_frame body); a trajectory its own feed-forward; a direction or a point
        none. A point at the body's position gives no direction: the last one is kept, else
        the axis is held where it points.
        """
        kind = self.kind
        if kind == TRAJECTORY:
            desired, twist = self.trajectory.sample(now)
            return desired, twist, None
        if kind == POINT:
            message = inputs.latest_messages.get('actual_pose')
            try:
                self.direction = pointing.direction_to(
                    conversions.position_of(message), self.point)
            except ValueError:
                if self.direction is None:
                    return None, ZERO, so3.rotate(actual, config.pointing_axis)
            return None, ZERO, self.direction
        if kind == DIRECTION:
            return None, ZERO, self.direction
        return inputs.desired, inputs.world_twist(config, now) or ZERO, None

    def followed(self, config, error_angle, now, goal):
        """
        Note a step of a trajectory at now with error_angle; return why it aborts, or None.

        goal: the loop's GoalMonitor, held unreached until the last point is due. Above
        path_tolerance (while the trajectory runs) it is aborted: the core then halts until a
        new target or a new config (which resumes it where it then is).
        """
        path = self.trajectory
        self.progress, self.time_left = path.state(now), path.time_left(now)
        self.path_error = error_angle
        if self.progress != trajectory.TrajectoryState.DONE:
            goal.reset()
        tolerance = config.path_tolerance
        following = self.progress == trajectory.TrajectoryState.FOLLOWING
        if tolerance > 0.0 and error_angle > tolerance and following:
            self.progress = ABORTED
            return (f'path error {error_angle:.3g} rad exceeds path_tolerance {tolerance:g}: '
                    'trajectory aborted; send a new target')
        return None
