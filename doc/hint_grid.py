#!/usr/bin/env python3
"""
The stability hint against the sampled loop simulated with its true event timing.

Pure Python, no ROS: a scalar error e about a fixed axis, e' = -w, with the robot's rate
loop w' = (u - w) / T_l (w = u for T_l = 0) integrated exactly under the held command u.
Poses are taken at their instants (a pattern of intervals cycled, as the mock plant's
publish_pattern), delivered pose_latency later, or bunched (every other pose delivered just
before the next); the control step runs at its own instants (event-driven: at each
delivery) on the newest delivered pose, whose age counts from its stamp; with prediction it
carries that pose forward by the commands held since. Each case starts at rest, e = 1, and
is classified as monotone (e never below -OVERSHOOT), overshooting, or diverging (|e| at the
end above 1). The hint sees the case's LoopTiming, measured as a node measures it: the
largest interval between arrivals and the largest age on arrival.

    python3 doc/hint_grid.py                     # the table of doc/theory.md (3 minutes)
    python3 doc/hint_grid.py --overshoot 1e-3    # overshoots below 0.1 % count as none
    python3 doc/hint_grid.py --quick             # the slice test/test_sampled_loop.py runs
"""

import argparse
import bisect
import itertools
import math
from pathlib import Path
import sys

try:
    from orientation_controller import control_law, sampled_loop
except ImportError:  # run from a source checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from orientation_controller import control_law, sampled_loop

# An error below -1e-9 of its start overshoots: rounding over a few thousand steps stays
# below 1e-12, so any overshoot the loop really makes counts. With --overshoot 1e-3 an
# overshoot a run could not see under noise counts as none.
OVERSHOOT = 1e-9
# Bunched poses arrive 1 us before the next one: as good as together, in order.
BUNCH_GAP = 1e-6


def _hold(e, w, u, duration, lag):
    """Return (e, w) after holding u for duration through the rate loop, exactly."""
    if lag == 0.0:
        return e - u * duration, u
    x = duration / lag
    left = math.exp(-x)
    # e loses u t - (u - w) T_l (1 - exp(-t / T_l)).
    return e - u * duration + (u - w) * lag * -math.expm1(-x), u + (w - u) * left


class Case:
    """One timing, gain and prediction setting of the grid."""

    def __init__(self, k, control_rate, pose_rate, latency=0.0, lag=0.0, pattern=(1.0,),
                 bunched=False, prediction=False):
        """Hold the case; pattern: pose intervals in pose periods, scaled to a mean of 1."""
        self.k, self.control_rate, self.pose_rate = k, control_rate, pose_rate
        self.latency, self.lag, self.bunched = latency, lag, bunched
        self.pattern, self.prediction = tuple(pattern), prediction

    def __repr__(self):
        """Name the case by its fields."""
        return (f'Case(k={self.k:g}, control_rate={self.control_rate:g}, '
                f'pose_rate={self.pose_rate:g}, latency={self.latency:g}, lag={self.lag:g}, '
                f'pattern={self.pattern}, bunched={self.bunched}, '
                f'prediction={self.prediction})')

    def poses(self, phase, end):
        """Return [(taken, delivered)] of the poses from before 0 up to end, in order."""
        period = 1.0 / self.pose_rate
        mean = sum(self.pattern) / len(self.pattern)
        intervals = [f / mean * period for f in self.pattern]
        # Start well before 0 so the newest pose at 0 is a full latency old.
        t, taken = phase * period - self.latency - 4.0 * period - sum(intervals), []
        for i in itertools.count():
            if t > end:
                break
            taken.append(t)
            t += intervals[i % len(intervals)]
        delivered = [s + self.latency for s in taken]
        if self.bunched:
            for i in range(1, len(delivered) - 1, 2):
                delivered[i] = delivered[i + 1] - BUNCH_GAP
        return list(zip(taken, delivered))

    def timing(self, poses):
        """Return the LoopTiming a node measures from poses (stamped ages)."""
        arrivals = [d for _, d in poses]
        interval = max(b - a for a, b in zip(arrivals, arrivals[1:]))
        age = max(d - s for s, d in poses)
        return sampled_loop.LoopTiming(self.control_rate, interval, age, self.lag,
                                       self.prediction)

    def duration(self):
        """Return a run long enough for the slowest mode to overshoot if it does."""
        return min(4.0, 12.0 / self.k + 20.0 * (self.latency + self.lag + 1.0 / self.pose_rate))

    def simulate(self, phase=0.0, control_phase=0.0):
        """Return (e at each control step, final e, the case's measured LoopTiming)."""
        end = self.duration()
        poses = self.poses(phase, end)
        if self.control_rate > 0.0:
            period = 1.0 / self.control_rate
            steps = [(control_phase + n) * period
                     for n in range(int(end / period) + 1)]
        else:
            steps = [d for _, d in poses if 0.0 <= d <= end]
        taken_sorted = [s for s, _ in poses]
        arrivals = [d for _, d in poses]
        # The events in time order: 0 = a pose is taken, 1 = a control step.
        events = sorted([(s, 0, i) for i, s in enumerate(taken_sorted) if s >= 0.0]
                        + [(t, 1, n) for n, t in enumerate(steps)])
        sample_error = [1.0 if s < 0.0 else None for s in taken_sorted]
        e, w, u, now = 1.0, 0.0, 0.0, 0.0
        command_times, commands, errors = [0.0], [0.0], []
        for t, kind, index in events:
            e, w = _hold(e, w, u, t - now, self.lag)
            now = t
            if kind == 0:
                sample_error[index] = e
                continue
            newest = bisect.bisect_right(arrivals, t) - 1
            while newest >= 0 and sample_error[newest] is None:
                newest -= 1
            measured = sample_error[newest]
            if self.prediction:
                measured -= _held_integral(command_times, commands, taken_sorted[newest], t)
            u = self.k * measured
            command_times.append(t)
            commands.append(u)
            errors.append(e)
        return errors, e, self.timing(poses)

    def outcome(self, phases=(0.0, 0.37, 0.71), overshoot=OVERSHOOT):
        """
        Return ('monotone' | 'overshoots' | 'diverges', the LoopTiming a node measures).

        Over the phases of the pose clock (the control clock's phase follows from each);
        an error below -overshoot overshoots. The timing is that of the largest interval.
        """
        worst, timing = 'monotone', None
        for phase in phases:
            errors, final, measured = self.simulate(phase, (phase * 7.3) % 1.0)
            if timing is None or measured.pose_interval > timing.pose_interval:
                timing = measured
            if abs(final) > 1.0 or not math.isfinite(final):
                return 'diverges', timing
            if min(errors) < -overshoot:
                worst = 'overshoots'
        return worst, timing

    def hint(self, timing):
        """Return the controller's StabilityHint for timing at this case's gain."""
        return sampled_loop.stability_hint(
            control_law.ControlSettings(gains=(self.k,) * 3), timing)


def _held_integral(times, commands, start, end):
    """Return the integral over [start, end] of the commands, each held from its time."""
    total = 0.0
    for i in range(len(times) - 1, -1, -1):
        low = max(times[i], start)
        high = end if i == len(times) - 1 else min(times[i + 1], end)
        if high > low:
            total += commands[i] * (high - low)
        if times[i] <= start:
            break
    return total


def grid(quick=False):
    """Return the cases of the grid; quick: a slice small enough for a test."""
    gains = (20.0, 100.0, 200.0) if quick else (
        5.0, 10.0, 20.0, 35.0, 50.0, 75.0, 100.0, 150.0, 200.0, 300.0)
    rates = ((0.0, 200.0), (100.0, 1000.0)) if quick else (
        (0.0, 200.0), (0.0, 100.0), (100.0, 1000.0), (100.0, 130.0), (250.0, 50.0),
        (500.0, 200.0), (1000.0, 1000.0))
    latencies = (0.0, 0.006, 0.03) if quick else (0.0, 0.002, 0.006, 0.01, 0.03)
    lags = (0.0, 0.02) if quick else (0.0, 0.005, 0.02, 0.05)
    shapes = ((1.0,), 'bunched', (0.2, 1.8)) if quick else (
        (1.0,), 'bunched', (0.2, 1.8), (0.6, 1.4, 1.0))
    for k, (control_rate, pose_rate), latency, lag, shape, prediction in itertools.product(
            gains, rates, latencies, lags, shapes, (False, True)):
        if quick and prediction and lag == 0.0:
            continue
        bunched = shape == 'bunched'
        yield Case(k, control_rate, pose_rate, latency, lag,
                   (1.0,) if bunched else shape, bunched, prediction)


def evaluate(cases, overshoot=OVERSHOOT):
    """Return [(case, its outcome, the hint on its measured timing)]."""
    rows = []
    for case in cases:
        outcome, timing = case.outcome(overshoot=overshoot)
        rows.append((case, outcome, case.hint(timing)))
    return rows


def summary(rows):
    """Return the lines of the table: counts and shares of each outcome and verdict."""
    silent = [r for r in rows if r[2] is None and r[1] != 'monotone']
    false_alarms = [r for r in rows if r[2] is not None and r[1] == 'monotone']
    monotone = sum(1 for r in rows if r[1] == 'monotone')
    lines = [f'{len(rows)} cases: {monotone} monotone, '
             f'{sum(1 for r in rows if r[1] == "overshoots")} overshooting, '
             f'{sum(1 for r in rows if r[1] == "diverges")} diverging',
             f'silent divergences: {len(silent)} ({100.0 * len(silent) / len(rows):.3g} % of '
             'the cases)',
             f'false alarms: {len(false_alarms)} ({100.0 * len(false_alarms) / len(rows):.3g} '
             f'% of the cases, {100.0 * len(false_alarms) / max(monotone, 1):.3g} % of the '
             'monotone ones)']
    lines += [f'  silent: {case!r} {outcome}' for case, outcome, _ in silent]
    return lines, silent, false_alarms


def main(argv=None):
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='the slice the test runs')
    parser.add_argument('--overshoot', type=float, default=OVERSHOOT,
                        help='share of the initial error below 0 that counts as overshoot')
    args = parser.parse_args(argv)
    lines, _, _ = summary(evaluate(grid(args.quick), args.overshoot))
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
