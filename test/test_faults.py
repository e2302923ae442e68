"""
Process-level faults: the installed executables killed, signalled and doubled up.

Each test starts mock_plant and orientation_controller as subprocesses with the shipped YAML
files, in a namespace of its own, and watches them from a probe node in the test process
(a helpers.ProbeNode, on a Context of its own). The probe publishes desired_pose at
20 Hz and records cmd_vel, orientation_controller/error, actual_pose and /diagnostics with
the DDS source timestamp of each message, so order and causality are judged on the
publisher's clock, not on when the probe got round to a callback.
"""

from collections import namedtuple
import math
import os
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, Vector3Stamped
from helpers import Executables, key_values, pose_msg, ProbeNode, quaternion_about, stop
import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

# Real-time closed loops of the executables: marked slow (README).
pytestmark = pytest.mark.slow

TILTED = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
CONVERGED = 1e-3
# gains 3: the error falls by e^-3 a second, so a step of 2 rad is below 1e-3 in 2.5 s.
FAST = 'gains:=[3.0,3.0,3.0]'
# The shipped YAML files: the controller's pose_timeout and the plant's command_timeout.
POSE_TIMEOUT = 0.5
COMMAND_TIMEOUT = 0.5
TARGET_PERIOD = 0.05
# How long after the zero command the controller's own diagnostics must still report the
# silence that follows it: on the controller's clock, so a stalled probe shortens nothing.
QUIET = 1.5
# A decision to inject a fault is taken on a message at most this old: a probe that lags
# behind its queues (a busy machine) would otherwise act on a state long gone.
CAUGHT_UP = 0.1
# Upper bounds on waiting: discovery and start-up take about a second on an idle machine,
# and convergence a few time constants; the rest is room for a machine that other test
# runs keep busy.
START = 30.0
SETTLE = 20.0

Sample = namedtuple('Sample', 'received sent seq value')


def angle_between(p, q):
    """Return the angle of the rotation between the unit quaternions p and q."""
    dot = min(1.0, abs(float(np.dot(p, q))))
    return 2.0 * math.atan2(math.sqrt(max(0.0, 1.0 - dot * dot)), dot)


def is_zero(w):
    """Return whether the angular velocity w is exactly zero."""
    return all(c == 0.0 for c in w)


class Probe(ProbeNode):
    """
    A node in a Context of its own: publishes the target and records the loop's traffic.

    Each record is a Sample: receive time (time.monotonic), DDS source timestamp (ns, the
    publisher's system clock), publication sequence number, and the value.
    """

    def __init__(self, context, namespace):
        """Create the node in namespace on context; publish nothing until target is set."""
        super().__init__(context, 'fault_probe', namespace)
        self.namespace = namespace
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self._target_pub = self.node.create_publisher(PoseStamped, 'desired_pose', reliable)
        self.target = None
        # Whether the target is published; the target stays known for true_angle().
        self.publishing = True
        self.commands, self.errors, self.poses, self.diagnostics = [], [], [], []
        # Deep queues: nothing is lost while the test process is descheduled.
        keep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(Twist, 'cmd_vel', self._recorder(
            self.commands, lambda m: (m.angular.x, m.angular.y, m.angular.z)), keep)
        self.node.create_subscription(
            Vector3Stamped, 'orientation_controller/error', self._recorder(
                self.errors, lambda m: (m.vector.x, m.vector.y, m.vector.z)), keep)
        self.pose_sub = self.node.create_subscription(
            PoseStamped, 'actual_pose', self._recorder(
                self.poses, lambda m: (m.pose.orientation.x, m.pose.orientation.y,
                                       m.pose.orientation.z, m.pose.orientation.w)),
            QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.BEST_EFFORT))
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diagnostics, keep)

    @staticmethod
    def _recorder(records, value_of):
        def record(msg, info):
            records.append(Sample(time.monotonic(), info['source_timestamp'],
                                  info['publication_sequence_number'], value_of(msg)))
        return record

    def _on_diagnostics(self, msg, info):
        for status in msg.status:
            if status.name.startswith('orientation_controller'):
                self.diagnostics.append(Sample(
                    time.monotonic(), info['source_timestamp'],
                    info['publication_sequence_number'], status))

    def _publish_target(self):
        if self.target is not None and self.publishing:
            self._target_pub.publish(
                pose_msg(self.target, stamp=self.node.get_clock().now().to_msg()))

    def spin_until(self, condition, timeout):
        """Spin, publishing the target, until condition() or timeout s; return condition()."""
        return super().spin_until(condition, timeout, feed=self._publish_target,
                                  feed_period=TARGET_PERIOD)

    def spin_for(self, duration):
        """Spin, publishing the target, for duration seconds."""
        self.spin_until(lambda: False, duration)

    def error_angle(self):
        """Return the angle of the latest ~/error, or inf before the first one."""
        return float(np.linalg.norm(self.errors[-1].value)) if self.errors else math.inf

    def reached(self, angle):
        """Return whether the latest ~/error, sent within CAUGHT_UP s, is below angle."""
        return (bool(self.errors) and time.time_ns() - self.errors[-1].sent < CAUGHT_UP * 1e9
                and self.error_angle() < angle)

    def true_angle(self):
        """Return the angle between the latest actual_pose and the target, or inf."""
        if not self.poses or self.target is None:
            return math.inf
        return angle_between(self.poses[-1].value, self.target)

    def converged(self, since_ns=0):
        """Return whether the controller's and the measured error are both below 1e-3 rad."""
        return (bool(self.errors) and self.errors[-1].sent > since_ns
                and self.error_angle() < CONVERGED and self.true_angle() < CONVERGED)


@pytest.fixture
def launch(ros_env, tmp_path):
    """
    Return start(executable, namespace, *overrides): an installed executable as a process.

    Each starts with its shipped YAML file and -p overrides, logging to tmp_path; whatever
    is still running at the end of the test is killed.
    """
    with Executables(ros_env, tmp_path) as executables:
        def start(executable, namespace, *overrides):
            return executables.start(executable, '-r', f'__ns:={namespace}',
                                     *(arg for o in overrides for arg in ('-p', o)))
        yield start


@pytest.fixture
def probe_in(make_context):
    """
    Return make(name) -> Probe in the namespace /<name>_<pid>; all are destroyed at the end.

    The process id keeps another test run that drew the same ROS_DOMAIN_ID off the topics.
    """
    probes = []

    def make(name):
        probes.append(Probe(make_context(), f'/{name}_{os.getpid()}'))
        return probes[-1]

    yield make
    for probe in probes:
        probe.destroy()


def reports_after(probe, since_ns):
    """Return the controller's diagnostics sent after since_ns, each as {key: value}."""
    hardware_id = f'{probe.namespace}/orientation_controller'
    return [key_values(d.value) for d in probe.diagnostics
            if d.sent > since_ns and d.value.hardware_id == hardware_id]


def wait_for_halt(probe, since_ns):
    """
    Wait for a zero command sent after since_ns, then for two reports after it, one QUIET s on.

    The zero command is due pose_timeout after the last fresh input, so the wait is bounded
    by that plus START for a busy machine; the controller reports once a second.
    """
    def zero():
        return next((c for c in probe.commands if c.sent > since_ns and is_zero(c.value)),
                    None)
    assert probe.spin_until(lambda: zero() is not None, POSE_TIMEOUT + START), (
        'no zero command after the fault')
    first_zero = zero()
    assert probe.spin_until(
        lambda: len(reports_after(probe, first_zero.sent)) >= 2
        and bool(reports_after(probe, first_zero.sent + int(QUIET * 1e9))), START), (
        f'no diagnostics {QUIET} s after the zero command')
    return first_zero


def assert_one_zero_command_then_silence(probe, since_ns):
    """
    Assert: after the last non-zero command, exactly one zero one, then no cmd_vel/error.

    Both as the probe saw it and as the controller reports it: from the zero command to a
    report QUIET s later, its state is stale and its count of commands does not change.
    """
    commands = probe.commands
    last_nonzero = max(i for i, c in enumerate(commands) if not is_zero(c.value))
    tail = commands[last_nonzero + 1:]
    assert len(tail) == 1, f'{len(tail)} commands after the last non-zero one: {tail[:5]}'
    zero = tail[0]
    assert is_zero(zero.value)
    assert zero.sent > since_ns, 'the zero command came before the fault'
    later = [e for e in probe.errors if e.sent > zero.sent]
    assert not later, f'{len(later)} ~/error messages after the zero command'
    reports = reports_after(probe, zero.sent)
    assert {r['state'] for r in reports} == {'stale'}, reports
    counts = [r['commands_published'] for r in reports]
    assert len(set(counts)) == 1, f'commands published: {counts}'
    return zero


def start_loop(launch, probe, target, *controller_overrides, plant_overrides=()):
    """Start the plant and the controller, aim at target, and wait for the first error."""
    ns = probe.namespace
    plant = launch('mock_plant', ns, *plant_overrides)
    controller = launch('orientation_controller', ns, *controller_overrides)
    probe.target = target
    assert probe.spin_until(lambda: bool(probe.errors and probe.poses), START), (
        f'no ~/error or actual_pose: {plant.log()} {controller.log()}')
    return plant, controller


def test_plant_killed_mid_run_gives_one_zero_command_then_silence_and_a_new_plant_resumes(
        launch, probe_in):
    """SIGKILL of mock_plant: one zero command, silence; a restarted plant is driven home."""
    probe = probe_in('f1')
    plant, controller = start_loop(launch, probe, quaternion_about(TILTED, 2.0), FAST)
    assert probe.spin_until(lambda: probe.reached(1.0), SETTLE)
    killed_ns = time.time_ns()
    plant.kill()
    plant.wait()
    wait_for_halt(probe, killed_ns)
    zero = assert_one_zero_command_then_silence(probe, killed_ns)
    assert controller.poll() is None, controller.log()

    restarted_ns = time.time_ns()
    launch('mock_plant', probe.namespace)
    assert probe.spin_until(lambda: probe.converged(restarted_ns), SETTLE), (
        f'error {probe.error_angle():.3g} rad after the restart: {controller.log()}')
    resumed = [c for c in probe.commands if c.sent > zero.sent]
    assert resumed and not is_zero(resumed[0].value)


def test_streamed_target_stopping_gives_one_zero_command_then_silence_and_it_resumes(
        launch, probe_in):
    """
    With desired_pose_timeout set, no more desired_pose stops the loop.

    One zero command, then silence; the target back, the loop converges.
    """
    # Saturated at 0.5 rad/s, the body needs 3.3 s from 1.8 rad to 0.17 rad (limit / k) and
    # 1 s more to 10 * CONVERGED: the probe may see the 1.8 rad up to 3.5 s late (plus the
    # 0.5 s timeout) and the halt still comes mid-manoeuvre. Unsaturated at k = 3 from
    # 1.0 rad, a run on a loaded machine once stopped the target too late.
    probe = probe_in('f2')
    _, controller = start_loop(launch, probe, quaternion_about(TILTED, 2.0), FAST,
                               'max_angular_velocity:=0.5',
                               f'desired_pose_timeout:={POSE_TIMEOUT}')
    assert probe.spin_until(lambda: probe.reached(1.8), SETTLE)
    probe.publishing = False
    stopped_ns = time.time_ns()
    wait_for_halt(probe, stopped_ns)
    zero = assert_one_zero_command_then_silence(probe, stopped_ns)
    halted_at = probe.true_angle()
    assert 10 * CONVERGED < halted_at < math.pi, 'converged before the target stopped'

    probe.publishing = True
    assert probe.spin_until(lambda: probe.converged(zero.sent), SETTLE), (
        f'error {probe.error_angle():.3g} rad after the target came back: '
        f'{controller.log()}')


def test_held_target_publisher_stopping_leaves_the_loop_converging_without_a_halt(
        launch, probe_in):
    """By default the target is held: its publisher gone, the loop goes on and converges."""
    probe = probe_in('f5')
    _, controller = start_loop(launch, probe, quaternion_about(TILTED, 2.0), FAST)
    assert probe.spin_until(lambda: probe.reached(1.0), SETTLE)
    probe.publishing = False
    stopped_ns = time.time_ns()
    assert probe.spin_until(lambda: probe.converged(stopped_ns), SETTLE), (
        f'error {probe.error_angle():.3g} rad with the target held: {controller.log()}')
    assert not any(is_zero(c.value) for c in probe.commands if c.sent > stopped_ns)


def test_controller_killed_mid_manoeuvre_a_new_one_picks_up_and_stays_saturated(
        launch, probe_in):
    """
    SIGKILL of the controller during a saturated step; a new controller takes over.

    The plant's command_timeout stops the body meanwhile; the new process starts from the
    orientation the body is at, and no command of either exceeds max_angular_velocity, nor
    does one command differ from the one before by more than it.
    """
    # At 0.5 rad/s the body needs 4.6 s from an error of 2.8 rad to 0.5 rad (the least at
    # which the new controller still starts saturated, above limit / k = 0.17 rad), less the
    # 0.25 rad it turns on the held command: the probe may see the 2.8 rad up to 4 s late and
    # the kill still comes mid-manoeuvre. At 1 rad/s (2 s of margin) a run on a machine
    # loaded by two other test runs once killed too late.
    limit = 0.5
    saturate = (FAST, f'max_angular_velocity:={limit}')
    probe = probe_in('f3')
    _, first = start_loop(launch, probe, quaternion_about(TILTED, 3.0), *saturate)
    assert probe.spin_until(lambda: probe.reached(2.8), SETTLE)
    killed_ns = time.time_ns()
    first.kill()
    first.wait()

    def at_rest():
        # 10 poses at 200 Hz: 50 ms without any change.
        recent = [p for p in probe.poses if p.sent > killed_ns][-10:]
        return len(recent) == 10 and all(p.value == recent[0].value for p in recent)
    assert probe.spin_until(at_rest, COMMAND_TIMEOUT + START), 'the body did not stop'
    rest = probe.poses[-1].value
    assert angle_between(rest, probe.target) > 0.5, 'the manoeuvre was over before the kill'
    old_commands = len(probe.commands)

    restarted_ns = time.time_ns()
    second = launch('orientation_controller', probe.namespace, *saturate)
    assert probe.spin_until(lambda: probe.converged(restarted_ns), SETTLE), (
        f'error {probe.error_angle():.3g} rad after the restart: {second.log()}')

    first_error = next(e for e in probe.errors if e.sent > restarted_ns)
    # The body is at rest, so the new controller's first error is the one of that pose.
    assert np.linalg.norm(first_error.value) == pytest.approx(
        angle_between(rest, probe.target), abs=1e-6)
    commands = np.array([c.value for c in probe.commands])
    norms = np.linalg.norm(commands, axis=1)
    assert norms.max() <= limit * (1.0 + 1e-12)
    jumps = np.linalg.norm(np.diff(commands, axis=0), axis=1)
    assert jumps.max() <= limit * (1.0 + 1e-12), f'jump of {jumps.max():.3g} rad/s'
    # The new controller starts saturated along the axis the old one was driving.
    before, after = commands[old_commands - 1], commands[old_commands]
    assert np.linalg.norm(after) == pytest.approx(limit, rel=1e-9)
    assert np.dot(before, after) / (np.linalg.norm(before) * limit) > 0.99


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_sigint_and_sigterm_publish_one_zero_command_then_exit_0(launch, probe_in, signum):
    """SIGINT or SIGTERM: the probe gets one zero Twist sent after the signal, the last one."""
    probe = probe_in(f'f4_{signum}')
    _, controller = start_loop(launch, probe, quaternion_about(TILTED, 1.0))
    assert probe.spin_until(lambda: len(probe.commands) >= 10, SETTLE)
    signalled_ns = time.time_ns()
    stop(controller, signum=signum, timeout=START, wait=probe.spin_until)
    # The zero command was acknowledged before the exit, so it is in the probe's queue: the
    # wait ends when it is taken from there.
    probe.spin_until(lambda: is_zero(probe.commands[-1].value), START)
    zeros = [c for c in probe.commands if is_zero(c.value) and c.sent > signalled_ns]
    assert len(zeros) == 1, f'{len(zeros)} zero commands after the signal'
    assert zeros[0] is probe.commands[-1], 'a command followed the zero one'
    assert zeros[0].seq == max(c.seq for c in probe.commands)


def test_sigkill_sends_no_zero_command_and_the_plant_command_timeout_stops_the_body(
        launch, probe_in):
    """
    SIGKILL: no zero command; the plant holds the last command for command_timeout, then stops.

    The rotation after the kill is bounded by the last commanded speed times command_timeout
    plus a margin, and from then on actual_pose does not change.
    """
    probe = probe_in('f5')
    _, controller = start_loop(launch, probe, quaternion_about(TILTED, 2.0))
    assert probe.spin_until(lambda: probe.reached(1.5), SETTLE)
    killed_ns = time.time_ns()
    controller.kill()
    controller.wait()
    before = [p for p in probe.poses if p.sent < killed_ns][-1]

    def at_rest():
        # 20 poses at 200 Hz: 100 ms without any change.
        recent = [p for p in probe.poses if p.sent > killed_ns][-20:]
        return len(recent) == 20 and all(p.value == recent[0].value for p in recent)
    assert probe.spin_until(at_rest, COMMAND_TIMEOUT + START), 'the body did not stop'
    rest = probe.poses[-1]
    probe.spin_for(0.5)
    assert all(p.value == rest.value for p in probe.poses if p.sent > rest.sent)

    assert controller.returncode == -signal.SIGKILL
    assert not is_zero(probe.commands[-1].value), 'a zero command was sent'
    assert probe.commands[-1].sent < killed_ns
    speed = max(np.linalg.norm(c.value) for c in probe.commands[-20:])
    # The path length, not the angle from start to end: a body that kept turning for
    # longer could have come round to near where it started.
    path = [p.value for p in probe.poses if before.sent <= p.sent <= rest.sent]
    moved = sum(angle_between(p, q) for p, q in zip(path, path[1:]))
    # The margin covers the pose and command in flight at the kill (milliseconds apart).
    assert moved <= speed * (COMMAND_TIMEOUT + 0.5), (
        f'turned {moved:.3g} rad after the kill at {speed:.3g} rad/s')
    # Held for command_timeout: the plant applies the last command it got from its arrival,
    # no earlier than it was sent, for COMMAND_TIMEOUT. That is the last command the probe
    # got or, if the kill cut its delivery to the plant, the one before, so the bound takes
    # the earlier send time and the smaller speed of the two. Every command is about TILTED
    # (the body starts at the identity, the target is about TILTED, and the error stays
    # below pi), so the angles between consecutive poses add up to the turn, whichever
    # poses the probe lost; before.sent is no earlier than the state it carries.
    last_two = probe.commands[-2:]
    held_speed = min(np.linalg.norm(c.value) for c in last_two)
    held_for = min(COMMAND_TIMEOUT, COMMAND_TIMEOUT + (last_two[0].sent - before.sent) * 1e-9)
    # 1 %: a command in flight that reached the plant and not the probe is one control step
    # later, by when the speed (k = 1 at 100 Hz) has fallen by 1 %.
    assert moved >= 0.99 * held_speed * held_for, (
        f'turned {moved:.3g} rad after the kill: not {held_speed:.3g} rad/s held for '
        f'{held_for:.3g} s')


def test_a_second_controller_on_the_same_topics_is_reported_in_diagnostics(launch, probe_in):
    """
    Two controllers in one namespace: each one's diagnostics WARN of 2 publishers on cmd_vel.

    Both run as <ns>/orientation_controller (ROS 2 allows duplicate node names; neither
    node warns), so their statuses carry the same name and hardware_id, and both publish
    commands, which the probe sees interleaved.
    """
    probe = probe_in('f6')
    ns = probe.namespace
    hardware_id = f'{ns}/orientation_controller'
    start_loop(launch, probe, quaternion_about(TILTED, 2.0))

    def first_reports():
        return [d.seq for d in probe.diagnostics if d.value.hardware_id == hardware_id]
    # A head start of three reports (one a second) keeps the first controller's numbers
    # ahead of the second's, so that reports of the second soon follow reports of the
    # first with higher numbers: that is how the two are told apart below.
    assert probe.spin_until(lambda: max(first_reports(), default=0) >= 3, START), (
        f'diagnostics numbered {first_reports()}')
    second_ns = time.time_ns()
    second = launch('orientation_controller', ns)
    text = f'2 publishers on {ns}/cmd_vel'

    def reported():
        return [d for d in probe.diagnostics if d.sent > second_ns
                and d.value.hardware_id == hardware_id
                and key_values(d.value).get('cmd_vel_publishers') == '2']

    # Nothing in a status, nor rclpy's message info (no publisher GID), says which of the two
    # sent it; the sequence numbers do. Each publisher numbers its messages 1, 2, 3, ... and
    # its reliable messages arrive in that order, so a report numbered no higher than one
    # that arrived before it comes from the other publisher.
    def one_of_each():
        reports = reported()
        return next(((earlier, later) for i, later in enumerate(reports)
                     for earlier in reports[:i] if later.seq <= earlier.seq), None)
    assert probe.spin_until(lambda: one_of_each() is not None, START), (
        'no cmd_vel_publishers 2 from both controllers: numbers '
        f'{[d.seq for d in reported()]}: {second.log()}')
    for sample in reported():
        status = sample.value
        assert status.level == DiagnosticStatus.WARN, (status.level, status.message)
        assert text in status.message, status.message

    def publishers():
        return [(p.node_namespace, p.node_name)
                for p in probe.node.get_publishers_info_by_topic(f'{ns}/cmd_vel')]
    # The endpoints may be discovered before the names of their nodes: wait for both.
    both = [(ns, 'orientation_controller')] * 2
    assert probe.spin_until(lambda: publishers() == both, START), publishers()

    # Each publisher numbers its messages: a number lower than the one before is the other's.
    def switches():
        seqs = [c.seq for c in probe.commands if c.sent > second_ns]
        return sum(b < a for a, b in zip(seqs, seqs[1:]))
    assert probe.spin_until(lambda: switches() >= 10, START), (
        f'{switches()} switches between the two controllers')
