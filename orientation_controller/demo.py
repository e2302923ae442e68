"""
The closed-loop demo behind ``make demo``.

It starts ``mock_plant`` and ``orientation_controller`` as separate processes with the
shipped YAML files (plus a higher gain and plant rate on the command line, as ``ros2 run``
would take them), commands three phases, prints the error against the theory of eq. (22),
and plots it (``make demo`` writes build/demo.png). It exits 0 only when every phase
converged and both nodes exited 0 on SIGINT. matplotlib is imported only to plot: no
executable of the package needs it.
"""

import argparse
import math
import os
from pathlib import Path
import random
import sys
import tempfile
import time

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from orientation_controller import so3
from orientation_controller.testing.processes import Executables, stop
from orientation_controller.testing.spin import release_context, spin_until
from orientation_controller.testing.target import TargetPublisher
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

GAIN = 3.0
CONVERGED = 1e-3
TARGET_RATE = 500.0
TRACKING_RATE = (0.0, 0.18, 0.24)


class Phase:
    """One step of the scenario: a target relative to where the body is, held for a while."""

    def __init__(self, name, angle, axis, duration, angular_velocity=None):
        """Store the step: angle (rad) about axis, and the target's angular velocity."""
        self.name = name
        self.angle = angle
        self.axis = [c / math.hypot(*axis) for c in axis]
        self.duration = duration
        self.angular_velocity = angular_velocity
        self.times, self.angles = [], []

    def target_from(self, q):
        """Return the target: this phase's rotation applied to the orientation q."""
        step = so3.quaternion_from_rotation_vector(*(self.angle * c for c in self.axis))
        return so3.unit_quaternion_from_floats(*so3.quaternion_multiply(step, q))

    def theory(self, t):
        """Return alpha(0) exp(-k t), eq. (22), for t seconds after the first sample."""
        return self.angles[0] * math.exp(-GAIN * t)

    @property
    def final_error(self):
        """Return the median error of the phase's last 0.5 s: one late sample is no verdict."""
        if not self.angles:
            return math.nan
        last = sorted(a for t, a in zip(self.times, self.angles) if t > self.times[-1] - 0.5)
        return last[len(last) // 2]

    @property
    def converged(self):
        """Whether the final error is below CONVERGED."""
        return self.final_error < CONVERGED


PHASES = (
    Phase('90 deg step', math.radians(90.0), (1.0, -2.0, 0.5), 3.0),
    Phase('179 deg step', math.radians(179.0), (0.0, 0.6, 0.8), 3.5),
    Phase('rotating target, feed-forward', math.radians(45.0), (1.0, 0.0, 0.0), 4.0,
          TRACKING_RATE),
)


class Demo:
    """The demo's own nodes: the target publisher, and a recorder of ~/error and actual_pose."""

    def __init__(self):
        """Create the nodes on a private context."""
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('demo', context=self.context)
        self.target = TargetPublisher(rate=TARGET_RATE, context=self.context)
        self.error_subscription = self.node.create_subscription(
            Vector3Stamped, 'orientation_controller/error', self.on_error, 100)
        self.node.create_subscription(PoseStamped, 'actual_pose', self.on_pose, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.target)
        self.actual = None
        self.phase = None

    def on_error(self, msg):
        """Record the error angle of the current phase, from its step on."""
        phase = self.phase
        if phase is None:
            return
        angle = math.hypot(msg.vector.x, msg.vector.y, msg.vector.z)
        # Errors computed before the new target reached the controller belong to the last
        # phase; the step shows as the first error above half its angle.
        if not phase.angles and angle < 0.5 * phase.angle:
            return
        phase.times.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        phase.angles.append(angle)

    def on_pose(self, msg):
        """Keep the latest measured orientation."""
        o = msg.pose.orientation
        self.actual = (o.x, o.y, o.z, o.w)

    def spin_until(self, condition, timeout):
        """Spin the nodes until condition() holds or timeout s pass; return condition()."""
        return spin_until([self.executor], condition, timeout)

    def run_phase(self, phase):
        """Step the target, then print the error against the theory as it decays."""
        self.phase = phase
        self.target.set_target(phase.target_from(self.actual), phase.angular_velocity)
        print(f'\n{phase.name}: k = {GAIN:g} 1/s')
        print(f'{"t [s]":>7} {"error [rad]":>12} {"theory [rad]":>13}')
        printed = 0.0
        end = time.monotonic() + phase.duration
        while time.monotonic() < end:
            self.spin_until(lambda: False, min(0.05, end - time.monotonic()))
            if phase.times and phase.times[-1] - phase.times[0] >= printed:
                t = phase.times[-1] - phase.times[0]
                print(f'{t:7.2f} {phase.angles[-1]:12.3e} {phase.theory(t):13.3e}')
                printed += 0.5
        verdict = 'converged' if phase.converged else 'NOT converged'
        print(f'{phase.name}: {verdict}, final error {phase.final_error:.2e} rad '
              f'(median of the last 0.5 s; threshold {CONVERGED:g} rad)')

    def close(self):
        """Destroy the nodes and shut the context down."""
        self.executor.shutdown()
        self.target.destroy_node()
        self.node.destroy_node()
        release_context(self.context)


def plot(phases, path):
    """Plot each phase's error on a log scale, with the theory overlaid, to path."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(phases), figsize=(4.2 * len(phases), 3.6), sharey=True)
    for ax, phase in zip(axes, phases):
        if phase.times:
            t = [s - phase.times[0] for s in phase.times]
            ax.semilogy(t, phase.angles, label='measured |eps|')
            ax.semilogy(t, [phase.theory(s) for s in t], 'k--', label='alpha(0) exp(-k t)')
        ax.axhline(CONVERGED, color='tab:red', lw=0.8, label='converged')
        ax.set_title(phase.name)
        ax.set_xlabel('t [s]')
        ax.grid(True, which='both', alpha=0.3)
    axes[0].set_ylabel('error angle [rad]')
    axes[0].legend(loc='lower left')
    fig.suptitle(f'orientation_controller closing the loop around mock_plant, K = {GAIN:g} I')
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run(log_dir):
    """Run the nodes and the phases; return the names of what failed (phases, exits)."""
    with Executables(dict(os.environ), log_dir) as executables:
        processes = [executables.start('mock_plant', '-p', 'rate:=1000.0'),
                     executables.start('orientation_controller',
                                       '-p', f'gains:=[{GAIN}, {GAIN}, {GAIN}]')]
        demo = Demo()
        try:
            # The first phase needs the pose, the target's reader and the error's writer all
            # matched: until then DDS drops what is sent, and the phase would record nothing.
            if not demo.spin_until(lambda: demo.actual is not None and (
                    demo.target.pose_publisher.get_subscription_count() > 0) and (
                    demo.error_subscription.get_publisher_count() > 0), 30.0):
                return ['the nodes did not connect within 30 s']
            print(f'mock_plant and orientation_controller are up (ROS_DOMAIN_ID='
                  f'{os.environ["ROS_DOMAIN_ID"]})')
            for phase in PHASES:
                demo.run_phase(phase)
        finally:
            demo.close()
            try:
                stop(*processes)
                failed = []
            except AssertionError as error:
                print(f'a node did not exit 0 on SIGINT: {error}')
                failed = ['exit on SIGINT']
    return [phase.name for phase in PHASES if not phase.converged] + failed


def main(argv=None):
    """Run the demo; return 0 when every phase converged and both nodes exited cleanly."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--plot', type=Path, default=Path('demo.png'),
                        help='where to write the plot (default: demo.png)')
    args = parser.parse_args(argv)
    # Like the tests, keep to this machine and to a domain of its own.
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
    try:
        with tempfile.TemporaryDirectory(prefix='orientation_controller_demo_') as log_dir:
            failed = run(log_dir)
    except FileNotFoundError as error:
        print(error)
        return 1
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    plot(PHASES, args.plot)
    print(f'\nplot written to {args.plot}')
    if failed:
        print('FAILED: ' + ', '.join(failed))
        return 1
    print('every phase converged')
    return 0


if __name__ == '__main__':
    sys.exit(main())
