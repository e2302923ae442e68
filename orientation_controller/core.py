"""
The controller without ROS: its settings, its inputs and their ages, its states, one step.

The nodes hand ``ControllerCore`` inputs that conversions has already checked, with their
receive times in ns on the node clock, and publish what ``step(now)`` returns: a
control_law.Command, or a ``Halt`` that says whether one zero command must go out. Nothing
here imports rclpy, so the state machine is tested without DDS (test/test_core.py).
"""

from dataclasses import dataclass
import enum
from typing import NamedTuple

from orientation_controller import control_law, conversions
from orientation_controller.parameters import (
    check_choice, check_present_and_finite, EXECUTOR_NAMES, MAX_CONTROL_RATE)

INPUT_TOPICS = ('actual_pose', 'desired_pose', 'desired_twist')

# Weight of the newest actual_pose interval in the running mean the stability hint uses:
# about the last 20 intervals, so a change of the pose rate shows within a second at 20 Hz
# and the jitter of one late message moves the estimate by 5 % of itself.
POSE_INTERVAL_WEIGHT = 0.05

ZERO = (0.0, 0.0, 0.0)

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
    """The validated parameters of the node; control holds those of the control law."""

    control: control_law.ControlSettings
    control_rate: float
    pose_timeout: float
    desired_pose_timeout: float
    twist_timeout: float
    frame_id: str
    body_frame_id: str
    stamped_command: bool
    actual_pose_type: str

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
            desired_twist_frame=values['desired_twist_frame'])
        for name in ('control_rate', 'pose_timeout', 'desired_pose_timeout', 'twist_timeout'):
            if values[name] < 0.0:
                raise ValueError(f'{name} must be >= 0, got {values[name]}')
        if values['control_rate'] > MAX_CONTROL_RATE:
            raise ValueError(f'control_rate must be <= {MAX_CONTROL_RATE}')
        check_choice('executor', values['executor'], EXECUTOR_NAMES)
        conversions.check_orientation_type(values['actual_pose_type'])
        return cls(control, values['control_rate'], values['pose_timeout'],
                   values['desired_pose_timeout'], values['twist_timeout'], values['frame_id'],
                   values['body_frame_id'], values['stamped_command'],
                   values['actual_pose_type'])


class InputTracker:
    """
    The latest accepted inputs, their receive times and frames, and the pose interval.

    Times are ns on the node clock. A clock that steps back (a simulator reset, a bag played
    in a loop) makes an input count as received at the jump, so it goes stale a timeout
    later, never not at all.
    """

    def __init__(self):
        """Start with no input."""
        self.actual = self.desired = self.twist = None
        self.received = dict.fromkeys(INPUT_TOPICS)
        self.frames = {'actual_pose': '', 'desired_pose': '', 'body': ''}
        self.pose_interval = None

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

    def accept_actual_pose(self, q, frame, body_frame, now):
        """Store a measured orientation received at now; update the pose interval."""
        self.actual = q
        self.frames['actual_pose'], self.frames['body'] = frame, body_frame
        previous = self.received['actual_pose']
        if previous is not None and now > previous:
            interval = (now - previous) * 1e-9
            mean = self.pose_interval
            self.pose_interval = interval if mean is None else (
                mean + POSE_INTERVAL_WEIGHT * (interval - mean))
        self.received['actual_pose'] = now

    def accept_desired_pose(self, q, frame, now):
        """Store a target orientation received at now."""
        self.desired = q
        self.frames['desired_pose'] = frame
        self.received['desired_pose'] = now

    def accept_desired_twist(self, w, now):
        """Store a feed-forward angular velocity received at now."""
        self.twist = w
        self.received['desired_twist'] = now

    def age(self, topic, now):
        """Return the age in s of the latest input on topic, which must have arrived."""
        received = self.received[topic]
        if received > now:
            self.received[topic] = received = now
        return (now - received) * 1e-9

    def world_frame_id(self, frame_id):
        """Return the world frame's name: frame_id, else that of actual_pose or desired_pose."""
        return frame_id or self.frames['actual_pose'] or self.frames['desired_pose']


class ControllerCore:
    """
    The state machine around control_law.control_step.

    WAITING until both poses have arrived, ACTIVE while they are fresh, STALE when one is
    older than its timeout, FAULT after a command that was not finite; INACTIVE and the
    lifecycle states are set by a managed node. Leaving ACTIVE asks for one zero command.
    """

    def __init__(self, config):
        """Start WAITING for both poses, with config a ControllerConfig."""
        self.config = config
        self.reset()

    def reset(self):
        """Forget every input, the held pi side and the last command."""
        self.inputs = InputTracker()
        self.state = ControllerState.WAITING
        self.detail = 'waiting for actual_pose, desired_pose'
        self.held_pi_axis = None
        self.last_command = None

    def set_state(self, state, detail=None):
        """Enter a state from outside the step (a lifecycle transition); forget the pi side."""
        self.state, self.detail = state, state.value if detail is None else detail
        self.held_pi_axis = None

    def input_problem(self, now):
        """Return None when both poses are fresh, else (state, what is wrong)."""
        received = self.inputs.received
        missing = [topic for topic in ('actual_pose', 'desired_pose') if received[topic] is None]
        if missing:
            return ControllerState.WAITING, 'waiting for ' + ', '.join(missing)
        config = self.config
        stale = []
        for topic, timeout in (('actual_pose', config.pose_timeout),
                               ('desired_pose', config.desired_pose_timeout)):
            if timeout > 0.0:
                age = self.inputs.age(topic, now)
                if age > timeout:
                    stale.append(f'{topic} ({age:.3g} s old)')
        if stale:
            return ControllerState.STALE, 'stale: ' + ', '.join(stale)
        return None

    def halt(self, state, detail):
        """Enter state without output; return the Halt, with a zero command if it left ACTIVE."""
        zero_command = self.state is ControllerState.ACTIVE
        self.state, self.detail = state, detail
        self.held_pi_axis = None
        return Halt(state, detail, zero_command)

    def check_inputs(self, now):
        """Return the Halt that stale or missing inputs call for at now, else None."""
        problem = self.input_problem(now)
        return None if problem is None else self.halt(*problem)

    def step(self, now):
        """Return the control_law.Command of one control step at now, or a Halt."""
        problem = self.input_problem(now)
        if problem is not None:
            return self.halt(*problem)
        inputs, config = self.inputs, self.config
        twist_fresh = inputs.received['desired_twist'] is not None and (
            config.twist_timeout == 0.0
            or inputs.age('desired_twist', now) <= config.twist_timeout)
        try:
            command = control_law.control_step(
                config.control, inputs.actual, inputs.desired,
                inputs.twist if twist_fresh else ZERO, self.held_pi_axis)
        except ValueError as error:
            return self.halt(ControllerState.FAULT, str(error))
        self.state, self.detail = ControllerState.ACTIVE, 'active'
        self.held_pi_axis = command.axis
        self.last_command = command
        return command

    def world_frame_id(self):
        """Return the frame of the error and of world-frame commands."""
        return self.inputs.world_frame_id(self.config.frame_id)

    def command_frame_id(self):
        """
        Return the header.frame_id of a stamped command.

        The body frame comes from the measurement when it names one (Odometry, Imu), else
        body_frame_id; the world frame is frame_id, else the frame of the poses.
        """
        if self.config.control.command_frame == 'body':
            return self.inputs.frames['body'] or self.config.body_frame_id
        return self.world_frame_id()
