"""
Node tests of orientation_controller.controller_node, without launch.

The node under test and a probe node (publishers of the inputs, subscribers of the outputs,
clients of the parameter services) live in two rclpy Contexts of this process, that is two
DDS participants, spun alternately in bounded loops. The tests of the executable start the
installed console script as a subprocess and talk to it with the same probe.
"""

import math
from pathlib import Path
import signal
import subprocess
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Pose, PoseStamped, Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
import numpy as np
from orientation_controller import control_law, controller_node
from orientation_controller.controller_node import OrientationController
from orientation_controller.installation import config_path, executable_path
from orientation_controller.runtime import executor_name_for, EXECUTORS, make_executor
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = config_path('orientation_controller.yaml')
EXECUTABLE = executable_path('orientation_controller')
NODE_NAME = 'orientation_controller'
FRAMES = control_law.FRAMES
TOLERANCE = 1e-12
ZERO = (0.0, 0.0, 0.0)
NAN = float('nan')
INF = float('inf')

WAIT = 5.0  # s, for what takes milliseconds: discovery, a message, a service call
DIAGNOSTICS_WAIT = 1.5  # s, for the next /diagnostics message (published at 1 Hz)
PROCESS_WAIT = 30.0  # s, for the executable to start and be discovered
EXIT_WAIT = 10.0  # s, for the executable to exit after a signal
FEED_PERIOD = 0.02  # s, between the messages of a topic that is fed continuously

# Two orientations 1 rad apart, R_d R^T = exp(S(eps)), far from the ambiguity at pi.
EPS = (2.0 / 3.0, 1.0 / 3.0, -2.0 / 3.0)
Q_ACTUAL = tuple(Rotation.from_rotvec([0.3, -0.2, 0.1]).as_quat().tolist())
Q_DESIRED = tuple((Rotation.from_rotvec(EPS) * Rotation.from_quat(Q_ACTUAL)).as_quat().tolist())

GOOD_VALUES = {
    'gains': [2.0, 3.0, 4.0],
    'control_rate': 50.0,
    'max_angular_velocity': 2.5,
    'error_deadband': 0.01,
    'pi_hysteresis': 0.1,
    'pose_timeout': 0.25,
    'desired_pose_timeout': 2.0,
    'twist_timeout': 0.75,
    'frame_id': 'odom',
    'command_frame': 'world',
    'body_frame_id': 'imu_link',
    'desired_twist_frame': 'body',
    'stamped_command': True,
    'actual_pose_type': 'odometry',
    'executor': 'events',
}

BAD_FILE_VALUES = {
    'negative_gain': ('gains', [1.0, -1.0, 1.0]),
    'control_rate_too_high': ('control_rate', 1.0e9),
    'unknown_command_frame': ('command_frame', 'sideways'),
    'bool_control_rate': ('control_rate', True),
    'string_gains': ('gains', 'fast'),
    'unknown_actual_pose_type': ('actual_pose_type', 'laser'),
    'unknown_executor': ('executor', 'multi_threaded'),
}


def settings_of(**values):
    """Return the ControlSettings of node parameter values, the rest at the node's defaults."""
    names = ('gains', 'max_angular_velocity', 'error_deadband', 'pi_hysteresis',
             'command_frame', 'desired_twist_frame')
    values = {**{spec.name: spec.default for spec in controller_node.PARAMETERS}, **values}
    return control_law.ControlSettings(**{k: v for k, v in values.items() if k in names})


def unit(q):
    """Return q / |q| as a tuple of floats."""
    q = np.asarray(q, dtype=float)
    return tuple((q / np.linalg.norm(q)).tolist())


def expected_command(q_actual, q_desired, w_desired=ZERO, axis=None, **values):
    """Return control_step of the node's parameter values on the normalised inputs."""
    return control_law.control_step(
        settings_of(**values), unit(q_actual), unit(q_desired), tuple(w_desired), axis)


def numpy_command(gains, q_actual, q_desired, w_desired, command_frame, desired_twist_frame):
    """Return w = w_d + K log(R_d R^T), R^T w in the body frame, with numpy and scipy."""
    R = Rotation.from_quat(q_actual).as_matrix()
    R_d = Rotation.from_quat(q_desired).as_matrix()
    K = np.array(gains, dtype=float).reshape(3, 3) if len(gains) == 9 else np.diag(gains)
    w_d = np.asarray(w_desired, dtype=float)
    if desired_twist_frame == 'body':
        w_d = R_d @ w_d
    w = w_d + K @ Rotation.from_matrix(R_d @ R.T).as_rotvec()
    return R.T @ w if command_frame == 'body' else w


def random_spd_gains(rng):
    """Return a random symmetric positive definite K, row-major, as 9 floats."""
    A = rng.normal(size=(3, 3))
    return (A @ A.T + np.eye(3)).ravel().tolist()


def pose_msg(q, frame_id='world', position=ZERO):
    """Return a PoseStamped with orientation q = (x, y, z, w)."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(c) for c in position)
    o.x, o.y, o.z, o.w = (float(c) for c in q)
    return msg


def odometry_msg(q, frame_id='world', child_frame_id='chassis'):
    """Return a nav_msgs/Odometry with pose.pose.orientation q = (x, y, z, w)."""
    msg = Odometry(child_frame_id=child_frame_id)
    msg.header.frame_id = frame_id
    msg.pose.pose = pose_msg(q).pose
    return msg


def imu_msg(q, frame_id='imu_link', orientation_known=True):
    """Return a sensor_msgs/Imu with orientation q; REP-145's -1 flag when not known."""
    msg = Imu()
    msg.header.frame_id = frame_id
    msg.orientation = pose_msg(q).pose.orientation
    if not orientation_known:
        msg.orientation_covariance[0] = -1.0
    return msg


ACTUAL_MESSAGES = {'pose_stamped': (PoseStamped, pose_msg), 'odometry': (Odometry, odometry_msg),
                   'imu': (Imu, imu_msg)}


def twist_msg(angular, frame_id='world', linear=ZERO):
    """Return a TwistStamped with the given angular and linear parts."""
    msg = TwistStamped()
    msg.header.frame_id = frame_id
    a, v = msg.twist.angular, msg.twist.linear
    a.x, a.y, a.z = (float(c) for c in angular)
    v.x, v.y, v.z = (float(c) for c in linear)
    return msg


def angular(msg):
    """Return the angular part of a Twist or TwistStamped as a tuple."""
    a = (msg.twist if isinstance(msg, TwistStamped) else msg).angular
    return (a.x, a.y, a.z)


def linear(msg):
    """Return the linear part of a Twist or TwistStamped as a tuple."""
    v = (msg.twist if isinstance(msg, TwistStamped) else msg).linear
    return (v.x, v.y, v.z)


def key_values(status):
    """Return the key/values of a DiagnosticStatus as a dict."""
    return {kv.key: kv.value for kv in status.values}


def assert_close(actual, expected, tolerance=TOLERANCE):
    """Assert that two vectors agree componentwise to tolerance."""
    np.testing.assert_allclose(
        np.asarray(actual, dtype=float), np.asarray(expected, dtype=float),
        rtol=0.0, atol=tolerance)


def node_value(node, name):
    """Return node.get_parameter(name).value, arrays as lists."""
    value = node.get_parameter(name).value
    return value if isinstance(value, (bool, int, float, str)) else list(value)


def parameter_messages(values):
    """Return rcl_interfaces/Parameter messages of a {name: value} dict."""
    return [Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]


def yaml_parameters(path):
    """Return the ros__parameters under /** of a parameter file."""
    return yaml.safe_load(Path(path).read_text())['/**']['ros__parameters']


def write_parameters(path, values):
    """Write a parameter file for /** with the given values; return its path."""
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
    return path


class Probe:
    """The other side of the node's interface, on a Context of its own."""

    def __init__(self, context, stamped=False, actual_reliability=ReliabilityPolicy.BEST_EFFORT,
                 actual_pose_type='pose_stamped'):
        """Create the publishers, subscribers and parameter clients, and an executor."""
        node = self.node = Node(
            'controller_test_probe', context=context, start_parameter_services=False)
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        actual_type, self.actual_msg = ACTUAL_MESSAGES[actual_pose_type]
        self.actual_pub = node.create_publisher(
            actual_type, 'actual_pose', QoSProfile(depth=1, reliability=actual_reliability))
        self.desired_pub = node.create_publisher(PoseStamped, 'desired_pose', reliable)
        self.twist_pub = node.create_publisher(TwistStamped, 'desired_twist', reliable)
        self.commands = []
        self.errors = []
        self.diagnostics = []
        self.command_sub = None
        self.subscribe_commands(stamped)
        self.error_sub = node.create_subscription(
            Vector3Stamped, f'{NODE_NAME}/error', self.errors.append, 1000)
        self.diagnostics_sub = node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diagnostics, 100)
        self.set_client = node.create_client(SetParameters, f'/{NODE_NAME}/set_parameters')
        self.get_client = node.create_client(GetParameters, f'/{NODE_NAME}/get_parameters')
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)

    def subscribe_commands(self, stamped):
        """Subscribe to cmd_vel as TwistStamped or Twist, replacing the subscription."""
        if self.command_sub is not None:
            self.node.destroy_subscription(self.command_sub)
        self.command_sub = self.node.create_subscription(
            TwistStamped if stamped else Twist, 'cmd_vel', self.commands.append,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def _on_diagnostics(self, msg):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for status in msg.status:
            if status.name.startswith(NODE_NAME):
                self.diagnostics.append((stamp, status))

    def connected(self):
        """Return whether the node's topics are matched from the probe's side."""
        return (all(pub.get_subscription_count() >= 1
                    for pub in (self.actual_pub, self.desired_pub, self.twist_pub))
                and all(sub.get_publisher_count() >= 1
                        for sub in (self.command_sub, self.error_sub, self.diagnostics_sub)))

    def destroy(self):
        """Stop the executor and destroy the node."""
        self.executor.shutdown()
        self.node.destroy_node()


class Rig:
    """An OrientationController and a Probe on two Contexts, spun alternately."""

    def __init__(self, node_context, probe_context, stamped, actual_reliability, values):
        """Create the node with parameter overrides `values` and the probe."""
        self.values = dict(values)
        self.node = OrientationController(
            context=node_context,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        # As the executable does: the executor its executor parameter names.
        self.executor = make_executor(executor_name_for(self.node), node_context)
        self.executor.add_node(self.node)
        self.probe = Probe(probe_context, stamped, actual_reliability,
                           values.get('actual_pose_type', 'pose_stamped'))
        self.wait_connected()

    def destroy(self):
        """Destroy the probe and the node."""
        self.probe.destroy()
        self.executor.shutdown()
        self.node.destroy_node()

    def spin_until(self, condition, timeout=WAIT, feed=None):
        """
        Spin both executors until condition() holds or timeout s pass; return condition().

        feed, if given, is called every FEED_PERIOD s, to publish inputs meanwhile.
        """
        deadline = time.monotonic() + timeout
        next_feed = time.monotonic()
        while True:
            if condition():
                return True
            now = time.monotonic()
            if now >= deadline:
                return bool(condition())
            if feed is not None and now >= next_feed:
                feed()
                next_feed = now + FEED_PERIOD
            self.executor.spin_once(timeout_sec=0.002)
            self.probe.executor.spin_once(timeout_sec=0.002)

    def spin_for(self, duration, feed=None):
        """Spin both executors for duration s, calling feed as spin_until does."""
        self.spin_until(lambda: False, duration, feed)

    def wait_connected(self):
        """Wait until every topic between node and probe is matched on both sides."""
        def node_side():
            subs = [s for s in self.node.subscriptions if s.topic_name in (
                '/actual_pose', '/desired_pose', '/desired_twist')]
            pubs = [p for p in self.node.publishers if p.topic_name in (
                '/cmd_vel', f'/{NODE_NAME}/error', '/diagnostics')]
            return (len(subs) == 3 and len(pubs) == 3
                    and all(s.get_publisher_count() >= 1 for s in subs)
                    and all(p.get_subscription_count() >= 1 for p in pubs))

        assert self.spin_until(lambda: self.probe.connected() and node_side()), \
            'node and probe did not discover each other'

    def now_ns(self):
        """Return the node's clock in ns."""
        return self.node.get_clock().now().nanoseconds

    def rejected(self, topic, reason):
        """Return the rejected/<topic>/<reason> count of node.diagnostic_status()."""
        return int(key_values(self.node.diagnostic_status())[f'rejected/{topic}/{reason}'])

    def send_desired(self, q, **kwargs):
        """Publish desired_pose and spin until the node has accepted it."""
        before = self.node._received['desired_pose']
        self.probe.desired_pub.publish(pose_msg(q, **kwargs))
        assert self.spin_until(lambda: self.node._received['desired_pose'] != before), \
            'desired_pose not received'

    def send_twist(self, w, **kwargs):
        """Publish desired_twist and spin until the node has accepted it."""
        before = self.node._received['desired_twist']
        self.probe.twist_pub.publish(twist_msg(w, **kwargs))
        assert self.spin_until(lambda: self.node._received['desired_twist'] != before), \
            'desired_twist not received'

    def send_actual(self, q, **kwargs):
        """Publish actual_pose (event-driven node); return the cmd_vel and ~/error it caused."""
        commands, errors = len(self.probe.commands), len(self.probe.errors)
        self.probe.actual_pub.publish(self.probe.actual_msg(q, **kwargs))
        assert self.spin_until(
            lambda: len(self.probe.commands) > commands and len(self.probe.errors) > errors), \
            'no command for actual_pose'
        assert len(self.probe.commands) == commands + 1
        return self.probe.commands[-1], self.probe.errors[-1]

    def send_rejected(self, publisher, msg, topic, reason):
        """Publish a message that the node must reject; spin until its counter rises by one."""
        before = self.rejected(topic, reason)
        publisher.publish(msg)
        assert self.spin_until(lambda: self.rejected(topic, reason) > before), \
            f'{topic} message not counted as {reason}'
        assert self.rejected(topic, reason) == before + 1

    def set_parameters(self, **values):
        """Set parameters through the node's set_parameters service; return the results."""
        client = self.probe.set_client
        assert self.spin_until(client.service_is_ready), 'no set_parameters service'
        future = client.call_async(SetParameters.Request(parameters=parameter_messages(values)))
        assert self.spin_until(future.done), 'no answer from set_parameters'
        return future.result().results

    def get_parameter(self, name):
        """Return a parameter's value read through the node's get_parameters service."""
        client = self.probe.get_client
        assert self.spin_until(client.service_is_ready), 'no get_parameters service'
        future = client.call_async(GetParameters.Request(names=[name]))
        assert self.spin_until(future.done), 'no answer from get_parameters'
        value = parameter_value_to_python(future.result().values[0])
        return list(value) if isinstance(value, (list, tuple, np.ndarray)) else value

    def diagnostics_after(self, stamp_ns, feed=None, condition=lambda status: True):
        """Return the first /diagnostics status stamped after stamp_ns that meets condition."""
        def found():
            return next((s for t, s in self.probe.diagnostics
                         if t > stamp_ns and condition(s)), None)

        assert self.spin_until(lambda: found() is not None, DIAGNOSTICS_WAIT, feed), \
            'no /diagnostics status in time'
        return found()


@pytest.fixture
def make_rig(make_context):
    """Return a factory of Rigs, called with stamped=... and parameters; destroyed after."""
    rigs = []

    def make(stamped=False, actual_reliability=ReliabilityPolicy.BEST_EFFORT, **values):
        rig = Rig(make_context(), make_context(), stamped, actual_reliability, values)
        rigs.append(rig)
        return rig

    yield make
    for rig in reversed(rigs):
        rig.destroy()


def event_driven(**values):
    """Return parameters for one command per actual_pose and inputs that never go stale."""
    return {'control_rate': 0.0, 'pose_timeout': 0.0, 'twist_timeout': 0.0, **values}


# 1. The command is the control law ---------------------------------------------------------


@pytest.mark.parametrize('stamped', [False, True], ids=['twist', 'twist_stamped'])
@pytest.mark.parametrize('desired_twist_frame', FRAMES)
@pytest.mark.parametrize('command_frame', FRAMES)
def test_command_equals_control_law_for_random_poses_and_twists(
        make_rig, command_frame, desired_twist_frame, stamped):
    """Each cmd_vel and ~/error equal control_step on the same inputs to 1e-12."""
    rng = np.random.default_rng(0)
    values = {'gains': random_spd_gains(rng), 'command_frame': command_frame,
              'desired_twist_frame': desired_twist_frame, 'stamped_command': stamped}
    rig = make_rig(stamped=stamped, **event_driven(**values))
    axis = None
    checked_with_numpy = 0
    for _ in range(12):
        q_actual = Rotation.random(rng=rng).as_quat().tolist()
        q_desired = Rotation.random(rng=rng).as_quat().tolist()
        w_desired = rng.normal(size=3).tolist()
        rig.send_desired(q_desired)
        rig.send_twist(w_desired)
        command, error = rig.send_actual(q_actual)

        expected = expected_command(q_actual, q_desired, w_desired, axis, **values)
        axis = expected.axis
        assert isinstance(command, TwistStamped if stamped else Twist)
        assert_close(angular(command), expected.angular_velocity)
        assert linear(command) == ZERO
        assert_close((error.vector.x, error.vector.y, error.vector.z), expected.error)
        if stamped:
            # A body-frame command names the body frame, a world-frame one the poses'.
            frame = 'base_link' if command_frame == 'body' else 'world'
            assert command.header.frame_id == frame
            assert command.header.stamp.sec > 0
        if expected.error_angle < math.pi - 0.1:
            assert_close(angular(command), numpy_command(
                values['gains'], q_actual, q_desired, w_desired, command_frame,
                desired_twist_frame))
            checked_with_numpy += 1
    assert checked_with_numpy >= 1


@pytest.mark.parametrize('reliability', [
    ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT], ids=['reliable', 'best_effort'])
def test_reliable_and_best_effort_actual_pose_publishers_both_give_commands(
        make_rig, reliability):
    """A reliable and a best-effort actual_pose publisher both reach the best-effort reader."""
    rig = make_rig(actual_reliability=reliability, **event_driven())
    rig.send_desired(Q_DESIRED)
    for _ in range(3):
        command, _ = rig.send_actual(Q_ACTUAL)
        assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity)


def test_feed_forward_is_zero_until_desired_twist_arrives_and_once_it_is_too_old(make_rig):
    """W_d is zero before any desired_twist and after twist_timeout; a fresh one applies."""
    twist_timeout = 0.3
    rig = make_rig(**event_driven(twist_timeout=twist_timeout))
    w_desired = (0.5, -1.5, 0.25)
    without = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    with_twist = expected_command(Q_ACTUAL, Q_DESIRED, w_desired).angular_velocity

    rig.send_desired(Q_DESIRED)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), without)
    rig.send_twist(w_desired)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), with_twist)
    received = rig.node._received['desired_twist']
    rig.spin_until(lambda: rig.now_ns() - received > 1.5 * twist_timeout * 1e9, timeout=2.0)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), without)
    rig.send_twist(w_desired)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), with_twist)


def test_saturation_error_angle_and_gains_are_reported_in_diagnostics(make_rig):
    """A saturated command keeps its direction; /diagnostics reports it with the gains."""
    values = {'gains': [2.0, 2.0, 2.0], 'max_angular_velocity': 0.5}
    rig = make_rig(**event_driven(**values))
    expected = expected_command(Q_ACTUAL, Q_DESIRED, **values)
    assert expected.saturated
    rig.send_desired(Q_DESIRED)
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected.angular_velocity)
    assert math.hypot(*angular(command)) == pytest.approx(0.5, abs=TOLERANCE)
    unsaturated = expected_command(Q_ACTUAL, Q_DESIRED, gains=values['gains'])
    assert_close(np.cross(angular(command), unsaturated.angular_velocity), ZERO)

    status = rig.diagnostics_after(rig.now_ns())
    kv = key_values(status)
    assert status.level == DiagnosticStatus.OK, status.message
    assert kv['state'] == 'active'
    assert kv['saturated'] == 'True'
    assert kv['error_angle'] == f'{expected.error_angle:.6g}'
    assert float(kv['error_angle']) == pytest.approx(1.0, abs=1e-5)
    gains = [float(k) for k in kv['gains'].split(',')]
    K = np.diag(gains) if len(gains) == 3 else np.reshape(gains, (3, 3))
    assert_close(K.ravel(), np.diag([2.0, 2.0, 2.0]).ravel())
    assert kv['stability_hint'] == 'ok'
    for topic in controller_node.INPUT_TOPICS:
        for reason in ('non_finite', 'zero_norm_quaternion', 'frame_mismatch'):
            assert kv[f'rejected/{topic}/{reason}'] == '0'


# 2. Parameters at run time -----------------------------------------------------------------


def test_live_gain_change_applies_to_the_next_command(make_rig):
    """Gains set through the set_parameters service are used from the next command on."""
    rig = make_rig(**event_driven())
    rig.send_desired(Q_DESIRED)
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity)

    rng = np.random.default_rng(0)
    for gains in ([2.0, 3.0, 4.0], random_spd_gains(rng)):
        results = rig.set_parameters(gains=gains)
        assert [r.successful for r in results] == [True], results
        assert rig.get_parameter('gains') == gains
        command, _ = rig.send_actual(Q_ACTUAL)
        assert_close(angular(command),
                     expected_command(Q_ACTUAL, Q_DESIRED, gains=gains).angular_velocity)


INVALID_VALUES = {
    'gains_of_length_2': ('gains', [1.0, 2.0]),
    'gains_of_length_4': ('gains', [1.0, 2.0, 3.0, 4.0]),
    'nan_gain': ('gains', [1.0, NAN, 1.0]),
    'negative_diagonal_gain': ('gains', [1.0, -1.0, 1.0]),
    'zero_diagonal_gain': ('gains', [1.0, 0.0, 1.0]),
    'non_symmetric_matrix_gain': ('gains', [1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
    'indefinite_matrix_gain': ('gains', [1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
    'string_gains': ('gains', 'fast'),
    'bool_gains': ('gains', [True, True, True]),
    'unknown_command_frame': ('command_frame', 'sideways'),
    'unknown_desired_twist_frame': ('desired_twist_frame', 'sideways'),
    'negative_max_angular_velocity': ('max_angular_velocity', -1.0),
    'nan_max_angular_velocity': ('max_angular_velocity', NAN),
    'bool_max_angular_velocity': ('max_angular_velocity', True),
    'negative_error_deadband': ('error_deadband', -0.1),
    'error_deadband_reaching_the_pi_band': ('error_deadband', math.pi - 0.05),
    'pi_hysteresis_too_wide': ('pi_hysteresis', 1.0),
    'negative_pose_timeout': ('pose_timeout', -1.0),
    'negative_desired_pose_timeout': ('desired_pose_timeout', -1.0),
    'string_desired_pose_timeout': ('desired_pose_timeout', '1.0'),
    'read_only_actual_pose_type': ('actual_pose_type', 'imu'),
    'read_only_executor': ('executor', 'events'),
    'nan_twist_timeout': ('twist_timeout', NAN),
    'control_rate_too_high': ('control_rate', 1e9),
    'string_control_rate': ('control_rate', '50'),
    'string_stamped_command': ('stamped_command', 'yes'),
}


@pytest.mark.parametrize('name, value', list(INVALID_VALUES.values()), ids=list(INVALID_VALUES))
def test_invalid_parameter_value_is_refused_with_a_reason_and_the_old_value_stays(
        make_rig, name, value):
    """An invalid value is refused with a reason; the old value stays and still applies."""
    values = event_driven(gains=[2.0, 3.0, 4.0], max_angular_velocity=0.0,
                          command_frame='world', desired_twist_frame='world')
    rig = make_rig(**values)
    old = rig.get_parameter(name)
    w_desired = (0.1, 0.2, -0.3)
    expected = expected_command(Q_ACTUAL, Q_DESIRED, w_desired, **values).angular_velocity
    rig.send_desired(Q_DESIRED)
    rig.send_twist(w_desired)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), expected)

    results = rig.set_parameters(**{name: value})
    assert len(results) == 1
    assert not results[0].successful
    assert name in results[0].reason, results[0].reason
    assert rig.get_parameter(name) == old
    assert node_value(rig.node, name) == old
    command, _ = rig.send_actual(Q_ACTUAL)
    assert isinstance(command, Twist)
    assert_close(angular(command), expected)
    commands = len(rig.probe.commands)
    rig.spin_for(0.1)
    assert len(rig.probe.commands) == commands


@pytest.mark.parametrize('executor', EXECUTORS)
def test_live_stamped_command_change_switches_cmd_vel_to_twist_stamped_and_back(
        make_rig, executor):
    """Setting stamped_command live changes the type of cmd_vel, both ways."""
    rig = make_rig(**event_driven(frame_id='odom', command_frame='world', executor=executor))
    expected = expected_command(Q_ACTUAL, Q_DESIRED, command_frame='world').angular_velocity
    rig.send_desired(Q_DESIRED, frame_id='')
    command, _ = rig.send_actual(Q_ACTUAL, frame_id='')
    assert isinstance(command, Twist)

    for stamped in (True, False):
        results = rig.set_parameters(stamped_command=stamped)
        assert [r.successful for r in results] == [True], results
        rig.probe.subscribe_commands(stamped)
        rig.wait_connected()
        command, _ = rig.send_actual(Q_ACTUAL, frame_id='')
        assert isinstance(command, TwistStamped if stamped else Twist)
        assert_close(angular(command), expected)
        assert linear(command) == ZERO
        if stamped:
            assert command.header.frame_id == 'odom'
    assert [p.topic_name for p in rig.node.publishers].count('/cmd_vel') == 1


@pytest.mark.parametrize('executor', EXECUTORS)
def test_live_control_rate_change_replaces_the_timer(make_rig, executor):
    """From control_rate 0.0 to 50.0 commands come without new actual_pose, and back."""
    rig = make_rig(**event_driven(executor=executor))
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    rig.send_desired(Q_DESIRED)
    rig.send_actual(Q_ACTUAL)
    rig.spin_for(0.3)
    assert len(rig.probe.commands) == 1

    results = rig.set_parameters(control_rate=50.0)
    assert [r.successful for r in results] == [True], results
    assert rig.spin_until(lambda: len(rig.probe.commands) >= 11), 'no commands from the timer'
    for command in rig.probe.commands:
        assert_close(angular(command), expected)

    results = rig.set_parameters(control_rate=0.0)
    assert [r.successful for r in results] == [True], results
    rig.spin_for(0.1)
    commands = len(rig.probe.commands)
    rig.spin_for(0.3)
    assert len(rig.probe.commands) == commands
    rig.send_actual(Q_ACTUAL)


# 3. Not ready, stale, recovery -------------------------------------------------------------


@pytest.mark.parametrize('control_rate', [100.0, 0.0])
@pytest.mark.parametrize('received, missing', [
    ('actual_pose', 'desired_pose'), ('desired_pose', 'actual_pose')])
def test_with_one_pose_only_no_command_and_diagnostics_name_the_missing_one(
        make_rig, received, missing, control_rate):
    """With only one pose received nothing is published; diagnostics wait for the other."""
    rig = make_rig(control_rate=control_rate)
    publisher = rig.probe.actual_pub if received == 'actual_pose' else rig.probe.desired_pub

    def feed():
        publisher.publish(pose_msg(Q_ACTUAL))

    assert rig.spin_until(lambda: rig.node._received[received] is not None, feed=feed)
    status = rig.diagnostics_after(rig.now_ns() + 50_000_000, feed=feed)
    assert rig.probe.commands == []
    assert rig.probe.errors == []
    assert status.level == DiagnosticStatus.WARN
    assert key_values(status)['state'] == 'waiting'
    assert f'waiting for {missing}' in status.message
    assert received not in status.message


# The executors differ where the watchdog runs (event-driven); the timer case runs on the
# default one.
@pytest.mark.parametrize('control_rate, executor', [
    (100.0, 'auto'), (0.0, 'events'), (0.0, 'single_threaded')])
@pytest.mark.parametrize('stale', ['actual_pose', 'desired_pose'])
def test_stale_pose_publishes_one_zero_command_then_silence_and_recovers(
        make_rig, stale, control_rate, executor):
    """A pose older than its timeout gives one zero command, then none until it resumes."""
    rig = make_rig(control_rate=control_rate, pose_timeout=0.3, desired_pose_timeout=0.3,
                   executor=executor)
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    commands = rig.probe.commands

    def feed_both():
        rig.probe.desired_pub.publish(pose_msg(Q_DESIRED))
        rig.probe.actual_pub.publish(pose_msg(Q_ACTUAL))

    def feed_fresh():
        if stale == 'actual_pose':
            rig.probe.desired_pub.publish(pose_msg(Q_DESIRED))
        else:
            rig.probe.actual_pub.publish(pose_msg(Q_ACTUAL))

    assert rig.spin_until(lambda: len(commands) >= 10, feed=feed_both), 'no commands'
    fed = len(commands)
    rig.spin_until(lambda: any(angular(c) == ZERO for c in commands[fed:]), 2.0, feed_fresh)
    zero_received = rig.now_ns()
    rig.spin_for(0.7, feed_fresh)
    status = rig.diagnostics_after(zero_received, feed_fresh)

    nonzero = [i for i, c in enumerate(commands) if angular(c) != ZERO]
    assert all(angular(c) != ZERO for c in commands[:fed])
    tail = commands[nonzero[-1] + 1:]
    assert [angular(c) for c in tail] == [ZERO]
    for command in commands[:nonzero[-1] + 1]:
        assert_close(angular(command), expected)
    assert status.level == DiagnosticStatus.ERROR
    assert key_values(status)['state'] == 'stale'
    assert 'stale' in status.message
    assert stale in status.message
    other = 'desired_pose' if stale == 'actual_pose' else 'actual_pose'
    assert other not in status.message

    resumed = len(commands)
    assert rig.spin_until(lambda: len(commands) >= resumed + 5, feed=feed_both), \
        'commands did not resume'
    for command in commands[resumed:]:
        assert_close(angular(command), expected)
    assert key_values(rig.node.diagnostic_status())['state'] == 'active'


# 4. Bad messages ---------------------------------------------------------------------------


def test_bad_messages_are_counted_in_diagnostics_and_the_node_keeps_working(make_rig):
    """Non-finite and zero-norm inputs are counted per topic and reason; commands stay right."""
    rig = make_rig(**event_driven())
    probe = rig.probe
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    rig.send_desired(Q_DESIRED)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), expected)

    bad_poses = {
        'non_finite': [
            pose_msg((NAN, 0.0, 0.0, 1.0)), pose_msg((0.0, 0.0, 0.0, INF)),
            pose_msg((0.0, -INF, 0.0, 1.0)), pose_msg(Q_ACTUAL, position=(NAN, 0.0, 0.0)),
            pose_msg(Q_ACTUAL, position=(0.0, 0.0, INF)),
            pose_msg(Q_ACTUAL, position=(0.0, -INF, 0.0))],
        'zero_norm_quaternion': [
            pose_msg((0.0, 0.0, 0.0, 0.0)),
            pose_msg(np.array(Q_ACTUAL) * 1e-300)],
    }
    for topic, publisher in (('actual_pose', probe.actual_pub),
                             ('desired_pose', probe.desired_pub)):
        for reason, messages in bad_poses.items():
            for msg in messages:
                rig.send_rejected(publisher, msg, topic, reason)
    for msg in (twist_msg((NAN, 0.0, 0.0)), twist_msg((0.0, 0.0, 1.0), linear=(INF, 0.0, 0.0))):
        rig.send_rejected(probe.twist_pub, msg, 'desired_twist', 'non_finite')

    status = rig.diagnostics_after(rig.now_ns())
    kv = key_values(status)
    for topic in ('actual_pose', 'desired_pose'):
        assert kv[f'rejected/{topic}/non_finite'] == '6'
        assert kv[f'rejected/{topic}/zero_norm_quaternion'] == '2'
        assert kv[f'rejected/{topic}/frame_mismatch'] == '0'
    assert kv['rejected/desired_twist/non_finite'] == '2'

    assert rig.get_parameter('gains') == [1.0, 1.0, 1.0]
    for scale in (0.5, 2.0, 1e300):
        q_desired = (np.array(Q_DESIRED) * scale).tolist()
        q_actual = (np.array(Q_ACTUAL) * scale).tolist()
        rig.send_desired(q_desired)
        assert_close(angular(rig.send_actual(q_actual)[0]), expected)
    rig.send_desired(Q_DESIRED)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), expected)
    assert all(math.isfinite(c) for command in probe.commands for c in angular(command))


def test_frame_mismatch_with_the_frame_id_parameter_is_counted_and_rejected(make_rig):
    """With frame_id 'world', inputs in 'map' are rejected and counted; 'world' ones are used."""
    rig = make_rig(**event_driven(frame_id='world'))
    probe = rig.probe
    probe.desired_pub.publish(pose_msg(Q_DESIRED, frame_id='map'))
    probe.twist_pub.publish(twist_msg((1.0, 0.0, 0.0), frame_id='map'))
    probe.actual_pub.publish(pose_msg(Q_ACTUAL, frame_id='map'))
    keys = [f'rejected/{topic}/frame_mismatch' for topic in controller_node.INPUT_TOPICS]
    status = rig.diagnostics_after(
        0, condition=lambda s: all(int(key_values(s)[k]) >= 1 for k in keys))
    assert [key_values(status)[k] for k in keys] == ['1', '1', '1']
    assert status.level == DiagnosticStatus.WARN
    assert 'rejected' in status.message
    assert probe.commands == []
    assert rig.node._twist is None

    rig.send_desired(Q_DESIRED, frame_id='world')
    rig.send_twist((1.0, 0.0, 0.0), frame_id='')
    command, _ = rig.send_actual(Q_ACTUAL, frame_id='world')
    assert_close(angular(command),
                 expected_command(Q_ACTUAL, Q_DESIRED, (1.0, 0.0, 0.0)).angular_velocity)


@pytest.mark.parametrize('first', ['actual_pose', 'desired_pose'])
def test_without_frame_id_the_later_pose_in_another_frame_is_rejected(make_rig, first):
    """With frame_id '', a pose whose frame differs from the other pose's is rejected."""
    rig = make_rig(**event_driven(frame_id=''))
    probe = rig.probe
    later = 'desired_pose' if first == 'actual_pose' else 'actual_pose'
    if first == 'actual_pose':
        probe.actual_pub.publish(pose_msg(Q_ACTUAL, frame_id='world'))
        assert rig.spin_until(lambda: rig.node._received['actual_pose'] is not None)
        rig.send_rejected(probe.desired_pub, pose_msg(Q_DESIRED, frame_id='map'),
                          later, 'frame_mismatch')
    else:
        rig.send_desired(Q_DESIRED, frame_id='map')
        rig.send_rejected(probe.actual_pub, pose_msg(Q_ACTUAL, frame_id='world'),
                          later, 'frame_mismatch')
    assert rig.rejected(first, 'frame_mismatch') == 0
    rig.spin_for(0.1)
    assert probe.commands == []

    frame = 'world' if first == 'actual_pose' else 'map'
    rig.send_desired(Q_DESIRED, frame_id=frame)
    command, _ = rig.send_actual(Q_ACTUAL, frame_id=frame)
    assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity)


# 5. The parameter file ---------------------------------------------------------------------


def test_parameter_file_sets_every_declared_parameter_and_nothing_else():
    """config/orientation_controller.yaml sets exactly the parameters the node declares."""
    assert set(yaml_parameters(CONFIG)) == {spec.name for spec in controller_node.PARAMETERS}


@pytest.mark.parametrize('source', ['config', 'non_default_copy'])
def test_parameter_file_loads_through_params_file_argument(make_context, tmp_path, source):
    """--ros-args --params-file gives every declared parameter the file's value and type."""
    path = CONFIG if source == 'config' else write_parameters(
        tmp_path / 'params.yaml', GOOD_VALUES)
    expected = yaml_parameters(path)
    if source == 'non_default_copy':
        assert all(expected[s.name] != s.default for s in controller_node.PARAMETERS)
    node = OrientationController(
        context=make_context(), cli_args=['--ros-args', '--params-file', str(path)])
    try:
        for spec in controller_node.PARAMETERS:
            value = node.get_parameter(spec.name).value
            if isinstance(spec.default, list):
                value = list(value)
                assert all(isinstance(v, float) for v in value)
            assert value == expected[spec.name], spec.name
            assert type(value) is type(spec.default), spec.name
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    'name, value', list(BAD_FILE_VALUES.values()), ids=list(BAD_FILE_VALUES))
def test_parameter_file_with_a_bad_value_makes_construction_raise(
        make_context, tmp_path, name, value):
    """A parameter file with an invalid value makes OrientationController() raise."""
    path = write_parameters(tmp_path / 'bad.yaml', {**yaml_parameters(CONFIG), name: value})
    context = make_context()
    with pytest.raises((ValueError, ParameterException), match=r'.'):
        OrientationController(
            context=context, cli_args=['--ros-args', '--params-file', str(path)])


def test_installed_executable_exists():
    """The orientation_controller console script is installed next to the interpreter."""
    assert EXECUTABLE.is_file(), f'{EXECUTABLE} is not installed'


# 6. The installed executable ---------------------------------------------------------------


# SIGINT on each executor, SIGTERM on the default: the handlers are the same for both signals.
@pytest.mark.parametrize('signum, executor', [
    (signal.SIGINT, 'events'), (signal.SIGINT, 'single_threaded'), (signal.SIGTERM, 'auto')],
    ids=['SIGINT-events', 'SIGINT-single_threaded', 'SIGTERM-auto'])
def test_executable_commands_then_publishes_zero_and_exits_zero_on_signal(
        make_context, ros_env, tmp_path, signum, executor):
    """The executable answers a pose pair, and on a signal sends a zero command, exits 0."""
    assert EXECUTABLE.is_file(), f'{EXECUTABLE} is not installed'
    probe = Probe(make_context())
    log_path = tmp_path / 'orientation_controller.log'
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity

    def spin_until(condition, timeout, feed=None, may_exit=False):
        deadline = time.monotonic() + timeout
        while not condition():
            assert may_exit or proc.poll() is None, \
                f'exited early with status {proc.returncode}:\n{log_path.read_text()}'
            if time.monotonic() > deadline:
                return False
            if feed is not None:
                feed()
            probe.executor.spin_once(timeout_sec=FEED_PERIOD)
        return True

    def feed():
        probe.desired_pub.publish(pose_msg(Q_DESIRED))
        probe.actual_pub.publish(pose_msg(Q_ACTUAL))

    with open(log_path, 'w') as log:
        proc = subprocess.Popen(
            [str(EXECUTABLE), '--ros-args', '--params-file', str(CONFIG),
             '-p', 'control_rate:=0.0', '-p', 'pose_timeout:=0.0', '-p', f'executor:={executor}'],
            env=ros_env, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log,
            stderr=subprocess.STDOUT)
    try:
        assert spin_until(lambda: probe.connected(), PROCESS_WAIT), \
            f'the executable was not discovered:\n{log_path.read_text()}'
        assert spin_until(lambda: probe.commands, WAIT, feed), 'no command'
        spin_until(lambda: False, 0.3)
        assert probe.commands
        for command in probe.commands:
            assert_close(angular(command), expected)
        commands = len(probe.commands)

        proc.send_signal(signum)
        assert spin_until(
            lambda: proc.poll() is not None and len(probe.commands) > commands, EXIT_WAIT,
            may_exit=True), f'no exit or no command after the signal:\n{log_path.read_text()}'
        assert proc.returncode == 0, log_path.read_text()
        assert 'commanding Twist on /cmd_vel in the body frame' in log_path.read_text()
        spin_until(lambda: False, 0.1, may_exit=True)
        after = probe.commands[commands:]
        assert [type(c) for c in after] == [Twist]
        assert angular(after[0]) == ZERO
        assert linear(after[0]) == ZERO
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        probe.destroy()


# 7. Setpoints, numbers, orientation sources, frames, mismatches ----------------------------


def test_a_target_sent_once_is_held_while_actual_pose_keeps_coming(make_rig):
    """With desired_pose_timeout 0, one desired_pose keeps commanding long after pose_timeout."""
    pose_timeout = 0.2
    rig = make_rig(control_rate=0.0, pose_timeout=pose_timeout)
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    rig.send_desired(Q_DESIRED)
    sent = rig.now_ns()
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), expected)
    rig.spin_until(lambda: rig.now_ns() - sent > 3 * pose_timeout * 1e9, timeout=WAIT,
                   feed=lambda: rig.probe.actual_pub.publish(pose_msg(Q_ACTUAL)))
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected)
    assert all(angular(c) != ZERO for c in rig.probe.commands)
    assert key_values(rig.node.diagnostic_status())['state'] == 'active'


def test_held_target_losing_actual_pose_stops_once_then_resumes_on_the_same_target(make_rig):
    """Stale actual_pose: one zero command; when it returns, the held target applies again."""
    pose_timeout = 0.2
    rig = make_rig(control_rate=50.0, pose_timeout=pose_timeout)
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    commands = rig.probe.commands

    def feed_actual():
        rig.probe.actual_pub.publish(pose_msg(Q_ACTUAL))

    rig.send_desired(Q_DESIRED)
    assert rig.spin_until(lambda: len(commands) >= 3, feed=feed_actual), 'no commands'
    assert rig.spin_until(lambda: angular(commands[-1]) == ZERO), 'no zero command'
    stopped = len(commands)
    assert key_values(rig.node.diagnostic_status())['state'] == 'stale'
    assert rig.spin_until(lambda: len(commands) >= stopped + 3, feed=feed_actual), \
        'commands did not resume on the held target'
    assert [angular(c) for c in commands].count(ZERO) == 1
    for command in commands[stopped:]:
        assert_close(angular(command), expected)


def test_a_new_target_while_saturated_applies_at_once_within_the_limit(make_rig):
    """A saturated step toward one target switches to the next target on the next command."""
    limit = 0.3
    rig = make_rig(**event_driven(gains=[5.0, 5.0, 5.0], max_angular_velocity=limit))
    rig.send_desired(Q_DESIRED)
    first, _ = rig.send_actual(Q_ACTUAL)
    q_other = tuple(Rotation.from_rotvec([0.0, 0.0, -2.0]).as_quat().tolist())
    rig.send_desired(q_other)
    second, _ = rig.send_actual(Q_ACTUAL)
    for command, target in ((first, Q_DESIRED), (second, q_other)):
        expected = expected_command(Q_ACTUAL, target, gains=[5.0] * 3, max_angular_velocity=limit)
        assert expected.saturated
        assert_close(angular(command), expected.angular_velocity)
        assert math.hypot(*angular(command)) == pytest.approx(limit, abs=TOLERANCE)


@pytest.mark.parametrize('name, value, expected', [
    ('control_rate', 500, 500.0),
    ('gains', [3, 3, 3], [3.0, 3.0, 3.0]),
    ('gains', [2, 0, 0, 0, 2, 0, 0, 0, 1], [2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0]),
    ('max_angular_velocity', 2, 2.0),
])
def test_integer_for_a_double_is_accepted_by_the_service_and_stored_as_a_double(
        make_rig, name, value, expected):
    """Through set_parameters, as ros2 param set sends it, an integer becomes a double."""
    rig = make_rig(**event_driven())
    results = rig.set_parameters(**{name: value})
    assert [r.successful for r in results] == [True], results
    assert rig.get_parameter(name) == expected
    stored = rig.node.get_parameter(name)
    assert stored.type_ in (Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY)
    assert node_value(rig.node, name) == expected


@pytest.mark.parametrize('route', ['parameter_overrides', 'command_line', 'params_file'])
def test_integers_for_doubles_are_accepted_at_start_up(make_context, tmp_path, route):
    """-p control_rate:=500, gains: [3, 3, 3] in YAML, and overrides all give doubles."""
    values = {'control_rate': 500, 'gains': [3, 3, 3], 'pose_timeout': 2}
    kwargs = {}
    if route == 'parameter_overrides':
        kwargs['parameter_overrides'] = [Parameter(k, value=v) for k, v in values.items()]
    elif route == 'command_line':
        kwargs['cli_args'] = ['--ros-args'] + [
            arg for k, v in values.items() for arg in ('-p', f'{k}:={v}')]
    else:
        path = write_parameters(tmp_path / 'integers.yaml', values)
        assert 'control_rate: 500\n' in path.read_text()
        kwargs['cli_args'] = ['--ros-args', '--params-file', str(path)]
    node = OrientationController(context=make_context(), **kwargs)
    try:
        assert node_value(node, 'control_rate') == 500.0
        assert node.get_parameter('control_rate').type_ == Parameter.Type.DOUBLE
        assert node_value(node, 'gains') == [3.0, 3.0, 3.0]
        assert node.get_parameter('gains').type_ == Parameter.Type.DOUBLE_ARRAY
        assert node_value(node, 'pose_timeout') == 2.0
        assert node._config.control_rate == 500.0
    finally:
        node.destroy_node()


@pytest.mark.parametrize('actual_pose_type', ['odometry', 'imu'])
@pytest.mark.parametrize('command_frame', FRAMES)
def test_orientation_from_odometry_or_imu_gives_the_same_command_as_a_pose(
        make_rig, actual_pose_type, command_frame):
    """With actual_pose_type odometry or imu, the command is the law's on that orientation."""
    values = event_driven(actual_pose_type=actual_pose_type, command_frame=command_frame,
                          stamped_command=True)
    rig = make_rig(stamped=True, **values)
    rng = np.random.default_rng(1)
    for _ in range(4):
        q_actual = Rotation.random(rng=rng).as_quat().tolist()
        q_desired = Rotation.random(rng=rng).as_quat().tolist()
        rig.send_desired(q_desired)
        command, _ = rig.send_actual(q_actual)
        expected = expected_command(q_actual, q_desired, **values)
        assert_close(angular(command), expected.angular_velocity)
        # The body frame is the one the measurement names; the world frame the target's.
        body = 'chassis' if actual_pose_type == 'odometry' else 'imu_link'
        assert command.header.frame_id == (body if command_frame == 'body' else 'world')
    status = rig.node.diagnostic_status()
    assert key_values(status)['actual_pose_type'] == actual_pose_type


def test_imu_without_orientation_is_rejected_as_no_orientation(make_rig):
    """An Imu whose orientation_covariance[0] is -1 (REP-145) is counted, never used."""
    rig = make_rig(**event_driven(actual_pose_type='imu'))
    rig.send_desired(Q_DESIRED)
    rig.send_rejected(rig.probe.actual_pub, imu_msg(Q_ACTUAL, orientation_known=False),
                      'actual_pose', 'no_orientation')
    rig.send_rejected(rig.probe.actual_pub, imu_msg((0.0, 0.0, 0.0, 0.0)),
                      'actual_pose', 'zero_norm_quaternion')
    rig.send_rejected(rig.probe.actual_pub, imu_msg((NAN, 0.0, 0.0, 1.0)),
                      'actual_pose', 'non_finite')
    assert rig.probe.commands == []
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity)


def test_odometry_frame_check_uses_its_header_frame(make_rig):
    """An Odometry whose header.frame_id is not frame_id is rejected as frame_mismatch."""
    rig = make_rig(**event_driven(actual_pose_type='odometry', frame_id='odom'))
    rig.send_desired(Q_DESIRED, frame_id='odom')
    rig.send_rejected(rig.probe.actual_pub, odometry_msg(Q_ACTUAL, frame_id='map'),
                      'actual_pose', 'frame_mismatch')
    command, _ = rig.send_actual(Q_ACTUAL, frame_id='odom', child_frame_id='odom')
    assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity)


@pytest.mark.parametrize('stamped, expected_frame', [(False, None), (True, 'base_link')])
def test_default_command_is_in_the_body_frame(make_rig, stamped, expected_frame):
    """By default cmd_vel carries R^T w, and a stamped one names body_frame_id."""
    rig = make_rig(stamped=stamped, **event_driven(stamped_command=stamped))
    rig.send_desired(Q_DESIRED)
    command, error = rig.send_actual(Q_ACTUAL)
    R = Rotation.from_quat(Q_ACTUAL).as_matrix()
    world = expected_command(Q_ACTUAL, Q_DESIRED, command_frame='world').angular_velocity
    assert_close(angular(command), R.T @ np.asarray(world))
    assert error.header.frame_id == 'world'
    if stamped:
        assert command.header.frame_id == expected_frame


def _wait_for_unmatched(rig, topic, status_key):
    assert rig.spin_until(
        lambda: key_values(rig.node.diagnostic_status())[status_key] == '1'), \
        f'no unmatched publisher reported on {topic}'
    return rig.node.diagnostic_status()


def test_best_effort_target_publisher_is_reported_and_warned(make_rig, make_context):
    """A best-effort desired_pose publisher reaches nothing: diagnostics WARN and count it."""
    rig = make_rig(**event_driven())
    other = Node('best_effort_planner', context=make_context())
    other.create_publisher(PoseStamped, 'desired_pose',
                           QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    try:
        status = _wait_for_unmatched(rig, 'desired_pose', 'unmatched_publishers/desired_pose')
        assert rig.spin_until(
            lambda: key_values(rig.node.diagnostic_status())['incompatible/desired_pose/qos']
            != '0'), 'no incompatible-QoS event'
        status = rig.node.diagnostic_status()
        assert status.level == DiagnosticStatus.WARN
        assert 'incompatible publishers on /desired_pose' in status.message
        assert key_values(status)['unmatched_publishers/actual_pose'] == '0'
    finally:
        other.destroy_node()


def test_wrong_message_type_on_actual_pose_is_reported(make_rig, make_context):
    """A geometry_msgs/Pose publisher on actual_pose is counted as unmatched; WARN."""
    rig = make_rig(**event_driven())
    other = Node('wrong_type_driver', context=make_context())
    other.create_publisher(Pose, 'actual_pose', 10)
    try:
        status = _wait_for_unmatched(rig, 'actual_pose', 'unmatched_publishers/actual_pose')
        assert status.level == DiagnosticStatus.WARN
        assert 'incompatible publishers on /actual_pose' in status.message
    finally:
        other.destroy_node()


@pytest.mark.parametrize('executor, use_sim_time, expected', [
    ('auto', False, 'events'), ('auto', True, 'single_threaded'),
    ('events', True, 'events'), ('single_threaded', False, 'single_threaded')])
def test_executor_parameter_chooses_the_executor(make_context, executor, use_sim_time, expected):
    """Auto is the EventsExecutor on the wall clock and the SingleThreadedExecutor on /clock."""
    node = OrientationController(context=make_context(), parameter_overrides=[
        Parameter('executor', value=executor), Parameter('use_sim_time', value=use_sim_time)])
    try:
        assert executor_name_for(node) == expected
    finally:
        node.destroy_node()
