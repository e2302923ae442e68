"""
The closed-loop demo behind ``make demo``.

It starts ``mock_plant`` and ``orientation_controller`` as separate processes with the
shipped YAML files (plus a higher gain and plant rate on the command line, as ``ros2 run``
would take them), commands three phases, prints the error against the theory of eq. (22),
and plots it to demo.png. It exits 0 only when every phase converged.
"""

import argparse
import math
import os
import random
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from orientation_controller import so3
from orientation_controller.installation import config_path, executable_path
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


def start(executable, config, *overrides):
    """Start an installed executable with its YAML and -p overrides, as ros2 run would."""
    path = executable_path(executable)
    if not path.is_file():
        sys.exit(f'{path} is not installed: run make venv, or colcon build')
    args = [str(path), '--ros-args', '--params-file', str(config_path(config))]
    for override in overrides:
        args += ['-p', override]
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


class Demo:
    """The demo's own node: publishes the target, records ~/error and the actual pose."""

    def __init__(self):
        """Create the node on a private context."""
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('demo', context=self.context)
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        best_effort = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.pose_pub = self.node.create_publisher(PoseStamped, 'desired_pose', reliable)
        self.twist_pub = self.node.create_publisher(TwistStamped, 'desired_twist', reliable)
        self.node.create_subscription(
            Vector3Stamped, 'orientation_controller/error', self.on_error, 100)
        self.node.create_subscription(PoseStamped, 'actual_pose', self.on_pose, best_effort)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.actual = None
        self.phase = None
        self.target = None
        self.t_phase = None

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

    def now(self):
        """Return the node clock in seconds."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def publish_target(self):
        """Publish the current phase's target (advanced by its rotation, if any)."""
        if self.target is None:
            return
        q, w = self.target, self.phase.angular_velocity
        msg = PoseStamped()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = 'world'
        if w is not None:
            dt = self.now() - self.t_phase
            step = so3.quaternion_from_rotation_vector(*(c * dt for c in w))
            q = so3.unit_quaternion_from_floats(*so3.quaternion_multiply(step, q))
            twist = TwistStamped()
            twist.header = msg.header
            twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = w
            self.twist_pub.publish(twist)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = q
        self.pose_pub.publish(msg)

    def spin_for(self, seconds, until=None):
        """Spin, publishing the target at TARGET_RATE, for seconds or until until()."""
        deadline = time.monotonic() + seconds
        next_publish = time.monotonic()
        while time.monotonic() < deadline and not (until and until()):
            if time.monotonic() >= next_publish:
                self.publish_target()
                next_publish += 1.0 / TARGET_RATE
            self.executor.spin_once(timeout_sec=max(0.0, next_publish - time.monotonic()))

    def run_phase(self, phase):
        """Step the target, then print the error against the theory as it decays."""
        self.phase, self.target = phase, phase.target_from(self.actual)
        self.t_phase = self.now()
        print(f'\n{phase.name}: k = {GAIN:g} 1/s')
        print(f'{"t [s]":>7} {"error [rad]":>12} {"theory [rad]":>13}')
        printed = 0.0
        end = time.monotonic() + phase.duration
        while time.monotonic() < end:
            self.spin_for(0.05)
            if phase.times and phase.times[-1] - phase.times[0] >= printed:
                t = phase.times[-1] - phase.times[0]
                print(f'{t:7.2f} {phase.angles[-1]:12.3e} {phase.theory(t):13.3e}')
                printed += 0.5
        verdict = 'converged' if phase.converged else 'NOT converged'
        print(f'{phase.name}: {verdict}, final error {phase.final_error:.2e} rad '
              f'(median of the last 0.5 s; threshold {CONVERGED:g} rad)')

    def close(self):
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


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


def stop(processes):
    """SIGINT the processes; return the names of those that did not exit with status 0."""
    failed = []
    for name, process in processes.items():
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    for name, process in processes.items():
        try:
            _, errors = process.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            _, errors = process.communicate()
        if process.returncode != 0:
            failed.append(name)
            print(f'{name} exited with status {process.returncode}:\n{errors}')
    return failed


def main(argv=None):
    """Run the demo; return 0 when every phase converged and both nodes exited cleanly."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--plot', default='demo.png', help='where to write the plot')
    args = parser.parse_args(argv)
    # Like the tests, keep to this machine and to a domain of its own.
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
    processes = {
        'mock_plant': start('mock_plant', 'mock_plant.yaml', 'rate:=1000.0'),
        'orientation_controller': start(
            'orientation_controller', 'orientation_controller.yaml',
            f'gains:=[{GAIN}, {GAIN}, {GAIN}]'),
    }
    demo = Demo()
    try:
        demo.spin_for(30.0, until=lambda: demo.actual is not None and (
            demo.pose_pub.get_subscription_count() > 0))
        if demo.actual is None:
            print('mock_plant published no pose within 30 s')
            return 1
        print(f'mock_plant and orientation_controller are up (ROS_DOMAIN_ID='
              f'{os.environ["ROS_DOMAIN_ID"]})')
        for phase in PHASES:
            demo.run_phase(phase)
    finally:
        demo.close()
        failed_exit = stop(processes)
    plot(PHASES, args.plot)
    print(f'\nplot written to {args.plot}')
    failed = [phase.name for phase in PHASES if not phase.converged] + failed_exit
    if failed:
        print('FAILED: ' + ', '.join(failed))
        return 1
    print('every phase converged')
    return 0


if __name__ == '__main__':
    sys.exit(main())
