"""orientation_controller.trajectory: the slerp, the tangent-space cubic, holds, refusals."""

import math

from helpers import assert_close, IDENTITY, TILTED
import numpy as np
from orientation_controller import so3, trajectory
from orientation_controller.control_law import error_vector_from_quaternions, ZERO
from orientation_controller.conversions import NON_FINITE, RejectedMessage, ZERO_NORM_QUATERNION
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation, Slerp

S = 1_000_000_000  # ns per second
T0 = 10 * S  # the first waypoint
OFFSETS = (0, 7 * S // 10, 19 * S // 10, 25 * S // 10)  # segments of 0.7, 1.2 and 0.6 s
D = 20_000  # ns, the half step of the central differences: 2e-5 s
KINDS = ['slerp', 'cubic']


def _distance(q, p):
    """Return the angle between two orientations, whatever the signs of q and p."""
    return math.hypot(*error_vector_from_quaternions(q, p))


def _random(seed, kind):
    """Return a Trajectory through random waypoints (and rates up to a few rad/s) at OFFSETS."""
    quaternions = [tuple(q) for q in Rotation.random(len(OFFSETS), random_state=seed).as_quat()]
    velocities = None
    if kind == 'cubic':
        velocities = [tuple(w) for w in np.random.default_rng(seed).normal(0, 1.5, (4, 3))]
    times = [T0 + offset for offset in OFFSETS]
    return trajectory.Trajectory(times, quaternions, velocities), times, quaternions, velocities


def _limit(traj, t, side):
    """Return the rate at t from one side (-1 left, +1 right), extrapolated from t + side ns."""
    return 2.0 * np.array(traj.sample(t + side)[1]) - traj.sample(t + 2 * side)[1]


@pytest.mark.parametrize('angle', [0.0, 1e-200, 1e-9, 1e-3, 0.5, 1.0 - 1e-12, 1.0, 2.0, math.pi])
def test_left_jacobian_and_its_inverse_are_the_integral_of_exp_and_its_inverse(angle):
    """J_l(v) = int_0^1 exp(s S(v)) ds: the top right block of expm([[S(v), I], [0, 0]])."""
    v, u = angle * TILTED, np.array([0.3, -1.2, 0.7])
    block = np.zeros((6, 6))
    block[:3, :3], block[:3, 3:] = so3.skew(v), np.eye(3)
    jacobian = expm(block)[:3, 3:]
    assert_close(trajectory.left_jacobian_times(v, u), jacobian @ u, 1e-15)
    assert_close(trajectory.inverse_left_jacobian_times(v, u), np.linalg.solve(jacobian, u), 2e-15)


def test_slerp_is_scipys_at_the_constant_rate_phi_over_h():
    """Between two waypoints 0.8 s apart, R(t) is scipy's Slerp and w = log(R_1 R_0^T) / h."""
    q0, q1 = tuple(Rotation.random(2, random_state=3).as_quat())
    traj = trajectory.Trajectory([T0, T0 + 8 * S // 10], [tuple(q0), tuple(q1)])
    oracle = Slerp([0.0, 0.8], Rotation.from_quat([q0, q1]))
    rate = np.array(error_vector_from_quaternions(q1, q0)) / 0.8
    for t in (1, S // 5, 2 * S // 5, 7 * S // 10, 8 * S // 10 - 1):
        q, w = traj.sample(T0 + t)
        assert _distance(q, oracle(t / S).as_quat()) < 1e-14
        assert_close(w, rate, 1e-15)


@pytest.mark.parametrize('kind', KINDS)
def test_sample_at_each_waypoint_returns_it_and_holds_it_at_rest_beyond_the_ends(kind):
    traj, times, quaternions, velocities = _random(1, kind)
    for t, q in zip(times, quaternions):
        assert traj.sample(t)[0] == q
    assert traj.sample(T0 - S) == (quaternions[0], ZERO) != traj.sample(T0)  # moving at T0
    assert traj.sample(times[-1]) == (quaternions[-1], ZERO) == traj.sample(times[-1] + S)


def test_cubic_meets_every_waypoint_velocity_so_its_rate_is_continuous():
    """The rate at t_i+ is w_i, and at t_i- too (the end of the segment before, via J_l^-1)."""
    traj, times, _, velocities = _random(2, 'cubic')
    limits = [_limit(traj, t, +1) for t in times[:-1]] + [_limit(traj, t, -1) for t in times[1:]]
    assert_close(np.concatenate(limits), np.concatenate(velocities[:-1] + velocities[1:]))


@pytest.mark.parametrize('seed', range(4))
@pytest.mark.parametrize('kind', KINDS)
def test_numerical_derivative_of_the_orientation_matches_the_rate(kind, seed):
    """vee(log(R(t + d) R(t - d)^T)) / 2d against w, inside segments, to O(d^2)."""
    traj, times, _, _ = _random(seed, kind)
    fractions = np.random.default_rng(seed + 10).uniform(0.01, 0.99, (3, 5))
    for t_i, t_next, row in zip(times, times[1:], fractions):
        for t in np.round(t_i + row * (t_next - t_i)).astype(int).tolist():
            q_plus, q_minus = traj.sample(t + D)[0], traj.sample(t - D)[0]
            rate = np.array(error_vector_from_quaternions(q_plus, q_minus)) / (2 * D / S)
            w = traj.sample(t)[1]
            assert np.linalg.norm(rate - w) < 1e-6 * max(1.0, np.linalg.norm(w)), (t, rate, w)


def test_state_and_time_left_from_waiting_to_done():
    traj, times, _, _ = _random(0, 'slerp')
    expected = [(T0 - S, 'waiting', 3.5), (T0, 'following', 2.5), (T0 + 2 * S, 'following', 0.5),
                (times[-1], 'done', 0.0), (times[-1] + S, 'done', 0.0)]
    assert [(traj.state(t), traj.time_left(t)) for t, _, _ in expected] == [
        (state, left) for _, state, left in expected]
    assert (traj.start, traj.end) == (T0, times[-1])


Q1 = (0.0, 0.0, 0.6, 0.8)
REFUSALS = [
    ([], 'no_points'),
    ([(0, Q1, None)] * 3, 'too_many_points'),
    ([(-1, Q1, None)], 'times_not_increasing'),
    ([(S, Q1, None), (S, Q1, None)], 'times_not_increasing'),
    ([(S, Q1, None), (S // 2, Q1, None)], 'times_not_increasing'),
    ([(0, (math.nan, 0.0, 0.0, 1.0), None)], NON_FINITE),
    ([(0, Q1, (0.0, math.inf, 0.0))], NON_FINITE),
    ([(0, (0.0, 0.0, 0.0, 0.0), None)], ZERO_NORM_QUATERNION),
    ([(0, (0.0, 0.0, 0.0, 1e-7), None)], ZERO_NORM_QUATERNION),
    ([(0, Q1, ZERO), (S, Q1, None)], 'partial_velocities')]


@pytest.mark.parametrize('points, reason', REFUSALS)
def test_trajectory_from_points_refuses_with_the_reason(points, reason):
    with pytest.raises(RejectedMessage) as refusal:
        trajectory.trajectory_from_points(0, T0, points, max_points=2)
    assert refusal.value.reason == reason and reason in trajectory.TRAJECTORY_REASONS


@pytest.mark.parametrize('velocity', [None, ZERO])
@pytest.mark.parametrize('start', [0, T0 + 2 * S])
def test_a_late_first_point_is_reached_from_the_measured_orientation(start, velocity):
    """The first point 1 s after max(now, start): q_now is held until then, then slerped."""
    q_now = tuple(Rotation.from_rotvec([0.0, 1.0, 0.0]).as_quat())
    begin = max(start, T0)
    on_time = trajectory.trajectory_from_points(start, T0, [(0, Q1, velocity)], 10, q_now=q_now)
    assert on_time.start == begin and on_time.sample(T0)[0] == Q1  # no point to prepend
    points = [(S, (0.0, 0.0, 3.0, 4.0), velocity)]  # normalised to Q1
    traj = trajectory.trajectory_from_points(start, T0, points, 10, q_now=q_now)
    assert traj.start == begin and traj.end == begin + S
    assert traj.sample(T0)[0] == q_now == traj.sample(begin)[0]
    assert _distance(traj.sample(begin + S - 1)[0], Q1) < 1e-8
    assert traj.sample(begin + S) == (Q1, ZERO)
    no_prepend = trajectory.trajectory_from_points(start, T0, points, 10)
    assert no_prepend.start == begin + S and no_prepend.sample(T0)[0] == Q1


def test_a_trajectory_started_in_the_past_is_sampled_where_it_is_now():
    _, _, quaternions, velocities = _random(5, 'cubic')
    points = list(zip(OFFSETS, quaternions, velocities))
    start = T0 - 15 * S // 10
    traj = trajectory.trajectory_from_points(start, T0, points, 10, q_now=IDENTITY)
    reference = trajectory.Trajectory([start + o for o in OFFSETS], quaternions, velocities)
    assert traj.start == start and traj.sample(T0) == reference.sample(T0)


def test_body_frame_velocities_are_rotated_by_their_waypoint():
    w_body = (0.3, -0.2, 0.5)
    points = [(0, Q1, ZERO), (S, Q1, w_body), (2 * S, Q1, ZERO)]
    traj = trajectory.trajectory_from_points(0, T0, points, 10, velocity_frame='body')
    assert_close(traj.sample(T0 + S)[1], so3.rotate(Q1, w_body), 1e-15)


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('degrees', [179.9, 180.0])
def test_half_turn_segments_are_finite_and_meet_their_end_points(degrees, kind):
    q1 = so3.quaternion_from_rotation_vector(*(math.radians(degrees) * TILTED))
    velocities = [(0.5, 0.0, 0.0), (0.0, -0.4, 0.2)] if kind == 'cubic' else None
    traj = trajectory.Trajectory([T0, T0 + S], [IDENTITY, q1], velocities)
    samples = [traj.sample(T0 + k * S // 64) for k in range(65)]
    assert np.isfinite([list(q) + list(w) for q, w in samples]).all()
    assert _distance(traj.sample(T0 + S - 1)[0], q1) < 1e-8
    if kind == 'slerp':  # the short way: half of the angle by half time
        assert _distance(samples[32][0], IDENTITY) == pytest.approx(math.radians(degrees) / 2)
    else:
        assert_close(_limit(traj, T0 + S, -1), velocities[1])
