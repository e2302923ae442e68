"""
Integral action: a constant body-rate bias rejected, and an integral that knows when to hold.

The loop is pinned on the lockstep harness with the mock plant's body_rate_bias; the
anti-windup and the resets on the core (doc/theory.md, Integral action).
"""

import math

from helpers import core_with, MS, quaternion_about, TILTED
import numpy as np
from orientation_controller.core import ControllerState
from orientation_controller.diagnostics import controller_status, GraphCounts, InputCounters
from orientation_controller.testing import Harness
import pytest

BIAS = (0.05, -0.02, 0.03)  # rad/s, body frame


@pytest.mark.parametrize('integral_gains', [[0.0] * 3, [16.0] * 3])
def test_a_body_rate_bias_leaves_bias_over_k_without_the_integral_and_nothing_with_it(
        integral_gains):
    """K = 8, Gamma = 16 (a double root at -4): after 5 s below 1e-6 rad, else |b| / k."""
    with Harness(controller={'gains': [8.0] * 3, 'integral_gains': integral_gains},
                 plant={'rate': 100.0, 'body_rate_bias': list(BIAS)}, sim_time=True) as h:
        h.set_target(quaternion_about(TILTED, 0.3))
        h.advance(5.0)
        angle = np.linalg.norm(h.true_errors()[-1][1])
    if any(integral_gains):
        assert angle < 1e-6
    else:
        assert angle == pytest.approx(math.hypot(*BIAS) / 8.0, rel=1e-6)


def integral_core(**values):
    """Return a ControllerCore of the default parameters, K = 2, Gamma = 1, changed by values."""
    return core_with(**{'gains': [2.0] * 3, 'integral_gains': [1.0] * 3, **values})


def run(core, target, steps, start=0):
    """Step core 10 ms apart with the body held at identity and target; return the last."""
    for n in range(start, start + steps):
        core.accept_actual_pose((0.0, 0.0, 0.0, 1.0), '', '', n * 10 * MS)
        core.accept_desired_pose(target, '', n * 10 * MS)
        result = core.step(n * 10 * MS)
    return result


SMALL = quaternion_about((0.0, 0.0, 1.0), 0.1)
# (parameters, target): a command at the norm limit, an error inside the deadband, an error
# the pi band holds a side of.
HELD = {'saturated': ({'max_angular_velocity': 0.1}, SMALL),
        'deadband': ({'error_deadband': 0.2}, SMALL),
        'pi band': ({}, quaternion_about((0.0, 0.0, 1.0), math.pi - 0.01))}


@pytest.mark.parametrize('case', sorted(HELD))
def test_the_integral_holds_while_the_command_is_not_the_plain_law(case):
    """Saturated, inside the deadband, or a pi side held: R xi stays, xi does not change."""
    values, target = HELD[case]
    core = integral_core(**values)
    run(core, target, 50)
    assert core.loop.integral.value == (0.0, 0.0, 0.0)
    plain = integral_core()
    run(plain, SMALL, 50)
    assert np.linalg.norm(plain.loop.integral.value) > 0.0


def test_the_integral_is_clipped_to_max_integral():
    """Gamma = 10 on 0.1 rad for 5 s would reach 5 rad/s: it stops at max_integral 0.3."""
    core = integral_core(integral_gains=[10.0] * 3, max_integral=0.3)
    run(core, SMALL, 500)
    assert np.linalg.norm(core.loop.integral.value) == pytest.approx(0.3, rel=1e-12)


def halt(core):
    """Step 1.5 s after the last pose: STALE."""
    core.accept_desired_pose(SMALL, '', 2000 * MS)
    assert core.step(2000 * MS).state is ControllerState.STALE


RESETS = {'halt': halt,
          'deactivate': lambda core: core.set_state(ControllerState.INACTIVE),
          'new integral_gains': lambda core: setattr(core, 'config', integral_core(
              integral_gains=[2.0] * 3).config)}


@pytest.mark.parametrize('case', sorted(RESETS))
def test_a_halt_a_deactivate_and_new_integral_gains_reset_the_integral(case):
    """Each sets xi to zero; another parameter change keeps it."""
    core = integral_core()
    run(core, SMALL, 50)
    kept = core.loop.integral.value
    core.config = integral_core(gains=[3.0] * 3).config
    assert np.linalg.norm(kept) > 0.0 and core.loop.integral.value == kept
    RESETS[case](core)
    assert core.loop.integral.value == (0.0, 0.0, 0.0)


def test_diagnostics_show_the_integral_and_that_the_hint_leaves_it_out():
    """integral: xi in the body frame; stability_hint says its model has no integrator."""
    core = integral_core()
    run(core, SMALL, 20)
    status = controller_status('c', '/c', core, InputCounters(), None,
                               GraphCounts('/cmd_vel', 1, 0, {}), 20)
    values = {kv.key: kv.value for kv in status.values}
    assert values['stability_hint'] == 'ok (the model leaves out the integral)'
    assert values['integral'] == ', '.join(f'{v:.6g}' for v in core.loop.integral.value)
    assert integral_core(integral_gains=[0.0] * 3).config.integral_gains is None
