"""The orientation_controller node in process (helpers.Rig): wiring, states, parameters."""

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Pose, PoseStamped, Twist, TwistStamped
from helpers import (
    angular, assert_close, control_settings, EVENT_DRIVEN, key_values, linear, ms, pose_msg,
    Q_ACTUAL, Q_DESIRED, stamp_ns, stamp_of, W_D)
from orientation_controller import control_law, sampled_loop
from orientation_controller.controller_node import OrientationController
from orientation_controller.core import ZERO
from orientation_controller.runtime import executor_name_for
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy


def command_of(q_actual=Q_ACTUAL, q_desired=Q_DESIRED, w_desired=ZERO, **values):
    return control_law.control_step(control_settings(**values), q_actual, q_desired, w_desired)


def stamps(commands):
    return [stamp_ns(c.header.stamp) for c in commands]


def wait_for_command_at(rig, t_ns):
    assert rig.spin_until(lambda: t_ns in stamps(rig.commands)), \
        f'no command stamped {t_ns} ns; stamps {stamps(rig.commands)}'
    return rig.commands[stamps(rig.commands).index(t_ns)]


@pytest.mark.parametrize('actual_pose_type, command_frame, values, command_frame_id', [
    ('pose_stamped', 'body', {'stamped_command': False}, None),
    ('pose_stamped', 'body', {}, 'base_link'), ('pose_stamped', 'world', {}, 'world'),
    ('odometry', 'body', {}, 'chassis'),
    ('imu', 'body', {'body_frame_id': 'unused'}, 'imu_link')])
def test_command_is_control_steps_and_its_header_names_the_command_frame(
        make_rig, actual_pose_type, command_frame, values, command_frame_id):
    """cmd_vel is control_step's command, ~/error its eps; a stamped one names the step's frame."""
    values = {'stamped_command': True, 'actual_pose_type': actual_pose_type,
              'command_frame': command_frame, 'gains': [2.0, 3.0, 4.0], **values, **EVENT_DRIVEN}
    rig = make_rig(values)
    rig.set_clock(ms(1250))
    rig.send_desired(Q_DESIRED)
    rig.send_twist(W_D)
    command = rig.send_actual(Q_ACTUAL)
    expected = command_of(w_desired=W_D, gains=values['gains'], command_frame=command_frame)
    assert type(command) is (TwistStamped if values['stamped_command'] else Twist)
    assert_close(angular(command), expected.angular_velocity)
    assert linear(command) == ZERO
    error = rig.errors[-1]
    assert_close((error.vector.x, error.vector.y, error.vector.z), expected.error)
    assert error.header.frame_id == 'world' and stamp_ns(error.header.stamp) == ms(1250)
    if command_frame_id is not None:
        assert command.header.frame_id == command_frame_id
        assert stamp_ns(command.header.stamp) == ms(1250)


def test_other_publishers_that_cannot_reach_an_input_are_counted_and_warned(
        make_rig, make_context):
    """A best-effort desired_pose and a Pose on actual_pose reach nothing: WARN, counted."""
    rig = make_rig(EVENT_DRIVEN)
    other = Node('mismatched_publishers', context=make_context())
    other.create_publisher(PoseStamped, 'desired_pose',
                           QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    other.create_publisher(Pose, 'actual_pose', 10)
    try:
        assert rig.spin_until(lambda: all(rig.status_values()[key] == '1' for key in (
            'unmatched_publishers/desired_pose', 'unmatched_publishers/actual_pose',
            'incompatible_qos/desired_pose'))), rig.status_values()
        status = rig.controller.diagnostic_status()
        assert status.level == DiagnosticStatus.WARN
        assert '1 incompatible publisher on desired_pose' in status.message
        assert '1 incompatible publisher on actual_pose' in status.message
        assert key_values(status)['unmatched_publishers/desired_twist'] == '0'
    finally:
        other.destroy_node()


def test_live_gain_change_applies_to_the_next_command(make_rig):
    """Gains set through the set_parameters service are used from the next command on."""
    rig = make_rig(EVENT_DRIVEN)
    rig.send_desired(Q_DESIRED)
    assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of().angular_velocity)
    for gains in ([2.0, 3.0, 4.0], [2.0, 0.5, 0.0, 0.5, 3.0, 0.0, 0.0, 0.0, 4.0]):
        rig.assert_set(gains=gains)
        assert rig.get_parameters(['gains']) == {'gains': gains}
        assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of(gains=gains).angular_velocity)


def test_live_stamped_command_change_switches_cmd_vel_unless_the_process_holds_it_as_twist(
        make_rig):
    """Set live, stamped_command changes cmd_vel's type, unless this Context reads it as Twist."""
    rig = make_rig({**EVENT_DRIVEN, 'frame_id': 'odom', 'command_frame': 'world'})
    rig.send_desired(Q_DESIRED, frame_id='')
    other = Node('same_process_listener', context=rig.node.context)
    other.create_subscription(Twist, 'cmd_vel', lambda msg: None, 10)
    try:
        [result] = rig.set_parameters(stamped_command=True)
        assert not result.successful
        assert result.reason.startswith('stamped_command: cannot change the type of cmd_vel')
        assert rig.get_parameters(['stamped_command']) == {'stamped_command': False}
        assert not rig.controller.core.config.stamped_command
        rig.wait_connected()
        assert type(rig.send_actual(Q_ACTUAL, frame_id='')) is Twist
    finally:
        other.destroy_node()
    for stamped in (True, False):
        rig.assert_set(stamped_command=stamped)
        rig.probe.subscribe_commands(stamped)
        rig.wait_connected()
        command = rig.send_actual(Q_ACTUAL, frame_id='')
        assert type(command) is (TwistStamped if stamped else Twist)
        assert_close(angular(command), command_of(command_frame='world').angular_velocity)
        if stamped:
            assert command.header.frame_id == 'odom'
    assert [p.topic_name for p in rig.node.publishers].count('/cmd_vel') == 1


def test_live_control_rate_change_replaces_the_timer(make_rig):
    """From control_rate 0 to 50 Hz commands come without new actual_pose, and back to 0."""
    rig = make_rig({**EVENT_DRIVEN, 'stamped_command': True})
    rig.set_clock(ms(1005))
    rig.send_desired(Q_DESIRED)
    rig.send_actual(Q_ACTUAL)
    rig.set_clock(ms(1295))
    rig.send_actual(Q_ACTUAL)
    rig.assert_set(control_rate=50.0)
    ticks = [ms(1295 + 20 * i) for i in range(1, 6)]
    for t in ticks:
        rig.set_clock(t)
        wait_for_command_at(rig, t)
    rig.assert_set(control_rate=0.0)
    rig.set_clock(ticks[-1] + ms(300))
    rig.send_actual(Q_ACTUAL)
    assert stamps(rig.commands) == [ms(1005), ms(1295)] + ticks + [ticks[-1] + ms(300)]
    assert rig.controller.commands_published == len(rig.commands)


def test_stability_hint_is_logged_on_each_change_and_once_when_it_clears(make_rig, capfd):
    """The node's hint of one period of delay is logged and in /diagnostics after each change."""
    def hint(k):
        return sampled_loop.stability_hint(
            control_settings(gains=[k] * 3), sampled_loop.LoopTiming(100.0))
    assert hint(30.0) and hint(40.0) and hint(2.0) is None
    rig = make_rig({'control_rate': 100.0, 'pose_timeout': 0.0, 'gains': [30.0] * 3})
    rig.set_clock(ms(1505))
    rig.send_desired(Q_DESIRED)
    rig.send('actual_pose', pose_msg(Q_ACTUAL))
    for k, second in ((30.0, 2), (40.0, 3), (2.0, 4), (30.0, 5)):
        if second > 2:
            rig.assert_set(gains=[k] * 3)
        status = rig.diagnostics_at(ms(1000 * second))
        log = capfd.readouterr().err
        # The level and message that a hint gives are test_diagnostics.py's.
        message = hint(k).message if hint(k) else 'ok'
        assert log.count(message if hint(k) else 'stability hint cleared') == 1, (k, log)
        assert second == 2 or f'set gains = [{k}, {k}, {k}]' in log
        assert key_values(status)['stability_hint'] == message
    rig.set_clock(ms(6000))
    assert 'stability hint cleared' not in capfd.readouterr().err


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


def test_with_one_pose_only_no_command_and_diagnostics_name_the_missing_one(make_rig):
    """With only actual_pose received nothing is published; diagnostics wait for the other."""
    # The other way round names actual_pose: test_core.py pins both details.
    rig = make_rig({'control_rate': 100.0})
    rig.set_clock(ms(1505))
    rig.send('actual_pose', pose_msg(Q_ACTUAL))
    rig.set_clock(ms(1600))
    status = rig.diagnostics_at(ms(2000))
    assert status.level == DiagnosticStatus.WARN
    assert key_values(status)['state'] == 'waiting'
    assert status.message == 'waiting for desired_pose'
    assert rig.commands == [] and rig.controller.commands_published == 0


@pytest.mark.parametrize('stale, control_rate', [('actual_pose', 100.0), ('desired_pose', 0.0)])
def test_stale_pose_publishes_one_zero_command_then_silence_and_recovers(
        make_rig, stale, control_rate):
    """A pose older than its timeout by receive time (stamped an hour ahead): one zero, no more."""
    fresh = 'desired_pose' if stale == 'actual_pose' else 'actual_pose'
    timeouts = {'actual_pose': 'pose_timeout', 'desired_pose': 'desired_pose_timeout'}
    rig = make_rig({'control_rate': control_rate, timeouts[stale]: 0.3, timeouts[fresh]: 0.0,
                    'stamped_command': True})
    future = stamp_of(ms(3_600_000))
    messages = {'actual_pose': pose_msg(Q_ACTUAL, stamp=future),
                'desired_pose': pose_msg(Q_DESIRED, stamp=future)}

    def feed(t, topics):
        rig.set_clock(ms(t))
        for topic in topics:
            rig.send(topic, messages[topic])
    feed(1550, ('desired_pose', 'actual_pose'))
    feed(1600, ('desired_pose', 'actual_pose'))
    wait_for_command_at(rig, ms(1600))
    feed(1950, [fresh])
    assert angular(wait_for_command_at(rig, ms(1950))) == ZERO
    status = rig.diagnostics_at(ms(2000))
    assert status.level == DiagnosticStatus.ERROR
    assert status.message.startswith(f'stale: {stale} ('), status.message
    assert fresh not in status.message
    feed(2250, [fresh])
    assert stamps(rig.commands)[-1] == ms(1950)
    feed(2305, ('desired_pose', 'actual_pose'))
    feed(2350, [fresh])
    wait_for_command_at(rig, ms(2350))
    assert [angular(c) for c in rig.commands].count(ZERO) == 1
    assert rig.state() == 'active'


def test_command_that_is_not_finite_gives_one_zero_command_a_count_and_a_fault(
        make_rig, capfd):
    """A w_d of 1.5e308 per component makes w_d + K eps overflow: no such command goes out."""
    huge = (1.5e308, -1.5e308, 0.0)
    with pytest.raises(ValueError, match='not finite'):
        command_of(w_desired=huge)
    rig = make_rig(EVENT_DRIVEN)
    key = 'rejected/command/non_finite_command'
    rig.set_clock(ms(1500))
    rig.send_desired(Q_DESIRED)
    rig.send_actual(Q_ACTUAL)
    rig.send_twist(huge)
    assert angular(rig.send_actual(Q_ACTUAL)) == ZERO
    assert rig.state() == 'fault' and rig.counters()[key] == 1
    rig.probe.actual_pub.publish(pose_msg(Q_ACTUAL))
    assert rig.spin_until(lambda: rig.counters()[key] == 2), 'second step not counted'
    assert rig.controller.commands_published == len(rig.commands) == 2
    errors = [line for line in capfd.readouterr().err.splitlines()
              if 'no command: command is not finite' in line]
    assert errors and all('ERROR' in line for line in errors), errors
    status = rig.diagnostics_at(ms(2000))
    assert status.level == DiagnosticStatus.ERROR
    assert key_values(status)['state'] == 'fault' and key_values(status)[key] == '2'
    rig.send_twist(W_D)
    assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of(w_desired=W_D).angular_velocity)
    assert rig.state() == 'active'
