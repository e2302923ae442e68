"""The message conversions: every rejection reason per input type, then fuzzing."""

from fractions import Fraction
import math

from helpers import IDENTITY, imu_msg, odometry_msg, pose_msg, twist_msg
from hypothesis import example, given, settings
from hypothesis import strategies as st
import numpy as np
from orientation_controller import conversions, so3
from orientation_controller.conversions import (
    FRAME_MISMATCH, NO_ORIENTATION, NON_FINITE, RejectedMessage, ZERO_NORM_QUATERNION)
import pytest

NAN, INF = math.nan, math.inf
FUZZ = settings(deadline=None, max_examples=300, derandomize=True)


def _imu(q=IDENTITY, covariance0=0.0):
    msg = imu_msg(q)
    msg.orientation_covariance[0] = covariance0
    return msg


def _reason(msg):
    with pytest.raises(RejectedMessage) as caught:
        conversions.orientation_from_msg(msg)
    return caught.value.reason


@pytest.mark.parametrize('make', [pose_msg, odometry_msg, _imu])
def test_orientations_are_normalised_with_their_frames(make):
    """A quaternion of norm 2 is halved; the frames are (reference, body) as REP-145 says."""
    q, frame, body = conversions.orientation_from_msg(make((0.0, 0.0, 1.2, 1.6)))
    assert q == pytest.approx((0.0, 0.0, 0.6, 0.8), abs=1e-16)
    assert (frame, body) == {pose_msg: ('world', ''), odometry_msg: ('world', 'chassis'),
                             _imu: ('', 'imu_link')}[make]


@pytest.mark.parametrize('make', [pose_msg, odometry_msg, _imu])
@pytest.mark.parametrize('q, reason', [
    ((NAN, 0.0, 0.0, 1.0), NON_FINITE), ((0.0, 0.0, 0.0, -INF), NON_FINITE),
    ((0.0, 0.0, 0.0, 0.0), ZERO_NORM_QUATERNION), ((5e-7, 0.0, 0.0, 5e-7), ZERO_NORM_QUATERNION)])
def test_a_bad_quaternion_is_rejected_for_its_reason_in_every_type(make, q, reason):
    """A NaN or inf in the orientation is non_finite; a norm below 1e-6 zero_norm_quaternion."""
    assert _reason(make(q)) == reason


@pytest.mark.parametrize('make', [pose_msg, odometry_msg])
@pytest.mark.parametrize('position', [(NAN, 0.0, 0.0), (0.0, 0.0, INF)])
def test_a_non_finite_position_rejects_a_pose(make, position):
    """The position is not used, but a NaN or inf in it says the message is broken."""
    assert _reason(make(IDENTITY, position=position)) == NON_FINITE


def test_an_imu_without_orientation_is_rejected_by_the_rep_145_flag():
    """orientation_covariance[0] = -1 is no_orientation; NaN there is non_finite."""
    assert _reason(_imu(covariance0=-1.0)) == NO_ORIENTATION
    assert _reason(_imu(covariance0=NAN)) == NON_FINITE
    conversions.orientation_from_msg(_imu(covariance0=-0.5))
    unused = _imu()
    unused.angular_velocity.x = NAN
    conversions.orientation_from_msg(unused)


SPECIAL_FLOATS = (0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1e-300, 1e-7, 1e-6, 1.0, -1.0,
                  1e300, -1.7976931348623157e308, NAN, INF, -INF)
any_floats = st.one_of(st.floats(), st.floats(width=32), st.sampled_from(SPECIAL_FLOATS),
                       st.floats(-1.0, 1.0))
scaled_quaternions = st.builds(
    lambda q, exponent: tuple(c * 10.0 ** exponent for c in q),
    st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: max(map(abs, q)) >= 0.5),
    st.integers(-320, 307))
quaternions = st.one_of(st.tuples(*[any_floats] * 4), scaled_quaternions)
vectors = st.tuples(any_floats, any_floats, any_floats)


def _squared_norm(values):
    return sum(Fraction(v) ** 2 for v in values)


@FUZZ
@given(vectors, quaternions)
def test_any_pose_gives_a_unit_quaternion_or_a_documented_rejection(position, q):
    """It is q / |q| to 1e-12, or non_finite exactly for NaN or inf, or a norm below 1e-6."""
    msg = pose_msg(q, position=position).pose
    fields = tuple(position) + tuple(q)
    try:
        unit = conversions.quaternion_from_pose_msg(msg)
    except RejectedMessage as error:
        if not all(map(math.isfinite, fields)):
            assert error.reason == NON_FINITE
        else:
            assert error.reason == ZERO_NORM_QUATERNION
            assert _squared_norm(q) < Fraction(so3.QUATERNION_MIN_NORM * (1 + 1e-12)) ** 2
        return
    assert all(map(math.isfinite, fields))
    assert _squared_norm(q) > Fraction(so3.QUATERNION_MIN_NORM * (1 - 1e-12)) ** 2
    scaled = np.divide(q, max(map(abs, q)))
    np.testing.assert_allclose(unit, scaled / np.linalg.norm(scaled), rtol=0, atol=1e-12)


@FUZZ
@given(vectors, vectors)
@example(linear=(0.0, NAN, 0.0), angular=(1.0, -2.0, 3.0))
@example(linear=(4.0, 5.0, 6.0), angular=(0.0, -INF, 0.0))
def test_any_twist_gives_its_angular_part_bit_for_bit_or_non_finite(linear, angular):
    """The angular part comes back bit for bit, or a NaN or inf in any field is non_finite."""
    values = tuple(linear) + tuple(angular)
    try:
        w = conversions.angular_velocity_from_twist_msg(twist_msg(angular, linear=linear).twist)
    except RejectedMessage as error:
        assert error.reason == NON_FINITE and not all(map(math.isfinite, values))
        return
    assert all(map(math.isfinite, values))
    assert [c.hex() for c in w] == [float(c).hex() for c in angular]


@FUZZ
@given(st.one_of(st.text(), st.text(min_size=65, max_size=300)),
       st.one_of(st.text(max_size=100), st.sampled_from(['', 'world'])))
@example(frame_id='world', expected='world')
def test_any_frame_pair_is_checked_and_a_long_frame_is_shortened(frame_id, expected):
    """frame_mismatch exactly when both are set and differ; a frame is quoted to 64 chars."""
    # The message with a source is pinned in test_core.py.
    try:
        conversions.check_frame_id(frame_id, expected)
    except RejectedMessage as error:
        assert error.reason == FRAME_MISMATCH and frame_id and expected
        assert frame_id != expected
        if len(frame_id) > 64:
            assert frame_id not in str(error) and f"'{frame_id[:61]}...'" in str(error)
        elif len(expected) <= 64:
            assert str(error) == f"frame_id '{frame_id}' is not '{expected}'"
        return
    assert not (frame_id and expected and frame_id != expected)
