"""
Fuzz tests of the message conversions and the control law, with hypothesis.

geometry_msgs messages built from any floats (NaN, +-inf, subnormals, huge and tiny values,
-0.0) go into the conversions, and what they accept, with any feed-forward and any valid
settings, goes into control_law.control_step. Nothing may escape but the documented
ValueErrors (conversions.RejectedMessage, and ValueError from control_step), and whatever
comes out must be finite and bounded.
"""

from fractions import Fraction
import math
import sys

from geometry_msgs.msg import Pose, PoseStamped, Twist, TwistStamped
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
import numpy as np
from orientation_controller import control_law, conversions, so3

EXAMPLES = 1000
CONTROL_EXAMPLES = 500  # each example runs three control steps
UNIT_TOLERANCE = 1e-12
BOUND_TOLERANCE = 1e-9
ZERO = (0.0, 0.0, 0.0)
NAN = float('nan')
INF = float('inf')
MIN_NORM = so3.QUATERNION_MIN_NORM
# Norms this close to QUATERNION_MIN_NORM may round either way in the library's hypot.
MIN_NORM_MARGIN = 1e-12
SMALLEST_NORMAL = sys.float_info.min
# A command bound above this may overflow on the way: ValueError is then allowed.
HUGE = 1e300

SPECIAL_FLOATS = (
    0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, -2.2250738585072014e-308, 1e-300,
    1e-7, 1e-6, 1.0, -1.0, 1e300, -1e300, 1.7976931348623157e308, -1.7976931348623157e308,
    NAN, INF, -INF)

any_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(width=64),
    st.floats(width=32),
    st.sampled_from(SPECIAL_FLOATS),
    st.floats(-1.0, 1.0))
finite_floats = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.floats(-1.0, 1.0),
    st.sampled_from([f for f in SPECIAL_FLOATS if math.isfinite(f)]))


def directions(size):
    """Return a strategy of size floats in [-1, 1], one of them of magnitude 0.5 or more."""
    return st.builds(
        lambda big, rest, at: tuple(rest[:at]) + (big,) + tuple(rest[at:]),
        st.one_of(st.floats(0.5, 1.0), st.floats(-1.0, -0.5)),
        st.tuples(*[st.floats(-1.0, 1.0)] * (size - 1)), st.integers(0, size - 1))


def scaled(exponents):
    """Return a strategy of quaternions: a direction times 10 to an exponent drawn."""
    return st.builds(lambda q, exponent: tuple(c * 10.0 ** exponent for c in q),
                     directions(4), exponents)


# A direction of any scale, from subnormal to near overflow: norms 1e-320 to 1e308; and of
# norms 1e-5 to 1e308 only, which the conversion accepts.
scaled_quaternions = scaled(st.integers(-320, 307))
acceptable_quaternions = scaled(st.integers(-5, 307))
quaternions = st.one_of(
    st.tuples(*[any_floats] * 4), scaled_quaternions, st.tuples(*[finite_floats] * 4))
vectors = st.tuples(any_floats, any_floats, any_floats)


def pose(position, orientation):
    """Return a geometry_msgs/Pose with the given position and orientation (x, y, z, w)."""
    msg = Pose()
    msg.position.x, msg.position.y, msg.position.z = map(float, position)
    o = msg.orientation
    o.x, o.y, o.z, o.w = map(float, orientation)
    return msg


def twist(linear, angular):
    """Return a geometry_msgs/Twist with the given linear and angular parts."""
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.linear.z = linear
    msg.angular.x, msg.angular.y, msg.angular.z = angular
    return msg


@st.composite
def pose_messages(draw):
    """Return a Pose, on its own or as the pose of a PoseStamped, of any floats."""
    msg = pose(draw(vectors), draw(quaternions))
    if draw(st.booleans()):
        return PoseStamped(pose=msg).pose
    return msg


@st.composite
def twist_messages(draw):
    """Return a Twist, on its own or as the twist of a TwistStamped, of any floats."""
    msg = twist(draw(vectors), draw(vectors))
    if draw(st.booleans()):
        return TwistStamped(twist=msg).twist
    return msg


def exact_squared_norm(values):
    """Return the sum of squares of finite floats, exactly."""
    return sum(Fraction(v) ** 2 for v in values)


def reference_unit(q):
    """Return q / |q| in numpy, scaled first so that neither overflow nor underflow occurs."""
    q = np.asarray(q, dtype=float)
    q = q / np.abs(q).max()
    return q / np.linalg.norm(q)


def norm(v):
    """Return the Euclidean norm of a vector of floats."""
    return math.hypot(*v)


def fields_of_pose(msg):
    """Return the seven floats of a Pose."""
    p, o = msg.position, msg.orientation
    return (p.x, p.y, p.z, o.x, o.y, o.z, o.w)


def assert_unit_quaternion(q):
    """Assert that q is four finite floats of norm within UNIT_TOLERANCE of 1."""
    assert len(q) == 4 and all(isinstance(c, float) for c in q), q
    assert all(map(math.isfinite, q)), q
    assert abs(norm(q) - 1.0) <= UNIT_TOLERANCE, (q, norm(q))


# Conversions -------------------------------------------------------------------------------


@settings(deadline=None, max_examples=EXAMPLES)
@given(pose_messages())
def test_pose_conversion_gives_a_unit_quaternion_or_a_documented_rejection(msg):
    """
    quaternion_from_pose_msg returns q / |q| to 1e-12 or raises RejectedMessage why not.

    non_finite exactly when a field, position included, is NaN or inf; zero_norm_quaternion
    when the norm is below 1e-6; every other quaternion is accepted.
    """
    fields = fields_of_pose(msg)
    o = msg.orientation
    q_in = (o.x, o.y, o.z, o.w)
    try:
        q = conversions.quaternion_from_pose_msg(msg)
    except conversions.RejectedMessage as error:
        assert error.reason in conversions.REASONS
        if not all(map(math.isfinite, fields)):
            assert error.reason == conversions.NON_FINITE, error
        else:
            assert error.reason == conversions.ZERO_NORM_QUATERNION, error
            assert exact_squared_norm(q_in) < Fraction(MIN_NORM * (1 + MIN_NORM_MARGIN)) ** 2
        return
    assert all(map(math.isfinite, fields)), f'{fields} accepted'
    assert exact_squared_norm(q_in) > Fraction(MIN_NORM * (1 - MIN_NORM_MARGIN)) ** 2
    assert_unit_quaternion(q)
    np.testing.assert_allclose(q, reference_unit(q_in), rtol=0.0, atol=UNIT_TOLERANCE)


@settings(deadline=None, max_examples=EXAMPLES)
@given(twist_messages())
def test_twist_conversion_gives_the_angular_part_or_rejects_non_finite(msg):
    """angular_velocity_from_twist_msg returns the angular floats as they are, or non_finite."""
    values = (msg.linear.x, msg.linear.y, msg.linear.z,
              msg.angular.x, msg.angular.y, msg.angular.z)
    try:
        w = conversions.angular_velocity_from_twist_msg(msg)
    except conversions.RejectedMessage as error:
        assert error.reason == conversions.NON_FINITE, error
        assert not all(map(math.isfinite, values))
        return
    assert all(map(math.isfinite, values)), f'{values} accepted'
    assert [c.hex() for c in w] == [c.hex() for c in values[3:]]


@settings(deadline=None, max_examples=EXAMPLES)
@given(st.one_of(st.text(), st.text(min_size=60, max_size=300), st.just(''),
                 st.builds(lambda t, n: t * n, st.text(min_size=1, max_size=8),
                           st.integers(1, 2000))),
       st.one_of(st.text(max_size=100), st.sampled_from(['', 'world', 'map'])))
def test_frame_check_rejects_only_two_different_non_empty_frames_and_shortens_the_frame(
        frame_id, expected):
    """
    check_frame_id raises frame_mismatch exactly when both frames are set and differ.

    Its message quotes at most 64 characters of the frame_id, however long it is.
    """
    try:
        conversions.check_frame_id(frame_id, expected)
    except conversions.RejectedMessage as error:
        assert error.reason == conversions.FRAME_MISMATCH
        assert frame_id and expected and frame_id != expected
        assert len(str(error)) <= len(repr(frame_id[:64])) + len(repr(expected)) + 32, \
            len(str(error))
        if len(frame_id) > 64:
            assert frame_id not in str(error)
        return
    assert not (frame_id and expected and frame_id != expected)


# The control law ---------------------------------------------------------------------------

positive_floats = st.one_of(
    st.floats(min_value=0.0, max_value=1e6, exclude_min=True),
    st.floats(min_value=0.0, exclude_min=True, allow_infinity=False),
    st.sampled_from([5e-324, 1e-300, 1.0, 1e300]))


@st.composite
def gains(draw):
    """Return valid gains: 3 positive numbers, or 9 of a symmetric positive definite K."""
    if draw(st.booleans()):
        return draw(st.lists(positive_floats, min_size=3, max_size=3))
    eigenvalues = draw(st.lists(st.floats(1e-3, 1e3), min_size=3, max_size=3))
    R = so3.matrix_from_quaternion(draw(directions(4)))
    K = R @ np.diag(eigenvalues) @ R.T
    return (0.5 * (K + K.T)).ravel().tolist()


@st.composite
def control_settings(draw):
    """Return valid ControlSettings: saturation on or off, both frames, any deadband."""
    limit = draw(st.one_of(
        st.just(0.0), st.floats(0.0, 1e3), st.floats(SMALLEST_NORMAL, 1e300),
        st.sampled_from([SMALLEST_NORMAL, 1e-300, 1.0, 1e300])))
    hysteresis = draw(st.one_of(
        st.floats(0.0, control_law.MAX_PI_HYSTERESIS),
        st.sampled_from([0.0, control_law.MAX_PI_HYSTERESIS])))
    # The deadband must be below pi - pi_hysteresis; the largest float below is a valid one.
    widest = math.nextafter(math.pi - hysteresis, 0.0)
    return control_law.ControlSettings(
        gains=draw(gains()),
        max_angular_velocity=limit,
        error_deadband=draw(st.one_of(
            st.just(0.0), st.floats(0.0, widest), st.just(widest))),
        pi_hysteresis=hysteresis,
        command_frame=draw(st.sampled_from(control_law.FRAMES)),
        desired_twist_frame=draw(st.sampled_from(control_law.FRAMES)))


@st.composite
def converted_quaternions(draw):
    """Return a quaternion that quaternion_from_pose_msg accepted from a message of it."""
    q = draw(st.one_of(acceptable_quaternions, st.tuples(*[finite_floats] * 4)))
    try:
        return conversions.quaternion_from_pose_msg(pose(ZERO, q))
    except conversions.RejectedMessage:
        assume(False)


@st.composite
def pose_pairs(draw):
    """Return (q_actual, q_desired): any two, or two about pi apart, where hysteresis acts."""
    q_actual = draw(converted_quaternions())
    if draw(st.booleans()):
        return q_actual, draw(converted_quaternions())
    axis = draw(directions(3))
    angle = draw(st.one_of(st.floats(math.pi - 0.6, math.pi), st.just(math.pi)))
    error = so3.quaternion_from_rotation_vector(*(angle * np.asarray(axis) / norm(axis)))
    q_desired = so3.quaternion_multiply(error, q_actual)
    msg = pose(ZERO, q_desired)
    return q_actual, conversions.quaternion_from_pose_msg(msg)


feed_forwards = st.one_of(vectors, st.tuples(*[finite_floats] * 3),
                          st.tuples(*[st.floats(-10.0, 10.0)] * 3))


def lambda_max(settings_):
    """Return the largest eigenvalue of K, from numpy."""
    return float(np.linalg.eigvalsh(np.reshape(settings_.gains, (3, 3)))[-1])


def command_bound(settings_, w_desired):
    """Return |w_d| + lambda_max(K) (pi + pi_hysteresis), inf for a non-finite w_d."""
    if not all(map(math.isfinite, w_desired)):
        return INF
    return norm(w_desired) + lambda_max(settings_) * (math.pi + settings_.pi_hysteresis)


def limit_is_normal(settings_):
    """
    Return whether max_angular_velocity is 0 (no limit) or a normal float.

    A subnormal limit has fewer than 52 bits: a command at it cannot be exact to 1e-12.
    Commands of any size above a normal limit are covered: the saturation never forms
    limit / |w| (test_saturation_of_a_command_far_above_the_limit pins the extreme).
    """
    limit = settings_.max_angular_velocity
    return limit == 0.0 or limit >= SMALLEST_NORMAL


def checked_step(settings_, q_actual, q_desired, w_desired, axis):
    """
    Run control_step; assert the documented outcome; return the Command or None.

    ValueError is the one exception allowed, and only when w_d is not finite or the bound
    of the command is near overflow. A Command is finite, its error angle is at most
    pi + pi_hysteresis, its norm is within max_angular_velocity when that is set, and
    within |w_d| + lambda_max(K) (pi + pi_hysteresis) always.
    """
    w_d_finite = all(map(math.isfinite, w_desired))
    band = math.pi + settings_.pi_hysteresis
    bound = command_bound(settings_, w_desired)
    try:
        command = control_law.control_step(settings_, q_actual, q_desired, w_desired, axis)
    except ValueError:
        assert not w_d_finite or bound >= HUGE, 'ValueError for a command of modest size'
        return None
    assert w_d_finite, f'a command for w_d = {w_desired}'
    w, error, angle = command.angular_velocity, command.error, command.error_angle
    assert all(map(math.isfinite, w + error + (angle,))), command
    assert 0.0 <= angle <= band, (angle, band)
    assert abs(norm(error) - angle) <= UNIT_TOLERANCE * max(angle, 1.0), (error, angle)
    limit = settings_.max_angular_velocity
    if limit > 0.0:
        assert norm(w) <= limit * (1.0 + UNIT_TOLERANCE), (norm(w), limit)
    assert norm(w) <= bound * (1.0 + BOUND_TOLERANCE), (norm(w), bound)
    if command.saturated:
        assert limit > 0.0 and abs(norm(w) - limit) <= limit * UNIT_TOLERANCE, (w, limit)
    if command.axis is not None:
        assert abs(norm(command.axis) - 1.0) <= UNIT_TOLERANCE, command.axis
        assert angle > math.pi - settings_.pi_hysteresis - UNIT_TOLERANCE, command
        np.testing.assert_allclose(command.axis, np.divide(error, angle),
                                   rtol=0.0, atol=UNIT_TOLERANCE)
    return command


@settings(deadline=None, max_examples=CONTROL_EXAMPLES)
@given(control_settings(), pose_pairs(), feed_forwards, pose_pairs(), feed_forwards)
def test_control_step_on_converted_inputs_is_finite_and_bounded_or_refused(
        settings_, first_poses, first_w_d, poses, w_d):
    """
    control_step on accepted quaternions and any w_d gives a finite, bounded command.

    Two steps run in a row, the second with the axis of the first, as the node does, so the
    hysteresis near pi sees arbitrary previous sides.
    """
    assume(limit_is_normal(settings_))
    first = checked_step(settings_, *first_poses, first_w_d, None)
    checked_step(settings_, *poses, w_d, first.axis if first else None)
    checked_step(settings_, *first_poses, w_d, first.axis if first else None)


@settings(deadline=None, max_examples=CONTROL_EXAMPLES // 3)
@example(gains=1e67, limit=4e-246, angle=3.0)
@given(st.floats(1e100, 1e300), st.floats(SMALLEST_NORMAL, 1e-10), st.floats(0.1, math.pi))
def test_saturation_of_a_command_far_above_the_limit_keeps_the_limit(gains, limit, angle):
    """
    A command 1e308 times the limit or more is scaled to the limit, to 1e-12.

    Valid settings (any gains > 0, a limit in the node's range) can make limit / |w|
    smaller than the smallest normal float.
    """
    settings_ = control_law.ControlSettings(gains=[gains] * 3, max_angular_velocity=limit)
    q_desired = so3.quaternion_from_rotation_vector(0.0, 0.0, angle)
    assume(limit / (gains * angle) < SMALLEST_NORMAL)
    command = control_law.control_step(settings_, (0.0, 0.0, 0.0, 1.0), q_desired)
    assert command.saturated
    assert abs(norm(command.angular_velocity) - limit) <= limit * UNIT_TOLERANCE, \
        (norm(command.angular_velocity), limit)
