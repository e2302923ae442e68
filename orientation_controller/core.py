"""
The controller without ROS: its settings, its inputs and their ages, its states, one step.

The nodes hand ``ControllerCore`` inputs that conversions has already checked, with their
receive times and header stamps in ns on the node clock, and publish what ``step(now)``
returns: a control_law.Command, or a ``Halt`` that says whether one zero command must go
out. An input's age counts from its receive time or, with input_age_source stamp, from its
stamp. Nothing here imports rclpy, so the state machine is tested without DDS
(test/test_core.py).
"""

from dataclasses import dataclass
import enum
import math
from typing import NamedTuple

from orientation_controller import control_law, conversions, feedback, pointing, so3, targets
from orientation_controller.feedback import FeedbackLoop
from orientation_controller.parameters import (
    AGE_SOURCES, check_choice, check_present_and_finite, EXECUTOR_NAMES, MAX_CONTROL_RATE)
from orientation_controller.prediction import CommandHistory
from orientation_controller.sampled_loop import LoopTiming

INPUT_TOPICS = ('actual_pose', 'desired_pose', 'desired_twist')

# With pose_timeout 0 (never stale), how long a stamp older than the latest counts as out of
# order: after that the stream is taken to have restarted (a bag played in a loop).
OUT_OF_ORDER_WINDOW = 1.0

ZERO = control_law.ZERO

_OTHER_POSE = {'actual_pose': 'desired_pose', 'desired_pose': 'actual_pose'}


class ControllerState(enum.Enum):
    """What the controller is doing; the value is what diagnostics report."""

    UNCONFIGURED = 'unconfigured'
    INACTIVE = 'inactive'
    WAITING = 'waiting'
    ACTIVE = 'active'
    STALE = 'stale'
    FAULT = 'fault'
    FINALIZED = 'finalized'


class Halt(NamedTuple):
    """A step without a command: the state entered, why, and whether to send one zero command."""

    state: ControllerState
    detail: str
    zero_command: bool


@dataclass(frozen=True)
class ControllerConfig:
    """
    The validated parameters of the node; control holds those of the control law.

    sensor_mounting_inverse is M^-1 of the sensor_mounting parameter M, None for identity;
    integral_gains is Gamma as a row-major 9-tuple, None when off; pointing_axis the unit
    body axis b to aim, None for full attitude.
    """

    control: control_law.ControlSettings
    control_rate: float
    pose_timeout: float
    desired_pose_timeout: float
    twist_timeout: float
    frame_id: str
    body_frame_id: str
    stamped_command: bool
    actual_pose_type: str
    input_age_source: str = 'receive'
    future_stamp_tolerance: float = 0.05
    pose_prediction: bool = False
    rate_loop_lag: float = 0.0
    sensor_mounting_inverse: tuple = None
    max_angular_acceleration: float = 0.0
    integral_gains: tuple = None
    max_integral: float = 0.5
    divergence_time: float = 0.0
    divergence_tolerance: float = 0.1
    goal_tolerance: float = 0.0
    goal_hold_time: float = 0.0
    pointing_axis: tuple = None
    twist_weight: float = 0.0
    max_trajectory_points: int = 1000
    path_tolerance: float = 0.0

    @property
    def stamped(self):
        """Whether ages count from header stamps."""
        return self.input_age_source == 'stamp'

    @property
    def limits_can_exclude(self):
        """Whether a limit is set that a w_d can exceed (max_angular_velocity, the box)."""
        return self.control.max_angular_velocity > 0.0 or self.control.body_box is not None

    def dropout_warning(self):
        """
        Return why a pose dropout would overshoot, or None.

        Without prediction the last command is held on the last pose until pose_timeout:
        about lambda_max(K) pose_timeout of the error is corrected open loop, so above 1 the
        error overshoots (doc/behaviour.md, Inputs).
        """
        open_loop = self.control.lambda_max * self.pose_timeout
        if self.pose_prediction or open_loop <= 1.0:
            return None
        return (f'lambda_max(K) * pose_timeout = {open_loop:.3g} > 1: a pose dropout runs the '
                'loop open long enough to overshoot; lower pose_timeout or set pose_prediction')

    @classmethod
    def from_values(cls, values):
        """Return the config of a {parameter name: value} dict; raise ValueError why not."""
        for name, value in values.items():
            check_present_and_finite(name, value)
        control = control_law.ControlSettings(
            gains=list(values['gains']),
            max_angular_velocity=values['max_angular_velocity'],
            error_deadband=values['error_deadband'],
            pi_hysteresis=values['pi_hysteresis'],
            command_frame=values['command_frame'],
            desired_twist_frame=values['desired_twist_frame'],
            gain_frame=values['gain_frame'],
            max_body_rates=list(values['max_body_rates']))
        for name in ('control_rate', 'pose_timeout', 'desired_pose_timeout', 'twist_timeout',
                     'future_stamp_tolerance', 'rate_loop_lag', 'max_angular_acceleration',
                     'divergence_time', 'goal_tolerance', 'goal_hold_time', 'path_tolerance'):
            if values[name] < 0.0:
                raise ValueError(f'{name} must be >= 0, got {values[name]}')
        if values['control_rate'] > MAX_CONTROL_RATE:
            raise ValueError(f'control_rate must be <= {MAX_CONTROL_RATE}')
        check_choice('executor', values['executor'], EXECUTOR_NAMES)
        conversions.check_orientation_type(values['actual_pose_type'])
        check_choice('input_age_source', values['input_age_source'], AGE_SOURCES)
        for name in ('max_integral', 'divergence_tolerance'):
            if not values[name] > 0.0:
                raise ValueError(f'{name} must be > 0, got {values[name]}')
        if not 0.0 <= values['twist_weight'] <= 1.0:
            raise ValueError(f"twist_weight must be in [0, 1], got {values['twist_weight']}")
        if values['max_trajectory_points'] < 1:
            raise ValueError('max_trajectory_points must be >= 1')
        axis = _pointing_axis(values['pointing_axis'])
        if axis is not None and values['max_angular_acceleration'] > 0.0:
            raise ValueError('max_angular_acceleration shapes a full orientation: it cannot '
                             'be set with a pointing_axis; set one of them to 0')
        return cls(control, values['control_rate'], values['pose_timeout'],
                   values['desired_pose_timeout'], values['twist_timeout'], values['frame_id'],
                   values['body_frame_id'], values['stamped_command'],
                   values['actual_pose_type'], values['input_age_source'],
                   values['future_stamp_tolerance'], values['pose_prediction'],
                   values['rate_loop_lag'], _mounting_inverse(values['sensor_mounting']),
                   values['max_angular_acceleration'],
                   _integral_gains(values['integral_gains']), values['max_integral'],
                   values['divergence_time'], values['divergence_tolerance'],
                   values['goal_tolerance'], values['goal_hold_time'], axis,
                   values['twist_weight'], values['max_trajectory_points'],
                   values['path_tolerance'])


def _pointing_axis(values):
    """Return the unit pointing axis, or None for [0, 0, 0] (full attitude)."""
    if isinstance(values, str) or len(values) != 3:
        raise ValueError('pointing_axis must be 3 numbers, all 0 for full attitude')
    return pointing.unit_vector(values, 'pointing_axis') if any(values) else None


def _integral_gains(values):
    """Return Gamma as a row-major 9-tuple, or None when every entry is 0 (off)."""
    if isinstance(values, str) or len(values) not in (3, 9):
        raise ValueError('integral_gains must be 3 or 9 numbers, all 0 for none')
    if not any(values):
        return None
    return control_law.gain_matrix_from_values(values, 'integral_gains')


def _mounting_inverse(values):
    """Return the inverse of the body-to-sensor quaternion, or None for the identity."""
    if isinstance(values, str) or len(values) != 4:
        raise ValueError('sensor_mounting must be a quaternion of 4 numbers (x, y, z, w)')
    try:
        x, y, z, w = so3.unit_quaternion_from_floats(*map(float, values))
    except ValueError as error:
        raise ValueError(f'sensor_mounting: {error}') from None
    return None if (x, y, z) == (0.0, 0.0, 0.0) else (-x, -y, -z, w)


def _angle_between(p, q):
    """Return the angle of the rotation between unit quaternions p and q."""
    return 2.0 * math.acos(min(1.0, abs(sum(a * b for a, b in zip(p, q)))))


def _keep_two_largest(top, value):
    """Put value among the two largest of this window, top[0] >= top[1]."""
    if value > top[1]:
        if value > top[0]:
            top[0], top[1] = value, top[0]
        else:
            top[1] = value


def _second_largest(tops):
    """
    Return the second largest value of the two windows' [1st, 2nd, 1st, 2nd].

    The largest interval or age that happened twice: a stream that is late, uneven or
    bunched is so at least twice in two seconds, but one stall of the process (a service
    client discovering the node stalls it for about 0.3 s) is not the loop's timing.
    """
    return sorted(tops)[-2]


class InputTracker:
    """
    The latest accepted inputs, the times their ages count from, their frames, the timing.

    Times are ns on the node clock. received holds arrival times; taken the times ages count
    from: the arrival, or with stamped ages the header stamp (the arrival for a zero stamp).
    A clock that steps back (a simulator reset, a bag played in a loop) makes an input count
    as taken at the jump, so it goes stale a timeout later, never not at all. The two
    largest actual_pose intervals, and with stamped ages the two largest ages on arrival,
    are kept for the current and the previous window (roll_window, once a second from the
    node); the timing the hint judges is the second largest of each (_second_largest).
    """

    def __init__(self, stamped=False, future_stamp_tolerance=0.0):
        """Start with no input; stamped: ages count from header stamps."""
        self.stamped = stamped
        self.future_stamp_tolerance = future_stamp_tolerance
        self.actual = self.desired = self.twist = None
        self.latest_messages = {}
        # The topic of the latest target, which problem() names when it is stale.
        self.target_topic = 'desired_pose'
        self.received = dict.fromkeys(INPUT_TOPICS)
        self.taken = dict.fromkeys(INPUT_TOPICS)
        self.frames = {'actual_pose': '', 'desired_pose': '', 'body': ''}
        self.zero_stamped = set()
        self._latest_stamp = 0
        # The two largest of this window and of the last: [this 1st, this 2nd, last 1st, 2nd].
        self._intervals = [0.0] * 4
        self._arrival_ages = [0.0] * 4

    def check_frame(self, topic, frame, frame_id):
        """
        Raise conversions.RejectedMessage when frame disagrees with what topic must name.

        That is frame_id when set, else the frame of the other pose; an empty frame on
        either side names nothing to disagree with.
        """
        if not frame:
            return
        other = _OTHER_POSE.get(topic)
        expected = frame_id or (self.frames[other] if other else '')
        if expected and frame != expected:
            source = 'the frame_id parameter' if frame_id else f'the frame of {other}'
            conversions.check_frame_id(frame, expected, source)

    def taken_at(self, topic, stamp, now, order_window):
        """
        Return the ns the age of an input on topic received at now counts from.

        stamp: its header stamp in ns, 0 when not stamped. With stamped ages that is the
        stamp, or now for a zero stamp (the topic goes into zero_stamped), and a stamp more
        than the tolerance ahead of now raises RejectedMessage(FUTURE_STAMP). An actual_pose
        stamped before the latest one accepted raises RejectedMessage(OUT_OF_ORDER), unless
        that one arrived order_window s ago or more (the stream restarted). Nothing changes
        until the input is accepted.
        """
        if topic == 'actual_pose' and 0 < stamp < self._latest_stamp:
            received = self.received['actual_pose']
            if received <= now < received + order_window * 1e9:
                raise conversions.RejectedMessage(
                    conversions.OUT_OF_ORDER,
                    f'stamped {(self._latest_stamp - stamp) * 1e-9:.3g} s before the latest '
                    'accepted actual_pose')
        if not self.stamped:
            return now
        if stamp == 0:
            self.zero_stamped.add(topic)
            return now
        if stamp > now + self.future_stamp_tolerance * 1e9:
            raise conversions.RejectedMessage(
                conversions.FUTURE_STAMP,
                f'stamped {(stamp - now) * 1e-9:.3g} s ahead of the node clock')
        return stamp

    def accept_actual_pose(self, q, frame, body_frame, now, taken=None, stamp=0,
                           mounting_inverse=None):
        """
        Store a measured orientation received at now, taken at taken (default now).

        It is the body's, or with a sensor_mounting M (body to sensor; mounting_inverse
        M^-1) the sensor's q_s = q M, and the body's q = q_s M^-1 is stored; the frame the
        message names is then the sensor's, so a stamped body-frame command names
        body_frame_id.
        """
        if mounting_inverse is not None:
            q, body_frame = so3.quaternion_multiply(q, mounting_inverse), ''
        taken = now if taken is None else taken
        self.actual = q
        self.frames['actual_pose'], self.frames['body'] = frame, body_frame
        previous = self.received['actual_pose']
        if previous is not None and now > previous:
            interval = (now - previous) * 1e-9
            _keep_two_largest(self._intervals, interval)
        if self.stamped:
            age = (now - taken) * 1e-9
            _keep_two_largest(self._arrival_ages, age)
        if stamp:
            self._latest_stamp = stamp
        self.received['actual_pose'], self.taken['actual_pose'] = now, taken

    def accept_desired_pose(self, q, frame, now, taken=None):
        """Store a target orientation received at now, taken at taken (default now)."""
        self.desired, self.target_topic = q, 'desired_pose'
        self.frames['desired_pose'] = frame
        self.received['desired_pose'] = now
        self.taken['desired_pose'] = now if taken is None else taken

    def world_twist(self, config, now):
        """
        Return the fresh w_d in the world frame, or None: none, stale or no target yet.

        Fresh is at most twist_timeout old (0: always); with desired_twist_frame body it is
        in the desired frame and comes back as R_d w_d.
        """
        twist = self.twist
        if twist is None or self.desired is None or config.twist_timeout and (
                self.age('desired_twist', now) > config.twist_timeout):
            return None
        if config.control.desired_twist_frame == 'body':
            return so3.rotate(self.desired, twist)
        return twist

    def check_twist_frame(self, frame, config):
        """
        Raise RejectedMessage when a desired_twist's frame is not the one it must name.

        A w_d in the desired frame (desired_twist_frame body) names the body frame; one in
        the world frame is checked against frame_id, as the poses are.
        """
        if config.control.desired_twist_frame == 'body':
            conversions.check_frame_id(frame, self.body_frame_id(config), 'the body frame')
        else:
            conversions.check_frame_id(frame, config.frame_id, 'the frame_id parameter')

    def accept_desired_twist(self, w, now, taken=None):
        """Store a feed-forward angular velocity received at now, taken at taken."""
        self.twist = w
        self.received['desired_twist'] = now
        self.taken['desired_twist'] = now if taken is None else taken

    def age(self, topic, now):
        """Return the age in s of the latest input on topic, which must have arrived."""
        taken = self.taken[topic]
        if taken > now:
            self.taken[topic] = taken = now
        return (now - taken) * 1e-9

    @property
    def pose_interval(self):
        """Return the second largest actual_pose interval of the last two windows, or None."""
        return _second_largest(self._intervals) or None

    @property
    def pose_arrival_age(self):
        """Return the second largest age of an actual_pose on arrival of the two windows."""
        return _second_largest(self._arrival_ages) if self.stamped else None

    def roll_window(self):
        """Start a new window of the largest intervals and ages: forget the one before last."""
        self._intervals = [0.0, 0.0] + self._intervals[:2]
        self._arrival_ages = [0.0, 0.0] + self._arrival_ages[:2]

    def problem(self, config, now):
        """Return None when both poses are fresh under config, else (state, what is wrong)."""
        missing = [topic for topic in ('actual_pose', 'desired_pose')
                   if self.received[topic] is None]
        if missing:
            return ControllerState.WAITING, 'waiting for ' + ', '.join(missing)
        stale = []
        # A trajectory is a plan, sent once: it does not go stale.
        target_timeout = (config.desired_pose_timeout
                          if self.target_topic != 'desired_trajectory' else 0.0)
        for topic, timeout in (('actual_pose', config.pose_timeout),
                               ('desired_pose', target_timeout)):
            if timeout > 0.0:
                age = self.age(topic, now)
                if age > timeout:
                    name = self.target_topic if topic == 'desired_pose' else topic
                    stale.append(f'{name} ({age:.3g} s old)')
        if stale:
            return ControllerState.STALE, 'stale: ' + ', '.join(stale)
        return None

    def command_frame_id(self, config):
        """
        Return the header.frame_id of a stamped command under config.

        The body frame comes from the measurement when it names one (Odometry, Imu), else
        body_frame_id; the world frame is frame_id, else the frame of the poses.
        """
        if config.control.command_frame == 'body':
            return self.body_frame_id(config)
        return self.world_frame_id(config.frame_id)

    def body_frame_id(self, config):
        """Return the body frame: named by the measurement (Odometry, Imu), else body_frame_id."""
        return self.frames['body'] or config.body_frame_id

    def world_frame_id(self, frame_id):
        """Return the world frame's name: frame_id, else that of actual_pose or desired_pose."""
        return frame_id or self.frames['actual_pose'] or self.frames['desired_pose']


class ControllerCore:
    """
    The state machine around the step of feedback.FeedbackLoop.

    WAITING until both poses have arrived, ACTIVE while they are fresh, STALE when one is
    older than its timeout, FAULT after a command that was not finite (until the next step)
    or after the divergence watchdog tripped (divergence: (why, the target), until a new
    target or config); INACTIVE and the lifecycle states are set by a managed node. Leaving
    ACTIVE asks for one zero command and resets the loop's state.
    """

    def __init__(self, config):
        """Start WAITING for both poses, with config a ControllerConfig (None until known)."""
        self._config = config
        self.loop = FeedbackLoop()
        self.divergence_faults = 0
        self.reset()

    @property
    def config(self):
        """Return the ControllerConfig in use."""
        return self._config

    @config.setter
    def config(self, config):
        """Use config from the next step on; keep the inputs; end a divergence fault."""
        old, self._config = self._config, config
        self.inputs.stamped = config.stamped
        self.inputs.future_stamp_tolerance = config.future_stamp_tolerance
        self.divergence = None
        self.loop.configure(old, config)
        self.targets.configure(config, self.inputs)

    def reset(self):
        """Forget every input, the loop's state (FeedbackLoop), the commands sent."""
        config = self._config
        self.inputs = InputTracker(config is not None and config.stamped,
                                   0.0 if config is None else config.future_stamp_tolerance)
        self.targets = targets.TargetTracker()
        self.state = ControllerState.WAITING
        self.detail = 'waiting for actual_pose, desired_pose'
        self.loop.reset()
        self.divergence = None
        self.last_command = None
        self.commands_sent = CommandHistory()

    @property
    def held_pi_axis(self):
        """Return the side the pi band holds, or None."""
        return self.loop.held_pi_axis

    @property
    def goal_reached(self):
        """Return whether the error has stayed within goal_tolerance for goal_hold_time."""
        return self.loop.goal.reached

    # Inputs -------------------------------------------------------------------------------

    def taken_at(self, topic, stamp, now):
        """Return the ns an input's age counts from, or raise RejectedMessage (InputTracker)."""
        return self.inputs.taken_at(
            topic, stamp, now, self.config.pose_timeout or OUT_OF_ORDER_WINDOW)

    def accept_orientation(self, topic, q, frame, body_frame, stamp, now):
        """
        Check and store an orientation on topic (actual_pose, desired_pose) received at now.

        stamp: its header stamp in ns. Raises conversions.RejectedMessage for a frame that
        disagrees (InputTracker.check_frame) or a stamp it refuses (taken_at).
        """
        self.inputs.check_frame(topic, frame, self.config.frame_id)
        taken = self.taken_at(topic, stamp, now)
        if topic == 'actual_pose':
            self.accept_actual_pose(q, frame, body_frame, now, taken, stamp)
        else:
            self.accept_desired_pose(q, frame, now, taken)

    def accept_twist(self, w, frame, stamp, now):
        """Check and store a desired_twist's w received at now (InputTracker.check_twist_frame)."""
        self.inputs.check_twist_frame(frame, self.config)
        self.inputs.accept_desired_twist(w, now, self.taken_at('desired_twist', stamp, now))

    def accept_actual_pose(self, q, frame, body_frame, now, taken=None, stamp=0):
        """Store a measured orientation of the body or of a sensor on it (InputTracker)."""
        self.inputs.accept_actual_pose(q, frame, body_frame, now, taken, stamp,
                                       self.config.sensor_mounting_inverse)

    def accept_desired_pose(self, q, frame, now, taken=None):
        """
        Store a target; forget the held pi side when it moved by more than pi_hysteresis.

        A target streamed in small steps keeps the side; a new one is not sent the long
        way round on the strength of a side chosen for the old one. One that moved by more
        than divergence_tolerance from the target of a divergence fault ends the fault.
        """
        previous = self.inputs.desired
        loop = self.loop
        if previous is not None and (loop.held_pi_axis or loop.held_pointing_side) and (
                _angle_between(previous, q) > self.config.control.pi_hysteresis):
            loop.held_pi_axis = loop.held_pointing_side = None
        if self.divergence is not None and (self.divergence[1] is None or _angle_between(
                self.divergence[1], q) > self.config.divergence_tolerance):
            self.divergence = None
        self.inputs.accept_desired_pose(q, frame, now, taken)
        self.targets.replace(targets.POSE)

    def accept_target(self, topic, value, frame, stamp, now):
        """
        Store a direction, a point or a trajectory (targets.TargetTracker.accept) at now.

        It ends a fault and lets go of a held side; raises conversions.RejectedMessage.
        """
        self.targets.accept(topic, value, frame, self.config, self.inputs, now,
                            lambda: self.taken_at(topic, stamp, now))
        self.divergence = self.loop.held_pi_axis = self.loop.held_pointing_side = None

    def record_command(self, w, now):
        """Note a command published at now (in command_frame), for the pose prediction."""
        if self.config.pose_prediction:
            self.commands_sent.record(now, w, self.config.control.command_frame)

    def limit_warning(self, now):
        """Return why the fresh w_d leaves no room for feedback in the limits, or None."""
        return feedback.limit_warning(self.config, self.inputs, now)

    def loop_timing(self):
        """Return the sampled_loop.LoopTiming of the settings and the measured timing."""
        config, inputs = self.config, self.inputs
        return LoopTiming(config.control_rate, inputs.pose_interval, inputs.pose_arrival_age,
                          config.rate_loop_lag, config.pose_prediction)

    # States -------------------------------------------------------------------------------

    def set_state(self, state, detail=None):
        """Enter a state from outside the step (a lifecycle transition); reset the loop."""
        self.state, self.detail = state, state.value if detail is None else detail
        self.loop.reset()

    def halt(self, state, detail):
        """Enter state without output; return the Halt, with a zero command if it left ACTIVE."""
        zero_command = self.state is ControllerState.ACTIVE
        self.state, self.detail = state, detail
        if zero_command or self.loop.step_time is not None:
            self.loop.reset()
        return Halt(state, detail, zero_command)

    def check_inputs(self, now):
        """Return the Halt that stale or missing inputs call for at now, else None."""
        problem = self.inputs.problem(self.config, now)
        return None if problem is None else self.halt(*problem)

    def step(self, now):
        """Return the control_law.Command of one control step at now, or a Halt."""
        problem = self.inputs.problem(self.config, now)
        if problem is not None:
            return self.halt(*problem)
        if self.divergence is not None:
            return self.halt(ControllerState.FAULT, self.divergence[0])
        inputs, config, aims = self.inputs, self.config, self.targets
        actual = inputs.actual
        if config.pose_prediction:
            taken = inputs.taken['actual_pose']
            self.commands_sent.forget_before(taken)
            actual = self.commands_sent.predict(actual, taken, now)
        try:
            desired, twist, direction = aims.aim(config, inputs, actual, now)
            command, divergence = self.loop.command(
                config, actual, inputs.actual, desired, twist, now, direction)
        except ValueError as error:
            return self.halt(ControllerState.FAULT, str(error))
        self.divergence_faults += divergence is not None
        if divergence is None and aims.kind == targets.TRAJECTORY:
            divergence = aims.followed(config, command.error_angle, now, self.loop.goal)
        if divergence is not None:
            self.divergence = (divergence, desired if aims.kind == targets.POSE else None)
            return self.halt(ControllerState.FAULT, divergence)
        self.state, self.detail = ControllerState.ACTIVE, 'active'
        self.last_command = command
        return command

    def world_frame_id(self):
        """Return the frame of the error and of world-frame commands."""
        return self.inputs.world_frame_id(self.config.frame_id)

    def body_frame_id(self):
        """Return the body frame (InputTracker.body_frame_id)."""
        return self.inputs.body_frame_id(self.config)

    def command_frame_id(self):
        """Return the header.frame_id of a stamped command (InputTracker.command_frame_id)."""
        return self.inputs.command_frame_id(self.config)
