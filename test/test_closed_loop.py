"""Closed-loop tests: the controller drives the mock plant, and the numbers follow eq. (22)."""

import contextlib
import io
import math
import subprocess
import sys

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from helpers import Executables, key_values, pose_msg, ProbeNode, quaternion_about, stop
import numpy as np
from orientation_controller import control_law
from orientation_controller.sampled_loop import sampled_error_model
from orientation_controller.testing import Harness
from orientation_controller.runtime import EXECUTORS
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

CONTROL_RATE = 100.0
TILTED = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
CONVERGED = 1e-3

# The lockstep harness (sim_time=True) makes every run the same: the controller, the plant
# and the target tick at multiples of their periods on a simulated clock, and a control
# step sees the pose of a known age. For K = k I, a target about a fixed axis a and a body
# that starts on that axis, every command lies along a, so the measured error y[n] = eps . a
# follows the scalar sampled model below exactly; only rounding separates the two.
EXACT = 1e-9


def converge(h, timeout):
    """Wait until the controller's and the true error are both below CONVERGED."""
    def done():
        true = h.true_errors()
        return h.error_angle() < CONVERGED and bool(true) and (
            np.linalg.norm(true[-1][1]) < CONVERGED)
    return h.wait_for(done, timeout)


def measured_along(h, axis):
    """Return the stamps and eps . axis of each control step's ~/error."""
    errors = h.errors()
    return (np.array([t for t, _ in errors]),
            np.array([np.dot(e, axis) for _, e in errors]))


def lockstep(k, control_rate=CONTROL_RATE, plant_rate=CONTROL_RATE, pose_first=True,
             controller=None, plant=None, **kwargs):
    """Return a lockstep Harness with K = k I at the given rates."""
    return Harness(controller={'gains': [k] * 3, 'control_rate': control_rate,
                               **(controller or {})},
                   plant={'rate': plant_rate, **(plant or {})}, sim_time=True,
                   pose_first=pose_first, **kwargs)


@pytest.mark.parametrize('k', [1.0, 2.0, 5.0, 20.0])
@pytest.mark.parametrize('alpha0', [0.5, 2.0, 3.0])
def test_regulation_error_follows_the_sampled_model_at_every_step(k, alpha0):
    """K = k I, pose of age 0: y[n+1] = (1 - k T) y[n] at every step, to 1e-9 rad."""
    with lockstep(k, plant_rate=200.0) as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        # (1 - k T)^n < exp(-k n T): this takes the error below CONVERGED.
        h.advance(math.log(alpha0 / CONVERGED) / k + 0.05)
        times, y = measured_along(h, TILTED)
        final = np.linalg.norm(h.true_errors()[-1][1])
    model = sampled_error_model(alpha0, k, 1.0 / CONTROL_RATE, 0.0, len(y))
    np.testing.assert_allclose(y, model, rtol=0.0, atol=EXACT)
    np.testing.assert_allclose(np.diff(times), 1.0 / CONTROL_RATE, rtol=0.0, atol=1e-12)
    assert y[0] == pytest.approx(alpha0, abs=EXACT)
    assert final < CONVERGED
    # Sampled, the decay is (1 - k T)^n against exp(-k n T) in continuous time (eq. 22).
    n = np.arange(len(y))
    continuous = alpha0 * np.exp(-k * n / CONTROL_RATE)
    assert np.max(np.abs(y - continuous)) <= alpha0 * (k / CONTROL_RATE)


# The stability map (doc/theory.md, "The sampled loop"): with one sample of delay,
# x[n+1] = x[n] - k T x[n-1] is monotone up to k T = 0.25 (a double root at 1/2 there),
# converges with overshoot below 1, is marginal at 1 and unstable beyond; with none,
# x[n+1] = (1 - k T) x[n] is monotone below 1, alternates between 1 and 2, diverges beyond.
STABILITY_MAP = {
    ('one_sample', 0.1): 'monotone', ('one_sample', 0.2): 'monotone',
    ('one_sample', 0.25): 'monotone', ('one_sample', 0.5): 'oscillatory',
    ('one_sample', 0.9): 'oscillatory', ('one_sample', 1.0): 'marginal',
    ('one_sample', 1.2): 'unstable',
    ('none', 0.5): 'monotone', ('none', 0.9): 'monotone', ('none', 1.5): 'oscillatory',
    ('none', 1.9): 'oscillatory', ('none', 2.1): 'unstable',
}


def behaviour_of(y, alpha0):
    """Name what a measured error series does: monotone, oscillatory, marginal, unstable."""
    if np.max(np.abs(y)) > 2.0:
        return 'unstable'
    # Below about 1e-16 rad the measured error is rounding, of either sign.
    if np.all(y > -1e-15) and np.all(np.diff(y) <= 1e-15):
        return 'monotone'
    if np.abs(y[-1]) < 1e-2 * alpha0:
        return 'oscillatory'
    if 0.3 * alpha0 < np.max(np.abs(y[-50:])) < 3.0 * alpha0:
        return 'marginal'
    return 'unclassified'


@pytest.mark.parametrize('delay, kT', sorted(STABILITY_MAP), ids=[
    f'{d}-kT{kT}' for d, kT in sorted(STABILITY_MAP)])
def test_stability_map_on_the_running_nodes_matches_the_model_per_step(delay, kT):
    """Each point of the map: the running loop follows its recursion and does as theory says."""
    period = 1.0 / CONTROL_RATE
    k = kT / period
    alpha0 = 0.05
    with lockstep(k, pose_first=delay == 'none') as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        h.wait_for(lambda: bool(h.errors()) and h.error_angle() > 2.0, timeout=1.5)
        _, y = measured_along(h, TILTED)
    tau = 0.0 if delay == 'none' else period
    model = sampled_error_model(alpha0, k, period, tau, len(y))
    np.testing.assert_allclose(y, model, rtol=0.0, atol=EXACT)
    assert behaviour_of(y, alpha0) == STABILITY_MAP[delay, kT]


# Each boundary of the stability hint on the running nodes: (plant rate, pose_first,
# control_rate) and the largest stable gain there. The hint cannot know the phase between
# the clocks, so it judges the worst pose age; each case is set up at that age. Poses at
# 50 Hz: T_eff = 20 ms, stable below 2 / T_eff = 100 with a fresh pose. At 100 Hz with the
# step first, one period of delay: stable below 1 / T = 100. At 200 Hz with the step first,
# a pose 5 ms old: stable below 1 / tau = 200. Event-driven (control_rate 0) on 200 Hz
# poses: a step per pose, of age 0, stable below 2 / T = 400.
HINT_BOUNDARIES = {'pose_slower': (50.0, True, CONTROL_RATE, 100.0),
                   'pose_equal': (100.0, False, CONTROL_RATE, 100.0),
                   'pose_faster': (200.0, False, CONTROL_RATE, 200.0),
                   'event_driven': (200.0, True, 0.0, 400.0)}


@pytest.mark.parametrize('margin', [0.9, 1.1])
@pytest.mark.parametrize('case', sorted(HINT_BOUNDARIES))
def test_stability_hint_of_the_node_agrees_with_the_loop_at_each_boundary(case, margin):
    """
    At each boundary the node's hint and the loop agree.

    Just below the stable gain the hint does not say unstable and the loop converges; just
    above, the hint says unstable and the loop diverges.
    """
    plant_rate, pose_first, control_rate, k_stable = HINT_BOUNDARIES[case]
    alpha0 = 0.05
    with lockstep(margin * k_stable, control_rate=control_rate, plant_rate=plant_rate,
                  pose_first=pose_first) as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        # The node measures the pose interval and judges it on its 1 Hz diagnostics.
        h.advance(1.0)
        hint = h.controller.diagnostic_status()
        kv = key_values(hint)
        diverged = h.wait_for(lambda: h.error_angle() > 2.0, timeout=3.0)
        final = h.error_angle()
    assert float(kv['pose_interval']) == pytest.approx(1.0 / plant_rate, rel=1e-9)
    assert ('is unstable' in kv['stability_hint']) == (margin > 1.0), kv['stability_hint']
    assert diverged == (margin > 1.0), f'final error {final:.3g}'
    if margin < 1.0:
        assert kv['stability_hint'] != 'ok'
        assert final < alpha0 / 100.0


def test_stability_hint_is_logged_once_while_its_verdict_holds(capfd):
    """
    An oscillatory K logs the hint at start-up, and no more while the verdict stays.

    k = 40 at 100 Hz: with the pose interval not yet measured (one period of delay assumed)
    and with the measured 5 ms poses alike, the loop overshoots (monotone only up to 34.3).
    The diagnostics of five seconds re-judge it and must not log it again.
    """
    with lockstep(40.0, plant_rate=200.0) as h:
        h.set_target(quaternion_about(TILTED, 0.5))
        h.advance(5.0)
        kv = key_values(h.controller.diagnostic_status())
    assert 'is oscillatory' in kv['stability_hint']
    assert float(kv['pose_interval']) == pytest.approx(0.005, rel=1e-9)
    assert capfd.readouterr().err.count('the sampled loop is') == 1


@pytest.mark.parametrize('feed_forward', [True, False])
def test_tracking_follows_the_sampled_model_with_and_without_feed_forward(feed_forward):
    """
    A target turning at w about a: each step as the sampled model says.

    With w_d on desired_twist the error decays as in regulation; without it, it settles at
    |w| / k.
    """
    k, omega, alpha0 = 2.0, 0.5, 0.4
    with lockstep(k, target_rate=CONTROL_RATE) as h:
        h.set_target(quaternion_about(TILTED, alpha0), angular_velocity=omega * TILTED,
                     feed_forward=feed_forward)
        h.advance(4.0)
        _, y = measured_along(h, TILTED)
        true = h.true_errors()
    period = 1.0 / CONTROL_RATE
    drift = 0.0 if feed_forward else omega * period
    # The first step comes one period after the target started to turn, the body at rest.
    model = sampled_error_model(alpha0 + omega * period, k, period, 0.0, len(y), drift)
    np.testing.assert_allclose(y, model, rtol=0.0, atol=EXACT)
    settled = np.linalg.norm(true[-1][1])
    if feed_forward:
        assert settled < CONVERGED
    else:
        assert settled == pytest.approx(omega / k, rel=1e-3)


def test_anisotropic_gains_error_never_increases():
    """With K = diag(1, 3, 6) the error angle never increases (the Lyapunov argument)."""
    with Harness(controller={'gains': [1.0, 3.0, 6.0]}, sim_time=True) as h:
        h.set_target(quaternion_about(TILTED, 2.0))
        assert h.wait_for(lambda: h.error_angle() < 0.1, timeout=8.0)
        _, angles = h.error_history()
    increases = np.diff(angles)
    # The plant is noise-free, so the floor is rounding in the log map.
    assert increases.max() <= 1e-12, f'largest increase {increases.max():.3g} rad'


def test_saturation_bounds_every_command_and_still_converges():
    """With max_angular_velocity set, no command exceeds it, and the loop converges."""
    limit = 1.0
    with Harness(controller={'gains': [2.0] * 3, 'max_angular_velocity': limit},
                 sim_time=True) as h:
        h.set_target(quaternion_about(TILTED, 2.0))
        assert converge(h, timeout=10.0)
        norms = [np.linalg.norm(w) for _, w in h.commands()]
        _, angles = h.error_history()
    assert max(norms) <= limit * (1.0 + 1e-12)
    saturated = sum(n > limit * (1.0 - 1e-9) for n in norms)
    # Saturated from 2 rad down to limit / k = 0.5 rad: 1.5 s of 100 Hz steps.
    assert saturated == pytest.approx(150, abs=2), 'saturation was not active as long'
    assert np.diff(angles).max() <= 1e-12


def _curve(command_frame, q0, q_target, k=2.0):
    with Harness(controller={'gains': [k] * 3, 'command_frame': command_frame},
                 plant={'command_frame': command_frame,
                        'initial_orientation': list(q0)}, sim_time=True) as h:
        h.set_target(q_target)
        # From 2.6 rad, exp(-2 t) is below 1e-3 after 3.9 s.
        h.advance(4.5)
        return h.error_history()


def test_body_frame_gives_the_same_error_curve_as_world_frame():
    """Controller and plant both in the body frame follow the world-frame curve to 1e-12."""
    q0 = quaternion_about((0.0, 1.0, 0.0), 1.2)
    q_target = quaternion_about(TILTED, 1.5)
    (tw, aw), (tb, ab) = (_curve(frame, q0, q_target) for frame in ('world', 'body'))
    assert tw == tb
    assert aw[0] == pytest.approx(np.linalg.norm(
        control_law.error_vector_from_quaternions(q_target, q0)), abs=1e-12)
    np.testing.assert_allclose(ab, aw, rtol=0.0, atol=1e-12)
    assert aw[-1] < CONVERGED


def _reversals(commands):
    """Return how many consecutive command pairs point against each other."""
    w = np.array([c for _, c in commands])
    return int(np.sum(np.einsum('ij,ij->i', w[1:], w[:-1]) < 0.0))


@pytest.mark.parametrize('pi_hysteresis', [0.05, 0.0])
def test_near_pi_under_noise_only_the_hysteresis_keeps_the_command_from_reversing(
        pi_hysteresis):
    """
    A body held within the band near pi under noise: no command reversal with hysteresis.

    The actuator limit holds the body still (1e-6 rad/s), so the measured error stays near
    pi and its axis, taken sample by sample, flips with the noise; the hysteresis keeps one
    side. Without it (pi_hysteresis 0) the same inputs reverse the command.
    """
    with Harness(controller={'gains': [2.0] * 3, 'pi_hysteresis': pi_hysteresis},
                 plant={'orientation_noise': 0.01, 'seed': 7, 'max_angular_velocity': 1e-6},
                 sim_time=True) as h:
        h.set_target(quaternion_about(TILTED, math.pi - 0.005))
        h.advance(2.0)
        commands = h.commands()
        angles = h.error_history()[1]
    assert len(commands) == 200
    assert min(angles) > math.pi - 0.05
    if pi_hysteresis > 0.0:
        assert _reversals(commands) == 0
        # The side kept is one of the two; the long way round shows as an angle above pi.
        assert max(angles) > math.pi
    else:
        assert _reversals(commands) > 20


def test_lockstep_records_are_identical_in_two_runs_and_on_both_executors():
    """The same lockstep scenario, noise included, gives bit-identical records each time."""
    def run(executor):
        with Harness(controller={'gains': [3.0] * 3}, plant={'orientation_noise': 1e-3},
                     sim_time=True, executor=executor) as h:
            h.set_target(quaternion_about(TILTED, 2.5), angular_velocity=(0.0, 0.0, 0.3))
            h.advance(1.0)
            return h.errors(), h.commands(), h.true_errors()
    first = run('events')
    assert run('events') == first
    assert run('single_threaded') == first
    assert len(first[0]) == 100


def test_a_gain_change_through_the_parameter_service_applies_from_the_next_step():
    """In lockstep, set_parameters takes no simulated time; the next step uses the new K."""
    alpha0, period = 1.0, 1.0 / CONTROL_RATE
    with lockstep(2.0, plant_rate=200.0) as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        h.advance(0.5)
        before = len(h.errors())
        results = h.set_parameters(h.controller, gains=[8, 8, 8])
        assert [r.successful for r in results] == [True]
        h.advance(0.5)
        _, y = measured_along(h, TILTED)
    assert before == 50
    first = sampled_error_model(alpha0, 2.0, period, 0.0, before + 1)
    model = first[:before] + sampled_error_model(first[-1], 8.0, period, 0.0, len(y) - before)
    np.testing.assert_allclose(y, model, rtol=0.0, atol=EXACT)


LOCKSTEP_SCENARIO = """
import hashlib, math
from orientation_controller.testing import Harness
with Harness(controller={'gains': [3.0] * 3}, plant={'orientation_noise': 1e-3},
             sim_time=True) as h:
    h.set_target((0.0, 0.0, math.sin(1.25), math.cos(1.25)), angular_velocity=(0.0, 0.0, 0.3))
    h.advance(1.0)
    print(hashlib.sha256(repr((h.errors(), h.commands(), h.true_errors())).encode()).hexdigest())
"""


def test_lockstep_records_are_identical_across_processes(tmp_path):
    """The same scenario in this process and in two others hashes the same, bit for bit."""
    digests = [subprocess.run(
        [sys.executable, '-c', LOCKSTEP_SCENARIO], capture_output=True, text=True,
        check=True, timeout=120, cwd=tmp_path).stdout.split()[-1] for _ in range(2)]
    here = io.StringIO()
    with contextlib.redirect_stdout(here):
        exec(LOCKSTEP_SCENARIO, {})
    digests.append(here.getvalue().split()[-1])
    assert len(set(digests)) == 1, digests
    assert len(digests[0]) == 64


@pytest.mark.slow
@pytest.mark.parametrize('executor', EXECUTORS)
def test_two_robots_in_namespaces_converge_to_their_own_targets(executor):
    """
    Pairs in /r1 and /r2, in one process, each reach their own target with no crosstalk.

    The real-time harness (sim_time False) on each executor: no timing is asserted, and the
    10 s bound is for a step that exp(-3 t) takes below 1e-3 rad in under 3 s.
    """
    targets = {'/r1': quaternion_about(TILTED, 1.0), '/r2': quaternion_about((0, 0, 1), -2.0)}
    harnesses = {ns: Harness(controller={'gains': [3.0] * 3}, namespace=ns, executor=executor)
                 for ns in targets}
    for h in harnesses.values():
        h.__enter__()
    try:
        for ns, h in harnesses.items():
            h.set_target(targets[ns])
        for h in harnesses.values():
            assert converge(h, timeout=10.0)
        for ns, h in harnesses.items():
            now = h.plant.get_clock().now().nanoseconds
            q = h.plant.orientation_at(now)
            assert abs(abs(np.dot(q, targets[ns])) - 1.0) < 1e-6
            assert h.plant.count_publishers(f'{ns}/cmd_vel') == 1
            assert h.controller.count_publishers(f'{ns}/desired_pose') == 1
    finally:
        for h in harnesses.values():
            h.__exit__(None, None, None)


class _Probe(ProbeNode):
    """Publishes a target and records ~/error, in a context of its own (from make_context)."""

    def __init__(self, context):
        super().__init__(context, 'probe')
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.target_pub = self.node.create_publisher(PoseStamped, 'desired_pose', reliable)
        self.errors = []
        self.node.create_subscription(
            Vector3Stamped, 'orientation_controller/error',
            lambda m: self.errors.append(math.hypot(m.vector.x, m.vector.y, m.vector.z)), 100)

    def spin_until(self, condition, timeout, target=None):
        """Spin, publishing target (if given) meanwhile, until condition() or timeout s."""
        feed = None if target is None else lambda: self.target_pub.publish(pose_msg(target))
        return super().spin_until(condition, timeout, feed=feed)


@pytest.fixture
def executables(ros_env, tmp_path):
    """Return an Executables logging to tmp_path; what still runs at the end is killed."""
    with Executables(ros_env, tmp_path) as executables:
        yield executables


@pytest.mark.slow
def test_installed_executables_close_the_loop_and_exit_cleanly(make_context, executables):
    """As ros2 run would: both executables with the shipped YAML converge, then exit 0."""
    processes = [executables.start('mock_plant'), executables.start('orientation_controller')]
    probe = _Probe(make_context())
    try:
        alpha0 = 0.3
        target = quaternion_about(TILTED, alpha0)
        assert probe.spin_until(lambda: bool(probe.errors), 30.0, target), 'no error published'
        # The shipped gains are K = I: the error decays as exp(-t).
        assert probe.spin_until(
            lambda: probe.errors[-1] < CONVERGED, math.log(alpha0 / CONVERGED) + 10.0, target)
        stop(*processes)
    finally:
        probe.destroy()


@pytest.mark.slow
def test_a_target_published_once_is_reached_and_held_by_the_installed_executables(
        make_context, executables):
    """As ros2 topic pub --once: one desired_pose; the loop converges and stays converged."""
    k = 3
    processes = [executables.start('mock_plant'),
                 executables.start('orientation_controller', '-p', f'gains:=[{k}, {k}, {k}]')]
    probe = _Probe(make_context())
    try:
        # First the identity, where the body is: its zero errors reaching the probe show that
        # the controller publishes ~/error to it (it may learn of the probe's subscription
        # later than of its publisher), so that the first error of the step is recorded.
        assert probe.spin_until(lambda: bool(probe.errors), 30.0, (0.0, 0.0, 0.0, 1.0)), (
            'no ~/error')
        assert max(probe.errors) == 0.0
        probe.target_pub.publish(pose_msg((0.0, 0.0, math.sin(math.pi / 4),
                                           math.cos(math.pi / 4))))
        # The shipped pose_timeout is 0.5 s: a target that went stale would stop the loop
        # within a second, long before exp(-3 t) takes 90 degrees below 1e-3 rad.
        assert probe.spin_until(
            lambda: max(probe.errors) > 0.0 and probe.errors[-1] < CONVERGED,
            math.log(math.pi / 2 / CONVERGED) / k + 10.0), \
            f'not converged: last error {probe.errors[-1:]}'
        # The first error after the zeros of the identity is the whole 90 degrees.
        step = next(i for i, e in enumerate(probe.errors) if e > 0.0)
        assert probe.errors[step] == pytest.approx(math.pi / 2, abs=1e-6)
        converged = len(probe.errors)
        # Held: the controller keeps commanding, with no further target, and stays there.
        assert probe.spin_until(lambda: len(probe.errors) >= converged + 200, 30.0)
        assert max(probe.errors[converged:]) < CONVERGED
        stop(*processes)
    finally:
        probe.destroy()
