"""
The only place where geometry_msgs meets the math: messages to float tuples and back.

Inputs are checked here, so nothing non-finite reaches the control law. A message that
cannot be used raises ``RejectedMessage``, a ``ValueError`` whose ``reason`` is the key the
node counts it under.
"""

import math

from geometry_msgs.msg import PoseStamped, Quaternion, Twist, TwistStamped, Vector3
from nav_msgs.msg import Odometry
from orientation_controller import pointing, so3
from sensor_msgs.msg import Imu

NON_FINITE = 'non_finite'
ZERO_NORM_QUATERNION = 'zero_norm_quaternion'
FRAME_MISMATCH = 'frame_mismatch'
NO_ORIENTATION = 'no_orientation'
FUTURE_STAMP = 'future_stamp'
OUT_OF_ORDER = 'out_of_order'
ZERO_NORM_VECTOR = 'zero_norm_vector'
REASONS = (NON_FINITE, ZERO_NORM_QUATERNION, FRAME_MISMATCH, NO_ORIENTATION, FUTURE_STAMP,
           OUT_OF_ORDER, ZERO_NORM_VECTOR)
# The targets beside desired_pose: where to aim a pointed axis, and trajectories (targets).
TARGET_TOPICS = ('desired_direction', 'desired_point', 'desired_trajectory')

# The message types a measured orientation can come as (the actual_pose_type parameter).
POSE_STAMPED, ODOMETRY, IMU = 'pose_stamped', 'odometry', 'imu'
ORIENTATION_TYPES = (POSE_STAMPED, ODOMETRY, IMU)
MESSAGE_TYPES = {POSE_STAMPED: PoseStamped, ODOMETRY: Odometry, IMU: Imu}


def rejection_reasons(topic, actual_pose_type=POSE_STAMPED, stamped=False):
    """
    Return the REASONS a message on the controller's input topic can be rejected for.

    Only an Imu can say it carries no orientation, and it names no reference frame to
    disagree with; a twist has no quaternion. Only actual_pose, which comes best effort, can
    arrive out of order; only ages from stamps (stamped) refuse a stamp in the future.
    """
    if topic == 'desired_twist':
        reasons = (NON_FINITE, FRAME_MISMATCH)
    elif topic == 'actual_pose' and actual_pose_type == IMU:
        reasons = (NON_FINITE, ZERO_NORM_QUATERNION, NO_ORIENTATION)
    else:
        reasons = (NON_FINITE, ZERO_NORM_QUATERNION, FRAME_MISMATCH)
    if stamped:
        reasons += (FUTURE_STAMP,)
    if topic == 'actual_pose':
        reasons += (OUT_OF_ORDER,)
    return reasons


def nanoseconds_from_stamp(stamp):
    """Return a builtin_interfaces/Time as int ns; 0 for the zero stamp of "not stamped"."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def check_orientation_type(name):
    """Return name when it is one of ORIENTATION_TYPES, else raise ValueError saying so."""
    if name not in ORIENTATION_TYPES:
        raise ValueError(
            f"actual_pose_type must be one of {', '.join(ORIENTATION_TYPES)}, got {name!r}")
    return name


class RejectedMessage(ValueError):
    """A message that must not reach the control law; ``reason`` is one of REASONS."""

    def __init__(self, reason, message):
        super().__init__(message)
        self.reason = reason


def quaternion_from_pose_msg(msg):
    """
    Return the unit quaternion (x, y, z, w) of a geometry_msgs/Pose.

    Raises RejectedMessage: NON_FINITE when any field, position included, is NaN or inf;
    ZERO_NORM_QUATERNION when the quaternion's norm is below so3.QUATERNION_MIN_NORM.
    Other norms are normalised.
    """
    p, o = msg.position, msg.orientation
    x, y, z, w = o.x, o.y, o.z, o.w
    if not math.isfinite(p.x + p.y + p.z + x + y + z + w):
        # A sum of finite floats can still overflow to inf; check one by one before refusing.
        if not all(map(math.isfinite, (p.x, p.y, p.z, x, y, z, w))):
            raise RejectedMessage(NON_FINITE, 'pose has a non-finite field')
    try:
        return so3.unit_quaternion_from_floats(x, y, z, w)
    except ValueError as error:
        raise RejectedMessage(ZERO_NORM_QUATERNION, str(error)) from None


def quaternion_from_imu_msg(msg):
    """
    Return the unit quaternion (x, y, z, w) of a sensor_msgs/Imu's orientation.

    By REP-145 an orientation_covariance[0] of -1 says the sensor gives no orientation: that
    raises RejectedMessage(NO_ORIENTATION). NaN or inf in the orientation or in that
    covariance entry raise NON_FINITE; a quaternion of zero norm ZERO_NORM_QUATERNION.
    The angular velocity and acceleration parts are not used, so they are not checked.
    """
    flag = msg.orientation_covariance[0]
    o = msg.orientation
    if not all(map(math.isfinite, (flag, o.x, o.y, o.z, o.w))):
        raise RejectedMessage(NON_FINITE, 'imu orientation has a non-finite field')
    if flag == -1.0:
        raise RejectedMessage(
            NO_ORIENTATION,
            'imu carries no orientation: orientation_covariance[0] is -1 (REP-145)')
    try:
        return so3.unit_quaternion_from_floats(o.x, o.y, o.z, o.w)
    except ValueError as error:
        raise RejectedMessage(ZERO_NORM_QUATERNION, str(error)) from None


def orientation_from_msg(msg):
    """
    Return (q, frame_id, child_frame_id) of a PoseStamped, Odometry or Imu message.

    q is the unit quaternion of the orientation, frame_id the frame it is expressed in
    (header.frame_id; for Odometry the orientation's parent frame) and child_frame_id the
    body's frame where the message names one, else ''. An Imu names no reference frame: by
    REP-145 its header.frame_id is the sensor's own frame, so it comes back as the body
    frame and frame_id is '' (nothing to check). Raises RejectedMessage as
    quaternion_from_pose_msg and quaternion_from_imu_msg do.
    """
    if isinstance(msg, PoseStamped):
        return quaternion_from_pose_msg(msg.pose), msg.header.frame_id, ''
    if isinstance(msg, Odometry):
        return (quaternion_from_pose_msg(msg.pose.pose), msg.header.frame_id,
                msg.child_frame_id)
    if isinstance(msg, Imu):
        return quaternion_from_imu_msg(msg), '', msg.header.frame_id
    raise TypeError(f'no orientation in a {type(msg).__name__}')


def angular_velocity_from_twist_msg(msg):
    """
    Return the angular part (x, y, z) of a geometry_msgs/Twist.

    Raises RejectedMessage(NON_FINITE) when any field, linear included, is NaN or inf.
    """
    v, a = msg.linear, msg.angular
    values = (v.x, v.y, v.z, a.x, a.y, a.z)
    if not all(map(math.isfinite, values)):
        raise RejectedMessage(NON_FINITE, 'twist has a non-finite field')
    return values[3:]


def check_frame_id(frame_id, expected, source=''):
    """
    Raise RejectedMessage(FRAME_MISMATCH) when both frame ids are set and differ.

    An empty frame_id on either side is not checked: it names no frame to disagree with.
    source says where expected comes from ('the frame_id parameter', 'the frame of
    actual_pose'); the message names it.
    """
    if frame_id and expected and frame_id != expected:
        # Quoted as they are: repr would double a backslash, and a shortened frame could then
        # spell out the whole one.
        where = f' ({source})' if source else ''
        raise RejectedMessage(
            FRAME_MISMATCH,
            f"frame_id '{_shortened(frame_id)}' is not '{_shortened(expected)}'{where}")


def _shortened(text, limit=64):
    """Return text, cut to limit characters for a log line: frame ids come from messages."""
    return text if len(text) <= limit else text[:limit - 3] + '...'


def vector3_msg_from_tuple(v):
    """Return a geometry_msgs/Vector3 with components v = (x, y, z)."""
    return Vector3(x=v[0], y=v[1], z=v[2])


def quaternion_msg_from_tuple(q):
    """Return a geometry_msgs/Quaternion with components q = (x, y, z, w)."""
    return Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def twist_msg_from_angular_velocity(w, stamp=None, frame_id=''):
    """
    Return a Twist with angular part w and zero linear part; a TwistStamped given a stamp.

    stamp is a builtin_interfaces/Time, frame_id the header's frame.
    """
    twist = Twist(angular=vector3_msg_from_tuple(w))
    if stamp is None:
        return twist
    msg = TwistStamped(twist=twist)
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


def direction_from_vector3_msg(msg):
    """Return the unit direction of a Vector3; RejectedMessage when zero or not finite."""
    v = (msg.x, msg.y, msg.z)
    if not all(map(math.isfinite, v)):
        raise RejectedMessage(NON_FINITE, 'direction has a non-finite component')
    try:
        return pointing.unit_vector(v, 'direction')
    except ValueError as error:
        raise RejectedMessage(ZERO_NORM_VECTOR, str(error)) from None


def point_from_msg(msg):
    """Return (x, y, z) of a geometry_msgs/Point; RejectedMessage(NON_FINITE) if not finite."""
    p = (msg.x, msg.y, msg.z)
    if not all(map(math.isfinite, p)):
        raise RejectedMessage(NON_FINITE, 'point has a non-finite component')
    return p


def position_of(msg):
    """Return the body position (x, y, z) of an accepted PoseStamped or Odometry."""
    if msg is None or isinstance(msg, Imu):
        raise ValueError('no actual_pose with a position has arrived')
    p = msg.pose.position if isinstance(msg, PoseStamped) else msg.pose.pose.position
    return (p.x, p.y, p.z)


def trajectory_points_from_msg(msg, not_one_joint):
    """
    Return (start in ns, [(time_from_start ns, raw quaternion, w or None)]) of a trajectory.

    msg: a trajectory_msgs/MultiDOFJointTrajectory. Only the rotation of each point's
    transform is read, with the angular part of its velocity where it has one; a non-finite
    velocity or acceleration raises RejectedMessage(NON_FINITE), and more than one joint, or
    a point with more than one transform, velocity or acceleration, RejectedMessage
    (not_one_joint). Quaternions and times are checked by trajectory.trajectory_from_points.
    """
    if len(msg.joint_names) > 1:
        raise RejectedMessage(not_one_joint, f'{len(msg.joint_names)} joints: one is followed')
    points = []
    for point in msg.points:
        if len(point.transforms) != 1 or len(point.velocities) > 1 or len(
                point.accelerations) > 1:
            raise RejectedMessage(
                not_one_joint, 'a point needs one transform and at most one velocity and '
                'acceleration: one joint is followed')
        r = point.transforms[0].rotation
        for acceleration in point.accelerations:  # checked, but not interpolated
            angular_velocity_from_twist_msg(acceleration)
        velocity = (angular_velocity_from_twist_msg(point.velocities[0])
                    if point.velocities else None)
        t = point.time_from_start
        points.append((t.sec * 1_000_000_000 + t.nanosec, (r.x, r.y, r.z, r.w), velocity))
    return nanoseconds_from_stamp(msg.header.stamp), points
