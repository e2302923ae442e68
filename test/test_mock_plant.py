"""The mock_plant node: exact integration of the held command, messages, time, refusals."""

import itertools
import math
import uuid

from geometry_msgs.msg import Twist, TwistStamped
from helpers import (
    assert_close, call_service, IDENTITY, parameter_msg, ProbeNode, spin_until, stamp_ns,
    stamp_of, twist_msg, unit)
from nav_msgs.msg import Odometry
import numpy as np
from orientation_controller import conversions
from orientation_controller.mock_plant_node import MockPlant
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger

WAIT = 10.0
EXACT = 1e-9
SECOND = 1_000_000_000
PERIOD_NS = 5_000_000  # of the default rate, 200 Hz
HOLD_NS = 200_000_000
QUARTER_TURN_X = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
W = (0.3, -0.2, 0.4)
TOPIC_TYPES = {'pose_stamped': 'geometry_msgs/msg/PoseStamped',
               'odometry': 'nav_msgs/msg/Odometry', 'imu': 'sensor_msgs/msg/Imu'}


def angular_velocity_of(msg):
    v = msg.twist.twist.angular if isinstance(msg, Odometry) else msg.angular_velocity
    return (v.x, v.y, v.z)


def zoh_error(pose1, pose2, w, frame):
    """Return |log(relative rotation) - w (t2 - t1)| of two (stamp_ns, q) poses in frame."""
    r1, r2 = Rotation.from_quat(pose1[1]), Rotation.from_quat(pose2[1])
    relative = r2 * r1.inv() if frame == 'world' else r1.inv() * r2
    dt = (pose2[0] - pose1[0]) * 1e-9
    return float(np.linalg.norm(relative.as_rotvec() - np.asarray(w) * dt))


def rotation_vector(pose):
    return Rotation.from_quat(pose[1]).as_rotvec()


def make_plant(context, namespace=None, **values):
    """Return a MockPlant in namespace, by default one of its own, with the start-up values."""
    return MockPlant(context=context, namespace=namespace or '/t' + uuid.uuid4().hex[:12],
                     parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


class Rig:
    """A MockPlant in a namespace of its own and a probe, on separate contexts."""

    def __init__(self, plant_context, probe_context, values=None, namespace=None):
        values = values or {}
        self.plant = make_plant(plant_context, namespace, **values)
        plant_executor = SingleThreadedExecutor(context=plant_context)
        plant_executor.add_node(self.plant)
        self.probe = ProbeNode(probe_context, 'probe', self.plant.get_namespace())
        self.executors, node = [plant_executor, self.probe.executor], self.probe.node
        self.stamped = values.get('stamped_command', False)
        self.sim_time = values.get('use_sim_time', False)
        self.cmd_pub = node.create_publisher(
            TwistStamped if self.stamped else Twist, 'cmd_vel', 10)
        self.poses, self.messages = [], []
        self.pose_sub = node.create_subscription(
            conversions.MESSAGE_TYPES[values.get('actual_pose_type', 'pose_stamped')],
            'actual_pose', self._on_pose,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        # rclpy's TimeSource subscribes to /clock best effort with depth 1.
        self.clock_pub = node.create_publisher(
            Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        fqn = self.plant.get_fully_qualified_name()
        self.set_client = node.create_client(SetParameters, f'{fqn}/set_parameters')
        self.reset_client = node.create_client(Trigger, f'{fqn}/reset')

    def _on_pose(self, msg):
        o = (msg.pose.pose if isinstance(msg, Odometry)
             else msg if isinstance(msg, Imu) else msg.pose).orientation
        self.poses.append((stamp_ns(msg.header.stamp), (o.x, o.y, o.z, o.w)))
        self.messages.append(msg)

    def destroy(self):
        self.probe.destroy()
        self.executors[0].shutdown()
        self.plant.destroy_node()

    def spin_until(self, condition, what=None, feed=None, feed_period=0.0, timeout=WAIT):
        """Spin plant and probe until condition() holds; fail after timeout, if what is given."""
        if not spin_until(self.executors, condition, timeout, feed, feed_period) and what:
            pytest.fail(f'timed out after {timeout} s waiting for {what}')
        return condition()

    def connect(self):
        """Wait for cmd_vel, actual_pose and /clock (sim time) or a pose (wall); return self."""
        self.spin_until(lambda: self.cmd_pub.get_subscription_count() >= 1
                        and self.pose_sub.get_publisher_count() >= 1 and (
                            self.clock_pub.get_subscription_count() >= 1 if self.sim_time
                            else bool(self.poses)), 'the plant to connect')
        return self

    def send(self, angular, linear=(0.0, 0.0, 0.0)):
        msg = twist_msg(angular, linear=linear)
        self.cmd_pub.publish(msg if self.stamped else msg.twist)

    def now(self):
        return self.plant.get_clock().now().nanoseconds

    def poses_after(self, t_ns, count, what='poses'):
        """Wait until count poses stamped after t_ns have arrived; return them all."""
        self.spin_until(lambda: sum(pose[0] > t_ns for pose in self.poses) >= count, what)
        return [pose for pose in self.poses if pose[0] > t_ns]

    def motion_from(self, reference, duration_ns=HOLD_NS):
        """Wait for the first pose off reference, then poses spanning duration_ns; return them."""
        self.spin_until(lambda: any(q != reference for _, q in self.poses),
                        'the orientation to change')
        start = next(stamp for stamp, q in self.poses if q != reference)
        self.spin_until(lambda: self.poses[-1][0] >= start + duration_ns, 'a held command')
        return [pose for pose in self.poses if pose[0] >= start]

    def call(self, client, request):
        return call_service(lambda c, t, f: self.spin_until(c, timeout=t, feed=f), client, request)

    def set_parameter(self, name, value):
        request = SetParameters.Request(parameters=[parameter_msg(name, value)])
        return self.call(self.set_client, request).results[0]

    def set_clock(self, t_ns):
        """Publish t_ns on /clock until the plant's clock reads it (use_sim_time)."""
        msg = Clock(clock=stamp_of(t_ns))
        self.spin_until(lambda: self.now() == t_ns, f'the plant clock to read {t_ns} ns',
                        feed=lambda: self.clock_pub.publish(msg))

    def pose_at(self, t_ns):
        """Set the clock to t_ns and return the pose stamped t_ns (the tick it causes)."""
        self.set_clock(t_ns)
        self.spin_until(lambda: self.poses and self.poses[-1][0] == t_ns,
                        f'the pose stamped {t_ns} ns')
        return self.poses[-1]

    def start_clock(self, t_ns):
        """Step /clock from 0 until a pose arrives (the writer matched), then return pose_at."""
        self.connect()
        for step in range(1, 1000):
            self.set_clock(step * PERIOD_NS)
            if self.spin_until(lambda: bool(self.poses), timeout=0.02):
                return self.pose_at(t_ns)
        pytest.fail('no pose on simulated time')

    def hold(self, angular):
        """Send a command and wait until the plant holds it (its state would move)."""
        q = self.plant.orientation_at(self.now())
        self.send(angular)
        self.spin_until(lambda: self.plant.orientation_at(self.now() + SECOND) != q,
                        'the plant to hold the command')


@pytest.fixture
def make_rig(make_context):
    """Return a factory of Rigs (values, namespace) on contexts of their own, destroyed after."""
    rigs = []
    yield lambda *args: rigs.append(Rig(make_context(), make_context(), *args)) or rigs[-1]
    for rig in rigs:
        rig.destroy()


# (actual_pose_type, command_frame (None: the default, body), stamped_command)
MESSAGE_CASES = [('pose_stamped', None, False), ('pose_stamped', 'world', True),
                 ('odometry', 'world', False), ('imu', 'body', False)]


@pytest.mark.parametrize('pose_type, frame, stamped', MESSAGE_CASES)
def test_a_held_command_is_integrated_exactly_and_published_as_the_pose_type_says(
        make_rig, pose_type, frame, stamped):
    """Poses of a held w turn by exp(S(w dt)) in its frame; each pose type's fields are set."""
    rig = make_rig({'actual_pose_type': pose_type, 'stamped_command': stamped,
                    'command_timeout': 0.0, 'initial_orientation': list(QUARTER_TURN_X),
                    'frame_id': 'plant_frame', 'child_frame_id': 'plant_body',
                    **({'command_frame': frame} if frame else {})}).connect()
    frame = frame or 'body'
    rig.send(W)
    window = rig.motion_from(QUARTER_TURN_X)
    for pose1, pose2 in zip(window, window[1:]):
        assert zoh_error(pose1, pose2, W, frame) <= EXACT
    assert zoh_error(window[0], window[-1], W, 'body' if frame == 'world' else 'world') > 1e-3
    stamps = [stamp for stamp, _ in rig.poses]
    assert stamps == sorted(set(stamps))
    infos = rig.probe.node.get_publishers_info_by_topic(rig.pose_sub.topic_name)
    assert [info.topic_type for info in infos] == [TOPIC_TYPES[pose_type]]
    assert infos[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    headers = {msg.header.frame_id for msg in rig.messages}
    assert headers == {'plant_body' if pose_type == 'imu' else 'plant_frame'}
    if pose_type == 'odometry':
        assert {msg.child_frame_id for msg in rig.messages} == {'plant_body'}
    if pose_type == 'imu':
        assert all(list(m.orientation_covariance) == [0.0] * 9
                   and m.linear_acceleration_covariance[0] == -1.0 for m in rig.messages)
    if pose_type != 'pose_stamped':
        assert angular_velocity_of(rig.messages[0]) == (0.0, 0.0, 0.0)
        for msg, (_, q) in zip(rig.messages[-len(window):], window):
            expected = W if frame == 'body' else Rotation.from_quat(q).inv().apply(W)
            assert_close(angular_velocity_of(msg), expected)


@pytest.mark.parametrize('limit, applied', [(1.0, (0.6, 0.0, 0.8)), (0.0, (6.0, 0.0, 8.0))])
def test_max_angular_velocity_keeps_the_direction_and_command_timeout_stops_the_body(
        make_rig, limit, applied):
    """A command of norm 10 turns at 1 rad/s about its axis under a limit of 1; 0 is no limit."""
    rig = make_rig({'max_angular_velocity': limit, 'command_timeout': 0.2,
                    'command_frame': 'world'}).connect()
    rig.send((6.0, 0.0, 8.0))
    window = rig.motion_from(IDENTITY, duration_ns=50_000_000)
    # At 10 rad/s the angle passes pi within 0.3 s: pairs of poses stay below it, and the
    # first 50 ms are before the expiry.
    window = [pose for pose in window if pose[0] <= window[0][0] + 50_000_000]
    for pose1, pose2 in zip(window, window[1:]):
        assert zoh_error(pose1, pose2, applied, 'world') <= EXACT
    expired = rig.poses_after(window[0][0] + 200_000_000, 20, 'poses after the expiry')
    assert {q for _, q in expired} == {expired[0][1]}
    assert np.linalg.norm(rotation_vector(expired[0]) - np.multiply(applied, 0.2)) <= EXACT


def test_non_finite_commands_change_nothing_and_the_reset_service_restores_the_start(make_rig):
    """A command with NaN or inf in any field changes nothing; the reset service restores."""
    initial = [0.0, 0.0, 2.0, 2.0]
    rig = make_rig({'initial_orientation': initial, 'command_timeout': 0.0}, '/').connect()
    start = rig.poses[0][1]
    for part, index, value in itertools.product((0, 1), range(3), (math.nan, math.inf, -math.inf)):
        fields = [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # linear, angular
        fields[part][index] = value
        rig.send(fields[1], fields[0])
    rig.send((0.3, 0.0, 0.0))
    window = rig.motion_from(start, duration_ns=100_000_000)
    assert all(q == start for _, q in rig.poses[:len(rig.poses) - len(window)])
    for _, q in window:
        rotation = (Rotation.from_quat(start).inv() * Rotation.from_quat(q)).as_rotvec()
        assert rotation[0] > 0.0 and np.linalg.norm(rotation[1:]) <= 1e-12
    services = dict(rig.probe.node.get_service_names_and_types())
    assert services.get('/mock_plant/reset') == ['std_srvs/srv/Trigger']
    assert rig.call(rig.reset_client, Trigger.Request()).success
    later = rig.poses_after(rig.now(), 20, 'poses after the reset')
    assert_close(later[0][1], unit(initial))
    assert {q for _, q in later} == {later[0][1]}


def test_orientation_noise_scatters_the_poses_but_not_the_state(make_rig):
    """With noise 0.01 rad per component the poses scatter with an RMS angle of 0.01 sqrt(3)."""
    initial = unit([0.1, 0.2, 0.3, 0.9])
    # At 1 kHz the 200 poses take 0.2 s of the wall clock.
    rig = make_rig({'orientation_noise': 0.01, 'initial_orientation': list(initial),
                    'rate': 1000.0}).connect()
    poses = rig.poses_after(rig.poses[0][0], 200, 'noisy poses')
    truth = Rotation.from_quat(initial)
    errors = np.array([(Rotation.from_quat(q) * truth.inv()).as_rotvec() for _, q in poses])
    rms = math.sqrt(np.mean(np.sum(errors ** 2, axis=1)))
    # N rms^2 / sigma^2 is chi-square with 3 N degrees of freedom: with N >= 200 the rms
    # spreads by 2.9 %, and +-15 % is 5 of those. sigma / sqrt(3) per component (-42 %) or
    # sigma sqrt(2) (+41 %) falls far outside.
    expected = 0.01 * math.sqrt(3.0)
    assert 0.85 * expected < rms < 1.15 * expected, (rms, expected, len(poses))
    assert np.linalg.norm(np.mean(errors, axis=0)) < 0.005
    assert_close(rig.plant.orientation_at(rig.now()), initial, 1e-15)


def test_live_changes_apply_from_their_instant_and_a_latency_set_live_queues_poses(make_rig):
    """
    On /clock, command_frame then a limit set mid-tick: old value up to it, new after.

    pose_latency 12.5 ms: a pose is published three ticks late; back to 0, the queue at once
    and the next a period later; one period, then /clock back to 0: the queued pose dropped.
    """
    rig = make_rig({'use_sim_time': True, 'initial_orientation': list(QUARTER_TURN_X),
                    'command_frame': 'world', 'command_timeout': 0.0})
    rig.start_clock(SECOND)
    rig.hold(W)
    pose, half = rig.pose_at(SECOND + PERIOD_NS), PERIOD_NS // 2
    expected = Rotation.from_quat(pose[1])
    for name, value, after in (('command_frame', 'body', W), (
            'max_angular_velocity', 0.25, np.multiply(W, 0.25 / np.linalg.norm(W)))):
        rig.set_clock(pose[0] + half)
        assert rig.set_parameter(name, value).successful
        pose = rig.pose_at(pose[0] + PERIOD_NS)
        first = Rotation.from_rotvec(np.multiply(W, half * 1e-9))
        expected = (first * expected if name == 'command_frame' else expected * first) * (
            Rotation.from_rotvec(np.multiply(after, half * 1e-9)))
        assert (Rotation.from_quat(pose[1]) * expected.inv()).magnitude() <= EXACT, name
    start = pose[0]
    assert rig.set_parameter('pose_latency', 0.0125).successful
    for step in range(1, 6):
        rig.set_clock(start + step * PERIOD_NS)
        latest = start + max(0, step - 3) * PERIOD_NS
        rig.spin_until(lambda: rig.poses[-1][0] >= latest, f'the pose stamped {latest} ns')
        assert rig.poses[-1][0] == latest, step
    assert rig.set_parameter('pose_latency', 0.0).successful
    now = start + 5 * PERIOD_NS
    rig.spin_until(lambda: rig.poses[-1][0] == now, 'the queued poses')
    assert [stamp for stamp, _ in rig.poses[-3:]] == [now - 2 * PERIOD_NS, now - PERIOD_NS, now]
    for t_ns in range(now + 1_000_000, now + PERIOD_NS + 1, 1_000_000):
        rig.set_clock(t_ns)
    rig.spin_until(lambda: rig.poses[-1][0] >= now + PERIOD_NS, 'the next pose')
    assert [stamp for stamp, _ in rig.poses if stamp > now] == [now + PERIOD_NS]
    later = now + PERIOD_NS
    assert rig.set_parameter('pose_latency', PERIOD_NS * 1e-9).successful
    for step in (1, 2):  # the pose taken at step 1 is published at step 2, the next queued
        rig.set_clock(later + step * PERIOD_NS)
    rig.spin_until(lambda: rig.poses[-1][0] == later + PERIOD_NS, 'the late pose')
    jump = len(rig.poses)
    for step in range(0, 4):
        rig.set_clock(step * PERIOD_NS)
    rig.spin_until(lambda: rig.poses[-1][0] == 2 * PERIOD_NS, 'the poses after the jump')
    assert [stamp for stamp, _ in rig.poses[jump:]] == [PERIOD_NS, 2 * PERIOD_NS]


# (publish_pattern, pose_latency in ms, actual_pose_type, sensor_mounting)
TIMING_CASES = [([1.0], 12, 'pose_stamped', IDENTITY), ([0.2, 1.8], 0, 'odometry', IDENTITY),
                ([1.0, 9.0], 3, 'imu', (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)))]


@pytest.mark.parametrize('pattern, latency_ms, pose_type, mounting', TIMING_CASES)
def test_poses_are_taken_as_the_pattern_says_and_published_latency_later(
        make_rig, pattern, latency_ms, pose_type, mounting):
    """Poses are taken at the pattern's intervals, published latency later, as the sensor's."""
    rig = make_rig({'use_sim_time': True, 'command_timeout': 0.0, 'publish_pattern': pattern,
                    'pose_latency': latency_ms * 1e-3, 'actual_pose_type': pose_type,
                    'sensor_mounting': list(mounting),
                    'initial_orientation': list(QUARTER_TURN_X)})
    rig.connect().hold(W)
    intervals = [round(f / np.mean(pattern) * PERIOD_NS) for f in pattern]
    truth, ms = {}, 1_000_000

    def step(t_ns):
        rig.set_clock(t_ns)
        truth[t_ns] = rig.plant.orientation_at(t_ns)
    t_ns = 0
    while len(rig.poses) < 2:  # the first two poses give the phase of the pattern
        t_ns += ms
        assert t_ns < SECOND, 'no poses on simulated time'
        step(t_ns)
        rig.spin_until(lambda: len(rig.poses) > 1, timeout=0.02)
    taken = [stamp for stamp, _ in rig.poses[:2]]
    phase = intervals.index(taken[1] - taken[0]) + 1
    for t_ns in range(t_ns + ms, t_ns + 60 * ms, ms):
        step(t_ns)
        while taken[-1] + intervals[phase % len(intervals)] <= t_ns:
            taken.append(taken[-1] + intervals[phase % len(intervals)])
            phase += 1
        published = [stamp for stamp in taken if stamp + latency_ms * ms <= t_ns]
        rig.spin_until(lambda: len(rig.poses) >= len(published), f'the poses by {t_ns} ns')
        assert [stamp for stamp, _ in rig.poses] == published, t_ns
    for msg, (stamp, q) in zip(rig.messages, rig.poses):
        sensor = Rotation.from_quat(truth[stamp]) * Rotation.from_quat(mounting)
        assert (Rotation.from_quat(q) * sensor.inv()).magnitude() <= EXACT, stamp
        if pose_type == 'imu':
            assert_close(angular_velocity_of(msg), Rotation.from_quat(mounting).inv().apply(W))


def test_after_a_backward_clock_jump_the_body_integrates_on_from_the_jump(make_rig):
    """/clock back from 100 s to 0 (a simulator reset): the body turns on from where it was."""
    rig = make_rig({'use_sim_time': True, 'command_timeout': 0.5})
    rig.start_clock(100 * SECOND - 200_000_000)
    rig.hold((0.0, 0.0, 1.0))
    assert np.linalg.norm(rotation_vector(rig.pose_at(100 * SECOND)) - (0.0, 0.0, 0.2)) <= EXACT
    rig.set_clock(0)
    steps = [step * PERIOD_NS for step in range(1, 21)] + [250_000_000, 500_000_000, 2 * SECOND]
    for t_ns in steps:
        pose = rig.pose_at(t_ns)
        angle = 0.2 + min(t_ns, 500_000_000) * 1e-9
        assert np.linalg.norm(rotation_vector(pose) - (0.0, 0.0, angle)) <= EXACT, t_ns


STARTUP_REFUSALS = [
    ('command_frame', 'sideways'), ('command_timeout', -1.0), ('rate', math.nan),
    ('rate', 0.0), ('max_angular_velocity', math.inf), ('orientation_noise', -0.1),
    ('initial_orientation', [0.0, 0.0, 0.0, 0.0]), ('initial_orientation', [0.0, 0.0, 1.0]),
    ('actual_pose_type', 'twist'), ('executor', 'fast'), ('command_timeout', True),
    ('initial_orientation', ['0', '0', '0', '1']), ('rate_loop_lag', -0.1),
    ('max_angular_acceleration', -1.0), ('pose_latency', -0.01), ('publish_pattern', [0.0]),
    ('body_rate_bias', [0.0, 1.0]), ('sensor_mounting', [0.0, 0.0, 0.0, 0.0]),
    ('command_signs', [1.0, 0.0, 1.0])]


@pytest.mark.parametrize('name, value', STARTUP_REFUSALS)
def test_a_refused_startup_value_makes_construction_raise_naming_it(make_context, name, value):
    """A bad start-up value (range, choice, quaternion, type) raises, naming the parameter."""
    with pytest.raises((ValueError, ParameterException), match=name):
        make_plant(make_context(), **{name: value})


LIVE_REFUSALS = [
    ('command_frame', 'sideways'), ('command_timeout', -1.0), ('command_timeout', math.nan),
    ('max_angular_velocity', math.nan), ('orientation_noise', math.nan),
    ('initial_orientation', [0.0, 0.0, 0.0, 0.0]),
    ('initial_orientation', [0.0, math.inf, 0.0, 1.0]),
    ('max_angular_velocity', 'fast'), ('orientation_noise', False),
    ('rate', 100.0), ('seed', 3), ('stamped_command', True), ('actual_pose_type', 'imu'),
    ('executor', 'events'), ('rate_loop_lag', -1.0), ('max_angular_acceleration', math.nan),
    ('pose_latency', 11.0), ('publish_pattern', [1.0, -0.5]), ('publish_pattern', [math.inf]),
    ('body_rate_bias', [0.0, math.nan, 0.0]), ('sensor_mounting', [0.0, 0.0, 0.0, 1e-9]),
    ('command_signs', [1.0, -1.0])]


def test_refused_live_changes_name_the_parameter_and_change_nothing(make_rig):
    """Bad values, wrong types and every read-only parameter are refused by the service."""
    rig = make_rig()
    names = sorted({name for name, _ in LIVE_REFUSALS})
    before = {name: rig.plant.get_parameter(name).value for name in names}
    for name, value in LIVE_REFUSALS:
        result = rig.set_parameter(name, value)
        assert not result.successful, (name, value)
        assert name in result.reason, (name, value, result.reason)
    assert {name: rig.plant.get_parameter(name).value for name in names} == before
