"""The demo behind make demo: it converges with room for a stall, plots, and says when not."""

import math
import re

from helpers import PNG, ROOT
from orientation_controller import demo
import pytest

# A phase's verdict is the median error of its last 0.5 s, so the error must be below
# CONVERGED about MEDIAN_LEAD s before the phase ends; a stall of d (the soaks' longest gaps
# are in benchmarks/README.md) holds w = k eps, taking the error to |1 - k d| of itself, no
# more than exp(-k d) up to d = 0.43 s. The rotating target's floor is |w_d| / TARGET_RATE.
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


def test_phase_verdict_is_the_median_error_of_its_last_half_second():
    """One late sample above the threshold is no verdict; the last 0.5 s mostly above is."""
    phase = demo.Phase('step', 1.0, (0.0, 0.0, 1.0), 3.0)
    phase.times = [0.1 * i for i in range(30)]
    phase.angles = [1e-4] * 29 + [5e-3]
    assert phase.converged
    phase.angles = [1e-4] * 25 + [5e-3] * 5
    assert not phase.converged


def test_make_demo_writes_its_plot_into_an_ignored_directory():
    """The plot of make demo goes where git ignores it; the docs show doc/demo.png."""
    recipe = re.search(r'^demo:.*\n\t(.*)$', (ROOT / 'Makefile').read_text(), re.M).group(1)
    plot = re.search(r'--plot (\S+)', recipe).group(1)
    assert plot.split('/')[0] + '/' in (ROOT / '.gitignore').read_text().split(), plot
    assert (ROOT / 'doc' / 'demo.png').read_bytes().startswith(PNG)


@pytest.mark.slow
def test_demo_converges_every_phase_and_writes_the_plot(tmp_path, capsys):
    """The demo returns 0 with every phase converged and both nodes exited 0, and plots."""
    plot = tmp_path / 'plots' / 'demo.png'
    status = demo.main(['--plot', str(plot)])
    out = capsys.readouterr().out
    assert status == 0, out
    assert all(f'{phase.name}: converged' in out for phase in demo.PHASES), out
    assert 'every phase converged' in out
    assert plot.read_bytes().startswith(PNG)
