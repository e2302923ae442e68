"""Malformed inputs counted, warned and kept from the law; refused parameter values."""

import functools
import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from helpers import (
    ACTUAL_MESSAGES, angular, assert_close, control_settings, imu_msg, ms, pose_msg, Q_ACTUAL,
    Q_DESIRED, quaternion_about, stamp_of, twist_msg, unit, W_D, write_parameters)
from orientation_controller import control_law, conversions, parameters
from orientation_controller.controller_node import OrientationController
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

NAN, INF = float('nan'), float('inf')
SUBNORMAL = 5e-324
LONG_FRAME = 'f' * 10_000
EVENT_DRIVEN = {'control_rate': 0.0, 'pose_timeout': 0.0, 'twist_timeout': 0.0,
                'frame_id': 'world'}
NOW = 10 * 10 ** 9  # the clock of a rig whose ages come from stamps

# The float fields of each input message, as attribute paths.
POSE = [f'{part}.{c}' for part in ('position', 'orientation') for c in 'xyz'] + ['orientation.w']
FIELDS = {'pose_stamped': ['pose.' + f for f in POSE],
          'odometry': ['pose.pose.' + f for f in POSE],
          'imu': [f'orientation.{c}' for c in 'xyzw'],
          'desired_twist': [f'twist.{part}.{c}' for part in ('linear', 'angular') for c in 'xyz']}


def with_field(msg, path, value):
    """Return msg with the float field at path ('pose.position.x') set to value."""
    *parents, name = path.split('.')
    setattr(functools.reduce(getattr, parents, msg), name, value)
    return msg


def good_msg(topic, actual_pose_type, value=None, **fields):
    """Return a valid message of topic: Q_ACTUAL, Q_DESIRED or W_D unless value is given."""
    if topic == 'desired_twist':
        return twist_msg(W_D if value is None else value, **fields)
    if topic == 'desired_pose':
        return pose_msg(Q_DESIRED if value is None else value, **fields)
    return ACTUAL_MESSAGES[actual_pose_type][1](Q_ACTUAL if value is None else value, **fields)


def bad_messages(topic, actual_pose_type, stamped=False):
    """Return {reason: [messages]} to reject on topic; the stamps are relative to NOW."""
    kind = 'desired_twist' if topic == 'desired_twist' else (
        'pose_stamped' if topic == 'desired_pose' else actual_pose_type)
    non_finite = [with_field(good_msg(topic, actual_pose_type), field, NAN)
                  for field in FIELDS[kind]]
    non_finite += [with_field(good_msg(topic, actual_pose_type), FIELDS[kind][0], INF),
                   with_field(good_msg(topic, actual_pose_type), FIELDS[kind][-1], -INF)]
    bad = {conversions.NON_FINITE: non_finite}
    if kind == 'imu':
        flag = good_msg(topic, kind)
        flag.orientation_covariance[0] = NAN
        bad[conversions.NON_FINITE].append(flag)
        bad[conversions.NO_ORIENTATION] = [imu_msg(Q_ACTUAL, orientation_known=False)]
    else:
        bad[conversions.FRAME_MISMATCH] = [good_msg(topic, kind, frame_id='map')]
    if kind != 'desired_twist':
        bad[conversions.ZERO_NORM_QUATERNION] = [
            good_msg(topic, kind, q) for q in (
                (0.0, 0.0, 0.0, 0.0), (SUBNORMAL,) * 4, tuple(1e-300 * c for c in Q_ACTUAL))]
    if topic == 'actual_pose':
        bad[conversions.OUT_OF_ORDER] = [good_msg(topic, kind, stamp=stamp_of(NOW - 1))]
    if stamped:
        bad[conversions.FUTURE_STAMP] = [good_msg(topic, kind, stamp=stamp_of(NOW + ms(60)))]
    return bad


def command_of(q_actual=Q_ACTUAL, q_desired=Q_DESIRED, w_desired=W_D):
    return control_law.control_step(
        control_settings(), unit(q_actual), unit(q_desired), w_desired).angular_velocity


@pytest.fixture(scope='module')
def rig_of(make_module_rig):
    """Return a function of actual_pose_type: a node of the module, reset, targets sent."""
    made = {}

    def rig_of(actual_pose_type='pose_stamped', input_age_source='receive', targets=True):
        key = (actual_pose_type, input_age_source)
        if key not in made:
            made[key] = make_module_rig({**EVENT_DRIVEN, 'actual_pose_type': actual_pose_type,
                                         'input_age_source': input_age_source})
            if input_age_source == 'stamp':
                made[key].set_clock(NOW)
        rig = made[key]
        rig.controller.core.reset()
        if targets:
            rig.send('desired_pose', pose_msg(Q_DESIRED))
            rig.send('desired_twist', twist_msg(W_D))
        return rig
    return rig_of


@pytest.mark.parametrize('topic, actual_pose_type, input_age_source', [
    ('actual_pose', 'pose_stamped', 'receive'), ('actual_pose', 'odometry', 'receive'),
    ('actual_pose', 'imu', 'receive'), ('desired_pose', 'pose_stamped', 'receive'),
    ('desired_twist', 'pose_stamped', 'receive'), ('actual_pose', 'pose_stamped', 'stamp'),
    ('desired_pose', 'pose_stamped', 'stamp'), ('desired_twist', 'pose_stamped', 'stamp')])
def test_every_rejection_reason_is_counted_once_and_keeps_the_message_from_the_law(
        rig_of, topic, actual_pose_type, input_age_source):
    """Each reason (non-finite: in each field) is counted alone; the next pose gets the law's."""
    rig = rig_of(actual_pose_type, input_age_source)
    stamped = input_age_source == 'stamp'
    bad = bad_messages(topic, actual_pose_type, stamped)
    assert set(bad) == set(conversions.rejection_reasons(topic, actual_pose_type, stamped))
    if topic == 'actual_pose':
        rig.send_actual(Q_ACTUAL, stamp=stamp_of(NOW))
    for reason, messages in bad.items():
        for msg in messages:
            rig.send_rejected(topic, msg, reason)
    assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of())


@pytest.mark.parametrize('topic, actual_pose_type', [
    ('actual_pose', 'pose_stamped'), ('actual_pose', 'odometry'), ('actual_pose', 'imu'),
    ('desired_pose', 'pose_stamped'), ('desired_twist', 'pose_stamped')])
def test_valid_edge_cases_are_used_as_they_are(rig_of, topic, actual_pose_type):
    """Norms 2 and 1e300 are normalised; a subnormal, an empty frame_id, an Imu's 'map' used."""
    rig = rig_of(actual_pose_type)
    before = rig.counters()
    if topic == 'desired_twist':
        w = (-0.4, 0.05, 0.25)
        values = [w] * 3
        messages = [twist_msg(w, frame_id=''), with_field(twist_msg(w), 'twist.linear.x', 1.0),
                    with_field(twist_msg(w), 'twist.linear.y', SUBNORMAL)]
    else:
        q = quaternion_about((0.0, 0.0, 1.0), 0.3)
        values = [tuple(2.0 * c for c in q), tuple(1e300 * c for c in q), q, q]
        kind = actual_pose_type if topic == 'actual_pose' else 'pose_stamped'
        messages = [good_msg(topic, kind, v) for v in values[:2]] + [
            good_msg(topic, kind, q, frame_id='' if kind != 'imu' else 'map'),
            with_field(good_msg(topic, kind, q), FIELDS[kind][0], SUBNORMAL)]
    for value, msg in zip(values, messages):
        if topic == 'actual_pose':
            rig.probe.actual_pub.publish(msg)
            commands = len(rig.commands)
            assert rig.spin_until(lambda: len(rig.commands) > commands)
            assert_close(angular(rig.commands[-1]), command_of(q_actual=value))
        else:
            rig.send(topic, msg)
            inputs = {'q_desired' if topic == 'desired_pose' else 'w_desired': value}
            assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of(**inputs))
    assert rig.counters() == {**before, 'commands_published': rig.controller.commands_published}


def test_rejections_since_the_last_status_are_warned_with_the_right_plural(make_rig):
    """One rejection: '1 input rejected', WARN; none since: OK; two: '2 inputs rejected'."""
    rig = make_rig(EVENT_DRIVEN)
    rig.set_clock(ms(500))
    rig.send_desired(Q_DESIRED)
    rig.send_actual(Q_ACTUAL)
    for second, rejections, level, text in (
            (1, 1, DiagnosticStatus.WARN, 'active; 1 input rejected'),
            (2, 0, DiagnosticStatus.OK, 'active'),
            (3, 2, DiagnosticStatus.WARN, 'active; 2 inputs rejected')):
        for _ in range(rejections):
            rig.send_rejected('desired_pose', pose_msg(Q_DESIRED, frame_id='map'),
                              'frame_mismatch')
        status = rig.diagnostics_at(ms(1000 * second))
        assert (status.level, status.message) == (level, text)


# Each source of the expected frame is pinned on the core (test_core.py); here the node's
# warning, a shortened frame and the body frame of a twist, which the node gives the core.
@pytest.mark.parametrize('frame_id, first, topic, msg, expected', [
    ('', ('actual_pose', pose_msg(Q_ACTUAL, frame_id='world')), 'desired_pose',
     pose_msg(Q_DESIRED, frame_id='map'),
     "frame_id 'map' is not 'world' (the frame of actual_pose)"),
    ('world', None, 'desired_twist', twist_msg(W_D, frame_id=LONG_FRAME),
     f"frame_id '{'f' * 61}...' is not 'world' (the frame_id parameter)"),
    ('world', ('desired_twist', twist_msg(W_D, frame_id='base_link')), 'desired_twist',
     twist_msg(W_D, frame_id='world'), "frame_id 'world' is not 'base_link' (the body frame)"),
], ids=['frame_of_actual_pose', 'long_frame_shortened', 'body_frame_twist'])
def test_frame_mismatch_warning_names_where_the_expected_frame_came_from(
        make_rig, capfd, frame_id, first, topic, msg, expected):
    """The warning names both frames (to 64 characters) and the expected's source or body."""
    body_twist = first is not None and first[0] == 'desired_twist'
    rig = make_rig({**EVENT_DRIVEN, 'frame_id': frame_id,
                    'desired_twist_frame': 'body' if body_twist else 'world'})
    if first is not None:
        rig.send(*first)
    capfd.readouterr()
    rig.send_rejected(topic, msg, conversions.FRAME_MISMATCH)
    lines = [line for line in capfd.readouterr().err.splitlines() if f'rejected {topic}' in line]
    assert len(lines) == 1 and lines[0].endswith(f'{expected} (1 so far)'), lines
    assert 'WARN' in lines[0]


def test_a_zero_stamp_counts_from_its_arrival_with_one_warning(rig_of, capfd):
    """Two zero-stamped poses: both give the law's command, one warning names the topic."""
    rig = rig_of('pose_stamped', 'stamp')
    capfd.readouterr()
    for _ in range(2):
        assert_close(angular(rig.send_actual(Q_ACTUAL)), command_of())
    lines = [line for line in capfd.readouterr().err.splitlines() if 'zero header.stamp' in line]
    assert len(lines) == 1 and 'actual_pose has a zero header.stamp' in lines[0], lines


def test_rejection_warnings_come_at_most_once_a_second(make_rig, capfd):
    """Twenty rejections in a row: at most one warning per second of their sending."""
    rig = make_rig(EVENT_DRIVEN)
    capfd.readouterr()
    start = time.monotonic()
    for _ in range(20):
        rig.send_rejected('actual_pose', pose_msg((NAN, 0.0, 0.0, 1.0)), 'non_finite')
    elapsed = time.monotonic() - start
    lines = [line for line in capfd.readouterr().err.splitlines()
             if 'rejected actual_pose: pose has a non-finite field' in line]
    assert 1 <= len(lines) <= elapsed + 1, (elapsed, lines)


MATRIX = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
# Outside each range (rclpy takes a value within 1e-6 relative of a bound), NaN; then the rest.
OUT_OF_RANGE = {spec.name: [low - 0.01, high + (0.01 if high <= 10.0 else 0.5), NAN]
                for spec in parameters.CONTROLLER if spec.value_range
                for low, high in [spec.value_range]}
OTHER_BAD = {
    'gains': ['fast', [True] * 3, ['1.0'] * 3, [], [1.0], [1.0, 2.0], [1.0] * 4, [1.0] * 8,
              [1.0] * 10, [1.0, 1.0, 0.0], [1.0, -1.0, 1.0], [1.0, NAN, 1.0], [INF, 1.0, 1.0],
              [-c for c in MATRIX], [1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
              [1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0], MATRIX[:8] + [NAN]],
    'control_rate': [1e9, '50', True, []], 'max_angular_velocity': [False],
    'error_deadband': [math.pi - 0.05, '0'], 'pose_timeout': [INF, True],
    'desired_pose_timeout': ['1.0'], 'frame_id': [1], 'command_frame': ['sideways', 'World', ''],
    'body_frame_id': [1.5], 'desired_twist_frame': ['map'], 'stamped_command': ['yes', 1],
    'input_age_source': ['header', ''], 'pose_prediction': ['on', 0], 'rate_loop_lag': [INF],
    'sensor_mounting': [[0.0, 0.0, 0.0], [0.0] * 4, [1e-7, 0.0, 0.0, 0.0], [NAN, 0.0, 0.0, 1.0],
                        'identity', [1.0] * 5],
    'actual_pose_type': ['laser', 'imu'], 'executor': ['multi_threaded', 'events'],
    'gain_frame': ['map', 1], 'integral_gains': [[1.0, -1.0, 1.0], [1.0, 2.0], [NAN, 0.0, 0.0]],
    'max_integral': [0.0], 'max_body_rates': [[-1.0, 0.0, 0.0], [1.0, 1.0], [NAN, 0.0, 0.0]],
    'divergence_tolerance': [0.0], 'pointing_axis': [[1.0, 0.0], [NAN, 0.0, 1.0], 'z'],
    'max_trajectory_points': [0, 1000001, 1.5]}
BAD_PARAMETERS = {name: OUT_OF_RANGE.get(name, []) + OTHER_BAD.get(name, [])
                  for name in {**OUT_OF_RANGE, **OTHER_BAD}}
CASES = [(name, value) for name, values in BAD_PARAMETERS.items() for value in values]
# Valid values of the read-only parameters: refused only while the node runs.
READ_ONLY_CHANGES = [('actual_pose_type', 'imu'), ('executor', 'events')]


def test_the_bad_values_cover_every_parameter():
    """Each parameter of the controller has refusals to try."""
    assert set(BAD_PARAMETERS) == {spec.name for spec in parameters.CONTROLLER}


@pytest.mark.parametrize('name, value', CASES + [('pi_hysteresis', 0.1)])
def test_bad_value_through_the_service_is_refused_naming_the_parameter(rig_of, name, value):
    """set_parameters refuses the value naming it; nothing changes (pi_hysteresis 0.1: by 2.9)."""
    rig = rig_of(targets=False)

    def values():  # read in the process: the service's writes are what is tested
        return [rig.node.get_parameter(spec.name).value for spec in parameters.CONTROLLER]
    if (name, value) == ('pi_hysteresis', 0.1):
        rig.assert_set(error_deadband=2.9)
    try:
        before, config = values(), rig.controller.core.config
        [result] = rig.set_parameters(**{name: value})
        assert not result.successful, f'{name} = {value!r} was accepted'
        assert name in result.reason, result.reason
        if (name, value) in READ_ONLY_CHANGES:
            assert 'read-only' in result.reason
        assert values() == before
        assert rig.controller.core.config is config
    finally:
        if name == 'pi_hysteresis':
            rig.assert_set(error_deadband=0.0)


@pytest.fixture(scope='module')
def construction_context(make_module_context):
    """Return one Context for the failed constructions, held open by a node of its own."""
    # Were a failed node the last of its context, Fast DDS could deadlock destroying its
    # participant while another of this process exchanges heartbeats with it.
    context = make_module_context()
    keeper = Node('construction_keeper', context=context)
    yield context
    keeper.destroy_node()


@pytest.mark.parametrize('name, value', [c for c in CASES if c not in READ_ONLY_CHANGES])
def test_bad_value_in_the_params_file_makes_construction_raise_naming_it(
        construction_context, tmp_path, name, value):
    """OrientationController() on a parameter file with a bad value raises, naming it."""
    path = write_parameters(tmp_path / 'bad.yaml', {name: value})
    with pytest.raises(ValueError, match=name):
        OrientationController(
            context=construction_context, cli_args=['--ros-args', '--params-file', str(path)])


INTEGERS = {'control_rate': 500, 'gains': [3, 3, 3], 'pose_timeout': 2, 'max_angular_velocity': 2}


def assert_doubles(node):
    """Assert that the node holds INTEGERS as doubles, in its parameters and its config."""
    for name, value in INTEGERS.items():
        parameter = node.get_parameter(name)
        assert parameter.type_ in (Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY), name
        assert list(parameter.value) == value if isinstance(value, list) else (
            parameter.value == value and isinstance(parameter.value, float))
    config = node.controller.core.config
    assert isinstance(config.control_rate, float) and config.control_rate == 500.0
    assert config.control == control_settings(gains=[3.0] * 3, max_angular_velocity=2.0)


@pytest.mark.parametrize('route', ['command_line', 'params_file', 'set_parameters'])
def test_integers_for_doubles_are_accepted_by_every_route(
        make_context, make_rig, tmp_path, route):
    """-p control_rate:=500, gains: [3, 3, 3] in YAML, and ros2 param set all give doubles."""
    if route == 'set_parameters':
        rig = make_rig(EVENT_DRIVEN)
        rig.assert_set(**INTEGERS)
        assert_doubles(rig.node)
        return
    if route == 'command_line':
        arguments = [arg for k, v in INTEGERS.items() for arg in ('-p', f'{k}:={v}')]
    else:
        path = write_parameters(tmp_path / 'integers.yaml', INTEGERS)
        assert 'control_rate: 500\n' in path.read_text()
        arguments = ['--params-file', str(path)]
    node = OrientationController(context=make_context(), cli_args=['--ros-args', *arguments])
    try:
        assert_doubles(node)
    finally:
        node.destroy_node()
