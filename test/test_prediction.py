"""Pose prediction against scipy's composition of exp(S(w tau)) over each held command."""

import numpy as np
from orientation_controller.prediction import CommandHistory, MAX_COMMANDS
import pytest
from scipy.spatial.transform import Rotation

MS = 1_000_000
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
    """From inside a segment, before the first and after the last, to 1e-13 rad of scipy."""
    rng = np.random.default_rng(3)
    times = [int(t) * MS for t in np.cumsum(rng.integers(1, 20, 40))]
    commands = [(rng.standard_normal(3) * 2.0, rng.choice(frames)) for _ in times]
    history = CommandHistory()
    for t, (w, frame) in zip(times, commands):
        history.record(t, tuple(w), frame)
    for taken, now in ((times[3] + 1, times[3] + 7), (times[5] - 3, times[30] + 4 * MS),
                       (0, times[2]), (times[-1] + 1, times[-1] + 50 * MS)):
        predicted = Rotation.from_quat(history.predict(Q0, taken, now))
        error = (predicted * held(times, commands, taken, now).inv()).magnitude()
        assert error < 1e-13, (taken, now)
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
    history.record(0, (1.0, 0.0, 0.0), 'world')
    assert len(history) == 1 and history.predict(Q0, 0, MS) != Q0
    with pytest.raises(ValueError, match='frame must be'):
        history.record(MS, (0.0, 0.0, 0.0), 'tool')
