"""The tests' scaffold: messages, one probe of a controller's interface, one rig on /clock."""

import ast
import math
from pathlib import Path
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
import numpy as np
from orientation_controller import control_law, parameters
from orientation_controller.controller_node import NODE_NAME, OrientationController
from orientation_controller.conversions import nanoseconds_from_stamp as stamp_ns
from orientation_controller.core import ControllerConfig, ControllerCore, ZERO
from orientation_controller.runtime import executor_name_for, make_executor
from orientation_controller.testing.processes import Executables, stop  # noqa: F401
from orientation_controller.testing.spin import FEED_PERIOD, spin_until, WAIT  # noqa: F401
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
import yaml

# s between two copies of the same /clock message: /clock is best effort, so one can be lost.
CLOCK_REPEAT = 0.05
FIRST_ANSWER_WAIT = 1.0  # s, for the reply to a repeatable service call before another
ROOT = Path(__file__).resolve().parents[1]  # the package's source tree
PNG = b'\x89PNG\r\n\x1a\n'  # the signature a PNG file starts with
IDENTITY = (0.0, 0.0, 0.0, 1.0)
MS = 1_000_000  # ns
TILTED = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])  # off every plane


def unit(q):
    """Return q / |q| as a tuple of floats, without overflow for huge components."""
    q = np.asarray(q, dtype=float) / np.abs(q).max()
    return tuple((q / np.linalg.norm(q)).tolist())


# hypothesis: unit quaternions (x, y, z, w), normalised from draws of norm above 0.1.
unit_quaternions = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
    lambda q: math.hypot(*q) > 0.1).map(lambda q: tuple(np.divide(q, math.hypot(*q))))


def assert_close(actual, expected, tolerance=1e-12):
    """Assert that two vectors agree componentwise to tolerance (rounding by default)."""
    assert all(abs(a - e) <= tolerance for a, e in zip(actual, expected)), (actual, expected)


def core_with(**values):
    """Return a ControllerCore of the controller's default parameters changed by values."""
    return ControllerCore(ControllerConfig.from_values(
        {**{spec.name: spec.default for spec in parameters.CONTROLLER}, **values}))


def quaternion_about(axis, angle):
    """Return the quaternion (x, y, z, w) of a rotation by angle about the unit axis."""
    s = math.sin(0.5 * angle)
    return (s * axis[0], s * axis[1], s * axis[2], math.cos(0.5 * angle))


# The inputs of the node tests: a pose, a target 1 rad about another axis, a feed-forward.
Q_ACTUAL = quaternion_about((0.0, 0.6, 0.8), 0.4)
Q_DESIRED = quaternion_about((2.0 / 3.0, 1.0 / 3.0, -2.0 / 3.0), 1.0)
W_D = (0.1, 0.2, -0.3)
# A node that steps on each actual_pose and holds its inputs for ever.
EVENT_DRIVEN = {'control_rate': 0.0, 'pose_timeout': 0.0, 'twist_timeout': 0.0}


def control_settings(**values):
    """Return the ControlSettings of the controller's default parameters changed by values."""
    merged = {**{spec.name: spec.default for spec in parameters.CONTROLLER}, **values}
    return control_law.ControlSettings(**{name: merged[name] for name in (
        'gains', 'max_angular_velocity', 'error_deadband', 'pi_hysteresis', 'command_frame',
        'desired_twist_frame')})


def ms(milliseconds):
    """Return a time given in whole milliseconds in ns, without rounding."""
    return milliseconds * 1_000_000


def stamp_of(ns):
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def stamped_msg(msg_type, frame_id, stamp=None):
    msg = msg_type()
    msg.header.frame_id, msg.header.stamp = frame_id, stamp or Time()
    return msg


def pose_msg(q, frame_id='world', position=ZERO, stamp=None):
    """Return a PoseStamped with orientation q = (x, y, z, w)."""
    msg = stamped_msg(PoseStamped, frame_id, stamp)
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(c) for c in position)
    o.x, o.y, o.z, o.w = (float(c) for c in q)
    return msg


def odometry_msg(q, frame_id='world', child_frame_id='chassis', position=ZERO, stamp=None):
    """Return a nav_msgs/Odometry with pose.pose.orientation q = (x, y, z, w)."""
    msg = stamped_msg(Odometry, frame_id, stamp)
    msg.child_frame_id = child_frame_id
    msg.pose.pose = pose_msg(q, position=position).pose
    return msg


def imu_msg(q, frame_id='imu_link', orientation_known=True, stamp=None):
    """Return a sensor_msgs/Imu with orientation q; REP-145's -1 flag when not known."""
    msg = stamped_msg(Imu, frame_id, stamp)
    msg.orientation = pose_msg(q).pose.orientation
    if not orientation_known:
        msg.orientation_covariance[0] = -1.0
    return msg


# actual_pose_type: (message type, function of (q, **fields) that makes one).
ACTUAL_MESSAGES = {'pose_stamped': (PoseStamped, pose_msg), 'odometry': (Odometry, odometry_msg),
                   'imu': (Imu, imu_msg)}


def twist_msg(angular, frame_id='world', linear=ZERO, stamp=None):
    msg = stamped_msg(TwistStamped, frame_id, stamp)
    a, v = msg.twist.angular, msg.twist.linear
    a.x, a.y, a.z = (float(c) for c in angular)
    v.x, v.y, v.z = (float(c) for c in linear)
    return msg


def angular(msg):
    a = (msg.twist if isinstance(msg, TwistStamped) else msg).angular
    return (a.x, a.y, a.z)


def linear(msg):
    v = (msg.twist if isinstance(msg, TwistStamped) else msg).linear
    return (v.x, v.y, v.z)


def key_values(status):
    return {kv.key: kv.value for kv in status.values}


def parameter_msg(name, value):
    """Return the rcl_interfaces/Parameter of a value; an empty list is a double array."""
    if isinstance(value, list) and not value:
        return Parameter(name, Parameter.Type.DOUBLE_ARRAY, []).to_parameter_msg()
    return Parameter(name, value=value).to_parameter_msg()


def setup_keywords():
    call = next(node for node in ast.walk(ast.parse((ROOT / 'setup.py').read_text()))
                if isinstance(node, ast.Call) and getattr(node.func, 'id', '') == 'setup')
    return {keyword.arg: keyword.value for keyword in call.keywords}


def console_scripts():
    scripts = ast.literal_eval(setup_keywords()['entry_points'])['console_scripts']
    return [script.split('=')[0].strip() for script in scripts]


def write_parameters(path, values):
    """Write a parameter file for /** with the given values; return its path."""
    path = Path(path)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
    return path


def call_service(spin_until, client, request, feed=None, repeat=False):
    """Call a service once it is there, waiting with spin_until(condition, timeout, feed)."""
    # repeat: a first reply can be lost before the reply writer matched; only for a request
    # that changes nothing when repeated.
    assert spin_until(client.service_is_ready, WAIT, feed), f'no service {client.srv_name}'
    deadline = time.monotonic() + WAIT
    while True:
        future = client.call_async(request)
        if spin_until(future.done, FIRST_ANSWER_WAIT if repeat else WAIT, feed):
            return future.result()
        client.remove_pending_request(future)
        assert repeat and time.monotonic() < deadline, f'no answer from {client.srv_name}'


class ProbeNode:
    """A test's node on a Context of its own, with its executor: what every probe shares."""

    def __init__(self, context, name, namespace='/', start_parameter_services=False):
        self.context = context
        self.node = Node(name, namespace=namespace, context=context,
                         start_parameter_services=start_parameter_services)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout=WAIT, feed=None, feed_period=FEED_PERIOD,
                   check=None):
        """Spin the node until condition() holds (see spin_until); return condition()."""
        return spin_until([self.executor], condition, timeout, feed, feed_period, check)

    def call(self, client, request, feed=None, repeat=False):
        return call_service(self.spin_until, client, request, feed, repeat)

    def destroy(self):
        self.executor.shutdown()
        self.node.destroy_node()


class Probe(ProbeNode):
    """The other side of a controller's interface: its inputs, /clock, outputs and parameters."""

    def __init__(self, context, namespace='', stamped=False, actual_pose_type='pose_stamped',
                 actual_reliability=ReliabilityPolicy.BEST_EFFORT, controller=NODE_NAME,
                 name='controller_test_probe'):
        super().__init__(context, name, namespace or '/')
        node = self.node
        self.controller = f"{namespace.rstrip('/')}/{controller}"
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        actual_type, self.actual_msg = ACTUAL_MESSAGES[actual_pose_type]
        self.publishers = {
            'actual_pose': node.create_publisher(
                actual_type, 'actual_pose', QoSProfile(depth=1, reliability=actual_reliability)),
            'desired_pose': node.create_publisher(PoseStamped, 'desired_pose', reliable),
            'desired_twist': node.create_publisher(TwistStamped, 'desired_twist', reliable)}
        self.actual_pub = self.publishers['actual_pose']
        self.desired_pub = self.publishers['desired_pose']
        self.clock_pub = node.create_publisher(Clock, '/clock', 10)
        self.commands, self.errors, self.diagnostics = [], [], []
        # Deep queues: nothing is lost while the test is busy elsewhere.
        self._outputs = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.command_sub = None
        self.subscribe_commands(stamped)
        self.error_sub = node.create_subscription(
            Vector3Stamped, f'{self.controller}/error', self.errors.append, self._outputs)
        self.diagnostics_sub = node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diagnostics, self._outputs)
        self.set_client = node.create_client(SetParameters, f'{self.controller}/set_parameters')
        self.get_client = node.create_client(GetParameters, f'{self.controller}/get_parameters')

    def subscribe_commands(self, stamped):
        """Subscribe to cmd_vel as TwistStamped or Twist, replacing the subscription."""
        if self.command_sub is not None:
            self.node.destroy_subscription(self.command_sub)
        self.command_sub = self.node.create_subscription(
            TwistStamped if stamped else Twist, 'cmd_vel', self.commands.append, self._outputs)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.hardware_id == self.controller:
                self.diagnostics.append((stamp_ns(msg.header.stamp), status))

    def connected(self):
        """Return whether every topic and service of the controller is matched from here."""
        return (all(pub.get_subscription_count() >= 1 for pub in self.publishers.values())
                and all(sub.get_publisher_count() >= 1
                        for sub in (self.command_sub, self.error_sub, self.diagnostics_sub))
                and self.set_client.service_is_ready() and self.get_client.service_is_ready())

    def publish_clock(self, t_ns):
        self.clock_pub.publish(Clock(clock=stamp_of(t_ns)))


class Rig:
    """A controller node and a Probe on two Contexts, spun alternately, on the probe's /clock."""

    def __init__(self, node_context, probe_context, values=None, namespace='', stamped=None,
                 actual_reliability=ReliabilityPolicy.BEST_EFFORT,
                 node_class=OrientationController):
        """Create the node and the probe; wait for discovery once the endpoints exist."""
        self.values = dict(values or {})
        overrides = {**self.values, 'use_sim_time': True}.items()
        self.node = node_class(context=node_context, namespace=namespace or '/',
                               parameter_overrides=[Parameter(k, value=v) for k, v in overrides])
        self.controller = self.node.controller
        self.executor = make_executor(executor_name_for(self.node), node_context)
        self.executor.add_node(self.node)
        stamped = self.values.get('stamped_command', False) if stamped is None else stamped
        self.probe = Probe(probe_context, namespace, stamped,
                           self.values.get('actual_pose_type', 'pose_stamped'), actual_reliability)
        self.commands, self.errors = self.probe.commands, self.probe.errors
        if self.controller.endpoints.created:
            self.wait_connected()

    def destroy(self):
        self.probe.destroy()
        self.executor.shutdown()
        self.node.destroy_node()

    def spin_until(self, condition, timeout=WAIT, feed=None, feed_period=FEED_PERIOD):
        """Spin node and probe until condition() holds (see spin_until); return condition()."""
        return spin_until([self.executor, self.probe.executor], condition, timeout, feed,
                          feed_period)

    def wait_connected(self):
        """Wait until every topic between node and probe is matched on both sides."""
        endpoints = self.controller.endpoints

        def node_side():
            return (all(sub.get_publisher_count() >= 1 for sub in endpoints.inputs.values())
                    and all(pub.get_subscription_count() >= 1 for pub in (
                        endpoints.command_publisher, endpoints.error_publisher)))
        assert self.spin_until(lambda: self.probe.connected() and node_side()), \
            'node and probe did not discover each other'

    def now_ns(self):
        return self.node.get_clock().now().nanoseconds

    def set_clock(self, t_ns):
        """Publish /clock = t_ns until the node's clock reads it and its due timers have run."""
        t_ns = int(t_ns)

        def reached():
            return self.now_ns() == t_ns and all(
                timer.time_until_next_call() > 0 for timer in self.node.timers)
        assert self.spin_until(reached, feed=lambda: self.probe.publish_clock(t_ns),
                               feed_period=CLOCK_REPEAT), \
            f'the node clock reads {self.now_ns()} ns, not {t_ns}, or a timer is still due'

    def status_values(self):
        return key_values(self.controller.diagnostic_status())

    def counters(self):
        """Return the rejected/... counters and commands_published of diagnostics, as ints."""
        return {k: int(v) for k, v in self.status_values().items()
                if k.startswith('rejected/') or k == 'commands_published'}

    def state(self):
        return self.controller.core.state.value

    def diagnostics_at(self, t_ns):
        """Move the clock to t_ns, a whole second; return the /diagnostics status stamped so."""
        self.set_clock(t_ns)

        def found():
            return next((s for t, s in self.probe.diagnostics if t == t_ns), None)
        assert self.spin_until(lambda: found() is not None), f'no /diagnostics at {t_ns} ns'
        return found()

    def _accepted(self, topic):
        inputs = self.controller.core.inputs
        value = {'actual_pose': inputs.actual, 'desired_pose': inputs.desired,
                 'desired_twist': inputs.twist}[topic]
        return inputs.received[topic], value

    def send(self, topic, msg):
        """Publish msg on an input topic and spin until the node has accepted it."""
        received, value = self._accepted(topic)

        def accepted():
            # Each accepted message gives a new object, even of an equal value: on a clock
            # that stands still the receive time alone cannot tell.
            now_received, now_value = self._accepted(topic)
            return now_received != received or now_value is not value
        self.probe.publishers[topic].publish(msg)
        assert self.spin_until(accepted), f'{topic} not received'

    def send_desired(self, q, **fields):
        self.send('desired_pose', pose_msg(q, **fields))

    def send_twist(self, w, **fields):
        self.send('desired_twist', twist_msg(w, **fields))

    def send_actual(self, q, **fields):
        """Publish actual_pose to an event-driven node; return the one cmd_vel it caused."""
        commands, errors = len(self.commands), len(self.errors)
        published = self.controller.commands_published
        self.probe.actual_pub.publish(self.probe.actual_msg(q, **fields))
        assert self.spin_until(
            lambda: self.controller.commands_published > published
            and len(self.commands) > commands
            and (len(self.errors) > errors or self.controller.core.state.value != 'active')
        ), 'no command for actual_pose'
        assert self.controller.commands_published == published + 1
        assert len(self.commands) == commands + 1
        return self.commands[-1]

    def send_rejected(self, topic, msg, reason):
        """Publish a message the node must reject; assert that only its counter rises, by one."""
        before = self.counters()
        key = f'rejected/{topic}/{reason}'
        assert key in before, f'diagnostics have no {key}'
        self.probe.publishers[topic].publish(msg)
        assert self.spin_until(lambda: self.counters()[key] > before[key]), \
            f'{topic} message not counted as {reason}'
        assert self.counters() == {**before, key: before[key] + 1}

    def call(self, client, request):
        return call_service(self.spin_until, client, request, repeat=True)

    def set_parameters(self, **values):
        """Set parameters through the node's set_parameters service; return the results."""
        request = SetParameters.Request(
            parameters=[parameter_msg(k, v) for k, v in values.items()])
        return self.call(self.probe.set_client, request).results

    def assert_set(self, **values):
        """Set parameters through the service and assert that each was taken."""
        results = self.set_parameters(**values)
        assert [r.successful for r in results] == [True] * len(values), results
        self.values.update(values)

    def get_parameters(self, names):
        """Return {name: value} read through the get_parameters service, arrays as lists."""
        names = list(names)
        response = self.call(self.probe.get_client, GetParameters.Request(names=names))
        values = [parameter_value_to_python(value) for value in response.values]
        return {name: list(value) if isinstance(value, (list, tuple, np.ndarray)) else value
                for name, value in zip(names, values)}
