"""
Node tests of orientation_controller.controller_node, without launch.

The node under test and a probe node (publishers of the inputs, subscribers of the outputs,
clients of the parameter services) live in two rclpy Contexts of this process, that is two
DDS participants, spun alternately in bounded loops (helpers.Rig). What depends on time
runs on simulated time: the probe publishes /clock, which stands still between the steps a
test makes, so a timeout expires exactly where the test says and never because the machine
stalled. The test of the executable starts the installed console script as a subprocess
and talks to it with the same probe. Malformed messages and parameters are the subject of
test_bad_input.py.
"""

import math
from pathlib import Path
import signal
import subprocess
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Pose, PoseStamped, Twist, TwistStamped
from helpers import (
    angular, expected_command, imu_msg, key_values, linear, odometry_msg, pose_msg, Probe,
    Rig, settings_of, stamp_ns, WAIT, write_parameters, yaml_parameters, ZERO)
import numpy as np
from orientation_controller import control_law, controller_node, so3
from orientation_controller.controller_node import OrientationController
from orientation_controller.installation import config_path, executable_path
from orientation_controller.runtime import executor_name_for, EXECUTORS
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
CONFIG = config_path('orientation_controller.yaml')
EXECUTABLE = executable_path('orientation_controller')
FRAMES = control_law.FRAMES
TOLERANCE = 1e-12

PROCESS_WAIT = 30.0  # s, for the executable to start and be discovered
EXIT_WAIT = 10.0  # s, for the executable to exit after a signal (it ends within 5 s)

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


def ms(milliseconds):
    """Return a simulated time given in whole milliseconds in ns, without rounding."""
    return milliseconds * 1_000_000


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


def assert_close(actual, expected, tolerance=TOLERANCE):
    """Assert that two vectors agree componentwise to tolerance."""
    np.testing.assert_allclose(
        np.asarray(actual, dtype=float), np.asarray(expected, dtype=float),
        rtol=0.0, atol=tolerance)


def node_value(node, name):
    """Return node.get_parameter(name).value, arrays as lists."""
    value = node.get_parameter(name).value
    return value if isinstance(value, (bool, int, float, str)) else list(value)


def stamps(commands):
    """Return the header stamps of TwistStamped commands in ns."""
    return [stamp_ns(c.header.stamp) for c in commands]


@pytest.fixture
def make_rig(make_context):
    """Return a factory of Rigs (helpers.Rig), called with options and parameters."""
    rigs = []

    def make(stamped=None, actual_reliability=ReliabilityPolicy.BEST_EFFORT, sim_time=False,
             **values):
        rig = Rig(make_context(), make_context(), values, stamped=stamped,
                  actual_reliability=actual_reliability, sim_time=sim_time)
        rigs.append(rig)
        return rig

    yield make
    for rig in reversed(rigs):
        rig.destroy()


def event_driven(**values):
    """Return parameters for one command per actual_pose and inputs that never go stale."""
    return {'control_rate': 0.0, 'pose_timeout': 0.0, 'twist_timeout': 0.0, **values}


def wait_for_command_at(rig, t_ns):
    """Wait for the TwistStamped command stamped t_ns; return it."""
    assert rig.spin_until(lambda: t_ns in stamps(rig.commands)), \
        f'no command stamped {t_ns} ns; stamps {stamps(rig.commands)}'
    return rig.commands[stamps(rig.commands).index(t_ns)]


# 1. The command is the control law ---------------------------------------------------------


@pytest.mark.parametrize('stamped', [False, True], ids=['twist', 'twist_stamped'])
@pytest.mark.parametrize('desired_twist_frame', FRAMES)
@pytest.mark.parametrize('command_frame', FRAMES)
def test_command_equals_the_control_law_and_a_numpy_reference_for_random_inputs(
        make_rig, command_frame, desired_twist_frame, stamped):
    """Each cmd_vel and ~/error equal control_step to 1e-12, and each command numpy's too."""
    rng = np.random.default_rng(0)
    values = {'gains': random_spd_gains(rng), 'command_frame': command_frame,
              'desired_twist_frame': desired_twist_frame, 'stamped_command': stamped}
    rig = make_rig(**event_driven(**values))
    axis = None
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
        # The seeded poses are all outside the pi band, where scipy's log map, which has
        # no hysteresis, is the same function.
        assert expected.error_angle < math.pi - settings_of().pi_hysteresis
        assert_close(angular(command), numpy_command(
            values['gains'], q_actual, q_desired, w_desired, command_frame,
            desired_twist_frame))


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
    """W_d is zero before any desired_twist and once older than twist_timeout (0.3 s)."""
    rig = make_rig(sim_time=True, **event_driven(twist_timeout=0.3))
    w_desired = (0.5, -1.5, 0.25)
    without = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    with_twist = expected_command(Q_ACTUAL, Q_DESIRED, w_desired).angular_velocity

    rig.set_clock(ms(1000))
    rig.send_desired(Q_DESIRED)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), without)
    rig.send_twist(w_desired)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), with_twist)
    rig.set_clock(ms(1250))
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), with_twist)
    rig.set_clock(ms(1350))
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), without)
    rig.send_twist(w_desired)
    assert_close(angular(rig.send_actual(Q_ACTUAL)[0]), with_twist)


def test_saturation_error_angle_and_gains_are_reported_in_diagnostics(make_rig):
    """A saturated command keeps its direction; /diagnostics reports it with the gains."""
    values = {'gains': [2.0, 2.0, 2.0], 'max_angular_velocity': 0.5}
    rig = make_rig(sim_time=True, **event_driven(**values))
    expected = expected_command(Q_ACTUAL, Q_DESIRED, **values)
    assert expected.saturated
    rig.set_clock(ms(1500))
    rig.send_desired(Q_DESIRED)
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected.angular_velocity)
    assert math.hypot(*angular(command)) == pytest.approx(0.5, abs=TOLERANCE)
    unsaturated = expected_command(Q_ACTUAL, Q_DESIRED, gains=values['gains'])
    assert_close(np.cross(angular(command), unsaturated.angular_velocity), ZERO)

    # The diagnostics timer is due at each whole simulated second.
    rig.set_clock(ms(2000))
    status = rig.diagnostics_after(ms(1500))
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


# 2. Near pi: the side of the error axis --------------------------------------------------

AXIS = np.array([2.0, -1.0, 2.0]) / 3.0
Q_TARGET = tuple(Rotation.from_rotvec([0.4, 0.3, -0.2]).as_quat().tolist())
HYSTERESIS = 0.1  # rad, pi_hysteresis of these tests: the band is (pi - 0.1, pi + 0.1)
K_PI = 2.0  # 1/s, K = K_PI I, so that the command (K eps) and the error (eps) differ


def actual_at(angle):
    """Return the actual orientation whose error to Q_TARGET is a rotation by angle about AXIS."""
    # R_d R^T = exp(S(angle AXIS)) for R = exp(S(-angle AXIS)) R_d.
    return so3.quaternion_multiply(
        so3.quaternion_from_rotation_vector(*(-angle * AXIS)), Q_TARGET)


def assert_error_along_axis(rig, angle, signed_error):
    """Send the pose at error angle; assert eps = signed_error AXIS and the command K eps."""
    command, error = rig.send_actual(actual_at(angle))
    eps = (error.vector.x, error.vector.y, error.vector.z)
    assert_close(eps, signed_error * AXIS, 1e-9)
    assert_close(angular(command), K_PI * signed_error * AXIS, 1e-9)
    return command


def near_pi_values(**values):
    """Return the parameters of the pi tests: world-frame commands, K = K_PI I, no w_d."""
    return event_driven(gains=[K_PI] * 3, pi_hysteresis=HYSTERESIS, command_frame='world',
                        **values)


def test_near_pi_the_node_keeps_the_side_of_the_error_axis_until_the_error_leaves_the_band(
        make_rig):
    """
    Within pi_hysteresis of pi the error keeps the side of the step before, across pi.

    The body is turned back and forth across pi about one axis: the log map alone would
    flip eps to the other side at each crossing, the node keeps the first side and drives
    the same rotation the long way round (|eps| > pi). Once the error leaves the band the
    side is forgotten, and the next error near pi is taken the short way.
    """
    values = near_pi_values()
    rig = make_rig(**values)
    rig.send_desired(Q_TARGET)
    pi = math.pi
    # (error angle about AXIS, the eps expected along AXIS): the first step in the band
    # chooses +AXIS; past pi that side is kept, eps = angle AXIS with angle > pi.
    kept = [(pi - 0.06, pi - 0.06), (pi + 0.03, pi + 0.03), (pi + 0.08, pi + 0.08),
            (pi - 0.03, pi - 0.03), (pi + 0.06, pi + 0.06)]
    # Out of the band (pi - 0.3), then back in past pi: the short way, about -AXIS.
    forgotten = [(pi - 0.3, pi - 0.3), (pi + 0.03, -(pi - 0.03))]
    axis = None
    for angle, signed_error in kept + forgotten:
        command = assert_error_along_axis(rig, angle, signed_error)
        expected = expected_command(actual_at(angle), Q_TARGET, axis=axis, **values)
        axis = expected.axis
        assert_close(angular(command), expected.angular_velocity, 1e-9)


@pytest.mark.parametrize('halt', ['stale', 'fault'])
def test_a_halt_forgets_the_side_of_the_error_axis_kept_near_pi(make_rig, halt):
    """
    After a halt (a stale desired_pose, or a command that is not finite) the side is gone.

    Before it the node holds the error the long way round; the first step after it takes
    the same pose the short way.
    """
    values = near_pi_values(desired_pose_timeout=1.0)
    rig = make_rig(sim_time=True, **values)
    pi = math.pi
    rig.set_clock(ms(1000))
    rig.send_desired(Q_TARGET)
    assert_error_along_axis(rig, pi - 0.06, pi - 0.06)
    assert_error_along_axis(rig, pi + 0.03, pi + 0.03)

    if halt == 'stale':
        # The watchdog finds desired_pose 1.5 s old.
        rig.set_clock(ms(2500))
        assert rig.spin_until(lambda: len(rig.commands) == 3), 'no zero command'
    else:
        rig.send_twist((1.5e308, -1.5e308, 0.0))  # w_d + K eps overflows
        rig.send_actual(actual_at(pi + 0.03), expect_error=False)
    assert angular(rig.commands[-1]) == ZERO
    assert rig.state() == halt
    if halt == 'stale':
        rig.send_desired(Q_TARGET)
    else:
        rig.send_twist(ZERO)

    command = assert_error_along_axis(rig, pi + 0.03, -(pi - 0.03))
    expected = expected_command(actual_at(pi + 0.03), Q_TARGET, **values)
    assert_close(angular(command), expected.angular_velocity, 1e-9)
    assert rig.state() == 'active'


# 3. Parameters at run time -----------------------------------------------------------------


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


def test_live_stamped_command_change_is_refused_while_the_process_holds_cmd_vel_as_twist(
        make_rig):
    """
    Another node of the same Context on cmd_vel as Twist: stamped_command true is refused.

    Fast DDS refuses two message types on one topic in one participant; the reason says
    so, the parameter stays false, and Twist commands go on. Without the other node the
    same change is taken.
    """
    rig = make_rig(**event_driven(command_frame='world'))
    expected = expected_command(Q_ACTUAL, Q_DESIRED, command_frame='world').angular_velocity
    rig.send_desired(Q_DESIRED)
    other = Node('same_process_listener', context=rig.node.context)
    other.create_subscription(Twist, 'cmd_vel', lambda msg: None, 10)
    try:
        results = rig.set_parameters(stamped_command=True)
        assert len(results) == 1 and not results[0].successful
        reason = results[0].reason
        assert reason.startswith('stamped_command: cannot change the type of cmd_vel'), reason
        assert 'incompatible type' in reason, reason
        assert rig.get_parameter('stamped_command') is False
        assert not rig.node._config.stamped_command
        rig.wait_connected()
        command, _ = rig.send_actual(Q_ACTUAL)
        assert isinstance(command, Twist)
        assert_close(angular(command), expected)
        assert [p.topic_name for p in rig.node.publishers].count('/cmd_vel') == 1
    finally:
        other.destroy_node()
    results = rig.set_parameters(stamped_command=True)
    assert [r.successful for r in results] == [True], results


@pytest.mark.parametrize('executor', EXECUTORS)
def test_live_control_rate_change_replaces_the_timer(make_rig, executor):
    """
    From control_rate 0.0 to 50.0 commands come without new actual_pose, and back.

    On simulated time: event-driven, 0.3 s pass with a command only for each actual_pose;
    at 50 Hz one command every 20 ms; back at 0, again only one per actual_pose.
    """
    rig = make_rig(sim_time=True, stamped_command=True, **event_driven(executor=executor))
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    rig.set_clock(ms(1005))
    rig.send_desired(Q_DESIRED)
    rig.send_actual(Q_ACTUAL)
    for t in range(1015, 1305, 10):
        rig.set_clock(ms(t))
    rig.send_actual(Q_ACTUAL)
    assert stamps(rig.commands) == [ms(1005), ms(1295)]

    results = rig.set_parameters(control_rate=50.0)
    assert [r.successful for r in results] == [True], results
    ticks = [ms(1295 + 20 * i) for i in range(1, 12)]
    for t in ticks:
        rig.set_clock(t)
        wait_for_command_at(rig, t)
    assert stamps(rig.commands) == [ms(1005), ms(1295)] + ticks
    for command in rig.commands:
        assert_close(angular(command), expected)

    results = rig.set_parameters(control_rate=0.0)
    assert [r.successful for r in results] == [True], results
    last = ticks[-1]
    for i in range(1, 16):
        rig.set_clock(last + ms(20 * i))
    rig.send_actual(Q_ACTUAL)
    assert stamps(rig.commands) == [ms(1005), ms(1295)] + ticks + [last + ms(300)]
    assert rig.counters()['commands_published'] == len(rig.commands)


# The README's ranges, and the parameters that cannot change while the node runs.
RANGES = {
    'control_rate': (0.0, 5000.0), 'max_angular_velocity': (0.0, 1000.0),
    'error_deadband': (0.0, math.pi), 'pi_hysteresis': (0.0, 0.5),
    'pose_timeout': (0.0, 3600.0), 'desired_pose_timeout': (0.0, 3600.0),
    'twist_timeout': (0.0, 3600.0),
}
READ_ONLY = {'actual_pose_type', 'executor'}
# What additional_constraints must name: the allowed values, where a range cannot say them.
CONSTRAINTS = {
    'gains': ('3', '9', 'positive definite'), 'command_frame': ('world', 'body'),
    'desired_twist_frame': ('world', 'body'),
    'actual_pose_type': ('pose_stamped', 'odometry', 'imu'),
    'executor': ('auto', 'events', 'single_threaded'),
}
TYPES = {float: ParameterType.PARAMETER_DOUBLE, list: ParameterType.PARAMETER_DOUBLE_ARRAY,
         str: ParameterType.PARAMETER_STRING, bool: ParameterType.PARAMETER_BOOL}


def test_every_parameter_is_described_with_its_range_through_describe_parameters(make_rig):
    """
    describe_parameters (ros2 param describe) gives each parameter its description and range.

    The ranges are the README's, read-only are actual_pose_type and executor, and the
    parameters whose values a range cannot state name them in additional_constraints.
    """
    rig = make_rig(**event_driven())
    specs = parameters.CONTROLLER
    descriptors = rig.describe_parameters([spec.name for spec in specs])
    assert len(descriptors) == len(specs)
    for spec, descriptor in zip(specs, descriptors):
        name = spec.name
        assert descriptor.name == name
        assert descriptor.type == TYPES[type(spec.default)], name
        assert descriptor.description == spec.description != '', name
        assert descriptor.read_only == (name in READ_ONLY), name
        assert not descriptor.integer_range, name
        ranges = [(r.from_value, r.to_value) for r in descriptor.floating_point_range]
        assert ranges == ([RANGES[name]] if name in RANGES else []), name
        for word in CONSTRAINTS.get(name, ()):
            assert word in descriptor.additional_constraints, (name, word)


def test_stability_hint_is_logged_at_start_up_and_on_each_change_and_warned_in_diagnostics(
        make_rig, capfd):
    """
    Gains too high for the sampled loop: a warning at start-up and after each change.

    Diagnostics go to WARN with the hint in stability_hint while the loop is not monotone,
    and back to OK when it is. On simulated time no pose interval is measured (one pose),
    so the hint is that of one control period of delay: lambda_max(K) T above 0.25.
    """
    rate = 100.0

    def hint(k):
        return sampled_loop.stability_hint(settings_of(gains=[k] * 3), rate)

    def logged(k):
        text = capfd.readouterr().err
        return [line for line in text.splitlines() if hint(k) in line]

    # k T = 0.3 and 0.4: oscillatory; 0.02: monotone.
    assert hint(30.0) and hint(40.0) and hint(2.0) is None
    rig = make_rig(sim_time=True, control_rate=rate, pose_timeout=0.0, gains=[30.0] * 3)
    assert len(logged(30.0)) == 1
    rig.set_clock(ms(1505))
    rig.send_desired(Q_DESIRED)
    rig.send('actual_pose', pose_msg(Q_ACTUAL))

    def diagnostics_at(second):
        # The control step at 10 ms before the second makes the node active; the
        # diagnostics timer fires at the second.
        rig.set_clock(ms(1000 * second - 10))
        assert rig.spin_until(lambda: rig.state() == 'active')
        rig.set_clock(ms(1000 * second))
        return rig.diagnostics_after(ms(1000 * second - 1))

    status = diagnostics_at(2)
    assert status.level == DiagnosticStatus.WARN, status.message
    assert 'gains too high for the sampled loop (see stability_hint)' in status.message
    assert key_values(status)['stability_hint'] == hint(30.0)
    assert key_values(status)['state'] == 'active'

    for k, second in ((40.0, 3), (2.0, 4), (30.0, 5)):
        results = rig.set_parameters(gains=[k] * 3)
        assert [r.successful for r in results] == [True], results
        status = diagnostics_at(second)
        if hint(k):
            assert len(logged(k)) == 1, k
            assert status.level == DiagnosticStatus.WARN, status.message
            assert key_values(status)['stability_hint'] == hint(k)
        else:
            assert 'the sampled loop is' not in capfd.readouterr().err
            assert status.level == DiagnosticStatus.OK, status.message
            assert key_values(status)['stability_hint'] == 'ok'
    # Another change while the hint holds logs it again.
    results = rig.set_parameters(max_angular_velocity=10.0)
    assert [r.successful for r in results] == [True], results
    assert len(logged(30.0)) == 1


# 4. Not ready, stale, faults, recovery -----------------------------------------------------


@pytest.mark.parametrize('control_rate', [100.0, 0.0])
@pytest.mark.parametrize('received, missing', [
    ('actual_pose', 'desired_pose'), ('desired_pose', 'actual_pose')])
def test_with_one_pose_only_no_command_and_diagnostics_name_the_missing_one(
        make_rig, received, missing, control_rate):
    """With only one pose received nothing is published; diagnostics wait for the other."""
    rig = make_rig(sim_time=True, control_rate=control_rate)
    rig.set_clock(ms(1505))
    rig.send(received, pose_msg(Q_ACTUAL))
    # A control step (or the watchdog, every 50 ms) sees the pose, then the diagnostics
    # timer fires at the whole second.
    rig.set_clock(ms(1600))
    assert rig.spin_until(lambda: rig.node.diagnostic_status().message == (
        f'waiting for {missing}')), rig.node.diagnostic_status().message
    rig.set_clock(ms(2000))
    status = rig.diagnostics_after(ms(1505))
    assert status.level == DiagnosticStatus.WARN
    assert key_values(status)['state'] == 'waiting'
    assert key_values(status)['commands_published'] == '0'
    assert f'waiting for {missing}' in status.message
    assert received not in status.message
    assert rig.commands == []
    assert rig.errors == []


# The executors differ where the watchdog runs (event-driven); the timer case runs on the
# default one, which is the SingleThreadedExecutor on simulated time.
@pytest.mark.parametrize('control_rate, executor', [
    (100.0, 'auto'), (0.0, 'events'), (0.0, 'single_threaded')])
@pytest.mark.parametrize('stale', ['actual_pose', 'desired_pose'])
def test_stale_pose_publishes_one_zero_command_then_silence_and_recovers(
        make_rig, stale, control_rate, executor):
    """
    A pose older than its timeout gives one zero command, then none until it resumes.

    On simulated time, the timeouts 0.3 s: both poses until 1.6 s, then only the other one,
    every 0.1 to 0.2 s; the stale one is 0.35 s old at 1.95 s, the step that halts; it
    comes back at 2.305 s. The times lie on the grids of the control timer (10 ms), the
    watchdog (50 ms) and diagnostics (1 s), or off them where no step must be due.
    """
    rig = make_rig(sim_time=True, control_rate=control_rate, pose_timeout=0.3,
                   desired_pose_timeout=0.3, stamped_command=True, executor=executor)
    fresh = 'desired_pose' if stale == 'actual_pose' else 'actual_pose'
    both = ('desired_pose', 'actual_pose')
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    messages = {'actual_pose': pose_msg(Q_ACTUAL), 'desired_pose': pose_msg(Q_DESIRED)}
    commands = rig.commands

    def feed(t, topics):
        # Event-driven, an accepted actual_pose has given its command when send returns.
        rig.set_clock(ms(t))
        for topic in topics:
            rig.send(topic, messages[topic])

    feed(1505, both)
    for t in (1550, 1600):
        feed(t, both)
        wait_for_command_at(rig, ms(t))
    feed(1750, [fresh])
    if control_rate > 0.0 or fresh == 'actual_pose':
        wait_for_command_at(rig, ms(1750))
    feed(1950, [fresh])
    assert angular(wait_for_command_at(rig, ms(1950))) == ZERO
    published = rig.counters()['commands_published']
    for t in (2050, 2150, 2250):
        feed(t, [fresh])
        detail = f'stale: {stale} ({(t - 1600) / 1000:.3g} s old)'
        assert rig.spin_until(lambda: rig.node.diagnostic_status().message.startswith(
            detail)), rig.node.diagnostic_status().message
    assert rig.counters()['commands_published'] == published
    status = rig.diagnostics_after(ms(2000))

    feed(2305, both)
    for t in (2350, 2400):
        feed(t, both)
        wait_for_command_at(rig, ms(t))

    zeros = [i for i, c in enumerate(commands) if angular(c) == ZERO]
    assert [stamps(commands)[i] for i in zeros] == [ms(1950)]
    assert all(t <= ms(1750) for t in stamps(commands[:zeros[0]]))
    assert all(t >= ms(2305) for t in stamps(commands[zeros[0] + 1:]))
    for command in commands[:zeros[0]] + commands[zeros[0] + 1:]:
        assert_close(angular(command), expected)
    assert rig.counters()['commands_published'] == len(commands)
    assert status.level == DiagnosticStatus.ERROR
    assert key_values(status)['state'] == 'stale'
    assert stale in status.message
    assert fresh not in status.message
    assert rig.state() == 'active'


def test_a_target_sent_once_is_held_while_actual_pose_keeps_coming(make_rig):
    """With desired_pose_timeout 0, one desired_pose keeps commanding long after pose_timeout."""
    pose_timeout = 0.2
    rig = make_rig(sim_time=True, control_rate=0.0, pose_timeout=pose_timeout)
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    rig.set_clock(ms(1000))
    rig.send_desired(Q_DESIRED)
    # An actual_pose every 0.1 s, for 5 pose timeouts after the only desired_pose.
    for t in range(1000, 2100, 100):
        rig.set_clock(ms(t))
        command, _ = rig.send_actual(Q_ACTUAL)
        assert_close(angular(command), expected)
    assert len(rig.commands) == 11
    assert rig.state() == 'active'


def test_held_target_losing_actual_pose_stops_once_then_resumes_on_the_same_target(make_rig):
    """
    Stale actual_pose: one zero command; when it returns, the held target applies again.

    On simulated time, at 50 Hz: actual_pose at 1.005 s, 0.235 s old at the tick of 1.24 s
    (pose_timeout 0.2 s), and again at 1.305 s.
    """
    rig = make_rig(sim_time=True, control_rate=50.0, pose_timeout=0.2, stamped_command=True)
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity
    rig.set_clock(ms(1005))
    rig.send_desired(Q_DESIRED)
    rig.send('actual_pose', pose_msg(Q_ACTUAL))
    for t in (1020, 1040, 1060, 1200, 1240, 1280):
        rig.set_clock(ms(t))
        if t <= 1200:
            wait_for_command_at(rig, ms(t))
    assert angular(wait_for_command_at(rig, ms(1240))) == ZERO
    stopped = len(rig.commands)
    assert rig.spin_until(lambda: rig.node.diagnostic_status().message.startswith(
        'stale: actual_pose (0.275 s old)'))
    assert rig.state() == 'stale'
    assert rig.counters()['commands_published'] == stopped
    rig.set_clock(ms(1305))
    rig.send('actual_pose', pose_msg(Q_ACTUAL))
    for t in (1320, 1340, 1360):
        rig.set_clock(ms(t))
        wait_for_command_at(rig, ms(t))
    assert stamps(rig.commands) == [ms(t) for t in (
        1020, 1040, 1060, 1200, 1240, 1320, 1340, 1360)]
    assert [angular(c) for c in rig.commands].count(ZERO) == 1
    for command in rig.commands[:stopped - 1] + rig.commands[stopped:]:
        assert_close(angular(command), expected)


@pytest.mark.parametrize('command_frame', FRAMES)
def test_command_that_is_not_finite_gives_one_zero_command_a_count_and_a_fault(
        make_rig, capfd, command_frame):
    """
    A finite w_d of 1.5e308 per component makes w_d + K eps overflow: no such command.

    The node publishes one zero command and no more while the fault lasts, counts each
    step as rejected/command/non_finite_command, logs an error, and /diagnostics reports
    state fault at level ERROR; a sane desired_twist brings the commands back.
    """
    values = event_driven(command_frame=command_frame)
    huge = (1.5e308, -1.5e308, 0.0)
    with pytest.raises(ValueError, match='not finite'):
        expected_command(Q_ACTUAL, Q_DESIRED, huge, **values)
    rig = make_rig(sim_time=True, **values)
    key = 'rejected/command/non_finite_command'
    rig.set_clock(ms(1500))
    rig.send_desired(Q_DESIRED)
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED, **values)
                 .angular_velocity)
    rig.send_twist(huge)
    capfd.readouterr()

    command, _ = rig.send_actual(Q_ACTUAL, expect_error=False)
    assert angular(command) == ZERO and linear(command) == ZERO
    assert rig.counters()[key] == 1
    assert rig.state() == 'fault'
    published = rig.counters()['commands_published']
    rig.probe.actual_pub.publish(pose_msg(Q_ACTUAL))
    assert rig.spin_until(lambda: rig.counters()[key] == 2), 'second step not counted'
    assert rig.counters()['commands_published'] == published
    errors = [line for line in capfd.readouterr().err.splitlines()
              if 'no command: command is not finite' in line]
    assert errors and all('ERROR' in line for line in errors), errors

    rig.set_clock(ms(2000))
    status = rig.diagnostics_after(ms(1500))
    assert status.level == DiagnosticStatus.ERROR
    assert key_values(status)['state'] == 'fault'
    assert key_values(status)[key] == '2'
    assert 'command is not finite' in status.message

    rig.send_twist((0.1, 0.2, -0.3))
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected_command(
        Q_ACTUAL, Q_DESIRED, (0.1, 0.2, -0.3), **values).angular_velocity)
    assert rig.state() == 'active'
    assert rig.counters()[key] == 2


def test_rejection_warnings_come_at_most_once_a_second(make_rig, capfd):
    """
    Two hundred rejected messages in a row: at most one warning per second of their sending.

    The warning's throttle runs on the wall clock, so the bound is the time the test
    measured around the messages: at most elapsed + 1 lines, and at least one.
    """
    rig = make_rig(**event_driven())
    capfd.readouterr()
    start = time.monotonic()
    for _ in range(200):
        rig.send_rejected('actual_pose', pose_msg((float('nan'), 0.0, 0.0, 1.0)), 'non_finite')
    elapsed = time.monotonic() - start
    lines = [line for line in capfd.readouterr().err.splitlines()
             if 'rejected actual_pose' in line]
    assert 1 <= len(lines) <= elapsed + 1, (elapsed, lines)
    assert rig.rejected('actual_pose', 'non_finite') == 200


# 5. The parameter file ---------------------------------------------------------------------


def test_parameter_file_sets_every_declared_parameter_and_nothing_else():
    """config/orientation_controller.yaml sets exactly the parameters the node declares."""
    assert set(yaml_parameters(CONFIG)) == {spec.name for spec in parameters.CONTROLLER}


@pytest.mark.parametrize('source', ['config', 'non_default_copy'])
def test_parameter_file_loads_through_params_file_argument(make_context, tmp_path, source):
    """--ros-args --params-file gives every declared parameter the file's value and type."""
    path = CONFIG if source == 'config' else write_parameters(
        tmp_path / 'params.yaml', GOOD_VALUES)
    expected = yaml_parameters(path)
    if source == 'non_default_copy':
        assert all(expected[s.name] != s.default for s in parameters.CONTROLLER)
    node = OrientationController(
        context=make_context(), cli_args=['--ros-args', '--params-file', str(path)])
    try:
        for spec in parameters.CONTROLLER:
            value = node.get_parameter(spec.name).value
            if isinstance(spec.default, list):
                value = list(value)
                assert all(isinstance(v, float) for v in value)
            assert value == expected[spec.name], spec.name
            assert type(value) is type(spec.default), spec.name
    finally:
        node.destroy_node()


# 6. The installed executable ---------------------------------------------------------------


def test_executable_commands_then_publishes_zero_and_exits_zero_on_signal(
        make_context, ros_env, tmp_path):
    """
    On the SingleThreadedExecutor the executable commands, then on SIGINT sends zero, exits 0.

    test_faults.py sends SIGINT and SIGTERM to the executable on its default executor (the
    EventsExecutor); this is the other one. It answers a pose pair with the law's command
    and logs its command frame; after the signal exactly one zero command follows, the
    last one before its cmd_vel writer leaves the graph.
    """
    assert EXECUTABLE.is_file(), f'{EXECUTABLE} is not installed'
    probe = Probe(make_context())
    log_path = tmp_path / 'orientation_controller.log'
    expected = expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity

    def alive():
        assert proc.poll() is None, \
            f'exited early with status {proc.returncode}:\n{log_path.read_text()}'

    def feed():
        probe.desired_pub.publish(pose_msg(Q_DESIRED))
        probe.actual_pub.publish(pose_msg(Q_ACTUAL))

    with open(log_path, 'w') as log:
        proc = subprocess.Popen(
            [str(EXECUTABLE), '--ros-args', '--params-file', str(CONFIG),
             '-p', 'control_rate:=0.0', '-p', 'pose_timeout:=0.0',
             '-p', 'executor:=single_threaded'],
            env=ros_env, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log,
            stderr=subprocess.STDOUT)
    try:
        assert probe.spin_until(probe.connected, PROCESS_WAIT, check=alive), \
            f'the executable was not discovered:\n{log_path.read_text()}'
        assert probe.spin_until(lambda: len(probe.commands) >= 5, WAIT, feed, check=alive), \
            'no command'

        proc.send_signal(signal.SIGINT)
        assert probe.spin_until(
            lambda: proc.poll() is not None and angular(probe.commands[-1]) == ZERO
            and probe.command_sub.get_publisher_count() == 0, EXIT_WAIT), \
            f'no exit or no zero command after the signal:\n{log_path.read_text()}'
        assert proc.returncode == 0, log_path.read_text()
        assert 'commanding Twist on /cmd_vel in the body frame' in log_path.read_text()
        assert all(type(c) is Twist for c in probe.commands)
        assert [angular(c) == ZERO for c in probe.commands].count(True) == 1
        assert linear(probe.commands[-1]) == ZERO
        for command in probe.commands[:-1]:
            assert_close(angular(command), expected)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        probe.destroy()


# 7. Setpoints, numbers, orientation sources, frames, mismatches ----------------------------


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
    rig = make_rig(**values)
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
    rig.send_rejected('actual_pose', imu_msg(Q_ACTUAL, orientation_known=False),
                      'no_orientation')
    rig.send_rejected('actual_pose', imu_msg((0.0, 0.0, 0.0, 0.0)), 'zero_norm_quaternion')
    rig.send_rejected('actual_pose', imu_msg((float('nan'), 0.0, 0.0, 1.0)), 'non_finite')
    assert rig.counters()['commands_published'] == 0
    command, _ = rig.send_actual(Q_ACTUAL)
    assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity)


def test_odometry_frame_check_uses_its_header_frame(make_rig):
    """An Odometry whose header.frame_id is not frame_id is rejected as frame_mismatch."""
    rig = make_rig(**event_driven(actual_pose_type='odometry', frame_id='odom'))
    rig.send_desired(Q_DESIRED, frame_id='odom')
    rig.send_rejected('actual_pose', odometry_msg(Q_ACTUAL, frame_id='map'), 'frame_mismatch')
    command, _ = rig.send_actual(Q_ACTUAL, frame_id='odom', child_frame_id='odom')
    assert_close(angular(command), expected_command(Q_ACTUAL, Q_DESIRED).angular_velocity)


@pytest.mark.parametrize('stamped, expected_frame', [(False, None), (True, 'base_link')])
def test_default_command_is_in_the_body_frame(make_rig, stamped, expected_frame):
    """By default cmd_vel carries R^T w, and a stamped one names body_frame_id."""
    rig = make_rig(**event_driven(stamped_command=stamped))
    rig.send_desired(Q_DESIRED)
    command, error = rig.send_actual(Q_ACTUAL)
    R = Rotation.from_quat(Q_ACTUAL).as_matrix()
    world = expected_command(Q_ACTUAL, Q_DESIRED, command_frame='world').angular_velocity
    assert_close(angular(command), R.T @ np.asarray(world))
    assert error.header.frame_id == 'world'
    if stamped:
        assert command.header.frame_id == expected_frame


def _wait_for_unmatched(rig, topic, status_key):
    assert rig.spin_until(lambda: rig.status_values()[status_key] == '1'), \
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
            lambda: rig.status_values()['incompatible/desired_pose/qos'] != '0'), \
            'no incompatible-QoS event'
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
