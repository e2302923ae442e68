"""
Bad-input tests of the orientation_controller node: malformed messages and parameters.

One node under test, in the namespace /bad_input, serves the whole module; a probe node
(publishers of the inputs, subscribers of cmd_vel, ~/error and /diagnostics, clients of the
parameter services) lives in a second rclpy Context of this process, and the two are spun
alternately in bounded loops (helpers.Rig). Before each test the node is put back in the
state of a new one: every writable parameter at its baseline value, every input and the
pi-hysteresis side forgotten, then the baseline inputs fed again. The node runs
event-driven (control_rate 0.0: one command per actual_pose), so every command can be
compared with control_law.control_step on the same normalised inputs. Start-up refusals
construct the node in this process and run the installed executable on a bad parameter
file, several processes at once.
"""

import math
import os
from pathlib import Path
import re
import subprocess
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from helpers import (
    angular, key_values, parameter_msg, pose_msg, Rig, settings_of, stamp_of, twist_msg,
    unit, WAIT, write_parameters, yaml_parameters, ZERO)
import numpy as np
from orientation_controller import control_law, conversions, so3
from orientation_controller.controller_node import (
    INPUT_TOPICS, OrientationController, PARAMETERS)
from orientation_controller.installation import config_path, executable_path
import pytest
from rclpy.exceptions import ParameterException
from rclpy.node import Node

ROOT = Path(__file__).resolve().parents[1]
CONFIG = config_path('orientation_controller.yaml')
EXECUTABLE = executable_path('orientation_controller')
NAMESPACE = '/bad_input'
TOLERANCE = 1e-12
NAN = float('nan')
INF = float('inf')
SUBNORMAL = 5e-324
LONG_FRAME = 'f' * 10_000
REASONS = conversions.REASONS

PROCESS_WAIT = 60.0  # s, for a batch of executables to start and exit
PARALLEL_PROCESSES = 6
ROUND_WAIT = 0.5  # s, for the command of one actual_pose before another is sent
BURST = 10_000
BURST_SPIN_EVERY = 10  # messages published between two turns of each executor
LIMIT = 2.0  # rad/s, max_angular_velocity of the saturated cases


def rotation(rotation_vector, q=(0.0, 0.0, 0.0, 1.0)):
    """Return the quaternion of exp(S(rotation_vector)) R(q)."""
    return so3.quaternion_multiply(so3.quaternion_from_rotation_vector(*rotation_vector), q)


# Q_DESIRED and Q_DESIRED_2 are 1 rad from Q_ACTUAL, far from the ambiguity at pi; the
# tests that change one input use Q_ACTUAL_2, Q_DESIRED_2 or W_D_2.
Q_ACTUAL = rotation((0.3, -0.2, 0.1))
Q_DESIRED = rotation((2.0 / 3.0, 1.0 / 3.0, -2.0 / 3.0), Q_ACTUAL)
Q_ACTUAL_2 = rotation((-0.5, 0.4, 0.2))
Q_DESIRED_2 = rotation((0.0, 0.6, 0.8), Q_ACTUAL)
W_D = (0.1, 0.2, -0.3)
W_D_2 = (-0.4, 0.05, 0.25)

# The settings every test starts from: a value for every parameter that can change while
# the node runs. The commands of the inputs above have norms of 2.8 to 5.4 rad/s, so LIMIT
# saturates all of them.
BASELINE = {
    'gains': [2.0, 3.0, 4.0],
    'control_rate': 0.0,
    'max_angular_velocity': 0.0,
    'error_deadband': 0.01,
    'pi_hysteresis': 0.1,
    'pose_timeout': 0.0,
    'desired_pose_timeout': 0.0,
    'twist_timeout': 0.0,
    'frame_id': 'world',
    'command_frame': 'world',
    'body_frame_id': 'base_link',
    'desired_twist_frame': 'world',
    'stamped_command': False,
}
PARAMETER_NAMES = tuple(BASELINE)

POSE_FIELDS = ('position.x', 'position.y', 'position.z',
               'orientation.x', 'orientation.y', 'orientation.z', 'orientation.w')
TWIST_FIELDS = ('linear.x', 'linear.y', 'linear.z', 'angular.x', 'angular.y', 'angular.z')
FIELD_CASES = ([('actual_pose', f) for f in POSE_FIELDS]
               + [('desired_pose', f) for f in POSE_FIELDS]
               + [('desired_twist', f) for f in TWIST_FIELDS])
NON_FINITE_VALUES = {'nan': NAN, 'inf': INF, '-inf': -INF}
POSE_TOPICS = ('actual_pose', 'desired_pose')


def limits(*values):
    """Return a parametrize mark over max_angular_velocity with readable ids."""
    return pytest.mark.parametrize(
        'limit', values, ids=['limited' if v else 'unlimited' for v in values])


def valid_msg(topic, **kwargs):
    """Return the baseline message of an input topic: Q_ACTUAL, Q_DESIRED or W_D."""
    if topic == 'desired_twist':
        return twist_msg(W_D, **kwargs)
    return pose_msg(Q_ACTUAL if topic == 'actual_pose' else Q_DESIRED, **kwargs)


def with_field(msg, field, value):
    """Set a field of a PoseStamped's pose or a TwistStamped's twist, e.g. 'position.x'."""
    parent, name = field.split('.')
    setattr(getattr(msg.pose if isinstance(msg, PoseStamped) else msg.twist, parent),
            name, value)
    return msg


def is_close(actual, expected):
    """Return whether two vectors agree componentwise to TOLERANCE."""
    return all(abs(a - e) <= TOLERANCE for a, e in zip(actual, expected))


class BadInputRig(Rig):
    """A helpers.Rig in a namespace of its own, with the checks of this module."""

    def __init__(self, node_context, probe_context, namespace, values):
        """Start the node with parameter overrides `values` and wait for discovery."""
        # On the SingleThreadedExecutor a turn takes whatever the latest sample is; the
        # EventsExecutor would queue one event per message of a burst, each a turn of its own.
        super().__init__(node_context, probe_context, values, namespace=namespace,
                         executor='single_threaded')
        self.fed = []

    def publish(self, topic, msg):
        """Publish msg on an input topic."""
        self.probe.publishers[topic].publish(msg)

    def get_parameters(self, names=PARAMETER_NAMES):
        """Return {name: value} of names (every baseline parameter) from get_parameters."""
        return super().get_parameters(names)

    def set_limit(self, limit):
        """Set max_angular_velocity; assert that it saturates the baseline command or not."""
        self.assert_set(max_angular_velocity=limit)
        assert self.expected().saturated == (limit > 0.0)

    def assert_answers_parameter_services(self):
        """Assert that a get_parameters call returns the values the test set."""
        assert self.get_parameters() == self.values

    # Commands ---------------------------------------------------------------------------

    def expected(self, q_actual=Q_ACTUAL, q_desired=Q_DESIRED, w_desired=W_D):
        """Return control_step of the current parameters on the normalised inputs."""
        return control_law.control_step(
            settings_of(self.values), unit(q_actual), unit(q_desired), tuple(w_desired))

    def fresh_actual(self):
        """
        Return an orientation near Q_ACTUAL that no earlier actual_pose of this rig had.

        Its command tells which message it answers, so a message still on its way from an
        earlier feed cannot be taken for it.
        """
        self.fed.append(rotation((0.0, 0.0, 1e-5 * (len(self.fed) + 1)), Q_ACTUAL))
        return self.fed[-1]

    def command_for(self, msg, expected, timeout=WAIT):
        """Publish an actual_pose once; assert that a command equal to expected follows."""
        start = len(self.commands)
        self.publish('actual_pose', msg)
        if not self.spin_until(
                lambda: any(is_close(angular(c), expected) for c in self.commands[start:]),
                timeout):
            got = [angular(c) for c in self.commands[start:]]
            pytest.fail(f'no command {expected} for actual_pose, got {got}')

    def check_command(self, q_desired=Q_DESIRED, w_desired=W_D, **actual):
        """Assert that a fresh actual_pose gets the law's command on the given inputs."""
        q = self.fresh_actual()
        self.command_for(pose_msg(q, **actual),
                         self.expected(q, q_desired, w_desired).angular_velocity)

    def settle(self, q_desired=Q_DESIRED, w_desired=W_D, desired=None, twist=None, **actual):
        """
        Feed new inputs until a command is the law's on them; return how many rounds it took.

        desired and twist (messages of q_desired and w_desired) are published each round with
        a fresh actual_pose, until one is answered by the command of the new inputs: the node
        shows their arrival only through the commands. A round ends when a command comes, or
        after ROUND_WAIT s without one (the best-effort actual_pose was lost). After a burst a
        reliable topic can hold new samples back for a heartbeat period (3 s in Fast DDS)
        while it repairs a gap, hence a deadline rather than a count.
        """
        deadline = time.monotonic() + WAIT
        rounds = 0
        while time.monotonic() < deadline:
            rounds += 1
            if desired is not None:
                self.publish('desired_pose', desired)
            if twist is not None:
                self.publish('desired_twist', twist)
            q = self.fresh_actual()
            expected = self.expected(q, q_desired, w_desired).angular_velocity
            start = len(self.commands)
            self.publish('actual_pose', pose_msg(q, **actual))
            self.spin_until(lambda: len(self.commands) > start, ROUND_WAIT)
            if any(is_close(angular(c), expected) for c in self.commands[start:]):
                return rounds
            self.spin_once()
        pytest.fail(f'inputs {q_desired}, {w_desired} never reached the command')

    def reset(self):
        """
        Make the node as a new one: BASELINE, no input, no pi side; feed the baseline inputs.

        What stays from earlier tests is only what no test compares across tests: the
        counters (every test compares them with their values at its start), the throttle of
        the warnings (the tests that read the log run a node of their own) and messages still
        on their way (settle and check_command tell them apart by the orientation).
        """
        self.values = {}
        self.assert_set(**BASELINE)
        self.node._reset_inputs()
        desired, twist = pose_msg(Q_DESIRED), twist_msg(W_D)
        # Both taken before the first actual_pose, so that the first round can succeed.
        self.send('desired_pose', desired)
        self.send('desired_twist', twist)
        self.settle(desired=desired, twist=twist)
        self.commands.clear()
        self.errors.clear()
        self.probe.diagnostics.clear()

    def assert_back_to_the_baseline_command(self):
        """Assert that a valid actual_pose gives the command of the baseline inputs again."""
        self.check_command()

    def assert_outputs_finite_and_bounded(self):
        """Assert every command and ~/error received is finite, commands within the limit."""
        limit = self.values['max_angular_velocity']
        for i, command in enumerate(self.commands):
            w = angular(command)
            assert all(map(math.isfinite, w)), f'command {i} is not finite: {w}'
            if limit > 0.0:
                assert math.hypot(*w) <= limit * (1.0 + TOLERANCE), \
                    f'command {i} exceeds max_angular_velocity {limit}: {w}'
        for i, error in enumerate(self.errors):
            e = (error.vector.x, error.vector.y, error.vector.z)
            assert all(map(math.isfinite, e)), f'~/error {i} is not finite: {e}'

    def burst(self, topic, messages, between=None):
        """
        Publish messages on topic as fast as one thread can, spinning the node meanwhile.

        Every BURST_SPIN_EVERY messages each executor gets one turn without waiting, and
        between(), if given, publishes another input.
        """
        publisher = self.probe.publishers[topic]
        for i, msg in enumerate(messages, 1):
            publisher.publish(msg)
            if i % BURST_SPIN_EVERY == 0:
                if between is not None:
                    between()
                self.spin_once(timeout=0.0)


@pytest.fixture(scope='module')
def module_rig(make_module_context):
    """Return the node and probe that all tests of this module share."""
    writable = {spec.name for spec in PARAMETERS if not spec.read_only}
    assert set(BASELINE) == writable, 'BASELINE must set every writable parameter'
    rig = BadInputRig(make_module_context(), make_module_context(), NAMESPACE, BASELINE)
    yield rig
    rig.destroy()


@pytest.fixture
def rig(module_rig):
    """Return the shared rig reset as a new node (BadInputRig.reset), outputs forgotten."""
    module_rig.reset()
    return module_rig


# 1. Non-finite fields ----------------------------------------------------------------------


@limits(0.0, LIMIT)
@pytest.mark.parametrize('value', list(NON_FINITE_VALUES.values()), ids=list(NON_FINITE_VALUES))
@pytest.mark.parametrize('topic, field', FIELD_CASES, ids=[f'{t}.{f}' for t, f in FIELD_CASES])
def test_non_finite_field_is_rejected_as_non_finite_and_the_command_stays_right(
        rig, topic, field, value, limit):
    """A NaN or +-inf in any float field is counted as non_finite and never reaches the law."""
    rig.set_limit(limit)
    rig.assert_back_to_the_baseline_command()
    rig.send_rejected(topic, with_field(valid_msg(topic), field, value), 'non_finite')
    rig.assert_answers_parameter_services()
    rig.assert_back_to_the_baseline_command()
    rig.assert_outputs_finite_and_bounded()
    assert rig.state() == 'active'


# 2. Quaternion norms and subnormals --------------------------------------------------------


@limits(0.0, LIMIT)
@pytest.mark.parametrize('norm', [0.0, 1e-300], ids=['zero', '1e-300'])
@pytest.mark.parametrize('topic', POSE_TOPICS)
def test_quaternion_of_zero_or_tiny_norm_is_rejected_as_zero_norm(rig, topic, norm, limit):
    """A pose whose quaternion has norm 0 or 1e-300 is counted as zero_norm_quaternion."""
    rig.set_limit(limit)
    q = Q_ACTUAL if topic == 'actual_pose' else Q_DESIRED
    rig.send_rejected(topic, pose_msg(np.multiply(q, norm)), 'zero_norm_quaternion')
    rig.assert_answers_parameter_services()
    rig.assert_back_to_the_baseline_command()
    rig.assert_outputs_finite_and_bounded()


@limits(0.0, LIMIT)
@pytest.mark.parametrize('norm', [0.5, 2.0, 1e300])
@pytest.mark.parametrize('topic', POSE_TOPICS)
def test_quaternion_of_other_norm_is_normalised_and_gives_the_command(rig, topic, norm, limit):
    """Norms of 0.5, 2 and 1e300 are normalised: the command is that of the unit quaternion."""
    rig.set_limit(limit)
    before = rig.rejections()
    if topic == 'actual_pose':
        q = np.multiply(Q_ACTUAL_2, norm)
        rig.command_for(pose_msg(q), rig.expected(q_actual=q).angular_velocity)
    else:
        q = np.multiply(Q_DESIRED_2, norm)
        rig.settle(q_desired=q, desired=pose_msg(q))
        rig.check_command(q_desired=q)
    assert rig.rejections() == before
    rig.assert_outputs_finite_and_bounded()


@pytest.mark.parametrize('field', POSE_FIELDS)
@pytest.mark.parametrize('topic', POSE_TOPICS)
def test_subnormal_pose_field_is_accepted(rig, topic, field):
    """A subnormal (5e-324) in one field is finite: the pose is used as it is."""
    before = rig.rejections()
    q = Q_ACTUAL_2 if topic == 'actual_pose' else Q_DESIRED_2
    msg = with_field(pose_msg(q), field, SUBNORMAL)
    o = msg.pose.orientation
    q = (o.x, o.y, o.z, o.w)
    if topic == 'actual_pose':
        rig.command_for(msg, rig.expected(q_actual=q).angular_velocity)
    else:
        rig.settle(q_desired=q, desired=msg)
    assert rig.rejections() == before
    rig.assert_outputs_finite_and_bounded()


@pytest.mark.parametrize('field', TWIST_FIELDS)
def test_subnormal_twist_field_is_accepted(rig, field):
    """A subnormal (5e-324) in one field of desired_twist is finite: the twist is used."""
    before = rig.rejections()
    msg = with_field(twist_msg(W_D_2), field, SUBNORMAL)
    a = msg.twist.angular
    rig.settle(w_desired=(a.x, a.y, a.z), twist=msg)
    assert rig.rejections() == before
    rig.assert_outputs_finite_and_bounded()


@pytest.mark.parametrize('topic', POSE_TOPICS)
def test_quaternion_of_subnormals_only_is_rejected_as_zero_norm(rig, topic):
    """A quaternion made only of subnormals has a norm far below 1e-6 and is rejected."""
    quaternions = [(SUBNORMAL,) * 4, (-SUBNORMAL, 0.0, 1e-310, SUBNORMAL)]
    for q in quaternions:
        rig.send_rejected(topic, pose_msg(q), 'zero_norm_quaternion')
    rig.assert_back_to_the_baseline_command()
    rig.assert_outputs_finite_and_bounded()


# 3. Frames ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    'frame_id_parameter', ['world', ''], ids=['frame_id_world', 'no_frame_id'])
@pytest.mark.parametrize('topic', INPUT_TOPICS)
def test_empty_frame_id_is_not_checked_and_the_input_is_used(rig, topic, frame_id_parameter):
    """An input with an empty header.frame_id is accepted, with or without frame_id set."""
    rig.assert_set(frame_id=frame_id_parameter)
    before = rig.rejections()
    if topic == 'actual_pose':
        rig.command_for(pose_msg(Q_ACTUAL_2, frame_id=''),
                        rig.expected(q_actual=Q_ACTUAL_2).angular_velocity)
    elif topic == 'desired_pose':
        rig.settle(q_desired=Q_DESIRED_2, desired=pose_msg(Q_DESIRED_2, frame_id=''))
    else:
        rig.settle(w_desired=W_D_2, twist=twist_msg(W_D_2, frame_id=''))
    assert rig.rejections() == before
    rig.assert_outputs_finite_and_bounded()


@pytest.mark.parametrize('frame', ['map', LONG_FRAME], ids=['map', '10kB'])
@pytest.mark.parametrize('topic', INPUT_TOPICS)
def test_wrong_or_huge_frame_id_is_rejected_as_frame_mismatch(rig, topic, frame):
    """With frame_id 'world', an input in 'map' or in a 10 kB frame is a frame_mismatch."""
    rig.send_rejected(topic, valid_msg(topic, frame_id=frame), 'frame_mismatch')
    rig.send_rejected(topic, valid_msg(topic, frame_id=frame), 'frame_mismatch')
    rig.assert_answers_parameter_services()
    rig.assert_back_to_the_baseline_command()
    rig.assert_outputs_finite_and_bounded()


@pytest.mark.parametrize('topic', INPUT_TOPICS)
def test_warning_about_a_10kb_frame_id_shortens_it(capfd, make_context, topic):
    """The rejection warning quotes at most 64 characters of a 10 kB frame_id."""
    rig = BadInputRig(make_context(), make_context(), f'{NAMESPACE}_log_{topic}', BASELINE)
    try:
        rig.settle(desired=pose_msg(Q_DESIRED), twist=twist_msg(W_D))
        capfd.readouterr()
        rig.send_rejected(topic, valid_msg(topic, frame_id=LONG_FRAME), 'frame_mismatch')
        rig.assert_back_to_the_baseline_command()
    finally:
        rig.destroy()
    log = ''.join(capfd.readouterr())
    lines = [line for line in log.splitlines() if f'rejected {topic}' in line]
    assert lines, f'no warning about {topic} in:\n{log[:2000]}'
    assert 'f' * 65 not in log
    assert max(map(len, lines)) < 300, lines


def test_warning_about_a_frame_mismatch_shortens_a_10kb_frame_of_the_other_pose(
        capfd, make_context):
    """
    With frame_id '', a 10 kB frame taken from one pose is shortened in the other's warning.

    The frame that the other pose must match came from a message too.
    """
    rig = BadInputRig(make_context(), make_context(), f'{NAMESPACE}_log_other',
                      {**BASELINE, 'frame_id': ''})
    try:
        rig.settle(desired=pose_msg(Q_DESIRED, frame_id=''), twist=twist_msg(W_D))
        rig.command_for(pose_msg(Q_ACTUAL_2, frame_id=LONG_FRAME),
                        rig.expected(q_actual=Q_ACTUAL_2).angular_velocity)
        capfd.readouterr()
        rig.send_rejected('desired_pose', pose_msg(Q_DESIRED, frame_id='world'),
                          'frame_mismatch')
    finally:
        rig.destroy()
    log = ''.join(capfd.readouterr())
    lines = [line for line in log.splitlines() if 'rejected desired_pose' in line]
    assert lines, f'no warning about desired_pose in:\n{log[:2000]}'
    assert 'f' * 65 not in log, f'warning of {max(map(len, lines))} characters'


@pytest.mark.parametrize('first', POSE_TOPICS)
def test_without_frame_id_the_later_pose_in_another_frame_is_rejected(rig, first):
    """
    With frame_id '', a pose whose frame differs from the other pose's is rejected.

    The first pose names the frame (a pose with an empty frame lets the other pose name
    another); the later one in another frame is a frame_mismatch and gives no command,
    and the later one in the first one's frame is used.
    """
    rig.assert_set(frame_id='')
    before = rig.rejections()
    later = 'desired_pose' if first == 'actual_pose' else 'actual_pose'
    if first == 'actual_pose':
        frame = 'world'
        rig.send_rejected(later, pose_msg(Q_DESIRED_2, frame_id='map'), 'frame_mismatch')
        rig.settle(Q_DESIRED_2, desired=pose_msg(Q_DESIRED_2, frame_id=frame), frame_id=frame)
    else:
        frame = 'map'
        rig.command_for(pose_msg(Q_ACTUAL_2, frame_id=''),
                        rig.expected(q_actual=Q_ACTUAL_2).angular_velocity)
        rig.settle(Q_DESIRED_2, desired=pose_msg(Q_DESIRED_2, frame_id=frame), frame_id='')
        rig.send_rejected(later, pose_msg(Q_ACTUAL_2, frame_id='world'), 'frame_mismatch')
        rig.check_command(Q_DESIRED_2, frame_id=frame)
    key = f'rejected/{later}/frame_mismatch'
    assert rig.rejections() == {**before, key: before[key] + 1}
    rig.assert_outputs_finite_and_bounded()


# 4. Stamps ---------------------------------------------------------------------------------

HOUR_NS = 3600 * 1_000_000_000


def stamps(kind, now_ns, count):
    """Return count header stamps: all zero, 1 h in the future, or 2 h further back each."""
    if kind == 'zero':
        return [Time()] * count
    if kind == 'future':
        return [stamp_of(now_ns + HOUR_NS)] * count
    return [stamp_of(now_ns - 2 * i * HOUR_NS) for i in range(count)]


@pytest.mark.parametrize('kind', ['zero', 'future', 'backwards'])
def test_header_stamps_do_not_make_fresh_inputs_stale_or_change_the_command(rig, kind):
    """
    Zero, future and backward stamps are accepted: staleness uses the receive time only.

    With timeouts of an hour, a node that aged inputs by their stamps would find zero or
    backward stamps hours to decades old and halt, or drop w_d; this one keeps commanding
    with w_d applied.
    """
    rig.assert_set(pose_timeout=3600.0, twist_timeout=3600.0)
    before = rig.rejections()
    now = rig.node.get_clock().now().nanoseconds
    for i, stamp in enumerate(stamps(kind, now, 6)):
        q_desired = Q_DESIRED_2 if i % 2 else Q_DESIRED
        w_desired = W_D_2 if i % 2 else W_D
        rig.settle(q_desired, w_desired, desired=pose_msg(q_desired, stamp=stamp),
                   twist=twist_msg(w_desired, stamp=stamp), stamp=stamp)
        rig.check_command(q_desired, w_desired, stamp=stamp)
        assert rig.state() == 'active'
    assert rig.rejections() == before
    rig.assert_outputs_finite_and_bounded()


def test_future_stamps_do_not_keep_inputs_fresh_once_they_stop(rig):
    """
    An actual_pose stamped 1 h ahead still goes stale pose_timeout after it was received.

    The desired pose keeps coming, also stamped 1 h ahead: the node publishes one zero
    command and then nothing while its watchdog finds the pose older and older, and the
    twist, as old by receive time, no longer applies.
    """
    rig.assert_set(pose_timeout=0.3, twist_timeout=0.3)
    future = stamp_of(rig.node.get_clock().now().nanoseconds + HOUR_NS)
    desired = pose_msg(Q_DESIRED_2, stamp=future)
    rig.settle(Q_DESIRED_2, W_D_2, desired=desired, twist=twist_msg(W_D_2, stamp=future),
               stamp=future)
    active, published = len(rig.commands), rig.counters()['commands_published']

    def feed_desired():
        rig.publish('desired_pose', desired)

    assert rig.spin_until(lambda: any(angular(c) == ZERO for c in rig.commands[active:]),
                          WAIT, feed_desired), 'no zero command after actual_pose stopped'

    def stale_for():
        # The watchdog's latest step says how old it found the pose: 'stale: ... (0.45 s old)'.
        found = re.search(r'\(([0-9.e+-]+) s old\)', rig.node.diagnostic_status().message)
        return float(found.group(1)) if found else 0.0

    # Two more watchdog periods (50 ms each) after the one that halted.
    halted_at = stale_for()
    assert rig.spin_until(lambda: stale_for() > halted_at + 0.1, WAIT, feed_desired)
    assert rig.counters()['commands_published'] - published == len(rig.commands) - active
    assert [angular(c) for c in rig.commands[active:]].count(ZERO) == 1
    assert angular(rig.commands[-1]) == ZERO
    status = rig.node.diagnostic_status()
    assert key_values(status)['state'] == 'stale'
    assert 'actual_pose' in status.message
    assert 'desired_pose' not in status.message

    rig.assert_set(pose_timeout=3600.0)
    rig.check_command(Q_DESIRED_2, ZERO, stamp=future)
    assert rig.state() == 'active'
    rig.assert_outputs_finite_and_bounded()


# 5. Bursts ---------------------------------------------------------------------------------


def bad_pose(q):
    """Return {reason: [messages]} of poses that the node must reject, around q."""
    return {
        'non_finite': [with_field(pose_msg(q), 'position.x', NAN),
                       with_field(pose_msg(q), 'orientation.w', INF),
                       with_field(pose_msg(q), 'orientation.y', -INF),
                       with_field(pose_msg(q), 'position.z', -INF)],
        'zero_norm_quaternion': [pose_msg(ZERO + (0.0,)), pose_msg((SUBNORMAL,) * 4),
                                 pose_msg(np.multiply(q, 1e-300))],
        'frame_mismatch': [pose_msg(q, frame_id='map'), pose_msg(q, frame_id=LONG_FRAME)],
    }


def good_pose(q):
    """Return poses that the node must take as the orientation q."""
    return [pose_msg(q), pose_msg(q, frame_id=''), pose_msg(np.multiply(q, 1e300)),
            with_field(pose_msg(q), 'position.y', SUBNORMAL)]


def bad_twist(w):
    """Return {reason: [messages]} of twists that the node must reject, around w."""
    return {
        'non_finite': [with_field(twist_msg(w), 'angular.x', NAN),
                       with_field(twist_msg(w), 'linear.y', INF),
                       with_field(twist_msg(w), 'angular.z', -INF)],
        'frame_mismatch': [twist_msg(w, frame_id='map'), twist_msg(w, frame_id=LONG_FRAME)],
    }


def good_twist(w):
    """Return twists that the node must take as the angular velocity w."""
    return [twist_msg(w), twist_msg(w, frame_id=''),
            with_field(twist_msg(w), 'linear.x', SUBNORMAL)]


def mixed_burst(good, bad, seed):
    """
    Return BURST messages, half of them valid, and how many of each reason were sent.

    The order is random (seeded), so that the samples the node happens to take, the latest
    at each of its turns, cover every reason.
    """
    rng = np.random.default_rng(seed)
    reasons = list(bad)
    messages, sent = [], dict.fromkeys(reasons, 0)
    for _ in range(BURST):
        if rng.random() < 0.5:
            messages.append(good[rng.integers(len(good))])
        else:
            reason = reasons[rng.integers(len(reasons))]
            sent[reason] += 1
            messages.append(bad[reason][rng.integers(len(bad[reason]))])
    return messages, sent


@limits(0.0, LIMIT)
@pytest.mark.parametrize('topic', INPUT_TOPICS)
def test_burst_of_mixed_messages_keeps_every_command_right_and_counts_what_arrived(
        rig, topic, limit):
    """
    A burst of 10 000 messages, half invalid, on one topic: the node survives and counts.

    Every command during and after it is the law's on the valid inputs, finite and within
    the limit; each rejection counter rose, by at most what was sent (depth 1 drops most);
    a valid input afterwards gives the right command.
    """
    rig.set_limit(limit)
    before = rig.counters()
    expected = rig.expected().angular_velocity
    if topic == 'actual_pose':
        good, bad = good_pose(Q_ACTUAL), bad_pose(Q_ACTUAL)
    elif topic == 'desired_pose':
        good, bad = good_pose(Q_DESIRED), bad_pose(Q_DESIRED)
    else:
        good, bad = good_twist(W_D), bad_twist(W_D)
    messages, sent = mixed_burst(good, bad, seed=INPUT_TOPICS.index(topic))
    between = None if topic == 'actual_pose' else (
        lambda: rig.publish('actual_pose', pose_msg(Q_ACTUAL)))
    rig.burst(topic, messages, between)
    during = len(rig.commands)
    actual_sent = BURST // BURST_SPIN_EVERY if between else 0

    fed = len(rig.fed)
    if topic == 'actual_pose':
        new = {}
        actual_sent += rig.settle()
    elif topic == 'desired_pose':
        new = {'q_desired': Q_DESIRED_2}
        actual_sent += rig.settle(desired=pose_msg(Q_DESIRED_2), **new)
    else:
        new = {'w_desired': W_D_2}
        actual_sent += rig.settle(twist=twist_msg(W_D_2), **new)
    after = [expected] + [rig.expected(q, **inputs).angular_velocity
                          for q in rig.fed[fed:] for inputs in ({}, new)]

    counters = rig.counters()
    rose = {k: counters[k] - before[k] for k in counters if counters[k] != before[k]}
    rejected = {r: rose.pop(f'rejected/{topic}/{r}', 0) for r in REASONS}
    assert set(rose) <= {'commands_published'}, f'other counters changed: {rose}'
    for reason, count in sent.items():
        assert 0 < rejected[reason] <= count, (reason, rejected[reason], count)
    published = rose.get('commands_published', 0)
    assert during <= published <= actual_sent + (BURST if topic == 'actual_pose' else 0)
    if topic == 'actual_pose':
        assert sum(rejected.values()) + published <= BURST + actual_sent
    assert during > 0, 'no command received during the burst'
    for i, command in enumerate(rig.commands):
        w = angular(command)
        assert any(is_close(w, e) for e in (after if i >= during else [expected])), \
            f'command {i} of {len(rig.commands)} ({during} during the burst) is {w}'
    rig.assert_outputs_finite_and_bounded()
    rig.assert_answers_parameter_services()
    assert rig.state() == 'active'
    rig.reset()
    rig.assert_back_to_the_baseline_command()


def test_slow_mixed_sequence_is_counted_exactly_and_published_on_diagnostics(rig):
    """
    Bad messages sent one at a time are all counted, per topic and reason, on /diagnostics.

    The status published after the last one carries the same counters and is WARN with the
    number of rejected inputs in its message.
    """
    before = rig.counters()
    sent = {}
    for topic in INPUT_TOPICS:
        if topic == 'desired_twist':
            bad = bad_twist(W_D)
        else:
            bad = bad_pose(Q_ACTUAL if topic == 'actual_pose' else Q_DESIRED)
        for reason, messages in bad.items():
            for msg in messages:
                rig.send_rejected(topic, msg, reason)
                key = f'rejected/{topic}/{reason}'
                sent[key] = sent.get(key, 0) + 1
            rig.assert_back_to_the_baseline_command()
    counters = rig.counters()
    assert {k: counters[k] - before[k] for k in counters if counters[k] != before[k]} == \
        {**sent, 'commands_published': len(rig.commands)}
    rejected = rig.rejections()

    def carries_all(status):
        return all(key_values(status)[k] == str(v) for k, v in rejected.items())

    status = rig.diagnostics_after(0, condition=carries_all)
    assert status.level == DiagnosticStatus.WARN
    assert 'inputs rejected' in status.message
    rig.assert_outputs_finite_and_bounded()


# 6. Parameters -----------------------------------------------------------------------------

BAD_PARAMETERS = {
    'string_control_rate': ('control_rate', '50'),
    'bool_max_angular_velocity': ('max_angular_velocity', False),
    'string_error_deadband': ('error_deadband', '0'),
    'bool_pose_timeout': ('pose_timeout', True),
    'negative_desired_pose_timeout': ('desired_pose_timeout', -1.0),
    'bool_gains': ('gains', [True, True, True]),
    'read_only_actual_pose_type': ('actual_pose_type', 'imu'),
    'unknown_actual_pose_type': ('actual_pose_type', 'laser'),
    'unknown_executor': ('executor', 'multi_threaded'),
    'string_gains': ('gains', 'fast'),
    'string_array_gains': ('gains', ['1.0', '1.0', '1.0']),
    'bool_control_rate': ('control_rate', True),
    'string_stamped_command': ('stamped_command', 'yes'),
    'integer_frame_id': ('frame_id', 1),
    'gains_of_length_0': ('gains', []),
    'empty_control_rate': ('control_rate', []),
    'gains_of_length_1': ('gains', [1.0]),
    'gains_of_length_2': ('gains', [1.0, 2.0]),
    'gains_of_length_4': ('gains', [1.0, 2.0, 3.0, 4.0]),
    'gains_of_length_8': ('gains', [1.0] * 8),
    'gains_of_length_10': ('gains', [1.0] * 10),
    'nan_gain': ('gains', [1.0, NAN, 1.0]),
    'nan_matrix_gain': ('gains', [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, NAN]),
    'inf_gain': ('gains', [INF, 1.0, 1.0]),
    'nan_control_rate': ('control_rate', NAN),
    'nan_max_angular_velocity': ('max_angular_velocity', NAN),
    'nan_error_deadband': ('error_deadband', NAN),
    'nan_pi_hysteresis': ('pi_hysteresis', NAN),
    'nan_pose_timeout': ('pose_timeout', NAN),
    'nan_twist_timeout': ('twist_timeout', NAN),
    'inf_pose_timeout': ('pose_timeout', INF),
    'negative_gain': ('gains', [1.0, -1.0, 1.0]),
    'zero_gain': ('gains', [1.0, 1.0, 0.0]),
    'negative_definite_matrix_gain': (
        'gains', [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]),
    'negative_max_angular_velocity': ('max_angular_velocity', -1.0),
    'negative_error_deadband': ('error_deadband', -0.1),
    'negative_pi_hysteresis': ('pi_hysteresis', -0.01),
    'negative_pose_timeout': ('pose_timeout', -1.0),
    'negative_twist_timeout': ('twist_timeout', -1.0),
    'negative_control_rate': ('control_rate', -1.0),
    'non_symmetric_matrix_gain': ('gains', [1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
    'indefinite_matrix_gain': ('gains', [1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
    'unknown_command_frame': ('command_frame', 'sideways'),
    'capitalised_command_frame': ('command_frame', 'World'),
    'empty_command_frame': ('command_frame', ''),
    'unknown_desired_twist_frame': ('desired_twist_frame', 'map'),
    'control_rate_of_1e9': ('control_rate', 1e9),
    'error_deadband_reaching_the_pi_band': ('error_deadband', math.pi - 0.05),
    'pi_hysteresis_too_wide': ('pi_hysteresis', 1.0),
    'string_desired_pose_timeout': ('desired_pose_timeout', '1.0'),
    'read_only_executor': ('executor', 'events'),
}

# The cases of the issue, each of which costs a process at start-up; BAD_PARAMETERS adds
# neighbours of them that the service, at a millisecond each, also refuses.
START_UP_CASES = (
    'string_control_rate', 'bool_max_angular_velocity', 'bool_gains', 'string_gains',
    'bool_control_rate', 'negative_desired_pose_timeout',
    'gains_of_length_0', 'empty_control_rate', 'gains_of_length_1', 'gains_of_length_2',
    'gains_of_length_4', 'gains_of_length_8', 'gains_of_length_10',
    'nan_gain', 'nan_control_rate', 'nan_max_angular_velocity', 'nan_error_deadband',
    'nan_pi_hysteresis', 'nan_pose_timeout', 'nan_twist_timeout',
    'negative_gain', 'negative_max_angular_velocity', 'negative_error_deadband',
    'negative_pose_timeout', 'negative_twist_timeout', 'negative_control_rate',
    'non_symmetric_matrix_gain', 'indefinite_matrix_gain',
    'unknown_command_frame', 'unknown_desired_twist_frame', 'control_rate_of_1e9',
    'unknown_actual_pose_type', 'unknown_executor',
)

# Settings a refused change must leave in force: none of them a default, K coupled, and the
# command saturated, so that a change of any one would show in the command.
OLD_SETTINGS = {
    'gains': [2.0, 0.5, 0.0, 0.5, 3.0, 0.0, 0.0, 0.0, 4.0],
    'max_angular_velocity': 3.0,
    'error_deadband': 0.01,
    'pi_hysteresis': 0.1,
    'pose_timeout': 10.0,
    'twist_timeout': 10.0,
    'frame_id': 'world',
    'command_frame': 'body',
    'desired_twist_frame': 'body',
}


@pytest.mark.parametrize('name, value', list(BAD_PARAMETERS.values()), ids=list(BAD_PARAMETERS))
def test_bad_parameter_through_the_service_is_refused_and_the_old_settings_stay(
        rig, name, value):
    """
    A bad value sent to set_parameters is refused with a reason; nothing changes.

    Every parameter reads back as before through get_parameters, and the next actual_pose
    gives one command, that of the old settings.
    """
    rig.assert_set(**OLD_SETTINGS)
    assert rig.expected().saturated
    rig.check_command()
    old = rig.get_parameters()
    assert old == rig.values

    published = rig.counters()['commands_published']
    results = rig.set_parameters_raw([parameter_msg(name, value)])
    assert len(results) == 1
    assert not results[0].successful, f'{name} = {value!r} was accepted'
    assert name in results[0].reason, f'the reason does not name {name}: {results[0].reason}'
    assert rig.get_parameters() == old
    rig.check_command()
    assert rig.counters()['commands_published'] == published + 1
    rig.assert_outputs_finite_and_bounded()


def run_executables(tmp_dir, cases):
    """
    Run the executable on a parameter file per case, PARALLEL_PROCESSES at a time.

    Return {case: (exit status, output)}; the status is None for a process that was still
    running at the deadline (it is killed).
    """
    base = yaml_parameters(CONFIG)
    pending = list(cases.items())
    running, results = {}, {}
    deadline = time.monotonic() + PROCESS_WAIT
    try:
        while pending or running:
            while pending and len(running) < PARALLEL_PROCESSES:
                case, (name, value) = pending.pop(0)
                path = write_parameters(tmp_dir / f'{case}.yaml', {**base, name: value})
                log = open(tmp_dir / f'{case}.log', 'w+')
                running[case] = (subprocess.Popen(
                    [str(EXECUTABLE), '--ros-args', '--params-file', str(path)],
                    env=dict(os.environ), cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log,
                    stderr=subprocess.STDOUT), log)
            for case, (proc, log) in list(running.items()):
                if proc.poll() is None and time.monotonic() < deadline:
                    continue
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
                    status = None
                else:
                    status = proc.returncode
                log.seek(0)
                results[case] = (status, log.read())
                log.close()
                del running[case]
            time.sleep(0.01)
    finally:
        for proc, log in running.values():
            proc.kill()
            proc.wait()
            log.close()
    return results


@pytest.fixture(scope='module')
def start_up_results(tmp_path_factory):
    """Return {case: (exit status, output)} of the executable on each bad parameter file."""
    assert EXECUTABLE.is_file(), f'{EXECUTABLE} is not installed'
    return run_executables(tmp_path_factory.mktemp('bad_parameter_files'),
                           {case: BAD_PARAMETERS[case] for case in START_UP_CASES})


def named_in_the_reason(name):
    """Return what a refusal of parameter name must say: the name (gains: the gain matrix)."""
    return 'gain' if name == 'gains' else name


@pytest.fixture(scope='module')
def construction_context(make_module_context):
    """
    Return one Context for all the failed constructions, held open by a node of its own.

    A node that fails to construct is destroyed at once. Were it the last node of its
    context, its DDS participant would go with it, and Fast DDS 2.14 can deadlock destroying
    a participant while another one in this process exchanges intraprocess heartbeats with it
    (seen here: DomainParticipant::set_listener spinning, with the GIL held, against an event
    thread in StatefulReader::processHeartbeatMsg). The keeper keeps the participant alive.
    """
    context = make_module_context()
    keeper = Node('construction_keeper', context=context)
    yield context
    keeper.destroy_node()


@pytest.mark.parametrize('case', START_UP_CASES)
def test_bad_parameter_in_the_params_file_makes_construction_raise_naming_it(
        construction_context, tmp_path, case):
    """OrientationController() on a parameter file with a bad value raises, naming it."""
    name, value = BAD_PARAMETERS[case]
    path = write_parameters(tmp_path / 'bad.yaml', {**yaml_parameters(CONFIG), name: value})
    with pytest.raises((ValueError, ParameterException), match=named_in_the_reason(name)):
        OrientationController(
            context=construction_context,
            cli_args=['--ros-args', '--params-file', str(path)])


@pytest.mark.parametrize('case', START_UP_CASES)
def test_bad_parameter_in_the_params_file_makes_the_executable_exit_1_with_the_reason(
        start_up_results, case):
    """
    The executable on a parameter file with a bad value exits with status 1 and says why.

    Its output names the parameter (gains: the gain matrix), without a Python traceback.
    """
    name, value = BAD_PARAMETERS[case]
    status, output = start_up_results[case]
    assert status is not None, f'still running after {PROCESS_WAIT} s:\n{output}'
    assert status == 1, output
    assert named_in_the_reason(name) in output, output
    assert 'Traceback' not in output, output
