"""
Lockstep figures: the wall-clock cost of one simulated second of the harness.

Harness(sim_time=True) runs the controller, the mock plant and the target publisher in one
process on a simulated clock that the harness advances itself. Each figure is one run of a
step to 1 rad, at the default rates (controller 100 Hz, plant 200 Hz, target 50 Hz) and
with controller and plant at 1 kHz.
"""

import math
import time

from orientation_controller.testing import Harness

CASES = {
    'defaults (controller 100 Hz, plant 200 Hz, target 50 Hz)': ({}, {}),
    'controller and plant at 1 kHz': ({'control_rate': 1000.0}, {'rate': 1000.0}),
}
SIMULATED = {'full': 10.0, 'smoke': 0.2}


def run(log_dir=None, smoke=False):
    """Return {case: {'wall': s per simulated s, 'cpu': s per simulated s, 'steps': n}}."""
    seconds = SIMULATED['smoke' if smoke else 'full']
    figures = {}
    for name, (controller, plant) in CASES.items():
        with Harness(controller={'gains': [2.0] * 3, **controller}, plant=plant,
                     sim_time=True) as h:
            h.set_target((0.0, 0.0, math.sin(0.5), math.cos(0.5)))
            wall, cpu = time.perf_counter(), time.process_time()
            h.advance(seconds)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            figures[name] = {'wall': wall / seconds, 'cpu': cpu / seconds,
                             'steps': len(h.errors())}
    return figures
