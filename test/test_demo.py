"""The demo behind make demo: it runs, converges, plots, and says when a phase did not."""

import math
import os
import subprocess
import sys

from orientation_controller import demo
import pytest

# The demo converges in real time: marked slow (README).
pytestmark = pytest.mark.slow

# What a loaded machine can take from the demo. A phase's verdict is the median error of its last
# 0.5 s, so the error must be below CONVERGED about MEDIAN_LEAD s before the phase ends. At k = 3
# the theory exp(-k t) takes 2.45 s from 90 degrees, 2.68 s from 179 and 2.22 s from the 45
# degree step of the rotating target (the measured loop is a little faster), which leaves 0.30,
# 0.57 and 1.53 s of the 3.0, 3.5 and 4.0 s phases. A stall spends that only at the start of a
# phase (the new target reaches the controller late) or at its end (the last errors come late or
# not at all). In between it costs nothing: a stalled controller leaves the plant on its last
# command, w = k eps, which for a stall of d takes the error to |1 - k d| of itself, no more than
# exp(-k d) up to k d = 1.28 (0.43 s; the plant's command_timeout is 0.5 s), and a stalled plant
# integrates the command over the real time it took; a stalled demo leaves the rotating target
# old by d, an error of |w_d| d that the loop removes again within that phase's 1.53 s. The
# longest gap between commands in the README's 10-minute soaks was 40 ms (load 0.7 to 2.8), and
# 265 ms before the EventsExecutor at load 4 to 7: even that fits in the first phase, and it
# would have to fall at one end of it. The rotating target's floor, |w_d| times the age of the
# latest target, is 6e-4 rad at most (0.3 rad/s x 2 ms at 500 Hz): below CONVERGED for as long as
# the demo publishes no more than 1.3 ms late on most steps of the last 0.5 s.
MEDIAN_LEAD = 0.25
STALL = 0.25


def test_each_phase_leaves_time_for_a_stall_before_its_verdict():
    """In theory each phase is below CONVERGED at least STALL s before its verdict needs it."""
    for phase in demo.PHASES:
        needed = math.log(phase.angle / demo.CONVERGED) / demo.GAIN
        assert phase.duration - MEDIAN_LEAD - needed >= STALL, phase.name
        if phase.angular_velocity is not None:
            floor = math.hypot(*phase.angular_velocity) / demo.TARGET_RATE
            assert floor < demo.CONVERGED, phase.name


def test_demo_converges_every_phase_and_writes_the_plot(tmp_path):
    """The demo module exits 0 with every phase converged, and writes the PNG."""
    # In real time, with the margins of the comment above (checked by the test before).
    plot = tmp_path / 'demo.png'
    result = subprocess.run(
        [sys.executable, '-m', 'orientation_controller.demo', '--plot', str(plot)],
        env=dict(os.environ), capture_output=True, text=True, timeout=120.0, cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    for phase in demo.PHASES:
        assert f'{phase.name}: converged' in result.stdout
    assert 'every phase converged' in result.stdout
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_phase_is_not_converged_when_its_final_error_is_above_the_threshold():
    """The verdict is the median of the last 0.5 s, not the last sample."""
    phase = demo.Phase('step', 1.0, (0.0, 0.0, 1.0), 3.0)
    assert not phase.converged
    phase.times = [0.1 * i for i in range(30)]
    phase.angles = [1.0 * math.exp(-0.1 * i) for i in range(30)]
    assert not phase.converged
    phase.angles = [1e-4] * 29 + [5e-3]
    assert phase.converged
    phase.angles = [1e-4] * 25 + [5e-3] * 5
    assert not phase.converged
