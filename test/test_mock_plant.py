"""
Node-level tests of the mock_plant node, written from its specification (issue 5).

The plant runs on one rclpy Context and a probe node on another, each with its own
executor; the test thread spins both in bounded loops. Every plant gets a namespace of its
own, so concurrent runs that share a ROS domain cannot feed it commands. Deadlines only
bound the waiting: no assertion depends on how fast anything runs. Orientations are
compared through their published header stamps, which are the node-clock times the state
was integrated to, so the zero-order hold can be checked to rounding. The simulated-time
tests drive the plant's clock with /clock messages of their own and wait for the pose
stamped with each time they set, so what they check does not depend on wall time.
scipy.spatial.transform.Rotation is the oracle.
"""

import math
import time
import uuid

from geometry_msgs.msg import Twist, TwistStamped
from helpers import FEED_PERIOD, stamp_ns, twist_msg, unit, write_parameters, yaml_parameters
from helpers import spin_until as spin_executors_until
from nav_msgs.msg import Odometry
import numpy as np
from orientation_controller import conversions, mock_plant_node
from orientation_controller.installation import config_path
from orientation_controller.mock_plant_node import integrate, MockPlant
import pytest
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger

CONFIG = config_path('mock_plant.yaml')
NAMES = [spec.name for spec in parameters.MOCK_PLANT]
READ_ONLY = {'rate', 'seed', 'stamped_command', 'actual_pose_type', 'executor'}

WAIT = 10.0
EXACT = 1e-9
HOLD_NS = 400_000_000
SECOND = 1_000_000_000
PERIOD_NS = 5_000_000  # of the default rate, 200 Hz

IDENTITY = (0.0, 0.0, 0.0, 1.0)
QUARTER_TURN_X = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))


def _orientation_msg(msg):
    """Return the geometry_msgs/Quaternion of a PoseStamped, Odometry or Imu."""
    if isinstance(msg, Odometry):
        return msg.pose.pose.orientation
    if isinstance(msg, Imu):
        return msg.orientation
    return msg.pose.orientation


def _quaternion_distance(actual, expected):
    """Return the distance of actual to the nearer of expected and -expected."""
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    return min(np.linalg.norm(actual - expected), np.linalg.norm(actual + expected))


def _relative_rotation_vector(q1, q2, frame):
    """Return the rotation vector of R2 R1^T (world) or R1^T R2 (body)."""
    r1, r2 = Rotation.from_quat(q1), Rotation.from_quat(q2)
    relative = r2 * r1.inv() if frame == 'world' else r1.inv() * r2
    return relative.as_rotvec()


def _zoh_error(pose1, pose2, w, frame):
    """Return |log(relative rotation) - w (t2 - t1)| of two (stamp_ns, q, frame_id) poses."""
    dt = (pose2[0] - pose1[0]) * 1e-9
    expected = np.asarray(w, dtype=float) * dt
    return float(np.linalg.norm(_relative_rotation_vector(pose1[1], pose2[1], frame) - expected))


def _parameter_values(node):
    """Return {name: value} of the plant's parameters, arrays as lists."""
    values = {name: node.get_parameter(name).value for name in NAMES}
    values['initial_orientation'] = list(values['initial_orientation'])
    return values


def _angle(q):
    """Return the rotation angle of a quaternion, in [0, pi]."""
    return float(Rotation.from_quat(q).magnitude())


def spin_until(rigs, condition, what, timeout=WAIT, feed=None, feed_period=FEED_PERIOD):
    """
    Spin the executors of the rigs in turn until condition() holds; fail after timeout.

    feed: as in helpers.spin_until.
    """
    executors = [e for rig in rigs for e in rig.executors]
    if not spin_executors_until(executors, condition, timeout, feed, feed_period):
        pytest.fail(f'timed out after {timeout} s waiting for {what}')


class Rig:
    """A MockPlant in a namespace of its own and a probe node, on separate contexts."""

    def __init__(self, plant_context, probe_context, parameters=None, namespace=None):
        """Create the plant, the probe and their executors; nothing is spun yet."""
        self.namespace = namespace or '/t' + uuid.uuid4().hex[:12]
        overrides = [Parameter(name, value=value) for name, value in (parameters or {}).items()]
        self.plant = MockPlant(
            context=plant_context, namespace=self.namespace, parameter_overrides=overrides)
        self.plant_executor = SingleThreadedExecutor(context=plant_context)
        self.plant_executor.add_node(self.plant)
        self.stamped = bool((parameters or {}).get('stamped_command', False))
        pose_type = (parameters or {}).get('actual_pose_type', conversions.POSE_STAMPED)
        self.probe = Node('probe', context=probe_context)
        self.probe_executor = SingleThreadedExecutor(context=probe_context)
        self.probe_executor.add_node(self.probe)
        self.executors = (self.plant_executor, self.probe_executor)
        self.fqn = self.plant.get_fully_qualified_name()
        prefix = self.namespace.rstrip('/')
        self.cmd_topic = f'{prefix}/cmd_vel'
        self.pose_topic = f'{prefix}/actual_pose'
        self.cmd_pub = self.probe.create_publisher(
            TwistStamped if self.stamped else Twist, self.cmd_topic, 10)
        self.poses = []
        self.messages = []
        self.pose_sub = self.probe.create_subscription(
            conversions.MESSAGE_TYPES[pose_type], self.pose_topic, self._on_pose,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        # rclpy's TimeSource subscribes to /clock best effort with depth 1.
        self.clock_pub = self.probe.create_publisher(
            Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.parameter_client = self.probe.create_client(
            SetParameters, f'{self.fqn}/set_parameters')
        self.get_parameter_client = self.probe.create_client(
            GetParameters, f'{self.fqn}/get_parameters')
        self.reset_client = self.probe.create_client(Trigger, f'{self.fqn}/reset')

    def _on_pose(self, msg):
        o = _orientation_msg(msg)
        self.poses.append((stamp_ns(msg.header.stamp), (o.x, o.y, o.z, o.w), msg.header.frame_id))
        self.messages.append(msg)

    def destroy(self):
        """Destroy the nodes and shut the executors down."""
        self.plant_executor.shutdown()
        self.probe_executor.shutdown()
        self.probe.destroy_node()
        self.plant.destroy_node()

    def spin_until(self, condition, what, timeout=WAIT, feed=None, feed_period=FEED_PERIOD):
        """Spin plant and probe alternately until condition() holds; fail after timeout."""
        spin_until([self], condition, what, timeout, feed, feed_period)

    def spin_for(self, seconds, feed=None):
        """Spin plant and probe alternately for the given time, calling feed at every turn."""
        spin_executors_until(self.executors, lambda: False, seconds, feed, 0.0)

    def connected(self):
        """Return whether cmd_vel and actual_pose have matched and a pose has arrived."""
        return (self.cmd_pub.get_subscription_count() >= 1
                and self.plant.count_publishers(self.cmd_topic) >= 1
                and self.pose_sub.get_publisher_count() >= 1
                and bool(self.poses))

    def connect(self):
        """Wait until connected; return the rig."""
        self.spin_until(self.connected, 'cmd_vel and actual_pose to connect')
        return self

    def send(self, angular, linear=(0.0, 0.0, 0.0)):
        """Publish one command with the given angular and linear parts."""
        msg = twist_msg(angular, linear=linear, stamp=self.probe.get_clock().now().to_msg())
        self.cmd_pub.publish(msg if self.stamped else msg.twist)

    def plant_now(self):
        """Return the plant's clock, in nanoseconds."""
        return self.plant.get_clock().now().nanoseconds

    def poses_after(self, t_ns):
        """Return the received poses stamped strictly after t_ns."""
        return [pose for pose in self.poses if pose[0] > t_ns]

    def wait_for_poses_after(self, t_ns, count, what):
        """Wait until count poses stamped after t_ns have arrived; return them."""
        self.spin_until(lambda: len(self.poses_after(t_ns)) >= count, what)
        return self.poses_after(t_ns)

    def wait_for_motion(self, reference):
        """Wait for the first pose whose orientation differs from reference; return it."""
        def moved():
            return [pose for pose in self.poses if pose[1] != reference]

        self.spin_until(moved, 'the orientation to change')
        return moved()[0]

    def hold_window(self, start, duration_ns=HOLD_NS, count=10):
        """Wait until poses span duration_ns after start; return start and the later ones."""
        self.spin_until(
            lambda: (len(self.poses_after(start[0])) >= count
                     and self.poses[-1][0] >= start[0] + duration_ns),
            'poses spanning the hold')
        return [start] + self.poses_after(start[0])

    def call(self, client, request, what):
        """Call a service of the plant from the probe and return the response."""
        self.spin_until(client.service_is_ready, f'the {what} service')
        future = client.call_async(request)
        self.spin_until(future.done, f'the {what} response')
        return future.result()

    def set_parameter(self, name, value):
        """Set one plant parameter through its set_parameters service; return the result."""
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self.call(self.parameter_client, request, 'set_parameters').results[0]

    def get_parameter(self, name):
        """Return the rcl_interfaces/ParameterValue of a plant parameter, by its service."""
        request = GetParameters.Request(names=[name])
        return self.call(self.get_parameter_client, request, 'get_parameters').values[0]

    def set_clock(self, t_ns):
        """Publish t_ns on /clock until the plant's clock reads it (use_sim_time)."""
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(t_ns, SECOND)
        # Published at every turn until the plant has it.
        self.spin_until(lambda: self.plant_now() == t_ns, f'the plant clock to read {t_ns} ns',
                        feed=lambda: self.clock_pub.publish(msg), feed_period=0.0)

    def pose_at(self, t_ns):
        """Set the clock to t_ns and return the pose stamped t_ns (the tick it causes)."""
        self.set_clock(t_ns)
        self.spin_until(lambda: self.poses and self.poses[-1][0] == t_ns,
                        f'the pose stamped {t_ns} ns')
        return self.poses[-1]

    def start_clock(self, t_ns):
        """
        Connect on simulated time and return the pose stamped t_ns.

        The clock steps one period at a time from 0 until a pose arrives, which shows that
        the plant's writer has matched the probe's reader, then jumps to t_ns.
        """
        self.spin_until(
            lambda: (self.cmd_pub.get_subscription_count() >= 1
                     and self.plant.count_publishers(self.cmd_topic) >= 1
                     and self.clock_pub.get_subscription_count() >= 1
                     and self.pose_sub.get_publisher_count() >= 1),
            'cmd_vel, /clock and actual_pose to connect')
        deadline = time.monotonic() + WAIT
        step = 0
        while not self.poses:
            if time.monotonic() > deadline:
                pytest.fail(f'no pose within {WAIT} s of simulated-time steps')
            step += 1
            self.set_clock(step * PERIOD_NS)
            spin_executors_until(self.executors, lambda: bool(self.poses), 0.02)
        return self.pose_at(t_ns)

    def send_and_wait_until_held(self, angular):
        """Send a command and wait until the plant holds it (its state would move)."""
        q = self.plant.orientation_at(self.plant_now())
        self.send(angular)
        self.spin_until(lambda: self.plant.orientation_at(self.plant_now() + SECOND) != q,
                        'the plant to hold the command')

    def reset(self):
        """Call ~/reset and return the response."""
        return self.call(self.reset_client, Trigger.Request(), 'reset')


@pytest.fixture
def contexts(make_context):
    """Return a plant context and a probe context (shut down after the test)."""
    return make_context(), make_context()


@pytest.fixture
def make_rig(contexts):
    """Return a factory of Rigs on the test's contexts; they are destroyed afterwards."""
    rigs = []

    def make(parameters=None, namespace=None):
        rig = Rig(*contexts, parameters=parameters, namespace=namespace)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.destroy()


def _random_cases(count, seed):
    """Return (q, w, dt) cases: random unit and non-unit q, rotations up to about 3 rad."""
    rng = np.random.default_rng(seed)
    cases = [(IDENTITY, (0.0, 0.0, 0.0), 0.1), (QUARTER_TURN_X, (0.0, 0.0, 1e-7), 1e-3)]
    for _ in range(count):
        q = rng.standard_normal(4) * rng.uniform(0.5, 2.0)
        w = rng.standard_normal(3) * rng.choice([1e-6, 1e-2, 1.0, 3.0])
        dt = rng.uniform(0.0, 1.0)
        cases.append((tuple(q), tuple(w), dt))
    return cases


@pytest.mark.parametrize('frame', ['world', 'body'])
def test_integrate_matches_scipy_composition_of_exponential(frame):
    """World integration is exp(S(w dt)) R and body R exp(S(w dt)), as in scipy, to 1e-14."""
    for q, w, dt in _random_cases(200, seed=5):
        step = Rotation.from_rotvec(np.asarray(w) * dt)
        r = Rotation.from_quat(q)
        expected = (step * r if frame == 'world' else r * step).as_quat()
        actual = integrate(q, w, dt, frame)
        assert _quaternion_distance(actual, expected) <= 1e-14, (q, w, dt)
        assert abs(np.linalg.norm(actual) - 1.0) <= 1e-15, (q, w, dt)


@pytest.mark.parametrize('frame', ['world', 'body'])
def test_integrate_many_small_steps_equal_one_step_for_constant_w(frame):
    """Integrating a constant w in 1000 steps gives the single step of the whole time."""
    rng = np.random.default_rng(11)
    for _ in range(5):
        q = tuple(unit(rng.standard_normal(4)))
        w = tuple(rng.standard_normal(3))
        total = rng.uniform(0.1, 1.0)
        stepped = q
        for _ in range(1000):
            stepped = integrate(stepped, w, total / 1000, frame)
        assert _quaternion_distance(stepped, integrate(q, w, total, frame)) <= 1e-12


def test_actual_pose_is_best_effort_and_carries_frame_id(make_rig):
    """actual_pose is a best-effort PoseStamped stamped in order with header.frame_id set."""
    rig = make_rig({'frame_id': 'plant_frame'}).connect()
    poses = rig.wait_for_poses_after(rig.poses[0][0], 10, 'poses')
    infos = rig.probe.get_publishers_info_by_topic(rig.pose_topic)
    assert [info.topic_type for info in infos] == ['geometry_msgs/msg/PoseStamped']
    assert infos[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert {pose[2] for pose in rig.poses} == {'plant_frame'}
    stamps = [pose[0] for pose in poses]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert all(q == IDENTITY for _, q, _ in rig.poses)


def test_default_rate_is_200_hz(make_rig):
    """The rate parameter defaults to 200 Hz."""
    assert make_rig().plant.get_parameter('rate').value == 200.0


@pytest.mark.parametrize('frame, initial, w', [
    ('world', IDENTITY, (0.0, 0.0, 0.5)),
    ('world', QUARTER_TURN_X, (0.3, -0.2, 0.4)),
    ('body', QUARTER_TURN_X, (0.3, -0.2, 0.4)),
])
def test_held_command_rotates_by_exp_of_w_times_stamp_difference(make_rig, frame, initial, w):
    """
    Between two poses of a held command the rotation is exp(S(w (t2 - t1))), to 1e-9 rad.

    World: R2 R1^T; body: R1^T R2. With a non-trivial start the other frame's relation
    must fail, so the test tells the frames apart.
    """
    rig = make_rig({'command_frame': frame, 'command_timeout': 0.0,
                    'initial_orientation': list(initial)}).connect()
    rig.send(w)
    window = rig.hold_window(rig.wait_for_motion(rig.poses[0][1]))
    for pose1, pose2 in zip(window, window[1:]):
        assert _zoh_error(pose1, pose2, w, frame) <= EXACT
    assert _zoh_error(window[0], window[-1], w, frame) <= EXACT
    if initial != IDENTITY:
        other = 'body' if frame == 'world' else 'world'
        assert _zoh_error(window[0], window[-1], w, other) > 1e-3


def test_stamped_command_follows_twist_stamped(make_rig):
    """With stamped_command true the plant integrates TwistStamped commands exactly."""
    w = (0.0, 0.4, 0.0)
    rig = make_rig({'stamped_command': True, 'command_timeout': 0.0}).connect()
    rig.send(w)
    window = rig.hold_window(rig.wait_for_motion(rig.poses[0][1]))
    assert _zoh_error(window[0], window[-1], w, 'world') <= EXACT
    assert _angle(window[-1][1]) > 0.0


def test_command_timeout_stops_body_after_exactly_the_timeout(make_rig):
    """
    One command held past command_timeout rotates by |w| timeout, then stops.

    The command is received at t_c before the first moved pose t_m; every pose stamped after
    t_m + timeout is past the expiry.
    """
    rig = make_rig({'command_timeout': 0.2}).connect()
    rig.send((0.0, 0.0, 0.5))
    moved = rig.wait_for_motion(IDENTITY)
    expired = rig.wait_for_poses_after(moved[0] + 200_000_000, 20, 'poses after the expiry')
    assert {q for _, q, _ in expired} == {expired[0][1]}
    rotation_vector = Rotation.from_quat(expired[0][1]).as_rotvec()
    assert np.linalg.norm(rotation_vector - (0.0, 0.0, 0.1)) <= EXACT


def test_max_angular_velocity_limits_the_norm_and_keeps_the_direction(make_rig):
    """A command of norm 10 under a limit of 1 rad/s rotates at 1 rad/s about its axis."""
    rig = make_rig({'max_angular_velocity': 1.0, 'command_timeout': 0.0}).connect()
    rig.send((6.0, 0.0, 8.0))
    window = rig.hold_window(rig.wait_for_motion(IDENTITY))
    for pose1, pose2 in zip(window, window[1:]):
        assert _zoh_error(pose1, pose2, (0.6, 0.0, 0.8), 'world') <= EXACT
    assert _zoh_error(window[0], window[-1], (0.6, 0.0, 0.8), 'world') <= EXACT


def test_zero_max_angular_velocity_means_no_limit(make_rig):
    """With max_angular_velocity 0 a command of norm 10 rotates at 10 rad/s."""
    w = (6.0, 0.0, 8.0)
    rig = make_rig({'max_angular_velocity': 0.0, 'command_timeout': 0.0}).connect()
    rig.send(w)
    window = rig.hold_window(rig.wait_for_motion(IDENTITY), duration_ns=100_000_000)
    for pose1, pose2 in zip(window, window[1:]):
        if pose2[0] - pose1[0] < 200_000_000:
            assert _zoh_error(pose1, pose2, w, 'world') <= EXACT


NON_FINITE_COMMANDS = [
    (part, index, value)
    for part in ('linear', 'angular') for index in range(3)
    for value in (math.nan, math.inf, -math.inf)]


def test_non_finite_commands_are_rejected_and_leave_the_state_unchanged(make_rig):
    """
    A command with NaN or inf in any field changes neither the orientation nor the motion.

    Each rejected command would otherwise spin the body about z; a valid command about x
    sent after them (same publisher, reliable, in order) proves they were all processed,
    and the orientation must then be a pure rotation about x from the initial one.
    """
    rig = make_rig({'command_timeout': 0.0}).connect()
    for part, index, value in NON_FINITE_COMMANDS:
        fields = {'linear': [0.0, 0.0, 0.0], 'angular': [0.0, 0.0, 1.0]}
        fields[part][index] = value
        rig.send(fields['angular'], fields['linear'])
        rig.spin_for(0.02)
    rig.spin_for(0.1)
    assert all(q == IDENTITY for _, q, _ in rig.poses)
    rig.send((0.3, 0.0, 0.0))
    window = rig.hold_window(rig.wait_for_motion(IDENTITY), duration_ns=100_000_000)
    assert all(np.all(np.isfinite(q)) for _, q, _ in rig.poses)
    for _, q, _ in window:
        rotation_vector = Rotation.from_quat(q).as_rotvec()
        assert rotation_vector[0] > 0.0
        assert np.linalg.norm(rotation_vector[1:]) <= 1e-12


def test_reset_service_restores_initial_orientation(make_rig):
    """After rotating, ~/reset makes the next pose the normalised initial_orientation, at rest."""
    initial = [0.0, 0.0, 2.0, 2.0]
    rig = make_rig({'initial_orientation': initial, 'command_timeout': 0.0}).connect()
    rig.send((0.4, 0.0, 0.0))
    rig.hold_window(rig.wait_for_motion(rig.poses[0][1]), duration_ns=200_000_000)
    assert _quaternion_distance(rig.poses[-1][1], unit(initial)) > 0.02
    response = rig.reset()
    after = rig.plant_now()
    assert response.success
    later = rig.wait_for_poses_after(after, 20, 'poses after the reset')
    assert np.max(np.abs(np.asarray(later[0][1]) - unit(initial))) <= 1e-12
    assert {q for _, q, _ in later} == {later[0][1]}


def test_reset_service_is_advertised_at_mock_plant_reset(make_rig):
    """In the root namespace the reset service is /mock_plant/reset, a std_srvs/Trigger."""
    rig = make_rig(namespace='/')

    def advertised():
        return dict(rig.probe.get_service_names_and_types()).get('/mock_plant/reset')

    rig.spin_until(advertised, '/mock_plant/reset in the graph')
    assert advertised() == ['std_srvs/srv/Trigger']
    assert rig.reset().success


def test_parameters_have_descriptions_and_ranges(make_rig):
    """Every parameter has a description, doubles and seed a range, and the right read_only."""
    plant = make_rig().plant
    assert sorted(NAMES) == sorted([
        'initial_orientation', 'rate', 'command_frame', 'command_timeout',
        'max_angular_velocity', 'orientation_noise', 'seed', 'actual_pose_type', 'frame_id',
        'child_frame_id', 'stamped_command', 'executor'])
    for descriptor in plant.describe_parameters(NAMES):
        name = descriptor.name
        assert descriptor.description.strip(), name
        assert descriptor.read_only == (name in READ_ONLY), name
        if descriptor.type == ParameterType.PARAMETER_DOUBLE:
            ranges = descriptor.floating_point_range
            assert len(ranges) == 1 and ranges[0].from_value < ranges[0].to_value, name
        if descriptor.type == ParameterType.PARAMETER_INTEGER:
            ranges = descriptor.integer_range
            assert len(ranges) == 1 and ranges[0].from_value < ranges[0].to_value, name
    types = {d.name: d.type for d in plant.describe_parameters(NAMES)}
    assert types['initial_orientation'] == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert {name for name, t in types.items() if t == ParameterType.PARAMETER_DOUBLE} == {
        'rate', 'command_timeout', 'max_angular_velocity', 'orientation_noise'}


@pytest.mark.parametrize('name, value', [
    ('command_frame', 'sideways'),
    ('command_timeout', -1.0),
    ('command_timeout', math.nan),
    ('rate', math.nan),
    ('rate', 0.0),
    ('max_angular_velocity', math.inf),
    ('orientation_noise', -0.1),
    ('initial_orientation', [0.0, 0.0, 0.0, 0.0]),
    ('initial_orientation', [math.nan, 0.0, 0.0, 1.0]),
    ('initial_orientation', [0.0, 0.0, 1.0]),
    ('actual_pose_type', 'pose'),
])
def test_bad_startup_value_makes_construction_raise(contexts, name, value):
    """A bad start-up parameter value makes MockPlant() raise instead of starting."""
    with pytest.raises((ValueError, ParameterException)):
        MockPlant(context=contexts[0], namespace='/t' + uuid.uuid4().hex[:12],
                  parameter_overrides=[Parameter(name, value=value)])


def test_invalid_live_changes_are_refused_with_a_reason(make_rig):
    """Unknown command_frame, NaN, a negative timeout or a zero quaternion are refused."""
    rig = make_rig()
    refused = [
        ('command_frame', 'sideways'),
        ('command_timeout', -1.0),
        ('command_timeout', math.nan),
        ('max_angular_velocity', math.nan),
        ('orientation_noise', math.nan),
        ('initial_orientation', [0.0, 0.0, 0.0, 0.0]),
        ('initial_orientation', [0.0, math.inf, 0.0, 1.0]),
    ]
    before = _parameter_values(rig.plant)
    for name, value in refused:
        result = rig.set_parameter(name, value)
        assert not result.successful, (name, value)
        assert result.reason, (name, value)
    assert _parameter_values(rig.plant) == before


@pytest.mark.parametrize('name, value', [
    ('rate', 100.0), ('seed', 3), ('stamped_command', True), ('actual_pose_type', 'imu')])
def test_read_only_parameters_refuse_a_live_change(make_rig, name, value):
    """rate, seed, stamped_command and actual_pose_type cannot change on a running plant."""
    rig = make_rig()
    before = rig.plant.get_parameter(name).value
    result = rig.set_parameter(name, value)
    assert not result.successful
    assert result.reason
    assert rig.plant.get_parameter(name).value == before


def test_live_command_frame_change_applies_to_the_held_command(make_rig):
    """Switching command_frame from world to body makes the held w act on the right."""
    w = (0.0, 0.0, 0.5)
    rig = make_rig({'initial_orientation': list(QUARTER_TURN_X), 'command_frame': 'world',
                    'command_timeout': 0.0}).connect()
    rig.send(w)
    window = rig.hold_window(rig.wait_for_motion(rig.poses[0][1]), duration_ns=200_000_000)
    assert _zoh_error(window[0], window[-1], w, 'world') <= EXACT
    assert rig.set_parameter('command_frame', 'body').successful
    after = rig.plant_now()
    later = rig.hold_window(rig.wait_for_poses_after(after, 1, 'a pose')[0])
    assert _zoh_error(later[0], later[-1], w, 'body') <= EXACT
    assert _zoh_error(later[0], later[-1], w, 'world') > 1e-3


def test_live_command_timeout_change_stops_the_held_command(make_rig):
    """
    With command_timeout 0 a command is held indefinitely; a live timeout then stops it.

    The hold lasts longer than the default 0.5 s timeout before the change.
    """
    w = (0.0, 0.0, 0.5)
    rig = make_rig({'command_timeout': 0.0}).connect()
    rig.send(w)
    window = rig.hold_window(rig.wait_for_motion(IDENTITY), duration_ns=700_000_000)
    assert _zoh_error(window[-2], window[-1], w, 'world') <= EXACT
    assert window[-2][1] != window[-1][1]
    assert rig.set_parameter('command_timeout', 0.1).successful
    later = rig.wait_for_poses_after(rig.plant_now(), 20, 'poses after the change')
    assert {q for _, q, _ in later} == {later[0][1]}


def test_live_max_angular_velocity_change_limits_the_held_command(make_rig):
    """Lowering max_angular_velocity limits the body's rate under the command it holds."""
    rig = make_rig({'command_timeout': 0.0}).connect()
    rig.send((0.0, 0.0, 2.0))
    rig.hold_window(rig.wait_for_motion(IDENTITY), duration_ns=50_000_000)
    assert rig.set_parameter('max_angular_velocity', 0.5).successful
    after = rig.plant_now()
    later = rig.hold_window(rig.wait_for_poses_after(after, 1, 'a pose')[0])
    assert _zoh_error(later[0], later[-1], (0.0, 0.0, 0.5), 'world') <= EXACT


def test_live_max_angular_velocity_change_limits_later_commands(make_rig):
    """After max_angular_velocity is set live, a new command of norm 2 turns at 0.5 rad/s."""
    rig = make_rig({'command_timeout': 0.0}).connect()
    assert rig.set_parameter('max_angular_velocity', 0.5).successful
    rig.send((0.0, 2.0, 0.0))
    window = rig.hold_window(rig.wait_for_motion(IDENTITY))
    assert _zoh_error(window[0], window[-1], (0.0, 0.5, 0.0), 'world') <= EXACT


def test_orientation_noise_scatters_published_poses_but_not_the_state(make_rig):
    """
    With noise 0.01 rad per component the poses scatter with an RMS angle of 0.01 sqrt(3).

    The true orientation, orientation_at(now), stays exactly the initial one at rest.
    """
    initial = unit([0.1, 0.2, 0.3, 0.9])
    rig = make_rig({'orientation_noise': 0.01, 'initial_orientation': list(initial)}).connect()
    poses = rig.wait_for_poses_after(rig.poses[0][0], 200, 'noisy poses')
    truth = Rotation.from_quat(initial)
    errors = np.array([(Rotation.from_quat(q) * truth.inv()).as_rotvec() for _, q, _ in poses])
    rms = math.sqrt(np.mean(np.sum(errors ** 2, axis=1)))
    # Each pose's |e|^2 / sigma^2 is chi-square with 3 degrees of freedom, so with N >= 200
    # poses N rms^2 / sigma^2 is chi-square with 3 N: its relative spread is sqrt(2 / (3 N)),
    # 2.9 % in the rms, and +-15 % is 5 of those (a false failure about once in 5e6 runs).
    # A plant that applied sigma / sqrt(3) per component (rms sigma, -42 %) or sigma sqrt(2)
    # (+41 %) falls far outside.
    expected = 0.01 * math.sqrt(3.0)
    assert 0.85 * expected < rms < 1.15 * expected, (rms, expected, len(poses))
    assert np.linalg.norm(np.mean(errors, axis=0)) < 0.005
    assert len({q for _, q, _ in poses}) == len(poses)
    state = rig.plant.orientation_at(rig.plant_now())
    assert np.max(np.abs(np.asarray(state) - initial)) <= 1e-15


def test_live_orientation_noise_change_applies(make_rig):
    """Setting orientation_noise live starts the scatter; setting it back to 0 ends it."""
    rig = make_rig().connect()
    assert rig.set_parameter('orientation_noise', 0.01).successful
    noisy = rig.wait_for_poses_after(rig.plant_now(), 20, 'noisy poses')
    assert len({q for _, q, _ in noisy}) == len(noisy)
    assert all(0.0 < _angle(q) < 0.2 for _, q, _ in noisy)
    assert rig.set_parameter('orientation_noise', 0.0).successful
    quiet = rig.wait_for_poses_after(rig.plant_now(), 20, 'quiet poses')
    assert all(q == IDENTITY for _, q, _ in quiet)


def test_same_seed_gives_the_same_noise_sequence(make_rig):
    """
    Two plants with seed 7 publish the same noisy sequence; a plant with seed 8 does not.

    The plants start together and tick at the same rate; best effort may drop samples, so
    the poses common to both seed-7 plants must come in the same order, and be many.
    """
    noise = {'orientation_noise': 0.01}
    rigs = [make_rig({**noise, 'seed': seed}) for seed in (7, 7, 8)]
    spin_until(rigs, lambda: all(len(rig.poses) >= 100 for rig in rigs), '100 poses each')
    a, b, c = ([q for _, q, _ in rig.poses] for rig in rigs)
    common_a = [q for q in a if q in frozenset(b)]
    common_b = [q for q in b if q in frozenset(a)]
    assert len(common_a) >= 20
    assert common_a == common_b
    assert not set(a) & set(c)


def test_command_frame_defaults_to_body(make_rig):
    """
    By default a cmd_vel is read in the body frame, as ROS reads one: R <- R exp(S(w dt)).

    From a quarter turn about x the world-frame relation must fail, so the test tells the
    frames apart.
    """
    w = (0.3, -0.2, 0.4)
    rig = make_rig({'command_timeout': 0.0,
                    'initial_orientation': list(QUARTER_TURN_X)}).connect()
    assert rig.plant.get_parameter('command_frame').value == 'body'
    rig.send(w)
    window = rig.hold_window(rig.wait_for_motion(rig.poses[0][1]), duration_ns=200_000_000)
    assert _zoh_error(window[0], window[-1], w, 'body') <= EXACT
    assert _zoh_error(window[0], window[-1], w, 'world') > 1e-3


POSE_TYPE_NAMES = {
    'pose_stamped': 'geometry_msgs/msg/PoseStamped',
    'odometry': 'nav_msgs/msg/Odometry',
    'imu': 'sensor_msgs/msg/Imu',
}


@pytest.mark.parametrize('pose_type', conversions.ORIENTATION_TYPES)
def test_actual_pose_type_selects_the_message_and_its_frames(make_rig, pose_type):
    """
    Each actual_pose_type is published best effort, with the frame ids it names.

    PoseStamped and Odometry: header.frame_id = frame_id, and Odometry's child_frame_id the
    body frame; Imu (REP-145): header.frame_id = the body frame, orientation covariance
    known (all 0), no linear acceleration (covariance[0] = -1).
    """
    rig = make_rig({'actual_pose_type': pose_type, 'frame_id': 'plant_frame',
                    'child_frame_id': 'plant_body'}).connect()
    rig.wait_for_poses_after(rig.poses[0][0], 5, 'poses')
    infos = rig.probe.get_publishers_info_by_topic(rig.pose_topic)
    assert [info.topic_type for info in infos] == [POSE_TYPE_NAMES[pose_type]]
    assert infos[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert all(q == IDENTITY for _, q, _ in rig.poses)
    headers = {frame for _, _, frame in rig.poses}
    if pose_type == 'imu':
        assert headers == {'plant_body'}
        for msg in rig.messages:
            assert list(msg.orientation_covariance) == [0.0] * 9
            assert msg.linear_acceleration_covariance[0] == -1.0
    else:
        assert headers == {'plant_frame'}
    if pose_type == 'odometry':
        assert {msg.child_frame_id for msg in rig.messages} == {'plant_body'}


def _angular_velocity(msg):
    """Return the angular velocity (x, y, z) of an Odometry or Imu message."""
    v = msg.twist.twist.angular if isinstance(msg, Odometry) else msg.angular_velocity
    return (v.x, v.y, v.z)


@pytest.mark.parametrize('frame', ['body', 'world'])
@pytest.mark.parametrize('pose_type', conversions.ORIENTATION_TYPES)
def test_every_pose_type_publishes_the_state_and_the_body_angular_velocity(
        make_rig, pose_type, frame):
    """
    Every actual_pose_type carries the orientation exactly: exp(S(w (t2 - t1))), to 1e-9.

    Odometry and Imu carry the angular velocity being applied in the body frame: w for a
    body-frame command, R^T w for a world-frame one, and 0 before the first command.
    """
    w = (0.3, -0.2, 0.4)
    rig = make_rig({'actual_pose_type': pose_type, 'command_frame': frame,
                    'command_timeout': 0.0,
                    'initial_orientation': list(QUARTER_TURN_X)}).connect()
    rig.send(w)
    window = rig.hold_window(rig.wait_for_motion(rig.poses[0][1]), duration_ns=200_000_000)
    for pose1, pose2 in zip(window, window[1:]):
        assert _zoh_error(pose1, pose2, w, frame) <= EXACT
    other = 'body' if frame == 'world' else 'world'
    assert _zoh_error(window[0], window[-1], w, other) > 1e-3
    if pose_type == 'pose_stamped':
        return
    assert _angular_velocity(rig.messages[0]) == (0.0, 0.0, 0.0)
    held = [msg for msg, pose in zip(rig.messages, rig.poses) if pose[0] >= window[0][0]]
    for msg, (_, q, _) in zip(held, window):
        expected = w if frame == 'body' else Rotation.from_quat(q).inv().apply(w)
        assert np.max(np.abs(np.subtract(_angular_velocity(msg), expected))) <= 1e-12


def test_odometry_angular_velocity_is_the_limited_command_until_it_expires(make_rig):
    """Odometry reports w limited to max_angular_velocity, and 0 once the command expired."""
    rig = make_rig({'actual_pose_type': 'odometry', 'command_timeout': 0.1,
                    'max_angular_velocity': 0.25}).connect()
    rig.send((0.0, 0.0, 0.5))
    moved = rig.wait_for_motion(IDENTITY)
    rig.wait_for_poses_after(moved[0] + 100_000_000, 5, 'poses after the expiry')
    pairs = list(zip(rig.poses, rig.messages))
    assert _angular_velocity(pairs[rig.poses.index(moved)][1]) == (0.0, 0.0, 0.25)
    expired = [msg for pose, msg in pairs if pose[0] > moved[0] + 100_000_000]
    assert {_angular_velocity(msg) for msg in expired} == {(0.0, 0.0, 0.0)}


def test_unknown_actual_pose_type_is_refused_at_startup_with_a_reason(contexts):
    """An actual_pose_type outside conversions.ORIENTATION_TYPES says which ones there are."""
    with pytest.raises(ValueError, match='actual_pose_type must be one of '
                                         'pose_stamped, odometry, imu'):
        MockPlant(context=contexts[0], namespace='/t' + uuid.uuid4().hex[:12],
                  parameter_overrides=[Parameter('actual_pose_type', value='twist')])


INTEGERS_FOR_DOUBLES = {
    'command_timeout': 2, 'max_angular_velocity': 3, 'initial_orientation': [0, 0, 0, 1]}
DOUBLE_TYPES = {
    'command_timeout': Parameter.Type.DOUBLE,
    'max_angular_velocity': Parameter.Type.DOUBLE,
    'initial_orientation': Parameter.Type.DOUBLE_ARRAY,
}


def test_integers_for_doubles_are_accepted_by_service_and_read_back_as_doubles(make_rig):
    """set_parameters takes 2, 3 and [0, 0, 0, 1]; get_parameters returns them as doubles."""
    rig = make_rig()
    for name, value in INTEGERS_FOR_DOUBLES.items():
        result = rig.set_parameter(name, value)
        assert result.successful, (name, result.reason)
        reply = rig.get_parameter(name)
        assert reply.type == DOUBLE_TYPES[name].value, name
        if reply.type == ParameterType.PARAMETER_DOUBLE:
            assert reply.double_value == value, name
        else:
            assert list(reply.double_array_value) == value, name
        assert rig.plant.get_parameter(name).type_ == DOUBLE_TYPES[name], name


@pytest.mark.parametrize('route', ['parameter_overrides', 'params_file', 'command_line'])
def test_integers_for_doubles_are_accepted_at_startup_as_doubles(contexts, tmp_path, route):
    """Integers by parameter_overrides, a --params-file or -p start the plant as doubles."""
    kwargs = {}
    if route == 'parameter_overrides':
        kwargs['parameter_overrides'] = [
            Parameter(name, value=value) for name, value in INTEGERS_FOR_DOUBLES.items()]
    elif route == 'params_file':
        path = write_parameters(tmp_path / 'integers.yaml', INTEGERS_FOR_DOUBLES)
        assert ': 2\n' in path.read_text()
        kwargs['cli_args'] = ['--ros-args', '--params-file', str(path)]
    else:
        kwargs['cli_args'] = ['--ros-args'] + [
            arg for name, value in INTEGERS_FOR_DOUBLES.items()
            for arg in ('-p', f'{name}:={value}')]
    plant = MockPlant(context=contexts[0], namespace='/t' + uuid.uuid4().hex[:12], **kwargs)
    try:
        for name, value in INTEGERS_FOR_DOUBLES.items():
            parameter = plant.get_parameter(name)
            assert parameter.type_ == DOUBLE_TYPES[name], name
            read = list(parameter.value) if isinstance(value, list) else parameter.value
            assert read == value, name
    finally:
        plant.destroy_node()


BOOLS_AND_STRINGS_FOR_DOUBLES = [
    ('command_timeout', True),
    ('max_angular_velocity', 'fast'),
    ('orientation_noise', False),
    ('initial_orientation', [True, False, False, True]),
    ('initial_orientation', ['0', '0', '0', '1']),
]


@pytest.mark.parametrize('name, value', BOOLS_AND_STRINGS_FOR_DOUBLES)
def test_bool_or_string_for_a_double_is_refused_naming_the_parameter(make_rig, name, value):
    """By the set_parameters service a bool or string for a double is refused, by name."""
    rig = make_rig()
    before = _parameter_values(rig.plant)
    result = rig.set_parameter(name, value)
    assert not result.successful
    assert name in result.reason
    assert _parameter_values(rig.plant) == before


@pytest.mark.parametrize('name, value', BOOLS_AND_STRINGS_FOR_DOUBLES)
def test_bool_or_string_for_a_double_is_refused_at_startup_naming_it(contexts, name, value):
    """At start-up a bool or string for a double makes MockPlant() raise, naming it."""
    with pytest.raises(ParameterException, match=f"parameter '{name}'"):
        MockPlant(context=contexts[0], namespace='/t' + uuid.uuid4().hex[:12],
                  parameter_overrides=[Parameter(name, value=value)])


def _rotation_vector(pose):
    """Return the rotation vector of a (stamp_ns, q, frame_id) pose."""
    return Rotation.from_quat(pose[1]).as_rotvec()


def _sim_rig(make_rig, **parameters):
    """Return a rig whose plant runs on /clock (use_sim_time), not yet connected."""
    return make_rig({'use_sim_time': True, **parameters})


def test_paused_simulated_time_publishes_nothing_and_holds_the_state(make_rig):
    """
    While /clock stands still the plant publishes no pose and its state does not move.

    There is no event to wait for in a pause: for 0.2 s of wall time, 40 periods of a
    wall-clock timer, /clock is published at the paused time. The next step of simulated
    time then integrates exactly its own w dt, not the wall time of the pause.
    """
    w = (0.0, 0.0, 1.0)
    rig = _sim_rig(make_rig, command_timeout=0.0)
    rig.start_clock(SECOND)
    rig.send_and_wait_until_held(w)
    paused = rig.pose_at(SECOND + 100_000_000)
    count = len(rig.poses)
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(paused[0], SECOND)
    rig.spin_for(0.2, feed=lambda: rig.clock_pub.publish(msg))
    assert len(rig.poses) == count
    assert rig.plant_now() == paused[0]
    assert rig.plant.orientation_at(rig.plant_now()) == paused[1]
    later = rig.pose_at(paused[0] + 100_000_000)
    assert np.linalg.norm(_rotation_vector(later) - (0.0, 0.0, 0.2)) <= EXACT


def test_simulated_time_integrates_w_dt_independent_of_wall_time(make_rig):
    """
    Each step of /clock, 5 ms to 2 s long, rotates the body by exactly w dt, to 1e-9 rad.

    Simulated time runs far faster than wall time here; a plant that integrated wall time
    would be off by orders of magnitude.
    """
    w = (0.3, -0.2, 0.4)
    rig = _sim_rig(make_rig, command_timeout=0.0, initial_orientation=list(QUARTER_TURN_X))
    start = rig.start_clock(SECOND)
    rig.send_and_wait_until_held(w)
    previous = start
    for dt_ns in (PERIOD_NS, 13_000_000, 250_000_000, 2 * SECOND):
        pose = rig.pose_at(previous[0] + dt_ns)
        assert _zoh_error(previous, pose, w, 'body') <= EXACT
        previous = pose
    assert _zoh_error(start, previous, w, 'body') <= EXACT
    assert _angle(previous[1]) > 1.0


@pytest.mark.parametrize('jump_from_s', [1, 100])
def test_backward_clock_jump_keeps_integrating_from_the_jump(make_rig, jump_from_s):
    """
    After /clock steps back to 0 (a simulator reset), 1 rad/s over 0.9 s turns 0.9 rad.

    The body keeps the orientation it had at the jump and integrates on from the new time,
    instead of holding still until the clock is back where it was (0.9 s or 100 s). The
    clock then advances one period at a time, and every period brings its pose: the timer
    keeps the rate after the jump.
    """
    w = (0.0, 0.0, 1.0)
    rig = _sim_rig(make_rig, command_timeout=0.0)
    jump_from = jump_from_s * SECOND
    rig.start_clock(jump_from - SECOND // 2)
    rig.send_and_wait_until_held(w)
    before = rig.pose_at(jump_from)
    assert np.linalg.norm(_rotation_vector(before) - (0.0, 0.0, 0.5)) <= EXACT
    rig.set_clock(0)
    for step in range(1, 181):
        pose = rig.pose_at(step * PERIOD_NS)
        expected = (0.0, 0.0, 0.5 + step * PERIOD_NS * 1e-9)
        assert np.linalg.norm(_rotation_vector(pose) - expected) <= EXACT, step
    assert _angle(pose[1]) - _angle(before[1]) == pytest.approx(0.9, abs=EXACT)


def test_command_timeout_after_a_backward_jump_counts_from_the_jump(make_rig):
    """
    A command received before /clock stepped back expires command_timeout after the jump.

    Received at 1 s, held to 1.2 s (0.2 rad), clock back to 0: the body turns 0.5 rad more,
    to 0.5 s simulated time, and then stops; not 1.5 s, the expiry of the old time line.
    """
    rig = _sim_rig(make_rig, command_timeout=0.5)
    rig.start_clock(SECOND)
    rig.send_and_wait_until_held((0.0, 0.0, 1.0))
    before = rig.pose_at(SECOND + 200_000_000)
    assert np.linalg.norm(_rotation_vector(before) - (0.0, 0.0, 0.2)) <= EXACT
    rig.set_clock(0)
    for t_ns, angle in [(100_000_000, 0.3), (250_000_000, 0.45), (500_000_000, 0.7),
                        (600_000_000, 0.7), (SECOND, 0.7), (2 * SECOND, 0.7)]:
        pose = rig.pose_at(t_ns)
        assert np.linalg.norm(_rotation_vector(pose) - (0.0, 0.0, angle)) <= EXACT, t_ns


def test_switching_use_sim_time_off_does_not_integrate_the_change_of_time_base(make_rig):
    """
    From simulated time near 1 s to system time, about 1.7e9 s, is no time the body lived.

    The held command turns the body on from where it was, by the wall time since the switch.
    """
    w = (0.0, 0.0, 1.0)
    rig = _sim_rig(make_rig, command_timeout=0.0)
    rig.start_clock(SECOND)
    rig.send_and_wait_until_held(w)
    before = rig.pose_at(SECOND + 200_000_000)
    switched = time.time_ns()
    assert rig.set_parameter('use_sim_time', False).successful
    after = rig.wait_for_poses_after(switched, 1, 'a pose on system time')[0]
    turned = _rotation_vector(after) - _rotation_vector(before)
    assert np.linalg.norm(turned[:2]) <= EXACT
    assert 0.0 <= turned[2] <= (after[0] - switched) * 1e-9 + EXACT


def _config():
    """Return the parameters that config/mock_plant.yaml sets."""
    return yaml_parameters(CONFIG)


def test_config_file_sets_every_declared_parameter_and_nothing_else():
    """config/mock_plant.yaml sets exactly the parameters in parameters.MOCK_PLANT."""
    assert sorted(_config()) == sorted(NAMES)


def test_config_file_values_are_the_declared_defaults():
    """config/mock_plant.yaml sets every parameter to its declared default, of its type."""
    config = _config()
    for spec in parameters.MOCK_PLANT:
        assert config[spec.name] == spec.default, spec.name
        assert type(config[spec.name]) is type(spec.default), spec.name


def test_config_file_loads_as_params_file(contexts):
    """The plant starts with --params-file config/mock_plant.yaml and takes its values."""
    plant = MockPlant(context=contexts[0], namespace='/t' + uuid.uuid4().hex[:12],
                      cli_args=['--ros-args', '--params-file', str(CONFIG)])
    try:
        assert _parameter_values(plant) == _config()
    finally:
        plant.destroy_node()
