"""The demo behind make demo: it runs, converges, plots, and says when a phase did not."""

import math
import os
import subprocess
import sys

from orientation_controller import demo
import pytest

# The demo converges in real time: marked slow (README).
pytestmark = pytest.mark.slow


def test_demo_converges_every_phase_and_writes_the_plot(tmp_path):
    """The demo module exits 0 with every phase converged, and writes the PNG."""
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
