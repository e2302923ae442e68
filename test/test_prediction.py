"""Pose prediction against scipy's composition of exp(S(w tau)) over each held command."""

from helpers import MS, quaternion_about, TILTED
import numpy as np
from orientation_controller.prediction import CommandHistory, MAX_COMMANDS
from orientation_controller.testing import Harness
import pytest
from scipy.spatial.transform import Rotation

Q0 = tuple(Rotation.from_rotvec([0.3, -1.1, 0.5]).as_quat())


def held(times, commands, taken, now):
    """Return scipy's Q0 turned by each command over its share of [taken, now]."""
    cuts = sorted({taken, now, *(t for t in times if taken < t < now)})
    r = Rotation.from_quat(Q0)
    for start, end in zip(cuts, cuts[1:]):
        i = np.searchsorted(times, start, side='right') - 1  # the command in force, if any
        if i >= 0:
            step = Rotation.from_rotvec(commands[i][0] * (end - start) * 1e-9)
            r = step * r if commands[i][1] == 'world' else r * step
    return r


@pytest.mark.parametrize('frames', [('world',), ('body',), ('world', 'body')])
def test_prediction_applies_each_held_command_in_order_exactly(frames):
    """From inside a segment, before the first, after the last, to 1e-13 rad of scipy."""
    rng = np.random.default_rng(3)
    times = [int(t) * MS for t in np.cumsum(rng.integers(1, 20, 40))]
    commands = [(rng.standard_normal(3) * 2.0, rng.choice(frames)) for _ in times]
    history = CommandHistory()
    for t, (w, frame) in zip(times, commands):
        history.record(t, tuple(w), frame)
    # The second interval goes on from the first; the others start afresh.
    for taken, now in ((times[5] - 3, times[12] + 2), (times[5] - 3, times[30] + 4 * MS),
                       (times[3] + 1, times[3] + 7), (0, times[2]),
                       (times[-1] + 1, times[-1] + 50 * MS)):
        predicted = Rotation.from_quat(history.predict(Q0, taken, now))
        assert (predicted * held(times, commands, taken, now).inv()).magnitude() < 1e-13, now
    assert history.predict(Q0, times[9], times[8]) == Q0


def test_history_is_bounded_and_forgets_only_what_later_poses_cannot_need():
    """forget_before keeps the command in force; a clock step back forgets everything."""
    history = CommandHistory()
    for n in range(3 * MAX_COMMANDS):
        history.record(n * MS, (0.0, 0.0, 1e-3 * (n % 7)), 'body')
    assert len(history) <= MAX_COMMANDS
    taken, now = (3 * MAX_COMMANDS - 10) * MS + 5, 3 * MAX_COMMANDS * MS
    before = history.predict(Q0, taken, now)
    history.forget_before(taken)
    assert len(history) == 10 and history.predict(Q0, taken, now) == before
    history.record(now - MS // 2, (0.0, 1.0, 0.0), 'world')  # inside what was predicted
    assert history.predict(Q0, taken, now) != before
    history.record(0, (1.0, 0.0, 0.0), 'world')
    assert len(history) == 1 and history.predict(Q0, 0, MS) != Q0
    with pytest.raises(ValueError, match='frame must be'):
        history.record(MS, (0.0, 0.0, 0.0), 'tool')


def lockstep_errors(gains, axis, alpha0, seconds, frame, prediction, plant, **controller):
    """Return the harness, stepped for seconds, and eps . axis of each ~/error from alpha0."""
    with Harness(controller={'gains': gains, 'control_rate': 100.0, 'command_frame': frame,
                             'pose_prediction': prediction, 'input_age_source': 'stamp',
                             **controller},
                 plant={'rate': 100.0, 'command_frame': frame, **plant}, sim_time=True) as h:
        h.set_target(quaternion_about(axis, alpha0))
        h.advance(seconds)
    return h, np.array([np.dot(eps, axis) for _, eps in h.errors()])


# (command frame, plant, k): poses two periods old, 1.37 periods old, and 20 poses then none
# for 0.31 s (the pattern's mean is one period at the plant's rate: 10 ms between the others).
DELAYS = {'latency-2T-world': ('world', {'pose_latency': 0.02}, 20.0),
          'latency-1.37T-body': ('body', {'pose_latency': 0.0137}, 20.0),
          'dropout-body': ('body', {'publish_pattern': [1.0] * 20 + [31.0],
                                    'rate': 100.0 * 21 / 51}, 3.0)}


@pytest.mark.parametrize('case', sorted(DELAYS))
def test_with_prediction_a_late_or_missing_pose_leaves_the_no_delay_loop(case):
    """Predicted, each step's error is x[n+1] = (1 - k T) x[n] to 1e-9 rad; not without."""
    frame, plant, k = DELAYS[case]
    for prediction in (True, False):
        _, y = lockstep_errors([k] * 3, TILTED, 0.5, 0.6, frame, prediction, plant)
        model = 0.5 * (1.0 - k * 0.01) ** np.arange(len(y))
        assert len(y) > 50
        assert (np.max(np.abs(y - model)) < 1e-9) == prediction, prediction


def test_prediction_makes_the_one_period_late_body_frame_loop_converge():
    """Unpredicted (the watchdog off), the 10 ms old pose keeps this K swinging, 0.6 to 2.2 rad."""
    gains = [86.599, -12.07, 7.033, -12.07, 37.379, 39.261, 7.033, 39.261, 54.557]
    axis = np.array([-0.538, -0.781, -0.317]) / np.linalg.norm([-0.538, -0.781, -0.317])
    for prediction in (True, False):
        h, _ = lockstep_errors(gains, axis, 0.973, 4.0, 'body', prediction,
                               {'pose_latency': 0.01}, divergence_time=1.0 if prediction else 0.0)
        _, angles = h.error_history()
        if prediction:
            assert np.linalg.norm(h.true_errors()[-1][1]) < 1e-6
        else:
            assert min(angles[-100:]) > 0.5 and max(angles[-100:]) > 1.8
