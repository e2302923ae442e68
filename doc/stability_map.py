"""
Draw the stability map of the sampled loop, measured on the running nodes (make stability-map).

Each curve is the error of a lockstep run of the controller and the mock plant (K = k I,
control and plant at 100 Hz, a 0.05 rad step about a fixed axis), drawn as dots over the
model y[n+1] = y[n] - k tau y[n-1] - k (T - tau) y[n] as a line: with one sample of delay
(the step sees the pose of the previous period) and with none. Writes doc/stability_map.png.
"""

import argparse
from pathlib import Path

import numpy as np
from orientation_controller import so3
from orientation_controller.sampled_loop import loop_behaviour, sampled_error_model
from orientation_controller.testing import Harness

RATE = 100.0
ALPHA0 = 0.05
AXIS = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
CASES = {'one_sample': (False, (0.1, 0.25, 0.5, 0.9, 1.0, 1.2)),
         'none': (True, (0.5, 0.9, 1.5, 1.9, 2.1))}


def measured(k, pose_first, duration):
    """Return eps . axis of each control step of a lockstep run, stopped past 1 rad."""
    with Harness(controller={'gains': [k] * 3, 'control_rate': RATE},
                 plant={'rate': RATE}, sim_time=True, pose_first=pose_first) as h:
        h.set_target(tuple(so3.quaternion_from_rotation_vector(*(ALPHA0 * AXIS))))
        h.wait_for(lambda: bool(h.errors()) and h.error_angle() > 1.0, timeout=duration)
        return np.array([np.dot(e, AXIS) for _, e in h.errors()])


def main(argv=None):
    """Run every case of the map and write the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--out', type=Path, default=Path(__file__).with_name(
        'stability_map.png'))
    parser.add_argument('--duration', type=float, default=0.6,
                        help='simulated seconds per case')
    parser.add_argument('--products', type=float, nargs='+',
                        help='the k T to draw in both panels (default: those of CASES)')
    args = parser.parse_args(argv)
    # Imported here, as in the demo: only the plot needs matplotlib, and the backend must be
    # chosen before pyplot loads.
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    period = 1.0 / RATE
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, (delay, (pose_first, products)) in zip(axes, CASES.items()):
        tau = 0.0 if pose_first else period
        for kt in args.products or products:
            k = kt / period
            y = measured(k, pose_first, args.duration) / ALPHA0
            model = np.array(sampled_error_model(1.0, k, period, tau, len(y)))
            verdict = loop_behaviour(k, period, tau).value
            line, = ax.plot(model, lw=1.0, label=f'k T = {kt:g}: {verdict}')
            ax.plot(y, '.', ms=3, color=line.get_color())
            print(f'{delay:10s} k T = {kt:4g}  {verdict:11s}  steps {len(y):3d}  '
                  f'largest |measured - model| {np.max(np.abs(y - model)) * ALPHA0:.2e} rad')
        ax.set_title('one sample of delay (tau = T)' if tau else 'no delay (tau = 0)')
        ax.set_xlabel('control step n')
        ax.axhline(0.0, color='k', lw=0.5)
        ax.set_ylim(-2.5, 2.5)
        ax.legend(fontsize=8, loc='lower left')
    axes[0].set_ylabel('y[n] / alpha(0): dots measured, lines the model')
    fig.suptitle('The sampled loop on the running nodes (lockstep, 100 Hz)')
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
