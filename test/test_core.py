"""The ROS-free controller core (config, inputs, state machine), driven with times in ns."""

import math

from helpers import core_with, IDENTITY
from orientation_controller import control_law, conversions, parameters, so3
from orientation_controller.core import ControllerState, Halt, InputTracker
import pytest

S = 1_000_000_000  # ns per s
TARGET = so3.quaternion_from_rotation_vector(0.0, 0.0, 0.5)


def _core(**values):
    return core_with(**{'command_frame': 'world', **values})


def _fed(now=0, q_actual=IDENTITY, q_desired=TARGET, **values):
    core = _core(**values)
    core.inputs.accept_actual_pose(q_actual, 'world', '', now)
    core.inputs.accept_desired_pose(q_desired, 'world', now)
    return core


@pytest.mark.parametrize('name, value, message', [
    ('pose_timeout', -0.1, 'pose_timeout must be >= 0'), ('gains', None, 'gains has no value'),
    ('control_rate', parameters.MAX_CONTROL_RATE * 2, 'control_rate must be <='),
    ('twist_timeout', math.nan, 'twist_timeout must be finite'), ('executor', 'fast', 'executor'),
    ('actual_pose_type', 'tf', 'actual_pose_type must be one of'),
    ('pi_hysteresis', 0.6, 'pi_hysteresis must be <=')])
def test_config_refuses_invalid_values_with_the_reason(name, value, message):
    """from_values raises ValueError naming what is wrong, law settings included."""
    with pytest.raises(ValueError, match=message):
        core_with(**{name: value})


def test_waiting_until_both_poses_then_active_with_the_law_command():
    """WAITING names the missing poses and asks no zero command; then step gives the law's."""
    core = _core()
    assert core.step(0) == Halt(ControllerState.WAITING, 'waiting for actual_pose, desired_pose',
                                False)
    core.inputs.accept_desired_pose(TARGET, 'world', 0)
    assert core.step(0) == Halt(ControllerState.WAITING, 'waiting for actual_pose', False)
    core.inputs.accept_actual_pose(IDENTITY, 'world', '', 0)
    command = core.step(0)
    assert command == control_law.control_step(core.config.control, IDENTITY, TARGET)
    assert (core.state, core.detail, core.last_command) == (
        ControllerState.ACTIVE, 'active', command)


@pytest.mark.parametrize('topic, name', [('actual_pose', 'pose_timeout'),
                                         ('desired_pose', 'desired_pose_timeout')])
def test_a_pose_older_than_its_timeout_is_stale_once_with_one_zero_command(topic, name):
    """Past the timeout the step halts STALE; only the step that left ACTIVE asks a zero."""
    core = _fed(**{'pose_timeout': 0.0, name: 0.5})
    assert isinstance(core.step(S // 2), control_law.Command)
    halt = core.step(S // 2 + 1)
    assert halt == Halt(ControllerState.STALE, f'stale: {topic} (0.5 s old)', True)
    assert core.step(S) == Halt(ControllerState.STALE, f'stale: {topic} (1 s old)', False)
    assert core.check_inputs(S).zero_command is False
    getattr(core.inputs, f'accept_{topic}')(*{
        'actual_pose': (IDENTITY, 'world', '', S), 'desired_pose': (TARGET, 'world', S)}[topic])
    assert isinstance(core.step(S), control_law.Command)


def test_a_timeout_of_zero_never_goes_stale_and_both_stale_poses_are_named():
    """Timeouts of 0 (desired_pose_timeout's default) hold a pose; the detail names both."""
    core = _fed(pose_timeout=0.0)
    assert isinstance(core.step(10 ** 6 * S), control_law.Command)
    assert core.check_inputs(10 ** 6 * S) is None
    core = _fed(desired_pose_timeout=0.5)
    assert core.step(2 * S).detail == 'stale: actual_pose (2 s old), desired_pose (2 s old)'


@pytest.mark.parametrize('twist_timeout', [0.5, 0.0])
def test_the_feed_forward_is_used_while_fresh_and_zero_after_twist_timeout(twist_timeout):
    """w_d goes into the command until twist_timeout, then zero; 0 holds it for ever."""
    core = _fed(twist_timeout=twist_timeout, pose_timeout=0.0)
    core.inputs.accept_desired_twist((0.0, 1.0, 0.0), 0)
    law = core.config.control
    fresh = control_law.control_step(law, IDENTITY, TARGET, (0.0, 1.0, 0.0))
    assert core.step(S // 2) == fresh
    expected = fresh if twist_timeout == 0.0 else control_law.control_step(law, IDENTITY, TARGET)
    assert core.step(S // 2 + 1) == expected


def test_a_halt_from_active_asks_one_zero_command_and_from_other_states_none():
    """halt() gives zero_command only when it leaves ACTIVE."""
    core = _fed()
    core.step(0)
    assert core.halt(ControllerState.INACTIVE, 'deactivated') == Halt(
        ControllerState.INACTIVE, 'deactivated', True)
    for state in (ControllerState.INACTIVE, ControllerState.STALE, ControllerState.WAITING):
        core.set_state(state)
        assert core.halt(ControllerState.INACTIVE, 'again').zero_command is False
    assert (core.state, core.detail) == (ControllerState.INACTIVE, 'again')


def test_the_held_pi_side_goes_into_the_next_step_and_is_forgotten_on_a_halt():
    """Near pi the step's axis is held for the next; a halt or a set_state forgets it."""
    a = (0.0, 0.0, 1.0)
    core = _fed(q_desired=so3.quaternion_from_rotation_vector(0.0, 0.0, math.pi - 0.01))
    assert core.step(0).axis == pytest.approx(a)
    assert core.held_pi_axis == pytest.approx(a)
    # The target crosses pi: the held side keeps the command turning about +z.
    core.inputs.accept_desired_pose(
        so3.quaternion_from_rotation_vector(0.0, 0.0, -(math.pi - 0.01)), 'world', 0)
    assert core.step(0).angular_velocity[2] > 0.0
    core.step(S)  # stale: the halt forgets the side
    assert core.held_pi_axis is None
    core.inputs.accept_actual_pose(IDENTITY, 'world', '', S)
    assert core.step(S).angular_velocity[2] < 0.0
    core.set_state(ControllerState.INACTIVE)
    assert core.held_pi_axis is None and core.detail == 'inactive'


def test_a_clock_that_steps_back_counts_the_input_as_received_at_the_jump():
    """After a jump back to t, a pose goes stale pose_timeout after t, not never."""
    core = _fed(now=10 * S)
    assert isinstance(core.step(2 * S), control_law.Command)
    assert core.inputs.taken['actual_pose'] == 2 * S
    assert isinstance(core.step(2 * S + S // 2), control_law.Command)
    assert core.step(2 * S + S // 2 + 1).state is ControllerState.STALE


def test_reset_forgets_inputs_side_and_command():
    """reset() goes back to WAITING with no input, side or last command."""
    core = _fed()
    core.step(0)
    core.reset()
    assert (core.state, core.last_command, core.held_pi_axis) == (
        ControllerState.WAITING, None, None)
    assert core.inputs.received == dict.fromkeys(('actual_pose', 'desired_pose', 'desired_twist'))


def test_the_pose_interval_is_the_second_largest_of_this_window_and_the_last():
    """One long gap is a stall, not the pose timing; two are; both windows roll away."""
    inputs = InputTracker()
    for ms in (0, 10, 60, 70, 0):  # intervals of 10, 50 and 10 ms; a step back counts none
        inputs.accept_actual_pose(IDENTITY, 'world', '', ms * S // 1000)
    inputs.accept_desired_pose(TARGET, 'world', 10 * S)
    assert inputs.pose_interval == pytest.approx(0.01)
    inputs.accept_actual_pose(IDENTITY, 'world', '', S // 20)
    inputs.accept_actual_pose(IDENTITY, 'world', '', S // 10)
    assert inputs.pose_interval == pytest.approx(0.05)
    inputs.roll_window()
    inputs.accept_actual_pose(IDENTITY, 'world', '', S // 10 + S // 50)
    assert inputs.pose_interval == pytest.approx(0.05)
    inputs.roll_window()
    assert (inputs.pose_interval, inputs.pose_arrival_age) == (None, None)


def test_stamped_ages_count_from_the_stamp_and_a_zero_stamp_from_the_arrival():
    """With stamps a pose stamped 0.4 s before it arrives is stale 0.1 s later."""
    core = _fed(input_age_source='stamp')
    assert core.taken_at('actual_pose', 0, 5 * S) == 5 * S
    assert core.inputs.zero_stamped == {'actual_pose'}
    for stamp in (4 * S, 5 * S):  # the largest age on arrival that happened twice
        taken = core.taken_at('actual_pose', stamp, stamp + 4 * S // 10)
        core.accept_actual_pose(IDENTITY, 'world', '', stamp + 4 * S // 10, taken, stamp)
    assert core.inputs.pose_arrival_age == pytest.approx(0.4)
    assert isinstance(core.step(5 * S + S // 2), control_law.Command)
    assert core.step(5 * S + S // 2 + 1).state is ControllerState.STALE
    assert _core().taken_at('actual_pose', 5 * S, 7 * S) == 7 * S


@pytest.mark.parametrize('source', ['receive', 'stamp'])
def test_future_stamps_and_out_of_order_poses_are_refused_until_the_stream_restarts(source):
    """Ahead of the clock past the tolerance (stamps only); older than the latest (both)."""
    core = _core(input_age_source=source, pose_timeout=0.5)
    core.accept_actual_pose(IDENTITY, 'world', '', 10 * S, 10 * S, 10 * S)
    with pytest.raises(conversions.RejectedMessage) as caught:
        core.taken_at('actual_pose', 10 * S - 1, 10 * S + 1)
    assert caught.value.reason == conversions.OUT_OF_ORDER
    ahead = 10 * S + S // 10
    if source == 'stamp':
        assert core.taken_at('desired_twist', ahead, ahead - S // 20) == ahead
        with pytest.raises(conversions.RejectedMessage, match='0.06 s ahead') as caught:
            core.taken_at('desired_twist', ahead, ahead - S // 100 * 6)
        assert caught.value.reason == conversions.FUTURE_STAMP
    else:
        assert core.taken_at('desired_twist', ahead, 0) == 0
    # Half a second after the latest pose, or after the clock stepped back: a new stream.
    restarted = 10 * S + S // 2
    assert core.taken_at('actual_pose', S, restarted) == (S if source == 'stamp' else restarted)
    assert core.taken_at('actual_pose', S, S) == S


def test_a_mounted_sensor_gives_the_body_orientation_and_names_no_body_frame():
    """q_sensor = q_body M is stored as q_body; the command is that of the body itself."""
    mounting = so3.quaternion_from_rotation_vector(0.0, math.pi, 0.0)
    body = so3.quaternion_from_rotation_vector(0.3, -0.2, 0.1)
    core = _fed(sensor_mounting=list(mounting), command_frame='body')
    core.accept_actual_pose(so3.quaternion_multiply(body, mounting), 'world', 'imu_link', 0)
    assert core.inputs.actual == pytest.approx(body)
    assert core.step(0).angular_velocity == pytest.approx(control_law.control_step(
        core.config.control, body, TARGET).angular_velocity, abs=1e-15)
    assert core.command_frame_id() == 'base_link'


@pytest.mark.parametrize('moved, kept', [(0.04, True), (0.06, False)])
def test_a_new_target_forgets_the_held_pi_side_when_it_moved_more_than_the_band(moved, kept):
    """A target at pi - 0.9 h about another axis is stepped to as from rest (h = 0.05)."""
    core = _fed(q_desired=so3.quaternion_from_rotation_vector(0.0, 0.0, math.pi - 0.01))
    core.step(0)
    nearby = so3.quaternion_multiply(
        so3.quaternion_from_rotation_vector(moved, 0.0, 0.0), core.inputs.desired)
    core.accept_desired_pose(nearby, 'world', 0)
    assert (core.held_pi_axis is not None) is kept
    far = [c * (math.pi - 0.045) / math.hypot(1.0, -0.1) for c in (1.0, 0.0, -0.1)]
    core.accept_desired_pose(so3.quaternion_from_rotation_vector(*far), 'world', 0)
    assert core.step(0).error_angle == pytest.approx(math.pi - 0.045)


def test_with_prediction_the_step_uses_the_pose_carried_forward_by_the_commands():
    """A pose 10 ms old is turned by the command held since: the step sees where it is now."""
    core = _fed(pose_prediction=True)
    w = core.step(0).angular_velocity
    core.record_command(w, 0)
    moved = so3.quaternion_from_rotation_vector(*(c * 0.01 for c in w))
    assert core.step(S // 100).error == pytest.approx(control_law.control_step(
        core.config.control, moved, TARGET).error, abs=1e-15)
    assert _fed().step(S // 100).error == pytest.approx((0.0, 0.0, 0.5))


@pytest.mark.parametrize('topic, frame_id, other, source', [
    *[(topic, 'world', '', 'the frame_id parameter')
      for topic in ('desired_pose', 'actual_pose', 'desired_twist')],
    ('desired_pose', '', 'world', 'the frame of actual_pose'),
    ('actual_pose', '', 'world', 'the frame of desired_pose')])
def test_a_frame_mismatch_names_where_the_expected_frame_came_from(
        topic, frame_id, other, source):
    """The frame_id parameter wins; without it, the other pose's frame; the source is named."""
    inputs = InputTracker()
    inputs.accept_actual_pose(IDENTITY, other if topic == 'desired_pose' else '', '', 0)
    inputs.accept_desired_pose(TARGET, other if topic == 'actual_pose' else '', 0)
    with pytest.raises(conversions.RejectedMessage) as caught:
        inputs.check_frame(topic, 'map', frame_id)
    assert caught.value.reason == conversions.FRAME_MISMATCH
    assert str(caught.value) == f"frame_id 'map' is not 'world' ({source})"
    inputs.check_frame(topic, 'world', frame_id)
    inputs.check_frame(topic, '', frame_id)
    InputTracker().check_frame(topic, 'map', '')  # no frame_id, no other frame: any frame


@pytest.mark.parametrize('command_frame, frame_id, body, expected', [
    ('body', '', 'imu_link', 'imu_link'), ('body', '', '', 'base_link'),
    ('world', 'world', 'imu_link', 'world'), ('world', '', '', 'odom')])
def test_command_and_world_frame_ids(command_frame, frame_id, body, expected):
    """Body: the measurement's body frame, else body_frame_id; world: frame_id, else the poses'."""
    core = _core(command_frame=command_frame, frame_id=frame_id)
    core.inputs.accept_actual_pose(IDENTITY, 'odom' if frame_id == '' else 'world', body, 0)
    assert core.command_frame_id() == expected
    assert core.world_frame_id() == (frame_id or 'odom')
    desired_only = _core()
    desired_only.inputs.accept_desired_pose(TARGET, 'map', 0)
    assert desired_only.world_frame_id() == 'map'
