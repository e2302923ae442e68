"""
Commands a real actuator can follow: the body-rate box, gains in the body frame, shaping.

The laws are pinned on control_law and shaping; the loops on the lockstep harness, against
the sampled model and the time-optimal bound (doc/theory.md, Body-rate limits, Gains in the
body frame, Reference shaping).
"""

import math
from unittest.mock import Mock

from helpers import core_with, quaternion_about, TILTED
import numpy as np
from orientation_controller import control_law, so3
from orientation_controller.diagnostics import StatusReporter
from orientation_controller.sampled_loop import sampled_error_model
from orientation_controller.shaping import approach_speed
from orientation_controller.testing import Harness
import pytest
from scipy.spatial.transform import Rotation

PERIOD = 0.01
PITCHED = quaternion_about((0.0, 1.0, 0.0), 0.5 * math.pi)  # the tool's z axis along world x


def command_for(settings, q_actual, error, w_desired=(0.0, 0.0, 0.0)):
    """Return the Command for the world-frame error eps of a body at q_actual."""
    q_desired = so3.quaternion_multiply(so3.quaternion_from_rotation_vector(*error), q_actual)
    return control_law.control_step(settings, q_actual, q_desired, w_desired)


def test_the_box_scales_the_feedback_where_clamping_each_axis_would_make_v_grow():
    """K = diag(4, 4, 1), 30 degrees about y, box (0.1, 10, 10): clamped +0.2785, scaled < 0."""
    q, eps, box = quaternion_about((0.0, 1.0, 0.0), math.radians(30.0)), [-1.0, 0.0, 1.0], (
        0.1, 10.0, 10.0)
    box = np.array(box)
    body = Rotation.from_quat(q)
    clamped = body.apply(np.clip(body.inv().apply(np.diag([4.0, 4.0, 1.0]) @ eps), -box, box))
    assert np.dot(eps, -clamped) == pytest.approx(0.2785, abs=1e-4)  # dV/dt = eps . (w_d - w)
    w = command_for(control_law.ControlSettings(
        gains=[4.0, 4.0, 1.0], max_body_rates=tuple(box), command_frame='body'), q, eps)
    assert np.dot(eps, np.negative(w.world_velocity)) == pytest.approx(-0.1261, abs=1e-4)
    assert w.saturated and abs(w.angular_velocity[0]) == pytest.approx(0.1, abs=1e-15)


@pytest.mark.parametrize('gain_frame', ['world', 'body'])
def test_with_w_d_inside_the_box_the_command_fits_it_and_v_decreases(gain_frame):
    """1000 random K, poses, boxes, norm limits, w_d inside: dV/dt = s (that of the law)."""
    rng = np.random.default_rng(21)
    for _ in range(1000):
        a = rng.standard_normal((3, 3))
        box = rng.uniform(0.2, 3.0, 3) * rng.choice([0.0, 1.0], 3, p=[0.2, 0.8])
        limit = rng.choice([0.0, rng.uniform(2.0, 6.0)])
        settings = control_law.ControlSettings(
            gains=(a @ a.T + 0.1 * np.eye(3)).ravel().tolist(), max_body_rates=box.tolist(),
            max_angular_velocity=limit, gain_frame=gain_frame, command_frame='body')
        q = tuple(Rotation.random(random_state=rng).as_quat())
        room = np.where(box > 0.0, box, 1.0) * rng.uniform(0.0, 0.95, 3)
        w_d = Rotation.from_quat(q).apply(room * rng.choice([-1.0, 1.0], 3))
        if limit and np.linalg.norm(w_d) >= limit:
            continue
        eps = rng.standard_normal(3) * rng.uniform(0.01, 0.9)
        free = command_for(control_law.ControlSettings(
            gains=settings.gains, max_angular_velocity=limit, gain_frame=gain_frame), q, eps, w_d)
        w = command_for(settings, q, eps, w_d)
        body = np.abs(w.angular_velocity)  # command_frame body: R^T w
        assert np.all((box == 0.0) | (body <= box + 1e-12))
        decrease, unlimited = (np.dot(v.error, np.subtract(v.world_velocity, w_d))
                               for v in (w, free))
        assert 0.0 < decrease <= unlimited * (1.0 + 1e-9)
        s = decrease / unlimited
        np.testing.assert_allclose(w.world_velocity, w_d + s * np.subtract(
            free.world_velocity, w_d), rtol=0.0, atol=1e-9)


def test_a_w_d_outside_the_box_is_commanded_clipped_and_warned_about():
    """No room for feedback: w = w_d clipped; limit_warning and settings_changed name the axis."""
    core, log = core_with(max_body_rates=[0.5, 0.0, 0.0], twist_timeout=0.0), Mock()
    boxed, report = core.config, StatusReporter(log)
    core.accept_actual_pose((0.0, 0.0, 0.0, 1.0), '', '', 0)
    core.accept_desired_pose(quaternion_about((0.0, 0.0, 1.0), 0.5), '', 0)
    assert core.limit_warning(0) is None
    core.config = core_with(twist_timeout=0.0).config
    core.accept_twist((0.8, 0.2, 0.0), '', 0, 0)
    report.settings_changed(core, 0)
    log.warning.assert_not_called()
    core.config = boxed
    report.settings_changed(core, 0)
    [(warning,), _] = log.warning.call_args
    assert 'reaches max_body_rates on x' in warning and 'no feedback' in warning
    w = core.step(0)
    assert w.angular_velocity == (0.5, 0.2, 0.0) and w.saturated
    assert 'max_body_rates on x' in core.limit_warning(0)


@pytest.mark.parametrize('gain_frame, rate', [('world', 4.0), ('body', 1.0)])
def test_pitched_tool_turns_about_its_axis_at_the_tool_axis_gain(gain_frame, rate):
    """Gains [4, 4, 1] for the tool's axes, the tool pitched 90 degrees: body gains give 1."""
    settings = control_law.ControlSettings(
        gains=[4.0, 4.0, 1.0], gain_frame=gain_frame, command_frame='body')
    w = command_for(settings, PITCHED, (0.1, 0.0, 0.0))  # 0.1 rad about the tool axis
    np.testing.assert_allclose(w.angular_velocity, (0.0, 0.0, 0.1 * rate), atol=1e-15)


@pytest.mark.parametrize('gain_frame, rate', [('world', 4.0), ('body', 1.0)])
def test_the_pitched_tool_loop_follows_the_sampled_model_of_its_axis_gain(gain_frame, rate):
    """On the lockstep harness the error about the tool axis decays as (1 - k T)^n."""
    axis = (1.0, 0.0, 0.0)
    target = so3.quaternion_multiply(quaternion_about(axis, 0.5), PITCHED)
    with Harness(controller={'gains': [4.0, 4.0, 1.0], 'gain_frame': gain_frame},
                 plant={'rate': 100.0, 'initial_orientation': list(PITCHED)},
                 sim_time=True) as h:
        h.set_target(target)
        h.advance(1.0)
        y = [np.dot(e, axis) for _, e in h.errors()]
    np.testing.assert_allclose(y, sampled_error_model(0.5, rate, PERIOD, 0.0, len(y)),
                               rtol=0.0, atol=1e-9)


def test_the_square_root_law_is_smooth_and_never_brakes_harder_than_a():
    """The law and its slope are continuous at a / k^2, f f' <= a; the naive min needs 2 a."""
    k, a = 3.0, 2.0
    switch = a / k ** 2
    h = 1e-7
    assert approach_speed(switch - h, k, a) == pytest.approx(approach_speed(switch + h, k, a))
    slopes = [(approach_speed(x + h, k, a) - approach_speed(x - h, k, a)) / (2 * h)
              for x in (switch - 1e-4, switch + 1e-4)]
    assert slopes == pytest.approx([k, k], rel=1e-3)
    x = np.linspace(1e-4, 3.0, 3001)
    f = np.array([approach_speed(v, k, a) for v in x])
    assert np.max(f * np.gradient(f, x)) <= a * (1.0 + 1e-3)
    naive = np.minimum(k * x, np.sqrt(2.0 * a * x))
    assert np.max(naive * np.gradient(naive, x)) == pytest.approx(2.0 * a, rel=1e-2)


ANGLE = math.radians(179.0)
SHAPED = {'gains': [3.0] * 3, 'max_angular_acceleration': 2.0, 'command_frame': 'world'}
# The time-optimal rest-to-rest time 2 sqrt(alpha0 / a) and the linear tail
# ln(alpha_s / 1e-3) / k the gain sets, with alpha_s = a / k^2: 2.50 s + 1.80 s.
BOUND = 2.0 * math.sqrt(ANGLE / 2.0) + math.log(2.0 / 9.0 / 1e-3) / 3.0


# A target turning at 0.4 rad/s about an axis normal to the error's: the error axis turns.
TURNING = tuple(0.4 * np.array([2.0, 1.0, 0.0]) / math.sqrt(5.0))


@pytest.mark.parametrize('w_d', [None, TURNING])
def test_a_shaped_179_degree_step_is_acceleration_limited_and_converges_in_time(w_d):
    """
    Commands change by at most a T; the angle never rises after its peak; 1e-3 rad in time.

    The angle is flat at the start while the reference accelerates from rest.
    """
    # The target is republished at each control instant: a turning one is then fresh at every
    # step, where a staircase 10 ms old would hold the angle at 4e-3 rad.
    with Harness(controller=SHAPED, plant={'rate': 100.0, 'command_frame': 'world'},
                 target_rate=100.0, sim_time=True) as h:
        h.set_target(quaternion_about(TILTED, ANGLE), w_d)
        h.advance(1.3 * BOUND + 0.2)
        commands = np.array([w for _, w in h.commands()])
        times, angles = h.error_history()
    assert np.max(np.linalg.norm(np.diff(commands, axis=0), axis=1)) <= 2.0 * PERIOD + 1e-12
    peak = int(np.argmax(angles))
    first = next(n for n, angle in enumerate(angles) if angle < 1e-3)
    assert peak < 3 and np.all(np.diff(angles[peak:]) <= 1e-12)
    assert 0.8 * BOUND < times[first] - times[0] <= 1.3 * BOUND
    assert max(angles[first:]) < 1e-3


def test_shaping_holds_the_acceleration_on_poses_that_arrive_unevenly():
    """A step on each pose, 5, 10 and 17 ms apart: |w[n+1] - w[n]| <= a (t[n+1] - t[n])."""
    with Harness(controller={**SHAPED, 'control_rate': 0.0},
                 plant={'rate': 100.0, 'command_frame': 'world',
                        'publish_pattern': [0.5, 1.0, 1.7]}, sim_time=True) as h:
        h.set_target(quaternion_about(TILTED, 2.0))
        h.advance(3.0)
        times, commands = zip(*h.commands())
    gaps = np.diff(times)
    assert len(set(np.round(gaps, 4))) == 3
    changes = np.linalg.norm(np.diff(commands, axis=0), axis=1)
    assert np.all(changes <= 2.0 * gaps + 1e-9) and np.max(changes / gaps) > 1.99
