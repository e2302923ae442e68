"""
The Schmitt pi band on the lockstep harness: orientation noise does not reverse the command.

A body starts pi - 1e-3 from its target, about a fixed axis a, and passes through the band
(pi_hysteresis h = 0.05) at the 0.2 rad/s limit under orientation noise of 0.03 rad per
axis, so every command lies along a. The band's edges, and the law, are
test_control_law.py's; doc/theory.md, The pi hysteresis, has reversals against sigma / h.
"""

import math

from helpers import quaternion_about
import numpy as np
from orientation_controller.testing import Harness

AXIS = np.array([0.6, 0.0, 0.8])
HYSTERESIS = 0.05
LIMIT = 0.2  # rad/s: 0.75 s through the band's exit edge, 3 h below pi, in a 1.5 s pass


def reversals_in_a_pass(seed):
    """Return how often w . a changes sign in a 1.5 s pass, and the true angle at its end."""
    with Harness(controller={'gains': [2.0] * 3, 'control_rate': 100.0,
                             'max_angular_velocity': LIMIT, 'pi_hysteresis': HYSTERESIS},
                 plant={'rate': 100.0, 'orientation_noise': 0.03, 'seed': seed},
                 sim_time=True) as h:
        h.set_target(quaternion_about(AXIS, math.pi - 1e-3))
        h.advance(1.5)
        along = np.array([np.dot(w, AXIS) for _, w in h.commands()])
        angle = np.linalg.norm(h.true_errors()[-1][1])
    return int(np.sum(along[1:] * along[:-1] < 0.0)), angle


def test_noise_of_0_6_h_reverses_the_command_at_most_once_in_8_passes_through_the_band():
    """
    Noise of sigma = 0.6 h leaves the band's side alone: at most 1 reversal in 8 passes.

    Each pass ends out of the band, past its exit edge; a band with one edge at pi - h, left
    as soon as the noisy angle dips below it, reverses the command in most of these passes.
    """
    results = [reversals_in_a_pass(seed) for seed in range(8)]
    assert all(angle < math.pi - 3.0 * HYSTERESIS for _, angle in results)
    assert sum(count for count, _ in results) <= 1
