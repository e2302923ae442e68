"""The sampled loop: control_step held for T on a pose tau old is the exact model."""

import math
import re
import runpy

from helpers import PNG, ROOT
import numpy as np
from orientation_controller import control_law, so3
from orientation_controller.sampled_loop import (
    delayed_error_model, delayed_loop_behaviour, largest_monotone_gain, largest_stable_gain,
    loop_behaviour, LoopBehaviour, LoopTiming, sampled_error_model, sampled_loop_roots,
    stability_hint, StabilityHint)
import pytest

MONOTONE, OSCILLATORY = LoopBehaviour.MONOTONE, LoopBehaviour.OSCILLATORY
MARGINAL, UNSTABLE = LoopBehaviour.MARGINAL, LoopBehaviour.UNSTABLE
DOC = ROOT / 'doc'
GRID = runpy.run_path(str(DOC / 'hint_grid.py'))
Case = GRID['Case']


def _gains(k):
    return control_law.ControlSettings(gains=(k, k, k))


def _closed_loop_errors(k, period, pose_age, steps, y0=0.8, drift=0.0):
    """Return eps . a of each step on the pose tau old, the target moving drift a period."""
    a = np.array([0.48, -0.6, 0.64])
    start = so3.quaternion_from_rotation_vector(0.3, 1.2, -0.7)
    settings = _gains(k)
    body, previous, errors = start, (0.0, 0.0, 0.0), []
    for n in range(steps):
        target = so3.quaternion_multiply(
            so3.quaternion_from_rotation_vector(*((y0 + n * drift) * a)), start)
        command = control_law.control_step(settings, body, target).angular_velocity
        errors.append(float(np.dot(control_law.error_vector_from_quaternions(target, body), a)))
        for w, duration in ((previous, pose_age), (command, period - pose_age)):
            turn = so3.quaternion_from_rotation_vector(*(np.multiply(w, duration)))
            body = so3.quaternion_multiply(turn, body)
        previous = command
    return np.array(errors)


@pytest.mark.parametrize('drift', [0.0, 1e-3])
@pytest.mark.parametrize('kt, ratio', [(0.2, 0.0), (0.9, 0.25), (0.7, 1.0), (1.5, 0.0)])
def test_the_law_in_closed_loop_is_the_exact_sampled_model(kt, ratio, drift):
    """control_step with a held command and a pose tau old follows sampled_error_model."""
    period = 0.01
    k, pose_age = kt / period, ratio * period
    errors = _closed_loop_errors(k, period, pose_age, 60, drift=drift)
    model = sampled_error_model(0.8, k, period, pose_age, 60, drift)
    np.testing.assert_allclose(errors, model, rtol=0, atol=1e-12)


@pytest.mark.parametrize('ratio', [0.0, 0.1, 0.25, 0.3, 1.0])
@pytest.mark.parametrize('period', [1e-3, 0.01, 5.0])
def test_gain_limits_are_where_the_verdict_changes(period, ratio):
    """largest_monotone_gain and largest_stable_gain are the boundaries of loop_behaviour."""
    # At T = 0.01 the closed forms below make these k T = 1/4 and 1 (tau = T), 1 and 2 (tau =
    # 0); between the boundaries the sweep's verdicts, which never improve, pin the rest.
    pose_age = ratio * period
    monotone, stable = largest_monotone_gain(period, pose_age), largest_stable_gain(
        period, pose_age)
    assert monotone == pytest.approx(1.0 / (math.sqrt(period) + math.sqrt(pose_age)) ** 2)
    for k, expected in ((monotone, MONOTONE), (monotone * (1.0 + 1e-4), OSCILLATORY),
                        (stable * (1.0 - 1e-4), OSCILLATORY), (stable, MARGINAL),
                        (stable * (1.0 + 1e-4), UNSTABLE)):
        assert loop_behaviour(k, period, pose_age) is expected, (k, expected)
    assert abs(sampled_loop_roots(stable, period, pose_age)[0]) == pytest.approx(1.0, abs=1e-7)


def test_gain_limits_closed_forms_at_the_ends():
    """1 / (4 T) and 1 / T with tau = T; 1 / T and 2 / T with tau = 0; 4 / T at tau = T / 4."""
    period = 0.01
    assert largest_monotone_gain(period, period) == pytest.approx(25.0, rel=1e-15)
    assert largest_stable_gain(period, period) == pytest.approx(100.0, rel=1e-15)
    assert largest_monotone_gain(period, 0.0) == pytest.approx(100.0, rel=1e-15)
    assert largest_stable_gain(period, 0.0) == pytest.approx(200.0, rel=1e-15)
    assert largest_stable_gain(period, period / 4) == pytest.approx(400.0, rel=1e-15)


@pytest.mark.parametrize('ratio, lag, prediction', [
    (0.0, 0.0, False), (0.25, 0.0, False), (1.0, 0.0, False), (3.4, 0.0, False),
    (0.0, 0.02, False), (2.5, 0.02, False), (2.5, 0.02, True), (2.5, 0.0, True)])
def test_the_verdict_only_worsens_with_the_gain_and_the_model_shows_it(ratio, lag, prediction):
    """Along k the severity never falls; the model decays, overshoots or grows as it says."""
    period = 0.01
    delay, gains = ratio * period, np.linspace(1.0, 600.0, 600)
    verdicts = [delayed_loop_behaviour(k, period, delay, lag, prediction) for k in gains]
    if ratio <= 1.0 and lag == 0.0 and not prediction:
        assert verdicts == [loop_behaviour(k, period, delay) for k in gains]
    # Up to the first unstable gain; beyond it prediction with a lag can be stable again.
    severities = [verdict.severity for verdict in verdicts]
    unstable = severities.index(3)
    assert min(np.diff(severities[:unstable + 1])) >= 0 and severities[0] == 0
    assert min(severities[unstable:]) >= 1
    for k, verdict in zip(gains[::7], verdicts[::7]):
        y = np.array(delayed_error_model(1.0, k, period, delay, 400, lag, prediction))
        if verdict is MONOTONE:
            assert y.min() >= -1e-12 and np.diff(y).max() <= 1e-15, k
        elif verdict is OSCILLATORY:
            assert y.min() < 0.0 and abs(y[-1]) < 1.0, k
        elif verdict is UNSTABLE:  # the envelope grows once the faster modes are gone
            assert abs(y[300:]).max() > abs(y[200:300]).max(), k


@pytest.mark.parametrize('args', [
    (-1.0, 0.01, 0.0), (math.nan, 0.01, 0.0), (1.0, 0.0, 0.0), (1.0, math.inf, 0.0),
    (1.0, 0.01, -1e-9), (1.0, 0.01, 0.02), (1.0, 0.01, math.nan)])
def test_loop_functions_refuse_invalid_arguments(args):
    """A negative or non-finite gain, a period <= 0 and a pose age outside [0, T] raise."""
    for function in (sampled_loop_roots, loop_behaviour):
        with pytest.raises(ValueError, match='must be'):
            function(*args)
    if args[0] == 1.0:
        for function in (largest_monotone_gain, largest_stable_gain):
            with pytest.raises(ValueError, match='must be'):
                function(*args[1:])
    # A k T beyond the float range is UNSTABLE; the roots refuse it.
    assert loop_behaviour(1e308, 10.0, 5.0) is UNSTABLE
    with pytest.raises(ValueError, match='overflows'):
        sampled_loop_roots(1e308, 10.0, 5.0)


@pytest.mark.parametrize('k, control_rate, pose_interval, verdict, worst_age, phrases', [
    # A pose at 50 Hz, control at 1 kHz: k T_eff = 2.4 > 2 + 2 k tau near tau = 0.
    (120.0, 1000.0, 0.02, UNSTABLE, 0.0,
     ('T_eff = 20 ms (the pose interval)', 'tau 0 to 1 ms', 'stable below 100',
      'the pose rate limits it, a higher control_rate cannot help')),
    # A pose at 200 Hz, control at 100 Hz: k tau < 1 and k T < 2, with overshoot.
    (190.0, 100.0, 0.005, OSCILLATORY, 0.005,
     ('T_eff = 10 ms (the control period)', 'tau 0 to 5 ms', 'stable below 200')),
    # Event-driven at 200 Hz: tau = 0 and k T = 2.25 > 2.
    (450.0, 0.0, 0.005, UNSTABLE, 0.0,
     ('event-driven', 'tau = 0', 'the pose rate limits it')),
    # Control 250 Hz, pose 50 Hz: oscillatory at tau = 4 ms, unstable near 0; the worse wins.
    (150.0, 250.0, 0.02, UNSTABLE, 0.0, ('tau 0 to 4 ms',))])
def test_the_hint_gives_the_worst_verdict_over_the_pose_age_and_says_why(
        k, control_rate, pose_interval, verdict, worst_age, phrases):
    """The verdict is the model's at the worse end of tau; the message names the numbers."""
    hint = stability_hint(_gains(k), LoopTiming(control_rate, pose_interval))
    assert isinstance(hint, StabilityHint) and hint.verdict is verdict
    assert f'the sampled loop is {verdict.value}' in hint.message
    for phrase in phrases:
        assert phrase in hint.message
    period = max(pose_interval, 1.0 / control_rate if control_rate else 0.0)
    y = np.array(sampled_error_model(1e-3, k, period, worst_age, 500))
    if verdict is UNSTABLE:
        assert abs(y[-1]) > 1.0
    else:
        assert y.min() < 0.0 and abs(y[-1]) < 1e-6


def test_the_hint_without_a_pose_interval_assumes_one_period_of_delay():
    """Two arguments: none to lambda_max T = 1/4, then oscillatory, marginal, unstable."""
    settings = control_law.ControlSettings(gains=(2.0, 1.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0))
    lambda_max = settings.lambda_max
    assert stability_hint(settings, LoopTiming(4.0 * lambda_max)) is None
    hint = stability_hint(settings, LoopTiming(2.0 * lambda_max))
    assert hint.verdict is OSCILLATORY
    assert 'lambda_max(K) = 3 1/s' in hint.message
    assert f'raise control_rate to {4.0 * lambda_max:.3g} Hz' in hint.message
    assert 'tau = T_eff (pose interval not measured)' in hint.message
    assert stability_hint(settings, LoopTiming(lambda_max)).verdict is MARGINAL
    assert stability_hint(settings, LoopTiming(0.5 * lambda_max)).verdict is UNSTABLE
    # The largest eigenvalue (3.0 here) counts, not the largest diagonal entry (2.0).
    diagonal = control_law.ControlSettings(gains=(2.0, 2.0, 1.0))
    assert stability_hint(diagonal, LoopTiming(10.0)) is None
    assert stability_hint(settings, LoopTiming(10.0)) is not None


@pytest.mark.parametrize('k, pose_interval', [(30.0, 0.02), (190.0, 0.005)])
def test_the_control_rate_the_hint_names_makes_the_loop_monotone(k, pose_interval):
    """At the control_rate the hint names, the hint is gone; 1 % below, it is not."""
    hint = stability_hint(_gains(k), LoopTiming(10.0, pose_interval))
    needed = (1.0 / math.sqrt(k) - math.sqrt(pose_interval)) ** -2
    assert f'raise control_rate to {needed:.3g} Hz' in hint.message
    assert stability_hint(_gains(k), LoopTiming(needed * (1.0 + 1e-9), pose_interval)) is None
    assert stability_hint(_gains(k), LoopTiming(needed * 0.99, pose_interval)) is not None


@pytest.mark.parametrize('timing, message', [
    *[(LoopTiming(100.0, interval), 'pose_interval must be finite and > 0')
      for interval in (0.0, -0.01, math.nan, math.inf)],
    (LoopTiming(100.0, 0.01, -1e-3), 'pose_age must be finite and >= 0'),
    (LoopTiming(100.0, 0.01, 0.0, math.nan), 'rate_loop_lag must be finite and >= 0')])
def test_the_hint_refuses_an_invalid_timing_and_needs_a_rate_or_an_interval(timing, message):
    """An interval not > 0, an age or a lag not >= 0 raise; event-driven with none is None."""
    with pytest.raises(ValueError, match=message):
        stability_hint(_gains(1.0), timing)
    assert stability_hint(_gains(1e6), LoopTiming(0.0)) is None


@pytest.mark.parametrize('control_rate, delay, lag, prediction', [
    (0.0, 0.013, 0.0, False), (0.0, 0.031, 0.02, False), (0.0, 0.013, 0.02, True),
    (200.0, 0.0123, 0.01, False), (200.0, 0.0123, 0.0, True)])
def test_the_delayed_model_is_the_loop_simulated_with_its_event_timing(
        control_rate, delay, lag, prediction):
    """Poses at 200 Hz delay late, steps 1.5 ms after each: the errors are the model's."""
    errors = Case(60.0, control_rate, 200.0, delay, lag, prediction=prediction).simulate(
        0.0, 0.3)[0]
    age = delay + (1.5e-3 if control_rate else 0.0)
    model = delayed_error_model(1.0, 60.0, 5e-3, age, len(errors), lag, prediction)
    # Rounding, relative to the largest error of a run that diverges.
    np.testing.assert_allclose(errors, model, rtol=0.0, atol=1e-12 * np.abs(model).max())


# (k, control_rate, pose_rate, other Case fields, the hint's verdict, a phrase of its
# advice); the simulated loop diverges where the verdict is unstable, else overshoots.
RATE_LOOP = "robot's rate loop limits"
ROBOT_TIMING = {
    'event-200Hz-6ms-late-k199': (199.0, 0.0, 200.0, {'latency': 0.006}, UNSTABLE, 'prediction'),
    'event-200Hz-10ms-late-k150': (150.0, 0.0, 200.0, {'latency': 0.01}, UNSTABLE, 'prediction'),
    '100Hz-poses-1kHz-30ms-late-k50': (50.0, 100.0, 1000.0, {'latency': 0.03}, UNSTABLE,
                                       'prediction'),
    'event-200Hz-bunched-k190': (190.0, 0.0, 200.0, {'bunched': True}, OSCILLATORY, 'pose rate'),
    'event-200Hz-bunched-k250': (250.0, 0.0, 200.0, {'bunched': True}, UNSTABLE, 'pose rate'),
    'event-200Hz-uneven-k300': (300.0, 0.0, 200.0, {'pattern': (0.2, 1.8)}, UNSTABLE, 'pose rate'),
    '100Hz-lag-20ms-k40': (40.0, 100.0, 1000.0, {'lag': 0.02}, OSCILLATORY, RATE_LOOP),
    '100Hz-lag-50ms-k55': (55.0, 100.0, 1000.0, {'lag': 0.05}, OSCILLATORY, RATE_LOOP)}


@pytest.mark.parametrize('name', sorted(ROBOT_TIMING))
def test_the_hint_warns_where_robot_timing_makes_the_loop_overshoot_or_diverge(name):
    """On the timing a node measures (largest interval, stamped age) the hint is not silent."""
    k, control_rate, pose_rate, fields, verdict, phrase = ROBOT_TIMING[name]
    case = Case(k, control_rate, pose_rate, **fields)
    simulated, timing = case.outcome()
    hint = case.hint(timing)
    outcome = 'diverges' if verdict is UNSTABLE else 'overshoots'
    assert simulated == outcome and hint.verdict is verdict, (simulated, hint)
    assert f'the sampled loop is {verdict.value}' in hint.message and phrase in hint.message


def test_the_hint_is_never_silent_where_the_simulated_loop_overshoots_on_a_grid_slice():
    """doc/hint_grid.py --quick: no silent overshoot or divergence, few false alarms."""
    _, silent, false_alarms = GRID['summary'](rows := GRID['evaluate'](GRID['grid'](True)))
    assert silent == [] and len(rows) > 150
    assert len(false_alarms) <= 0.02 * len(rows)


def test_stability_map_draws_the_measured_runs_on_their_model(tmp_path, capfd):
    """The script writes the PNG, and each run's dots lie on its model line to rounding."""
    script = runpy.run_path(str(DOC / 'stability_map.py'))
    out = tmp_path / 'map.png'
    script['main'](['--out', str(out), '--duration', '0.05', '--products', '0.9'])
    assert out.read_bytes().startswith(PNG)
    deviations = re.findall(r'largest \|measured - model\| (\S+) rad', capfd.readouterr().out)
    assert len(deviations) == len(script['CASES'])
    assert max(float(d) for d in deviations) < 1e-12
