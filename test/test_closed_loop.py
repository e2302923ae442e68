"""Closed-loop tests: the controller drives the mock plant, and the numbers follow eq. (22)."""

import math
import os
from pathlib import Path
import signal
import subprocess
import sys

from geometry_msgs.msg import PoseStamped, Vector3Stamped
import numpy as np
from orientation_controller import so3
from orientation_controller.harness import decay_deviation, Harness
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

CONFIG = Path(__file__).resolve().parents[1] / 'config'
CONTROL_RATE = 100.0
TILTED = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
CONVERGED = 1e-3

# The decay, tracking and monotonicity checks compare a real-time loop with theory. These
# machines stall a plain 1 ms sleep loop by up to ~80 ms, and the harness's executor thread
# by up to ~110 ms (measured), during which the plant keeps integrating the last command. A
# stall of s seconds costs about (k s)^2 / 2 of the error, 2 % for k = 2 and s = 0.1, so
# the gains stay moderate and each such test gets two more runs: it fails when three runs
# in a row miss.
stall_tolerant = pytest.mark.flaky(reruns=2)


def quaternion_about(axis, angle):
    """Return the quaternion (x, y, z, w) of a rotation by angle about the unit axis."""
    return tuple(so3.quaternion_from_rotation_vector(*(angle * np.asarray(axis))))


def converge(h, timeout):
    """Wait until the controller's and the true error are both below CONVERGED."""
    def done():
        true = h.true_errors()
        return h.error_angle() < CONVERGED and bool(true) and (
            np.linalg.norm(true[-1][1]) < CONVERGED)
    return h.wait_for(done, timeout)


@stall_tolerant
@pytest.mark.parametrize('k', [1.0, 2.0])
@pytest.mark.parametrize('alpha0', [0.5, 2.0, 3.0])
def test_regulation_error_decays_as_exp_minus_k_t(k, alpha0):
    """For K = k I the error angle follows alpha(0) exp(-k t) and ends below 1e-3 rad."""
    # A 1 kHz plant keeps the age of the measured pose small against the control period.
    with Harness(controller={'gains': [k] * 3, 'control_rate': CONTROL_RATE},
                 plant={'rate': 1000.0}) as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        assert converge(h, timeout=math.log(alpha0 / CONVERGED) / k + 5.0)
        times, angles = h.error_history()
    assert angles[0] == pytest.approx(alpha0, abs=1e-9)
    deviation, delay = decay_deviation(
        times, angles, k, duration=3.0 / k, max_delay=2.0 / CONTROL_RATE)
    assert deviation <= 0.05, f'max deviation {deviation:.3g} alpha(0) at delay {delay:.3g} s'


@stall_tolerant
def test_anisotropic_gains_error_never_increases():
    """With K = diag(1, 3, 6) the error angle is non-increasing (Lyapunov, NOTES item 4)."""
    with Harness(controller={'gains': [1.0, 3.0, 6.0], 'control_rate': CONTROL_RATE}) as h:
        h.set_target(quaternion_about(TILTED, 2.0))
        h.wait_for(lambda: h.error_angle() < 0.1, timeout=8.0)
        _, angles = h.error_history()
    assert angles[-1] < 0.1
    increases = np.diff(angles)
    # The plant is noise-free, so the floor is rounding in the log map.
    assert increases.max() <= 1e-12, f'largest increase {increases.max():.3g} rad'


@stall_tolerant
@pytest.mark.parametrize('feed_forward', [True, False])
def test_tracking_needs_feed_forward(feed_forward):
    """A rotating target is tracked to below 1e-3 rad with w_d, and lags by |w_d| / k without."""
    k, w_d = 2.0, 0.5 * TILTED
    with Harness(controller={'gains': [k] * 3, 'control_rate': CONTROL_RATE},
                 plant={'rate': 1000.0}, target_rate=500.0) as h:
        h.set_target(quaternion_about((0.0, 0.0, 1.0), 1.0), angular_velocity=w_d,
                     feed_forward=feed_forward)
        h.wait_for(lambda: False, timeout=5.0)
        true = h.true_errors()
        measured = h.errors()
    t_end = true[-1][0]
    settled_true = [np.linalg.norm(e) for t, e in true if t > t_end - 1.0]
    settled_measured = [np.linalg.norm(e) for t, e in measured if t > t_end - 1.0]
    if feed_forward:
        assert max(settled_true) < CONVERGED
        # A late control step sees the target move on; most steps must still be converged.
        assert np.percentile(settled_measured, 95) < CONVERGED
    else:
        lag = np.linalg.norm(w_d) / k
        assert np.mean(settled_true) == pytest.approx(lag, rel=0.02)
        assert np.mean(settled_measured) == pytest.approx(lag, rel=0.02)


def test_saturation_bounds_every_command_and_still_converges():
    """With max_angular_velocity set, no command exceeds it, and the loop converges."""
    limit = 1.0
    with Harness(controller={'gains': [2.0] * 3, 'max_angular_velocity': limit}) as h:
        h.set_target(quaternion_about(TILTED, 2.0))
        assert converge(h, timeout=10.0)
        norms = [np.linalg.norm(w) for _, w in h.commands()]
    assert max(norms) <= limit * (1.0 + 1e-12)
    assert sum(n > limit * (1.0 - 1e-9) for n in norms) > 10, 'saturation was never active'


def _decay(command_frame, q0, q_target, k=2.0):
    with Harness(controller={'gains': [k] * 3, 'command_frame': command_frame},
                 plant={'command_frame': command_frame,
                        'initial_orientation': list(q0)}) as h:
        h.set_target(q_target)
        assert converge(h, timeout=10.0)
        return h.error_history()


@stall_tolerant
def test_body_frame_gives_the_same_error_curve_as_world_frame():
    """Controller and plant both in body frame follow the same decay as both in world frame."""
    k = 2.0
    q0 = quaternion_about((0.0, 1.0, 0.0), 1.2)
    q_target = quaternion_about(TILTED, 1.5)
    curves = {frame: _decay(frame, q0, q_target, k) for frame in ('world', 'body')}
    (tw, aw), (tb, ab) = curves['world'], curves['body']
    assert aw[0] == pytest.approx(ab[0], abs=1e-9)
    t = np.linspace(0.0, 3.0 / k, 60)
    world = np.interp(t, np.subtract(tw, tw[0]), aw)
    body = np.interp(t, np.subtract(tb, tb[0]), ab)
    assert np.max(np.abs(world - body)) <= 0.05 * aw[0]


def _first_reversal(commands, angles_at):
    """Return the index of the first command pointing against the first one, or None."""
    first = np.asarray(commands[0][1])
    for i, (t, w) in enumerate(commands):
        if angles_at(t) > 0.1 and np.dot(w, first) <= 0.0:
            return i
    return None


@pytest.mark.parametrize('alpha0, noise', [(3.1, 0.0), (math.pi - 1e-6, 1e-4)])
def test_near_pi_commands_never_reverse_and_converge(alpha0, noise):
    """From 3.1 rad, and from pi - 1e-6 with 1e-4 rad of noise, the command never reverses."""
    with Harness(controller={'gains': [2.0] * 3},
                 plant={'orientation_noise': noise, 'seed': 7}) as h:
        h.set_target(quaternion_about(TILTED, alpha0))
        assert converge(h, timeout=12.0)
        times, angles = h.error_history()
        commands = h.commands()
    assert max(angles) > math.pi - 0.05
    reversal = _first_reversal(commands, lambda t: np.interp(t, times, angles))
    assert reversal is None, f'command {reversal} reversed: {commands[reversal]}'


def test_two_robots_in_namespaces_converge_to_their_own_targets():
    """Pairs in /r1 and /r2, in one process, each reach their own target with no crosstalk."""
    targets = {'/r1': quaternion_about(TILTED, 1.0), '/r2': quaternion_about((0, 0, 1), -2.0)}
    harnesses = {ns: Harness(controller={'gains': [3.0] * 3}, namespace=ns) for ns in targets}
    for h in harnesses.values():
        h.__enter__()
    try:
        for ns, h in harnesses.items():
            h.set_target(targets[ns])
        for h in harnesses.values():
            assert converge(h, timeout=10.0)
        for ns, h in harnesses.items():
            now = h.plant.get_clock().now().nanoseconds
            q = h.plant.orientation_at(now)
            assert abs(abs(np.dot(q, targets[ns])) - 1.0) < 1e-6
            assert h.plant.count_publishers(f'{ns}/cmd_vel') == 1
            assert h.controller.count_publishers(f'{ns}/desired_pose') == 1
    finally:
        for h in harnesses.values():
            h.__exit__(None, None, None)


class _Probe:
    """Publishes a target and records ~/error, in a context of its own."""

    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('probe', context=self.context)
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.target_pub = self.node.create_publisher(PoseStamped, 'desired_pose', reliable)
        self.errors = []
        self.node.create_subscription(
            Vector3Stamped, 'orientation_controller/error',
            lambda m: self.errors.append(math.hypot(m.vector.x, m.vector.y, m.vector.z)), 100)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout, target=None):
        deadline = self.node.get_clock().now().nanoseconds + int(timeout * 1e9)
        while not condition() and self.node.get_clock().now().nanoseconds < deadline:
            if target is not None:
                msg = PoseStamped()
                msg.header.frame_id = 'world'
                o = msg.pose.orientation
                o.x, o.y, o.z, o.w = target
                self.target_pub.publish(msg)
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _start(executable, config, *arguments):
    exe = Path(sys.executable).parent / executable
    assert exe.is_file(), f'{exe} is not installed: run make venv'
    return subprocess.Popen(
        [str(exe), '--ros-args', '--params-file', str(CONFIG / config), *arguments],
        env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(processes):
    """SIGINT each process; assert that each exits 0; kill what is left."""
    try:
        for process in processes:
            process.send_signal(signal.SIGINT)
        for process in processes:
            output, _ = process.communicate(timeout=15.0)
            assert process.returncode == 0, output
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.communicate()


def test_installed_executables_close_the_loop_and_exit_cleanly():
    """As ros2 run would: both executables with the shipped YAML converge, then exit 0."""
    processes = [_start('mock_plant', 'mock_plant.yaml'),
                 _start('orientation_controller', 'orientation_controller.yaml')]
    probe = _Probe()
    try:
        alpha0 = 0.3
        target = quaternion_about(TILTED, alpha0)
        assert probe.spin_until(lambda: bool(probe.errors), 30.0, target), 'no error published'
        # The shipped gains are K = I: the error decays as exp(-t).
        assert probe.spin_until(
            lambda: probe.errors[-1] < CONVERGED, math.log(alpha0 / CONVERGED) + 10.0, target)
        _stop(processes)
    finally:
        _stop(p for p in processes if p.poll() is None)
        probe.close()


def test_a_target_published_once_is_reached_and_held_by_the_installed_executables():
    """As ros2 topic pub --once: one desired_pose; the loop converges and stays converged."""
    k = 3
    processes = [_start('mock_plant', 'mock_plant.yaml'),
                 _start('orientation_controller', 'orientation_controller.yaml',
                        '-p', f'gains:=[{k}, {k}, {k}]')]
    probe = _Probe()
    try:
        assert probe.spin_until(
            lambda: probe.target_pub.get_subscription_count() >= 1, 30.0), 'no controller'
        msg = PoseStamped()
        msg.header.frame_id = 'world'
        o = msg.pose.orientation
        o.z, o.w = math.sin(math.pi / 4), math.cos(math.pi / 4)
        probe.target_pub.publish(msg)
        # The shipped pose_timeout is 0.5 s: a target that went stale would stop the loop
        # within a second, long before exp(-3 t) takes 90 degrees below 1e-3 rad.
        assert probe.spin_until(
            lambda: bool(probe.errors) and probe.errors[-1] < CONVERGED,
            math.log(math.pi / 2 / CONVERGED) / k + 10.0), \
            f'not converged: last error {probe.errors[-1:]}'
        assert probe.errors[0] == pytest.approx(math.pi / 2, abs=1e-6)
        converged = len(probe.errors)
        # Held: the controller keeps commanding, with no further target, and stays there.
        assert probe.spin_until(lambda: len(probe.errors) >= converged + 200, 30.0)
        assert max(probe.errors[converged:]) < CONVERGED
        _stop(processes)
    finally:
        _stop(p for p in processes if p.poll() is None)
        probe.close()
