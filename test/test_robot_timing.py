"""
The stability hint on a robot's timing, in lockstep: late poses, uneven poses, a rate loop.

Each case runs the controller (ages from header stamps, the robot's rate_loop_lag declared)
against the mock plant with that timing for 2 simulated s, long enough for two diagnostics
windows, and reads the hint from the controller's diagnostics; the loop's own error along
the axis shows it overshoots or grows. The pure model of each case is test_sampled_loop.py's.
"""

from helpers import key_values, quaternion_about
import numpy as np
from orientation_controller.testing import Harness
import pytest

AXIS = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
ALPHA0 = 0.05  # rad: small, so a diverging loop stays far from pi in 2 s

# (k, control_rate, plant {parameter: value}, the verdict the hint gives).
CASES = {
    'event-driven-200Hz-6ms-late-k199': (199.0, 0.0, {'rate': 200.0, 'pose_latency': 0.006},
                                         'unstable'),
    '100Hz-poses-1kHz-30ms-late-k50': (50.0, 100.0, {'rate': 1000.0, 'pose_latency': 0.03},
                                       'unstable'),
    'event-driven-uneven-0.2-1.8-k300': (300.0, 0.0,
                                         {'rate': 200.0, 'publish_pattern': [0.2, 1.8]},
                                         'unstable'),
    'event-driven-paired-k190': (190.0, 0.0, {'rate': 200.0, 'publish_pattern': [1.99, 0.01]},
                                 'oscillatory'),
    '100Hz-poses-1kHz-lag-20ms-k40': (40.0, 100.0, {'rate': 1000.0, 'rate_loop_lag': 0.02},
                                      'oscillatory'),
    '100Hz-poses-1kHz-lag-50ms-k55': (55.0, 100.0, {'rate': 1000.0, 'rate_loop_lag': 0.05},
                                      'oscillatory'),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_the_hint_warns_where_the_robot_timing_makes_the_loop_overshoot(case):
    """The diagnostics name the verdict while the error along the axis changes sign."""
    k, control_rate, plant, verdict = CASES[case]
    controller = {'gains': [k] * 3, 'control_rate': control_rate,
                  'input_age_source': 'stamp',
                  'rate_loop_lag': plant.get('rate_loop_lag', 0.0)}
    with Harness(controller=controller, plant=plant, sim_time=True) as h:
        h.set_target(quaternion_about(AXIS, ALPHA0))
        h.advance(2.05)
        hint = key_values(h.controller.controller.diagnostic_status())['stability_hint']
        along = [float(np.dot(e, AXIS)) for _, e in h.errors()]
    assert f'the sampled loop is {verdict}' in hint, hint
    assert min(along) < -0.05 * ALPHA0
