"""
The machine's own ceiling for a periodic task: a plain Python loop, no ROS, at a rate.

    python benchmarks/plain_loop.py RATE SECONDS    # prints {"ticks": n, "seconds": s}

It sleeps to absolute deadlines and, like an rcl timer, skips the ticks it wakes up a
period or more late for (rcl_timer_call moves the next call past now). What it achieves is
what the scheduler leaves to any node on this machine at that rate, however cheap its work.
"""

import json
import math
import sys
import time


def run(rate, seconds):
    """Return the number of ticks the loop ran in seconds at rate."""
    period = 1.0 / rate
    start = time.monotonic()
    end = start + seconds
    next_call = start + period
    ticks = 0
    while True:
        delay = next_call - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        now = time.monotonic()
        if now >= end:
            return ticks
        ticks += 1
        next_call += period
        if next_call < now:
            next_call += math.ceil((now - next_call) / period) * period


def main():
    """Run the loop with the rate and duration of the command line; print the result."""
    rate, seconds = float(sys.argv[1]), float(sys.argv[2])
    print(json.dumps({'ticks': run(rate, seconds), 'seconds': seconds}))


if __name__ == '__main__':
    main()
