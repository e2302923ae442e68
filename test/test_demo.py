"""The demo behind make demo: it converges with room for a stall, plots, and says when not."""

import math
import re

from helpers import IDENTITY, PNG, ROOT, unit
import numpy as np
from orientation_controller import demo
import pytest
from scipy.spatial.transform import Rotation

# A phase's verdict is the median error of its last 0.5 s, so the error must be below
# CONVERGED about MEDIAN_LEAD s before the phase ends; a stall of d (the soaks' longest gaps
# are in benchmarks/README.md) holds w = k eps, taking the error to |1 - k d| of itself, no
# more than exp(-k d) up to d = 0.43 s. The rotating target's floor is |w_d| / TARGET_RATE.
MEDIAN_LEAD = 0.25
STALL = 0.25


def test_each_phase_leaves_time_for_a_stall_before_its_verdict():
    """In theory each phase is below CONVERGED at least STALL s before its verdict needs it."""
    for phase in (p for p in demo.PHASES if type(p) is demo.Phase):
        needed = math.log(phase.angle / demo.CONVERGED) / demo.GAIN
        assert phase.duration - MEDIAN_LEAD - needed >= STALL, phase.name
        if phase.angular_velocity is not None:
            floor = math.hypot(*phase.angular_velocity) / demo.TARGET_RATE
            assert floor < demo.CONVERGED, phase.name


def test_trajectory_and_look_at_leave_time_for_their_verdicts():
    """The last kick decays with room for a stall; the look-at settles before its closest pass."""
    trajectory, look_at = (p for p in demo.PHASES if type(p) is not demo.Phase)
    hold = trajectory.duration - trajectory.point_times[-1]
    kick = trajectory.rate_jumps[-1] * (1.0 / demo.CONTROL_RATE + demo.LOOP_DELAY)
    assert hold - MEDIAN_LEAD - math.log(kick / demo.CONVERGED) / demo.GAIN >= STALL
    lag = look_at.bound / demo.LAG_MARGIN
    assert math.pi * math.exp(-demo.GAIN * look_at.settle) < 0.05 * lag
    t = np.linspace(0.0, look_at.duration, 601)
    closest = t[np.argmax([look_at.rate_at(s) for s in t])]
    assert look_at.settle < closest < look_at.duration
    assert look_at.rate_at(closest) / demo.GAIN == pytest.approx(lag, rel=1e-6)


def test_trajectory_starts_at_the_body_and_turns_about_each_world_axis():
    """One joint, stamp 0, no velocities; each point is the last turned by angle about axis."""
    phase = next(p for p in demo.PHASES if isinstance(p, demo.TrajectoryPhase))
    q0 = unit((0.1, -0.2, 0.3, 0.9))
    msg = phase.trajectory_from(q0)
    assert msg.joint_names == ['body'] and msg.header.stamp.sec == msg.header.stamp.nanosec == 0
    times = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points]
    assert times == pytest.approx(phase.point_times) and times[0] == 0.0
    assert not any(p.velocities for p in msg.points)
    qs = [(r.x, r.y, r.z, r.w) for r in (p.transforms[0].rotation for p in msg.points)]
    assert qs[0] == pytest.approx(q0)
    phase.first_point = q0
    for (seconds, angle, axis), p, q, t in zip(phase.turns, qs, qs[1:], times):
        turn = (Rotation.from_quat(q) * Rotation.from_quat(p).inv()).as_rotvec()
        assert turn == pytest.approx(angle * np.array(axis) / np.linalg.norm(axis))
        assert demo.orientation_angle(phase.reference_at(t + seconds / 2), p) == pytest.approx(
            angle / 2)
    assert demo.orientation_angle(phase.reference_at(times[-1] + 1.0), qs[-1]) < 1e-12


def test_trajectory_verdict_needs_the_bound_the_convergence_and_the_last_point():
    """An angle from R_ref above the bound while the points last fails, so does one at the end."""
    phase = demo.TrajectoryPhase('turn', ((1.0, 1.0, (0.0, 0.0, 1.0)),), hold=1.0)
    phase.start_time = 5.0
    phase.times, phase.angles = [5.0 + 0.01 * i for i in range(200)], [1e-4] * 200
    phase.pose_times, phase.path_errors = phase.times, list(phase.angles)
    assert phase.converged and phase.bound == pytest.approx(0.01 + demo.LOOP_DELAY)
    phase.path_errors[90] = 1.1 * phase.bound
    assert not phase.converged
    phase.path_errors[90], phase.path_errors[-1] = 1e-4, 2.0 * demo.CONVERGED
    assert not phase.converged


@pytest.mark.parametrize('angle', [1e-7, 0.05, 3.0])
def test_look_at_measures_the_angle_from_the_axis_to_the_point(angle):
    """The angle of R b to the point's direction, small ones included; lag |v| / (k r)."""
    phase = demo.LookAtPhase('look', (1.0, 0.0, 0.0), (2.0, -0.9, 0.0), (0.0, 0.3, 0.0), 6.0, 1.0)
    phase.start_time = 7.0
    q = demo.rotated(angle + math.atan2(0.9, 2.0), (0.0, 0.0, -1.0), IDENTITY)
    phase.record_pose(phase.start_time, q, (0.0, 0.0, 0.0))
    assert phase.angles == [pytest.approx(angle, rel=1e-7)]
    assert phase.bound == pytest.approx(demo.LAG_MARGIN * 0.3 / (demo.GAIN * 2.0))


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
@pytest.mark.demo
def test_demo_converges_every_phase_and_writes_the_plot(tmp_path, capsys):
    """The demo returns 0 with every phase converged and both nodes exited 0, and plots."""
    plot = tmp_path / 'plots' / 'demo.png'
    status = demo.main(['--plot', str(plot)])
    out = capsys.readouterr().out
    assert status == 0, out
    assert all(f'{phase.name}: converged' in out for phase in demo.PHASES), out
    assert 'every phase converged' in out
    assert plot.read_bytes().startswith(PNG)
