"""
Memory: the resident set of the controller at 1 kHz, sampled once a second.

The installed controller runs with the shipped parameter file at control_rate 1000 Hz, fed
like the rate benchmark (actual_pose at 200 Hz from a turning body, desired_pose at 10 Hz);
a probe counts its commands. The growth is the RSS at the end minus the RSS at the end of
the warm-up, in which imports, DDS buffers and the allocator's pools settle.
"""

import os
import time

import common
import numpy as np
import psutil
import rate_cpu

CONTROL_RATE = 1000.0
DURATION = {'full': 60.0, 'smoke': 0.6}
WARM_UP = {'full': 10.0, 'smoke': 0.2}
SAMPLE_PERIOD = {'full': 1.0, 'smoke': 0.1}


def run(log_dir, smoke=False):
    """Return the RSS samples [(s since the start of the feed, bytes)] and the figures."""
    mode = 'smoke' if smoke else 'full'
    namespace = f'/bench_memory_{os.getpid()}/controller'
    commands = [('memory_controller', namespace, common.controller_command(
        namespace, control_rate=CONTROL_RATE, stamped_command=True))]
    with common.probe_and_servers('memory_probe', commands, rate_cpu.Feeder, log_dir) as (
            probe, processes, (feeder,)):
        process = psutil.Process(processes[0].pid)
        feeder.active = True
        start = time.monotonic()
        samples = [(0.0, process.memory_info().rss)]
        commands_at_warm_up = None
        for i in range(1, round(DURATION[mode] / SAMPLE_PERIOD[mode]) + 1):
            probe.spin_for(start + i * SAMPLE_PERIOD[mode] - time.monotonic())
            common.check_running(processes)
            samples.append((time.monotonic() - start, process.memory_info().rss))
            if commands_at_warm_up is None and samples[-1][0] >= WARM_UP[mode]:
                commands_at_warm_up = (len(feeder.stamps), samples[-1][0])
        feeder.active = False
    after = [rss for t, rss in samples if t >= WARM_UP[mode]]
    times = [t for t, _ in samples if t >= WARM_UP[mode]]
    count, t_warm = commands_at_warm_up
    return {
        # A leak grows steadily; the allocator grows in steps. The slope of the least-squares
        # line tells the two apart where the growth alone cannot.
        'slope': float(np.polyfit(times, after, 1)[0]) if len(after) > 1 else 0.0,
        'samples': samples,
        'warm_up': WARM_UP[mode],
        'rss_warm': after[0],
        'rss_end': after[-1],
        'rss_max': max(after),
        'growth': after[-1] - after[0],
        'rate': (len(feeder.stamps) - count) / (samples[-1][0] - t_warm),
    }
