"""Process faults: the executables killed mid-manoeuvre and doubled up (DDS source stamps)."""

from collections import namedtuple
import math
import os
import time
import uuid

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, Vector3Stamped
from helpers import (
    angular, Executables, key_values, pose_msg, ProbeNode, quaternion_about, TILTED)
import numpy as np
from orientation_controller.core import ZERO
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

pytestmark = pytest.mark.slow

FAST = 'gains:=[3.0,3.0,3.0]'
COMMAND_TIMEOUT = 0.5  # s, the plant's in the shipped YAML
TARGET_PERIOD = 0.05
# A decision to inject a fault is taken on a message at most this old: a probe that lags
# behind its queues (a busy machine) would otherwise act on a state long gone.
CAUGHT_UP = 0.1
# s: how long after the zero command the controller's diagnostics must still report the
# silence, on its clock, so a stalled probe shortens nothing.
QUIET = 1.0
WAIT = 30.0  # s, the bound on start-up, discovery and a manoeuvre on a busy machine

Sample = namedtuple('Sample', 'sent value')


def angle_between(p, q):
    dot = min(1.0, abs(float(np.dot(p, q))))
    return 2.0 * math.atan2(math.sqrt(max(0.0, 1.0 - dot * dot)), dot)


class Probe(ProbeNode):
    """Publishes the target and records the loop's traffic as Samples."""

    def __init__(self, context, namespace, target):
        super().__init__(context, 'fault_probe', namespace)
        self.namespace, self.target = namespace, target
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self._target_pub = self.node.create_publisher(PoseStamped, 'desired_pose', reliable)
        keep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.commands = self._record(Twist, 'cmd_vel', angular, keep)
        self.errors = self._record(Vector3Stamped, 'orientation_controller/error', lambda m: (
            m.vector.x, m.vector.y, m.vector.z), keep)
        best_effort = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.poses = self._record(PoseStamped, 'actual_pose', lambda m: tuple(
            getattr(m.pose.orientation, c) for c in 'xyzw'), best_effort)
        hardware_id = f'{namespace}/orientation_controller'
        self.diagnostics = self._record(DiagnosticArray, '/diagnostics', lambda m: next(
            (s for s in m.status if s.hardware_id == hardware_id), None), keep)

    def _record(self, msg_type, topic, value_of, qos):
        """Return the list of Samples of value_of(msg) on topic that are not None."""
        records = []

        def record(msg, info):
            value = value_of(msg)
            if value is not None:
                records.append(Sample(info['source_timestamp'], value))
        self.node.create_subscription(msg_type, topic, record, qos)
        return records

    def spin_until(self, condition, timeout=WAIT, check=None):
        """Spin, publishing the target, until condition() or timeout s; return condition()."""
        return super().spin_until(
            condition, timeout, feed=lambda: self._target_pub.publish(
                pose_msg(self.target, stamp=self.node.get_clock().now().to_msg())),
            feed_period=TARGET_PERIOD, check=check)

    def error_angle(self):
        """Return the angle of the latest ~/error, or inf before the first one."""
        return float(np.linalg.norm(self.errors[-1].value)) if self.errors else math.inf

    def reached(self, angle, since_ns=0):
        """Return whether the latest ~/error, sent after since_ns and lately, is below angle."""
        return (bool(self.errors) and self.errors[-1].sent > since_ns
                and time.time_ns() - self.errors[-1].sent < CAUGHT_UP * 1e9
                and self.error_angle() < angle)

    def reports_after(self, since_ns):
        return [d for d in self.diagnostics if d.sent > since_ns]


@pytest.fixture
def loop(ros_env, tmp_path, make_context):
    """Return start(target, *overrides) -> (probe, plant, controller, start_process(exe, *o))."""
    # The process id in the namespace keeps another run on the same domain off the topics.
    namespace = f'/faults_{os.getpid()}_{uuid.uuid4().hex[:8]}'
    with Executables(ros_env, tmp_path) as executables:
        def start_process(executable, *overrides):
            return executables.start(executable, '-r', f'__ns:={namespace}',
                                     *(arg for o in overrides for arg in ('-p', o)))

        def start(target, *controller_overrides):
            probe = Probe(make_context(), namespace, target)
            plant = start_process('mock_plant')
            controller = start_process('orientation_controller', *controller_overrides)

            def running():
                for process in (plant, controller):
                    assert process.poll() is None, process.log()
            assert probe.spin_until(lambda: bool(probe.errors and probe.poses),
                                    check=running), 'no ~/error or actual_pose'
            return probe, plant, controller, start_process
        yield start


def test_a_controller_killed_mid_manoeuvre_sends_nothing_and_a_new_one_picks_up(loop):
    """SIGKILL of a saturated controller: no zero command; a new one picks up along the axis."""
    # At 0.5 rad/s the body needs 4.6 s from 2.8 rad to 0.5 rad, above limit / k: the probe
    # may see the 2.8 rad up to 4 s late and the kill still comes mid-manoeuvre, saturated.
    limit = 0.5
    saturate = (FAST, f'max_angular_velocity:={limit}')
    probe, _, first, start_process = loop(quaternion_about(TILTED, 3.0), *saturate)
    assert probe.spin_until(lambda: probe.reached(2.8))
    killed_ns = time.time_ns()
    first.kill()
    first.wait()
    before = [p for p in probe.poses if p.sent < killed_ns][-1]

    def at_rest():  # 20 poses at 200 Hz, sent after the kill: 100 ms without any change
        recent = [p.value for p in probe.poses if p.sent > killed_ns][-20:]
        return len(recent) == 20 and len(set(recent)) == 1
    assert probe.spin_until(at_rest), 'the body did not stop'
    rest = probe.poses[-1]
    assert probe.commands[-1].value != ZERO, 'a zero command was sent'
    assert probe.commands[-1].sent < killed_ns
    # Every command is about TILTED, so the angles between poses add up to the turn: at most
    # the limit for command_timeout (and what was in flight), at least the limit held from
    # the one but last command (the last may not have reached the plant) on, from `before`.
    path = [p.value for p in probe.poses if before.sent <= p.sent <= rest.sent]
    moved = sum(angle_between(p, q) for p, q in zip(path, path[1:]))
    held = COMMAND_TIMEOUT + min(0.0, (probe.commands[-2].sent - before.sent) * 1e-9)
    assert 0.99 * limit * held <= moved <= limit * (COMMAND_TIMEOUT + 0.5), (moved, held)
    assert angle_between(rest.value, probe.target) > 0.5, 'the manoeuvre ended before the kill'
    old_commands = len(probe.commands)
    restarted_ns = time.time_ns()
    second = start_process('orientation_controller', *saturate)
    assert probe.spin_until(lambda: probe.reached(
        angle_between(rest.value, probe.target) - 0.2, restarted_ns)), (
        f'no progress after the restart: {second.log()}')
    first_error = next(e for e in probe.errors if e.sent > restarted_ns)
    # The body is at rest, so the new controller's first error is the one of that pose.
    assert np.linalg.norm(first_error.value) == pytest.approx(
        angle_between(rest.value, probe.target), abs=1e-6)
    commands = np.array([c.value for c in probe.commands])
    assert np.linalg.norm(commands, axis=1).max() <= limit * (1.0 + 1e-12)
    jumps = np.linalg.norm(np.diff(commands, axis=0), axis=1)
    assert jumps.max() <= limit * (1.0 + 1e-12), f'jump of {jumps.max():.3g} rad/s'
    before_kill, after_restart = commands[old_commands - 1], commands[old_commands]
    assert np.linalg.norm(after_restart) == pytest.approx(limit, rel=1e-9)
    assert np.dot(before_kill, after_restart) / (np.linalg.norm(before_kill) * limit) > 0.99


def test_a_plant_killed_gives_one_zero_command_then_silence_and_doubles_are_reported(loop):
    """SIGKILL of mock_plant: one zero command, silence, a new plant driven; doubles WARN."""
    probe, plant, controller, start_process = loop(quaternion_about(TILTED, 2.0), FAST)
    assert probe.spin_until(lambda: probe.reached(1.0))
    killed_ns = time.time_ns()
    plant.kill()
    plant.wait()

    def first_zero():
        return next((c for c in probe.commands if c.sent > killed_ns and c.value == ZERO), None)
    assert probe.spin_until(lambda: first_zero() is not None), 'no zero command'
    zero = first_zero()
    assert probe.spin_until(lambda: bool(probe.reports_after(zero.sent + int(QUIET * 1e9))))
    assert probe.commands[-1] is zero, 'a command followed the zero one'
    assert not [e for e in probe.errors if e.sent > zero.sent]
    reports = [key_values(d.value) for d in probe.reports_after(zero.sent)]
    assert {r['state'] for r in reports} == {'stale'}, reports
    assert len({r['commands_published'] for r in reports}) == 1, reports
    assert controller.poll() is None, controller.log()
    restarted_ns = time.time_ns()
    start_process('mock_plant')
    # The new plant starts at the identity, 2 rad from the target.
    assert probe.spin_until(lambda: probe.reached(1.0, restarted_ns)), (
        f'error {probe.error_angle():.3g} rad after the restart: {controller.log()}')
    doubled_ns = time.time_ns()
    second = start_process('orientation_controller')
    text = f'2 publishers on {probe.namespace}/cmd_vel'

    def doubled():
        return [d.value for d in probe.reports_after(doubled_ns)
                if key_values(d.value).get('cmd_vel_publishers') == '2']
    assert probe.spin_until(lambda: bool(doubled())), f'no report of 2: {second.log()}'
    for status in doubled():
        assert status.level == DiagnosticStatus.WARN and text in status.message, status.message
