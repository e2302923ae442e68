"""The controller's DiagnosticStatus and the StatusReporter's log lines, without DDS."""

from unittest.mock import call, Mock

from diagnostic_msgs.msg import DiagnosticStatus
from helpers import core_with, key_values
from orientation_controller import control_law, parameters, sampled_loop
from orientation_controller.core import ControllerConfig, ControllerState, INPUT_TOPICS
from orientation_controller.diagnostics import (
    controller_status, GraphCounts, InputCounters, NON_FINITE_COMMAND, StatusReporter)
from orientation_controller.sampled_loop import LoopTiming
import pytest

DEFAULTS = {spec.name: spec.default for spec in parameters.CONTROLLER}
NO_GRAPH = GraphCounts('/cmd_vel', 1, 0, {})
DROPOUT_ADVICE = ('a pose dropout runs the loop open long enough to overshoot; lower '
                  'pose_timeout or set pose_prediction')
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def _core(state=ControllerState.ACTIVE, **values):
    core = core_with(**values)
    if state is not ControllerState.WAITING:
        core.set_state(state)
    return core


def _status(core=None, counters=None, hint=None, graph=NO_GRAPH):
    return controller_status('orientation_controller', '/orientation_controller',
                             core or _core(), counters or InputCounters(), hint, graph, 7)


@pytest.mark.parametrize('state, level', [
    (ControllerState.ACTIVE, OK), (ControllerState.INACTIVE, OK),
    (ControllerState.WAITING, WARN), (ControllerState.STALE, ERROR),
    (ControllerState.FAULT, ERROR)])
def test_the_level_follows_the_state_and_the_message_is_its_detail(state, level):
    """ERROR while stale or in fault, WARN while waiting, else OK; the message is the detail."""
    status = _status(_core(state))
    assert (status.level, status.message) == (level, _core(state).detail)
    assert status.name == 'orientation_controller: orientation control'
    assert key_values(status)['state'] == state.value


@pytest.mark.parametrize('actual_pose_type, source', [
    ('pose_stamped', 'receive'), ('odometry', 'receive'), ('imu', 'receive'),
    ('pose_stamped', 'stamp')])
def test_only_keys_that_can_be_non_zero_are_reported(actual_pose_type, source):
    """No incompatible/*/type, no_orientation only for imu, future_stamp only with stamps."""
    keys = set(key_values(_status(_core(actual_pose_type=actual_pose_type,
                                        input_age_source=source))))
    imu = actual_pose_type == 'imu'
    assert not [key for key in keys if key.startswith('incompatible/')]
    rejected = {key for key in keys if key.startswith('rejected/')}
    assert rejected == {
        'rejected/actual_pose/non_finite', 'rejected/actual_pose/zero_norm_quaternion',
        'rejected/actual_pose/' + ('no_orientation' if imu else 'frame_mismatch'),
        'rejected/actual_pose/out_of_order',
        'rejected/desired_pose/non_finite', 'rejected/desired_pose/zero_norm_quaternion',
        'rejected/desired_pose/frame_mismatch', 'rejected/desired_twist/non_finite',
        'rejected/desired_twist/frame_mismatch', f'rejected/command/{NON_FINITE_COMMAND}'} | {
        f'rejected/{topic}/future_stamp' for topic in INPUT_TOPICS if source == 'stamp'} | {
        f'rejected/{topic}/{reason}' for topic, reasons in (
            ('desired_direction', 'non_finite zero_norm_vector frame_mismatch no_pointing_axis'
             + (' future_stamp' if source == 'stamp' else '')),
            ('desired_point', 'non_finite frame_mismatch no_pointing_axis'
             + (' future_stamp' if source == 'stamp' else '') + (' no_position' if imu else '')),
            ('desired_trajectory', 'non_finite frame_mismatch not_one_joint zero_norm_quaternion '
             'times_not_increasing too_many_points no_points partial_velocities'))
        for reason in reasons.split()}


def test_the_values_report_the_last_command_the_settings_and_the_pose_interval():
    """error_angle, saturated, gains, control_rate, pose_interval and the counts."""
    core = _core(ControllerState.WAITING, max_angular_velocity=0.1, gains=[1.0, 2.0, 3.0])
    values = key_values(_status(core))
    assert (values['error_angle'], values['saturated'], values['pose_interval']) == (
        'none', 'False', 'none')
    for now in (0, 20_000_000, 40_000_000):  # the largest interval that happened twice
        core.inputs.accept_actual_pose((0.0, 0.0, 0.0, 1.0), 'world', '', now)
    core.inputs.accept_desired_pose((0.0, 0.0, 0.6, 0.8), 'world', 20_000_000)
    core.step(20_000_000)
    values = key_values(_status(core))
    assert values['error_angle'] == f'{core.last_command.error_angle:.6g}'
    assert (values['saturated'], values['pose_interval']) == ('True', '0.02')
    assert values['gains'] == '1, 0, 0, 0, 2, 0, 0, 0, 3'
    assert (values['control_rate'], values['commands_published']) == ('100', '7')
    assert (values['command_frame'], values['actual_pose_type']) == ('body', 'pose_stamped')
    assert values['stability_hint'] == 'ok'


def test_graph_problems_warn_and_are_in_the_message():
    """Two publishers, a cmd_vel subscriber of the other type, unmatched publishers warn."""
    graph = GraphCounts('/cmd_vel', 2, 1, {'actual_pose': 3, 'desired_pose': 0})
    counters = InputCounters()
    counters.count_incompatible_qos('desired_twist')
    status = _status(graph=graph, counters=counters)
    assert status.level == WARN
    assert status.message == (
        'active; 2 publishers on /cmd_vel; 1 subscriber of /cmd_vel expects another message '
        'type (stamped_command); 3 incompatible publishers on actual_pose')
    values = key_values(status)
    assert (values['cmd_vel_publishers'], values['cmd_vel_subscribers_of_other_type']) == (
        '2', '1')
    assert (values['unmatched_publishers/actual_pose'],
            values['unmatched_publishers/desired_twist']) == ('3', '0')
    assert values['incompatible_qos/desired_twist'] == '1'
    other_type_only = _status(graph=GraphCounts('/cmd_vel', 1, 2, {}))
    assert other_type_only.level == WARN
    assert '2 subscribers of /cmd_vel expect another message type' in other_type_only.message


def test_a_stability_hint_warns_and_is_reported_in_full():
    """A hint raises OK to WARN (ERROR stays ERROR); its message is the stability_hint value."""
    hint = sampled_loop.StabilityHint(sampled_loop.LoopBehaviour.UNSTABLE, 'the loop is bad')
    status = _status(hint=hint)
    assert (status.level, key_values(status)['stability_hint']) == (WARN, 'the loop is bad')
    assert status.message == 'active; gains too high for the sampled loop (see stability_hint)'
    assert _status(_core(ControllerState.FAULT), hint=hint).level == ERROR


def test_the_reporter_judges_a_timing_once_within_its_rounding_step(monkeypatch):
    """Intervals within 5 % of each other are judged once, a settings change always."""
    judged = []
    monkeypatch.setattr(sampled_loop, 'stability_hint', lambda s, t: judged.append(t))
    reporter = StatusReporter(Mock(spec=['warning', 'info']))
    settings = control_law.ControlSettings()
    for interval, changed in ((0.02001, False), (0.02002, False), (0.02002, True), (0.03, False)):
        reporter.update_hint(settings, LoopTiming(250.0, interval, 0.01), changed)
    assert [t.pose_interval for t in judged] == pytest.approx([0.0201] * 2 + [0.03], rel=0.05)
    assert len({t.pose_interval for t in judged}) == 2 and judged[0].pose_age >= 0.01


def test_a_pose_timeout_long_enough_for_an_open_loop_overshoot_is_warned_about_once():
    """lambda_max(K) pose_timeout > 1 without prediction: a dropout would overshoot."""
    logger = Mock(spec=['warning', 'info'])
    reporter = StatusReporter(logger)
    for values in ({'gains': [3.0] * 3}, {'gains': [3.0] * 3, 'control_rate': 50.0},
                   {'gains': [3.0] * 3, 'pose_prediction': True}, {'pose_timeout': 0.3},
                   {'gains': [3.0] * 3}, {}):
        reporter.update_dropout_warning(
            ControllerConfig.from_values({**DEFAULTS, **values}).dropout_warning())
    warning = call.warning(f'lambda_max(K) * pose_timeout = 1.5 > 1: {DROPOUT_ADVICE}')
    assert logger.mock_calls == [warning, warning]


def test_the_reporter_logs_a_hint_on_a_settings_change_or_a_new_verdict_and_its_clearing():
    """A hint is logged when new, on a settings change and on a new verdict; cleared once."""
    logger = Mock(spec=['warning', 'info'])
    reporter = StatusReporter(logger)
    high = control_law.ControlSettings(gains=(150.0,) * 3)
    reporter.update_hint(high, LoopTiming(250.0, 0.02), settings_changed=True)
    assert reporter.hint.verdict is sampled_loop.LoopBehaviour.UNSTABLE
    unstable = call.warning(reporter.hint.message)
    reporter.update_hint(high, LoopTiming(250.0, 0.0201), settings_changed=False)
    assert logger.mock_calls == [unstable]
    reporter.update_hint(high, LoopTiming(250.0, 0.0201), settings_changed=True)
    assert logger.mock_calls == [unstable, call.warning(reporter.hint.message)]
    reporter.update_hint(high, LoopTiming(250.0, 0.004), settings_changed=False)
    assert reporter.hint.verdict is sampled_loop.LoopBehaviour.OSCILLATORY
    assert logger.mock_calls[2:] == [call.warning(reporter.hint.message)]
    low = control_law.ControlSettings(gains=(1.0,) * 3)
    reporter.update_hint(low, LoopTiming(250.0, 0.004), settings_changed=True)
    reporter.update_hint(low, LoopTiming(250.0, 0.004), settings_changed=False)
    assert reporter.hint is None
    assert logger.mock_calls[3:] == [
        call.info('stability hint cleared: the sampled loop is monotone')]


def test_the_reporter_warns_about_unmatched_publishers_and_readers_of_the_other_type():
    """Each graph problem is one throttled warning naming the topic and the count."""
    logger = Mock(spec=['warning', 'info'])
    StatusReporter(logger, throttle=2.0).warn_about(
        GraphCounts('/ns/cmd_vel', 1, 1, {'actual_pose': 2, 'desired_pose': 0}))
    StatusReporter(logger).warn_about(NO_GRAPH)
    assert [(name, len(args), kwargs) for name, args, kwargs in logger.mock_calls] == [
        ('warning', 1, {'throttle_duration_sec': 2.0})] * 2
    assert logger.mock_calls[0].args[0].startswith('2 publishers on actual_pose not connected')
    assert logger.mock_calls[1].args[0].startswith(
        '1 subscriber of /ns/cmd_vel expects another message')
