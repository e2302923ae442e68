"""The managed (lifecycle) controller: transitions in process, then through services."""

import math
import time

from helpers import (
    angular, assert_close, control_settings, EVENT_DRIVEN, Executables, IDENTITY, pose_msg, Probe,
    Q_ACTUAL, quaternion_about, stamp_ns, stop)
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from orientation_controller import control_law
from orientation_controller.core import ZERO
from orientation_controller.managed_controller_node import ManagedOrientationController
import pytest
from rclpy.lifecycle import TransitionCallbackReturn

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
Q_DESIRED = IDENTITY
Q_NEAR_PI = quaternion_about((0.0, 0.0, 1.0), math.pi - 0.01)


def command_of(q_actual=Q_ACTUAL):
    return control_law.control_step(control_settings(), q_actual, Q_DESIRED).angular_velocity


@pytest.fixture
def managed_rig(make_rig):
    return make_rig(EVENT_DRIVEN, node_class=ManagedOrientationController)


def test_transitions_make_endpoints_command_only_while_active_and_stop_with_one_zero(
        managed_rig):
    """Endpoints from configure, commands while active; deactivate and shutdown send one zero."""
    rig, node = managed_rig, managed_rig.node
    assert not rig.controller.endpoints.created and rig.state() == 'unconfigured'
    assert node.trigger_configure() == SUCCESS
    assert rig.controller.endpoints.created and rig.state() == 'inactive'
    rig.wait_connected()
    rig.send_desired(Q_DESIRED)
    rig.send('actual_pose', pose_msg(Q_ACTUAL))
    assert node.trigger_activate() == SUCCESS
    assert rig.state() == 'waiting'
    assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of())
    rig.send_actual(Q_NEAR_PI)
    assert rig.controller.core.held_pi_axis is not None
    assert node.trigger_deactivate() == SUCCESS
    assert rig.spin_until(lambda: len(rig.commands) == 3)
    assert angular(rig.commands[-1]) == ZERO
    assert rig.controller.core.held_pi_axis is None and rig.state() == 'inactive'
    rig.send('actual_pose', pose_msg(Q_ACTUAL))
    assert rig.controller.commands_published == 3
    assert node.trigger_cleanup() == SUCCESS
    assert not rig.controller.endpoints.created and rig.state() == 'unconfigured'
    assert rig.spin_until(lambda: rig.probe.node.count_publishers('/cmd_vel') == 0)
    assert [p for p in node.publishers if p.topic_name == '/cmd_vel'] == []
    assert node.trigger_configure() == SUCCESS and node.trigger_activate() == SUCCESS
    rig.wait_connected()
    rig.send_desired(Q_DESIRED)
    assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of())
    assert node.trigger_shutdown() == SUCCESS
    assert rig.spin_until(lambda: len(rig.commands) == 5)
    assert angular(rig.commands[-1]) == ZERO and rig.state() == 'finalized'
    assert not rig.controller.endpoints.created
    assert rig.controller.commands_published == 5


@pytest.mark.parametrize('start_up, fix, reason', [
    ({'gains': [1.0, -1.0, 1.0]}, {'gains': [1.0, 1.0, 1.0]},
     'diagonal gains must be positive, got [1.0, -1.0, 1.0]'),
    ({'control_rate': 1e9}, {'control_rate': 0.0},
     'control_rate (start-up value refused: control_rate: start-up value 1000000000.0 '
     'refused: outside its range 0.0 to 5000.0)'),
    ({'executor': 'multi_threaded'}, None,
     'executor (start-up value refused: executor must be one of auto, events, '
     "single_threaded, got 'multi_threaded')"),
], ids=['negative_gain', 'control_rate_out_of_range', 'unknown_read_only_executor'])
def test_an_invalid_start_up_value_fails_configure_until_it_is_set(
        make_rig, capfd, start_up, fix, reason):
    """Configure fails, saying why, until the value is set (a read-only one: until a restart)."""
    rig = make_rig({**EVENT_DRIVEN, **start_up}, node_class=ManagedOrientationController)
    assert rig.node.trigger_configure() == FAILURE
    assert rig.state() == 'unconfigured' and not rig.controller.endpoints.created
    log = capfd.readouterr().err
    assert f'configure failed, invalid parameters: {reason}' in log, log
    if fix is None:
        assert 'until the node is restarted with a valid executor (read-only)' in log
        [result] = rig.set_parameters(executor='events')
        assert not result.successful and 'read-only' in result.reason
        assert rig.node.trigger_configure() == FAILURE
    else:
        rig.assert_set(**fix)
        assert rig.node.trigger_configure() == SUCCESS
        assert rig.state() == 'inactive'
    assert rig.commands == []


def test_the_executable_goes_through_the_lifecycle_services(make_context, ros_env, tmp_path):
    """~/change_state: configure, activate, deactivate (one zero), shutdown; SIGINT exits 0."""
    probe = Probe(make_context(), stamped=True, name='lifecycle_manager')
    change = probe.node.create_client(ChangeState, '/orientation_controller/change_state')
    get_state = probe.node.create_client(GetState, '/orientation_controller/get_state')
    commands = probe.commands

    def feed():
        probe.desired_pub.publish(pose_msg(Q_DESIRED))
        probe.actual_pub.publish(pose_msg(Q_ACTUAL))

    def call(client, request, repeat=False):
        return probe.call(client, request, feed, repeat)

    def transition(transition_id):
        assert call(change, ChangeState.Request(transition=Transition(id=transition_id))).success
        return call(get_state, GetState.Request()).current_state.label
    with Executables(ros_env, tmp_path) as executables:
        process = executables.start('managed_orientation_controller', '-p',
                                    'stamped_command:=true', '-p', 'pose_timeout:=0.0')
        try:
            assert call(get_state, GetState.Request(), repeat=True).current_state.label == (
                'unconfigured')
            # A label that names no transition is refused and changes nothing.
            assert not call(change, ChangeState.Request(
                transition=Transition(label='no_such_transition')), repeat=True).success
            assert transition(Transition.TRANSITION_CONFIGURE) == 'inactive'
            activated = time.time_ns()
            assert transition(Transition.TRANSITION_ACTIVATE) == 'active'
            assert probe.spin_until(lambda: len(commands) >= 3, feed=feed), process.log()
            assert_close(angular(commands[-1]), command_of())
            assert transition(Transition.TRANSITION_DEACTIVATE) == 'inactive'
            assert probe.spin_until(lambda: angular(commands[-1]) == ZERO, feed=feed)
            count = len(commands)
            assert transition(Transition.TRANSITION_INACTIVE_SHUTDOWN) == 'finalized'
            stop(process, wait=lambda condition, wait_s: probe.spin_until(condition, wait_s, feed))
        finally:
            probe.destroy()
    assert len(commands) == count
    assert [angular(c) for c in commands].count(ZERO) == 1
    assert all(stamp_ns(c.header.stamp) >= activated for c in commands)
