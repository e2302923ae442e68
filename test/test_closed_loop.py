"""Closed loops of the controller and the mock plant, in lockstep, against exact models."""

import contextlib
import io
import math
import random
import subprocess
import sys

from helpers import key_values, quaternion_about, TILTED
import numpy as np
from orientation_controller import control_law
from orientation_controller.sampled_loop import delayed_error_model, sampled_error_model
from orientation_controller.testing import Harness, isolated_context
from orientation_controller.testing.harness import ISOLATED_DOMAINS
import pytest

CONTROL_RATE = 100.0
PERIOD = 1.0 / CONTROL_RATE
CONVERGED = 1e-3
EXACT = 1e-9  # rad: rounding, over a few hundred steps of the loop
DIVERGED = 1.0  # rad: a run stops there, well before the log map folds the angle at pi


def measured_along(h, axis):
    errors = h.errors()
    return np.array([t for t, _ in errors]), np.array([np.dot(e, axis) for _, e in errors])


def true_angle(h):
    """Return the latest true error angle: the plant's noise-free state against the target."""
    return float(np.linalg.norm(h.true_errors()[-1][1]))


def lockstep(k, plant_rate=CONTROL_RATE, pose_first=True, controller=None, plant=None,
             **kwargs):
    return Harness(controller={'gains': [k] * 3, 'control_rate': CONTROL_RATE,
                               **(controller or {})},
                   plant={'rate': plant_rate, **(plant or {})}, sim_time=True,
                   pose_first=pose_first, **kwargs)


# (k, plant rate, pose_first, pose age tau, start angle): fresh poses; poses one period old,
# oscillating and diverging; poses of 200 Hz half a period old, the step first.
SAMPLED_CASES = {'fresh-k2': (2.0, 200.0, True, 0.0, 0.9),
                 'fresh-k20': (20.0, 200.0, True, 0.0, 0.5),
                 'one-period-kT0.5': (50.0, 100.0, False, PERIOD, 0.05),
                 'one-period-kT1.2': (120.0, 100.0, False, PERIOD, 0.05),
                 'half-period-k60': (60.0, 200.0, False, 0.5 * PERIOD, 0.05)}


@pytest.mark.parametrize('case', sorted(SAMPLED_CASES))
def test_the_loop_follows_the_sampled_model_at_every_step(case):
    """Each control step's error is the sampled model's for its pose age, to 1e-9 rad."""
    k, plant_rate, pose_first, tau, alpha0 = SAMPLED_CASES[case]
    with lockstep(k, plant_rate, pose_first) as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        # Until it diverges, or ten errors in a row are below 1e-7 rad: from there the model and
        # the loop agree to far better than EXACT, whatever they do.
        h.wait_for(lambda: len(h.errors()) >= 30 and (h.error_angle() > DIVERGED or max(
            h.error_history()[1][-10:]) < 1e-7), timeout=5.0)
        times, y = measured_along(h, TILTED)
        final = true_angle(h)
    model = sampled_error_model(alpha0, k, PERIOD, tau, len(y))
    np.testing.assert_allclose(y, model, rtol=0.0, atol=EXACT)
    np.testing.assert_allclose(np.diff(times), PERIOD, rtol=0.0, atol=1e-12)
    assert len(y) >= 30
    if abs(model[-1]) < CONVERGED:
        # The plant's true state, not only what the controller measured, converged.
        assert final < CONVERGED


@pytest.mark.parametrize('feed_forward', [True, False])
def test_tracking_follows_the_sampled_model_with_and_without_feed_forward(feed_forward):
    """A target turning at w about a: with w_d the error decays as in regulation, else to w / k."""
    k, omega, alpha0 = 2.0, 0.5, 0.4
    # The target publisher ticks with the controller, so its staircase does not show.
    with lockstep(k, target_rate=CONTROL_RATE) as h:
        h.set_target(quaternion_about(TILTED, alpha0), angular_velocity=omega * TILTED,
                     feed_forward=feed_forward)
        h.advance(4.0)
        _, y = measured_along(h, TILTED)
        settled = true_angle(h)
    drift = 0.0 if feed_forward else omega * PERIOD
    # The first step comes one period after the target started to turn, the body at rest.
    model = sampled_error_model(alpha0 + omega * PERIOD, k, PERIOD, 0.0, len(y), drift)
    np.testing.assert_allclose(y, model, rtol=0.0, atol=EXACT)
    if feed_forward:
        assert settled < CONVERGED
    else:
        assert settled == pytest.approx(omega / k, rel=1e-3)


def test_saturation_bounds_every_command_and_still_converges():
    """With max_angular_velocity set, no command exceeds it, and the loop converges."""
    limit = 1.0
    with lockstep(2.0, controller={'max_angular_velocity': limit}) as h:
        h.set_target(quaternion_about(TILTED, 2.0))
        assert h.wait_for(lambda: h.error_angle() < CONVERGED, timeout=10.0)
        norms = [np.linalg.norm(w) for _, w in h.commands()]
        _, angles = h.error_history()
        final = true_angle(h)
    assert max(norms) <= limit * (1.0 + 1e-12)
    saturated = sum(n > limit * (1.0 - 1e-9) for n in norms)
    # Saturated from 2 rad down to limit / k = 0.5 rad: 1.5 s of 100 Hz steps.
    assert saturated == pytest.approx(150, abs=2), 'saturation was not active as long'
    assert np.diff(angles).max() <= 1e-12
    assert final < CONVERGED


def error_curve(q0, q_target, controller_frame, plant_frame, k=2.0):
    with lockstep(k, controller={'command_frame': controller_frame},
                  plant={'command_frame': plant_frame, 'initial_orientation': list(q0)}) as h:
        h.set_target(q_target)
        # From 2.6 rad, exp(-2 t) is below 1e-3 after 3.9 s.
        h.advance(4.5)
        return h.error_history()


def test_body_frame_gives_the_same_error_curve_as_world_frame():
    """Both nodes in the body frame follow the world-frame curve to 1e-12."""
    q0 = quaternion_about((0.0, 1.0, 0.0), 1.2)
    q_target = quaternion_about(TILTED, 1.5)
    tw, aw = error_curve(q0, q_target, 'world', 'world')
    tb, ab = error_curve(q0, q_target, 'body', 'body')
    assert tw == tb
    assert aw[0] == pytest.approx(np.linalg.norm(
        control_law.error_vector_from_quaternions(q_target, q0)), abs=1e-12)
    np.testing.assert_allclose(ab, aw, rtol=0.0, atol=1e-12)
    assert aw[-1] < CONVERGED


def reversals_in_a_pass(seed, pi_hysteresis=0.05):
    """Return the sign changes of w . a in a 1.5 s pass through the pi band, the end angle."""
    axis = np.array([0.6, 0.0, 0.8])
    with lockstep(2.0, controller={'max_angular_velocity': 0.2, 'pi_hysteresis': pi_hysteresis},
                  plant={'orientation_noise': 0.03, 'seed': seed}) as h:
        h.set_target(quaternion_about(axis, math.pi - 1e-3))
        h.advance(1.5)
        along = np.array([np.dot(w, axis) for _, w in h.commands()])
        return int(np.sum(along[1:] * along[:-1] < 0.0)), true_angle(h)


def test_noise_of_0_6_h_reverses_the_command_at_most_once_in_8_passes_through_the_pi_band():
    """From pi - 1e-3 at 0.2 rad/s, noise 0.6 h: at most 1 reversal in 8 passes; no band: many."""
    results = [reversals_in_a_pass(seed) for seed in range(8)]
    assert all(angle < math.pi - 0.15 for _, angle in results)
    assert sum(count for count, _ in results) <= 1
    assert reversals_in_a_pass(0, pi_hysteresis=0.0)[0] > 5


@pytest.mark.parametrize('mounting', [(0.0, 0.0, 1.0, math.pi / 2), (1.0, 0.0, 0.0, math.pi)],
                         ids=['yawed-90', 'upside-down'])
def test_a_mounted_sensor_converges_only_when_the_controller_knows_the_mounting(mounting):
    """An IMU yawed 90 degrees circles, one upside down diverges; with the mounting, exact."""
    q_mount = list(quaternion_about(mounting[:3], mounting[3]))
    finals = []
    for controller in ({}, {'sensor_mounting': q_mount}):
        with lockstep(2.0, 200.0, controller=controller, plant={'sensor_mounting': q_mount}) as h:
            h.set_target(quaternion_about(TILTED, 0.5))
            h.advance(2.0)
            times, y = measured_along(h, TILTED)
            finals.append(true_angle(h))
    np.testing.assert_allclose(y, sampled_error_model(0.5, 2.0, PERIOD, 0.0, len(y)),
                               rtol=0.0, atol=EXACT)
    assert finals[0] > 0.3 and finals[1] < 0.01, finals


def test_a_gain_change_through_the_parameter_service_applies_from_the_next_step():
    """In lockstep, set_parameters takes no simulated time; the next step uses the new K."""
    alpha0 = 1.0
    with lockstep(2.0, plant_rate=200.0) as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        h.advance(0.5)
        before = len(h.errors())
        h.set_parameters(h.controller, gains=[8, 8, 8])
        h.advance(0.5)
        _, y = measured_along(h, TILTED)
    assert before == 50
    first = sampled_error_model(alpha0, 2.0, PERIOD, 0.0, before + 1)
    model = first[:before] + sampled_error_model(first[-1], 8.0, PERIOD, 0.0, len(y) - before)
    np.testing.assert_allclose(y, model, rtol=0.0, atol=EXACT)


LOCKSTEP_SCENARIO = """
import hashlib, math
from orientation_controller.testing import Harness
with Harness(controller={{'gains': [3.0] * 3}}, plant={{'orientation_noise': 1e-3}},
             sim_time=True, executor='{executor}', domain_id={domain}) as h:
    h.set_target((0.0, 0.0, math.sin(1.25), math.cos(1.25)), angular_velocity=(0.0, 0.0, 0.3))
    h.advance(1.0)
    records = h.errors(), h.commands(), h.true_errors()
print(len(records[0]), hashlib.sha256(repr(records).encode()).hexdigest())
"""


def test_lockstep_records_are_identical_in_every_run_process_and_executor(tmp_path):
    """A noisy scenario hashes the same here on both executors and in another process."""
    low, high = ISOLATED_DOMAINS  # two apart, drawn as a harness draws one
    here_domain, other_domain = random.SystemRandom().sample(range(low, high + 1), 2)

    def here(executor):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(LOCKSTEP_SCENARIO.format(executor=executor, domain=here_domain), {})
        return out.getvalue().split()
    # The other process runs meanwhile, on a domain apart from the one here.
    elsewhere = subprocess.Popen(
        [sys.executable, '-c', LOCKSTEP_SCENARIO.format(executor='events', domain=other_domain)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    runs = [here('events'), here('single_threaded')]
    out, err = elsewhere.communicate(timeout=120)
    assert elsewhere.returncode == 0, err
    runs.append(out.split())
    assert all(run == runs[0] for run in runs), runs
    assert runs[0][0] == '100'


def test_two_loops_in_namespaces_of_one_graph_each_record_what_they_record_alone():
    """Loops in /r1 and /r2 of one context, on either executor, record what each does alone."""
    targets = {'/r1': quaternion_about(TILTED, 1.0), '/r2': quaternion_about((0, 0, 1), -2.0)}
    executors = {'/r1': 'events', '/r2': 'single_threaded'}

    def alone(ns):
        with lockstep(6.0, namespace=ns, executor=executors[ns]) as h:
            h.set_target(targets[ns])
            h.advance(1.5)
            return h.errors(), h.commands()
    context = isolated_context()
    try:
        with contextlib.ExitStack() as stack:
            loops = {ns: stack.enter_context(lockstep(
                6.0, namespace=ns, context=context, executor=executors[ns])) for ns in targets}
            for ns, h in loops.items():
                h.set_target(targets[ns])
            # Each scheduler moves its own loop; the other's nodes wait on the same graph. At
            # k = 6 the 2 rad of /r2 are below 1e-3 rad after 1.3 s.
            for ns in ('/r1', '/r2', '/r1', '/r2'):
                loops[ns].advance(0.75)
            for ns, h in loops.items():
                assert (h.plant.count_publishers(f'{ns}/cmd_vel'),
                        h.controller.count_publishers(f'{ns}/desired_pose'),
                        h.controller.count_publishers(f'{ns}/actual_pose')) == (1, 1, 1), ns
                assert true_angle(h) < CONVERGED, ns
            shared = {ns: (h.errors(), h.commands()) for ns, h in loops.items()}
    finally:
        context.try_shutdown()
    for ns in targets:
        assert shared[ns] == alone(ns), ns


ROBOT_ALPHA0 = 0.05  # rad: small, so a diverging loop stays far from pi in 1 s
# (the verdict the hint gives, k, control_rate (0: event-driven), plant {parameter: value}).
CASES = {
    'event-6ms-late-k199': ('unstable', 199.0, 0.0, {'rate': 200.0, 'pose_latency': 0.006}),
    '1kHz-30ms-late-k50': ('unstable', 50.0, 100.0, {'rate': 1000.0, 'pose_latency': 0.03}),
    'event-uneven-k300': ('unstable', 300.0, 0.0, {'rate': 200.0, 'publish_pattern': [0.2, 1.8]}),
    'paired-k190': ('oscillatory', 190.0, 0.0, {'rate': 200.0, 'publish_pattern': [1.99, 0.01]}),
    '1kHz-lag-20ms-k40': ('oscillatory', 40.0, 100.0, {'rate': 1000.0, 'rate_loop_lag': 0.02})}


@pytest.mark.parametrize('case', sorted(CASES))
def test_the_hint_warns_where_the_robot_timing_makes_the_loop_overshoot(case):
    """Late or uneven poses, a rate loop: the hint names the verdict as the error overshoots."""
    verdict, k, control_rate, plant = CASES[case]
    controller = {'control_rate': control_rate, 'input_age_source': 'stamp',
                  'rate_loop_lag': plant.get('rate_loop_lag', 0.0)}
    with lockstep(k, controller=controller, plant=plant) as h:
        h.set_target(quaternion_about(TILTED, ROBOT_ALPHA0))
        # Past the status at 1 s, the first on the measured timing; the overshoots come before.
        h.advance(1.05)
        hint = key_values(h.controller.controller.diagnostic_status())['stability_hint']
        along = [float(np.dot(e, TILTED)) for _, e in h.errors()]
    assert f'the sampled loop is {verdict}' in hint, hint
    assert min(along) < -0.05 * ROBOT_ALPHA0


@pytest.mark.parametrize('latency, lag, prediction', [
    (0.0, 0.03, False), (0.02, 0.02, False), (0.02, 0.02, True)])
def test_a_lagging_rate_loop_with_or_without_late_poses_follows_its_exact_model(
        latency, lag, prediction):
    """The true error at each step is delayed_error_model's to 1e-12; prediction keeps the lag."""
    with lockstep(20.0, controller={'input_age_source': 'stamp', 'rate_loop_lag': lag,
                                    'pose_prediction': prediction},
                  plant={'pose_latency': latency, 'rate_loop_lag': lag}) as h:
        h.set_target(quaternion_about(TILTED, 0.1))
        h.advance(1.0)
        steps = np.array([t for t, _ in h.errors()])
        times, along = np.array([[t, np.dot(e, TILTED)] for t, e in h.true_errors()]).T
    model = delayed_error_model(0.1, 20.0, PERIOD, latency, len(steps), lag, prediction)
    np.testing.assert_allclose(np.interp(steps, times, along), model, rtol=0.0, atol=1e-12)
    assert len(steps) >= 95
