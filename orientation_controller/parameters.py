"""
Every parameter of the package's nodes, declared once: name, default, range, one line.

The nodes' ParameterDescriptors (ros_parameters), the tables of doc/parameters.md and the
commented YAML files in config/ are all made from these tables; ``python -m
orientation_controller.parameters`` rewrites the last two, and a test fails when any of them
disagrees with the tables. No rclpy here: the tables are plain data.
"""

import array
import math
from pathlib import Path
import re
import sys
from typing import Any, NamedTuple, Optional, Tuple

from orientation_controller import control_law, conversions


class ParameterSpec(NamedTuple):
    """
    The declaration of one parameter.

    The type is that of the default; a range (low, high) is inclusive and applies to doubles
    and integers; constraints is the text shown for what a range cannot say; a read-only
    parameter is one whose change could not apply without a restart.
    """

    name: str
    default: Any
    description: str
    value_range: Optional[Tuple[float, float]] = None
    constraints: str = ''
    read_only: bool = False


MAX_CONTROL_RATE = 5000.0
EXECUTOR_NAMES = ('auto', 'events', 'single_threaded')
AGE_SOURCES = ('receive', 'stamp')

EXECUTOR = ParameterSpec(
    'executor', 'auto',
    'rclpy executor: events (rclpy.experimental.EventsExecutor), single_threaded '
    '(SingleThreadedExecutor) or auto (events, but single_threaded with use_sim_time)',
    constraints=', '.join(EXECUTOR_NAMES), read_only=True)

CONTROLLER = (
    ParameterSpec(
        'gains', [1.0, 1.0, 1.0],
        'K of w = w_d + K eps, in 1/s: a diagonal (3 numbers) or a row-major matrix (9)',
        constraints='3 entries > 0, or 9 of a symmetric positive definite matrix'),
    ParameterSpec(
        'gain_frame', 'world',
        'axes K acts in: world (K eps) or body (R K R^T eps, gains meant for the body axes)',
        constraints='world or body'),
    ParameterSpec(
        'integral_gains', [0.0, 0.0, 0.0],
        'Gamma of the body-frame integral dxi/dt = Gamma R^T eps, w += R xi, in 1/s^2, as '
        'gains; all 0 = off',
        constraints='all 0, or as gains'),
    ParameterSpec(
        'max_integral', 0.5,
        'rad/s limit on the norm of the integral term',
        (0.0, 1000.0), constraints='> 0'),
    ParameterSpec(
        'control_rate', 100.0,
        'Hz of the control step; 0 = one step per actual_pose (lowest latency); the node '
        'warns when K is too high for the sampled loop',
        (0.0, MAX_CONTROL_RATE)),
    ParameterSpec(
        'max_angular_velocity', 0.0,
        'rad/s limit on the norm of the command, met by projecting w_d + K eps onto it in the '
        'K^-1 metric; 0 = none',
        (0.0, 1000.0)),
    ParameterSpec(
        'max_body_rates', [0.0, 0.0, 0.0],
        'rad/s limits on the body-frame command per axis, met by scaling the feedback; '
        '0 = none on that axis',
        constraints='3 entries >= 0'),
    ParameterSpec(
        'max_angular_acceleration', 0.0,
        'rad/s^2; a new target is approached along a reference whose rate changes by at '
        'most this; 0 = none',
        (0.0, 10000.0)),
    ParameterSpec(
        'error_deadband', 0.0,
        'rad; below this error angle the feedback K eps is zero (w_d still applies); below '
        'pi - 3 pi_hysteresis',
        (0.0, math.pi)),
    ParameterSpec(
        'pi_hysteresis', 0.05,
        'rad; the error axis takes a side above pi - pi_hysteresis and keeps it down to '
        'pi - 3 pi_hysteresis',
        (0.0, control_law.MAX_PI_HYSTERESIS)),
    ParameterSpec(
        'pose_timeout', 0.5,
        's; an actual_pose older than this stops the controller with one zero command; '
        '0 = never',
        (0.0, 3600.0)),
    ParameterSpec(
        'desired_pose_timeout', 0.0,
        's; a desired_pose older than this stops the controller too; 0 = held until replaced',
        (0.0, 3600.0)),
    ParameterSpec(
        'twist_timeout', 0.5,
        's; a desired_twist older than this is ignored (w_d = 0); 0 = never',
        (0.0, 3600.0)),
    ParameterSpec(
        'divergence_time', 1.0,
        's the error may grow by divergence_tolerance while the body turns against the '
        'commands before the node halts in FAULT; 0 = never',
        (0.0, 3600.0)),
    ParameterSpec(
        'divergence_tolerance', 0.1,
        'rad of growth of the error and of commanded rotation the divergence test needs',
        (0.0, math.pi), constraints='> 0'),
    ParameterSpec(
        'goal_tolerance', 0.0,
        'rad; ~/goal_reached is true once the error has stayed below this for goal_hold_time; '
        '0 = never',
        (0.0, math.pi)),
    ParameterSpec(
        'goal_hold_time', 0.5,
        's the error must stay below goal_tolerance',
        (0.0, 3600.0)),
    ParameterSpec(
        'pointing_axis', [0.0, 0.0, 0.0],
        'body-frame axis b to aim at the target direction (R_d b, desired_direction, or the '
        'line to desired_point); all 0 = full attitude control',
        constraints='3 numbers, all 0 or not'),
    ParameterSpec(
        'twist_weight', 0.0,
        'with a pointing_axis and a desired orientation, the weight of the rotation about the '
        'axis: 0 = free, 1 = the full-attitude law',
        (0.0, 1.0)),
    ParameterSpec(
        'max_trajectory_points', 1000,
        'a desired_trajectory with more points is refused',
        (1, 1000000)),
    ParameterSpec(
        'path_tolerance', 0.0,
        'rad; a desired_trajectory whose tracking error exceeds this is aborted, with one zero '
        'command, until a new target; 0 = never',
        (0.0, math.pi)),
    ParameterSpec(
        'input_age_source', 'receive',
        "where an input's age counts from: receive (its arrival) or stamp (header.stamp, "
        'a zero stamp counting as its arrival)',
        constraints=', '.join(AGE_SOURCES)),
    ParameterSpec(
        'future_stamp_tolerance', 0.05,
        's; with input_age_source stamp, an input stamped further ahead of the node clock is '
        'rejected',
        (0.0, 10.0)),
    ParameterSpec(
        'pose_prediction', False,
        'predict actual_pose to each command instant from its age and the commands sent '
        'since; the loop stays closed through a dropout until pose_timeout'),
    ParameterSpec(
        'rate_loop_lag', 0.0,
        "s; time constant of the robot's own rate loop, for the stability hint; 0 = none",
        (0.0, 10.0)),
    ParameterSpec(
        'sensor_mounting', [0.0, 0.0, 0.0, 1.0],
        'quaternion (x, y, z, w) from the body to the frame actual_pose measures, as a '
        'static transform gives it',
        constraints='4 entries, norm >= 1e-6'),
    ParameterSpec(
        'frame_id', '',
        'inputs whose non-empty header.frame_id differs are rejected; when empty, '
        'actual_pose and desired_pose must agree'),
    ParameterSpec(
        'command_frame', 'body',
        'frame of the published command: body (R^T w, what a cmd_vel consumer reads) or world',
        constraints='world or body'),
    ParameterSpec(
        'body_frame_id', 'base_link',
        'header.frame_id of a stamped body-frame command, unless an Odometry child_frame_id '
        'or an Imu header.frame_id names the body'),
    ParameterSpec(
        'desired_twist_frame', 'world',
        'frame of w_d on desired_twist: world, or body (the desired frame)',
        constraints='world or body'),
    ParameterSpec(
        'stamped_command', False,
        'publish geometry_msgs/TwistStamped instead of Twist; cmd_vel subscribers of the '
        'other type are warned about'),
    ParameterSpec(
        'actual_pose_type', conversions.POSE_STAMPED,
        'message type of actual_pose: geometry_msgs/PoseStamped, nav_msgs/Odometry or '
        'sensor_msgs/Imu',
        constraints=', '.join(conversions.ORIENTATION_TYPES), read_only=True),
    EXECUTOR,
)

MOCK_PLANT = (
    ParameterSpec(
        'initial_orientation', [0.0, 0.0, 0.0, 1.0],
        'quaternion (x, y, z, w) at start and after ~/reset', constraints='norm >= 1e-6'),
    ParameterSpec('rate', 200.0, 'Hz of actual_pose', (1.0, 5000.0), read_only=True),
    ParameterSpec(
        'command_frame', 'body', 'frame of w: body (as ROS reads cmd_vel) or world',
        constraints='body or world'),
    ParameterSpec('command_signs', [1.0, 1.0, 1.0],
                  'sign applied to each axis of w: [1, -1, -1] is FRD under FLU',
                  constraints='each 1 or -1'),
    ParameterSpec('command_timeout', 0.5, 's until a command is zero; 0 = never',
                  (0.0, 3600.0)),
    ParameterSpec('max_angular_velocity', 0.0, 'rad/s limit on the norm of w; 0 = none',
                  (0.0, 1000.0)),
    ParameterSpec('rate_loop_lag', 0.0, 's, first-order rate loop; 0 = none', (0.0, 10.0)),
    ParameterSpec('max_angular_acceleration', 0.0, 'rad/s^2 limit on dw/dt; 0 = none',
                  (0.0, 10000.0)),
    ParameterSpec('body_rate_bias', [0.0, 0.0, 0.0], 'rad/s added to w, body frame',
                  constraints='finite'),
    ParameterSpec('orientation_noise', 0.0, 'rad per axis, on published poses only',
                  (0.0, math.pi)),
    ParameterSpec('seed', 0, 'of the noise', (0, 2 ** 31 - 1), read_only=True),
    ParameterSpec('pose_latency', 0.0, "s from a pose's stamp to its publication",
                  (0.0, 10.0)),
    ParameterSpec('publish_pattern', [1.0], 'pose intervals in periods, cycled',
                  constraints='entries > 0'),
    ParameterSpec('sensor_mounting', [0.0, 0.0, 0.0, 1.0],
                  "quaternion body -> sensor; poses are the sensor's",
                  constraints='4 entries, norm >= 1e-6'),
    ParameterSpec(
        'actual_pose_type', conversions.POSE_STAMPED, 'odometry and imu carry w too',
        constraints=', '.join(conversions.ORIENTATION_TYPES), read_only=True),
    ParameterSpec('frame_id', 'world', 'header.frame_id (not imu)'),
    ParameterSpec('child_frame_id', 'base_link',
                  'body frame: odometry child_frame_id, imu header.frame_id'),
    ParameterSpec('stamped_command', False, 'cmd_vel is TwistStamped', read_only=True),
    EXECUTOR,
)

# The node of each table (its parameter file is config/<node>.yaml) and the markdown file
# that shows the table.
TABLES = {
    'orientation_controller': CONTROLLER,
    'mock_plant': MOCK_PLANT,
}
TABLE_FILES = {
    'orientation_controller': 'doc/parameters.md',
    'mock_plant': 'doc/parameters.md',
}


def check_present_and_finite(name, value):
    """
    Return value, or raise ValueError when it is missing or a non-finite float.

    rclpy lets a start-up override without a type (an empty list in YAML, `-p gains:=[]`)
    through to a typed parameter as None.
    """
    if value is None:
        raise ValueError(f'{name} has no value (an empty list is not a value of its type)')
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value}')
    return value


def check_choice(name, value, choices):
    """Return value when it is one of choices, else raise ValueError naming them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def type_name(spec):
    """Return the ROS parameter type of a spec's default: 'double', 'double[]', 'string'..."""
    default = spec.default
    if isinstance(default, list):
        return type_name(spec._replace(default=default[0])) + '[]'
    return {bool: 'bool', int: 'integer', float: 'double', str: 'string'}[type(default)]


def value_text(value):
    """Return a parameter value as YAML and the command line write it."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple, array.array)):
        return '[' + ', '.join(map(value_text, value)) + ']'
    if isinstance(value, str):
        return f"'{value}'"
    return repr(value)


def _bound_text(spec, bound):
    """Return one end of a range in the default's type, pi by its name."""
    return 'pi' if bound == math.pi else value_text(type(spec.default)(bound))


def range_text(spec):
    """Return the range column: 'low to high', the constraints, or ''."""
    if spec.value_range is not None:
        low, high = spec.value_range
        bounds = f'{_bound_text(spec, low)} to {_bound_text(spec, high)}'
        return f'{bounds}, {spec.constraints}' if spec.constraints else bounds
    return spec.constraints


def markdown_table(specs):
    """Return the README's parameter table of specs, one row a parameter."""
    rows = ['| name | type | default | range | description |', '|---|---|---|---|---|']
    for spec in specs:
        description = spec.description + (' (read-only)' if spec.read_only else '')
        cells = [f'`{spec.name}`', type_name(spec), f'`{value_text(spec.default)}`',
                 range_text(spec), description]
        rows.append('| ' + ' | '.join(cell.replace('|', '\\|') for cell in cells) + ' |')
    return '\n'.join(rows) + '\n'


def _comment(text, width=91):
    """Return text as '    # '-prefixed lines of at most width characters after the '#'."""
    lines, line = [], ''
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f'{line} {word}' if line else word
    lines.append(line)
    return ''.join(f'    # {line}\n' for line in lines)


def yaml_text(node, specs):
    """Return the parameter file of a node: every parameter at its default, commented."""
    text = (f'# Parameters of the {node} node, each at its default (generated from\n'
            '# orientation_controller/parameters.py). `ros2 param set` changes any of them\n'
            '# while the node runs, except those marked read-only. Integers are accepted\n'
            '# where a double is declared (500 means 500.0).\n'
            '/**:\n  ros__parameters:\n')
    for spec in specs:
        notes = [range_text(spec)] if range_text(spec) else []
        if spec.read_only:
            notes.append('read-only')
        suffix = f" ({'; '.join(notes)})" if notes else ''
        text += _comment(spec.description + suffix)
        text += f'    {spec.name}: {value_text(spec.default)}\n'
    return text


def with_tables(text, nodes):
    """Return a markdown text with the table of each of nodes made anew between its markers."""
    for node in nodes:
        pattern = re.compile(
            rf'(<!-- parameters of {node} -->\n).*?(<!-- end of parameters -->)', re.S)
        if not pattern.search(text):
            raise ValueError(f'no <!-- parameters of {node} --> marker')
        text = pattern.sub(
            lambda match: match.group(1) + markdown_table(TABLES[node]) + match.group(2), text)
    return text


def main(argv=None):
    """Rewrite config/*.yaml and the parameter tables of the markdown files from TABLES."""
    root = Path(argv[0] if argv else sys.argv[1] if len(sys.argv) > 1 else '.')
    for node, specs in TABLES.items():
        (root / 'config' / f'{node}.yaml').write_text(yaml_text(node, specs))
    for name in set(TABLE_FILES.values()):
        path = root / name
        nodes = [node for node, shown_in in TABLE_FILES.items() if shown_in == name]
        path.write_text(with_tables(path.read_text(), nodes))


if __name__ == '__main__':
    main()
