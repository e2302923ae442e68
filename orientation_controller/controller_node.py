"""
The orientation_controller node: ROS topics and parameters around control_law.control_step.

Subscribes to actual_pose (PoseStamped, Odometry or Imu), desired_pose and desired_twist,
publishes cmd_vel, ~/error and /diagnostics. See the README for the interface and
config/orientation_controller.yaml for the parameters.
"""

from collections import Counter
from dataclasses import dataclass
import math
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from orientation_controller import control_law, conversions
from orientation_controller.parameters import (
    check_value, declare_from_specs, NamedRefusals, ParameterSpec, values_with_changes)
from orientation_controller.runtime import (
    argument_free, check_executor, EXECUTOR_PARAMETER, run_node)
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, qos_policy_name_from_kind, QoSProfile, ReliabilityPolicy

MAX_CONTROL_RATE = 5000.0

PARAMETERS = (
    ParameterSpec(
        'gains', [1.0, 1.0, 1.0],
        'K of w = w_d + K eps: 3 numbers (a positive diagonal) or 9 (a row-major symmetric '
        'positive definite matrix), in 1/s',
        constraints='3 entries > 0, or 9 entries of a symmetric positive definite matrix'),
    ParameterSpec(
        'control_rate', 100.0,
        'Hz; 0 computes once per actual_pose message (lowest latency)',
        (0.0, MAX_CONTROL_RATE)),
    ParameterSpec(
        'max_angular_velocity', 0.0,
        'rad/s limit on the norm of the command, met by scaling the feedback K eps (the error '
        'keeps decreasing while |w_d| is below it); 0 = none',
        (0.0, 1000.0)),
    ParameterSpec(
        'error_deadband', 0.0,
        'rad; below this error angle the feedback K eps is zero (w_d still applies); must stay '
        'below pi - pi_hysteresis',
        (0.0, math.pi)),
    ParameterSpec(
        'pi_hysteresis', 0.05,
        'rad; above pi - pi_hysteresis the error axis keeps the side of the previous step',
        (0.0, control_law.MAX_PI_HYSTERESIS)),
    ParameterSpec(
        'pose_timeout', 0.5,
        's; an actual_pose older than this (receive time) stops the controller with one '
        'zero command; 0 = never stale',
        (0.0, 3600.0)),
    ParameterSpec(
        'desired_pose_timeout', 0.0,
        's; a desired_pose older than this stops the controller as pose_timeout does; '
        '0 = the target is held until a new one replaces it',
        (0.0, 3600.0)),
    ParameterSpec(
        'twist_timeout', 0.5,
        's; a desired_twist older than this is ignored (w_d = 0); 0 = never stale',
        (0.0, 3600.0)),
    ParameterSpec(
        'frame_id', '',
        'when set, inputs whose non-empty header.frame_id differs are rejected; when empty, '
        'actual_pose and desired_pose must agree with each other'),
    ParameterSpec(
        'command_frame', 'body',
        'frame of the published command: body (R^T w, what a cmd_vel consumer reads) or world',
        constraints='world or body'),
    ParameterSpec(
        'body_frame_id', 'base_link',
        'header.frame_id of a stamped body-frame command; an Odometry child_frame_id or an '
        'Imu header.frame_id, when set, takes its place'),
    ParameterSpec(
        'desired_twist_frame', 'world',
        'frame of w_d on desired_twist: world, or body (the desired frame)',
        constraints='world or body'),
    ParameterSpec(
        'stamped_command', False, 'publish geometry_msgs/TwistStamped instead of Twist'),
    ParameterSpec(
        'actual_pose_type', conversions.POSE_STAMPED,
        'message type of actual_pose: pose_stamped (geometry_msgs/PoseStamped), odometry '
        '(nav_msgs/Odometry) or imu (sensor_msgs/Imu)',
        constraints=', '.join(conversions.ORIENTATION_TYPES), read_only=True),
    EXECUTOR_PARAMETER,
)

WAITING, ACTIVE, STALE, FAULT, INACTIVE = 'waiting', 'active', 'stale', 'fault', 'inactive'
NON_FINITE_COMMAND = 'non_finite_command'
INPUT_TOPICS = ('actual_pose', 'desired_pose', 'desired_twist')

# In event-driven mode (control_rate 0) a watchdog notices inputs that stop arriving; at
# 20 Hz the zero command follows the pose timeout within 50 ms.
WATCHDOG_PERIOD = 0.05

# Weight of the newest actual_pose interval in the running mean the stability hint uses:
# about the last 20 intervals, so a change of the pose rate shows within a second at 20 Hz
# and the jitter of one late message moves the estimate by 5 % of itself.
POSE_INTERVAL_WEIGHT = 0.05

_ZERO = (0.0, 0.0, 0.0)

# rclpy gives every publisher and subscription two QoS-event handlers by default (a warning
# on an incompatible QoS or message type), waitables that its executor walks in Python on
# every spin, ready or not. For this node's six endpoints that costs more CPU than the
# control step and both publishes (benchmarks/results.md). The outputs go without them (the
# subscriber on the other side of a mismatch gets the event and warns); the inputs keep the
# two that say why nothing arrives, with handlers of the node's own.
_NO_PUBLISHER_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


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
            check_value(name, value)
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
        check_executor(values['executor'])
        conversions.check_orientation_type(values['actual_pose_type'])
        return cls(control, values['control_rate'], values['pose_timeout'],
                   values['desired_pose_timeout'], values['twist_timeout'], values['frame_id'],
                   values['body_frame_id'], values['stamped_command'],
                   values['actual_pose_type'])

    def command_frame_id(self, frames):
        """
        Return the header.frame_id of a stamped command, given the frames the inputs named.

        frames: {'actual_pose', 'desired_pose', 'body'} as last received. The body frame
        comes from the measurement when it names one (Odometry, Imu), else body_frame_id;
        the world frame is frame_id, else the frame of the poses.
        """
        if self.control.command_frame == 'body':
            return frames['body'] or self.body_frame_id
        return self.world_frame_id(frames)

    def world_frame_id(self, frames):
        """Return the world frame's name: frame_id, else that of actual_pose or desired_pose."""
        return self.frame_id or frames['actual_pose'] or frames['desired_pose']


class ControllerBehaviour:
    """
    The controller's behaviour: a mixin on an rclpy Node, Node or LifecycleNode.

    OrientationController and the managed (lifecycle) one in managed_controller_node differ
    only in when they call these methods.

    The node declares the parameters and calls _init_behaviour(); _create_endpoints() then
    makes the subscriptions, publishers and the diagnostics timer, _start_commanding() the
    control timer, and _stop_commanding() and _destroy_endpoints() undo them.
    """

    def _init_behaviour(self, refused_at_startup=None):
        """
        Install the parameter callbacks and set the state of a node without endpoints.

        refused_at_startup: {name: reason} of start-up values held back (a managed node's);
        a successful change of such a parameter removes it.
        """
        self._pending = None
        self._refused_at_startup = {} if refused_at_startup is None else refused_at_startup
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._inputs = []
        self._error_pub = self._diagnostics_pub = self._diagnostics_timer = None
        self._cmd_pub = None
        self._control_timer = None
        self._commanding = False
        self._reset_inputs()
        self._published = 0
        self._rejected = Counter()
        self._rejected_reported = 0
        self._incompatible = Counter()

    def _reset_inputs(self):
        """Forget every input, the pi-hysteresis side and the last command."""
        self._actual = self._desired = self._twist = None
        # Receive times on the node clock, in ns, of the latest accepted message of each input.
        self._received = dict.fromkeys(INPUT_TOPICS)
        self._frames = {'actual_pose': '', 'desired_pose': '', 'body': ''}
        self._state, self._detail = WAITING, 'waiting for actual_pose, desired_pose'
        self._axis = None
        self._last = None
        self._pose_interval = None
        self._hint = None

    def _create_endpoints(self):
        """Create the subscriptions, the publishers and the diagnostics timer of _config."""
        best_effort = QoSProfile(
            depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        actual_type = conversions.MESSAGE_TYPES[self._config.actual_pose_type]
        self._inputs = [
            self.create_subscription(
                msg_type, topic, callback, qos, event_callbacks=self._input_events(topic))
            for msg_type, topic, callback, qos in (
                (actual_type, 'actual_pose', self._on_actual_pose, best_effort),
                (PoseStamped, 'desired_pose', self._on_desired_pose, reliable),
                (TwistStamped, 'desired_twist', self._on_desired_twist, reliable))]
        self._error_pub = self.create_publisher(
            Vector3Stamped, '~/error', 10, event_callbacks=_NO_PUBLISHER_EVENTS)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, '/diagnostics', 10, event_callbacks=_NO_PUBLISHER_EVENTS)
        self._error_msg = Vector3Stamped()
        self._make_command_publisher(self._config.stamped_command)
        self._diagnostics_timer = self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'commanding {"TwistStamped" if self._config.stamped_command else "Twist"} on '
            f'{self._cmd_pub.topic_name} in the {self._config.control.command_frame} frame; '
            f'{actual_type.__name__} on {self._inputs[0].topic_name}')
        self._warn_stability()

    def _destroy_endpoints(self):
        """Destroy what _create_endpoints and _start_commanding made; forget the inputs."""
        self._stop_commanding()
        for sub in self._inputs:
            self.destroy_subscription(sub)
        for pub in (self._error_pub, self._diagnostics_pub, self._cmd_pub):
            if pub is not None:
                self.destroy_publisher(pub)
        if self._diagnostics_timer is not None:
            self.destroy_timer(self._diagnostics_timer)
        self._inputs = []
        self._error_pub = self._diagnostics_pub = self._diagnostics_timer = None
        self._cmd_pub = None
        self._reset_inputs()

    def _start_commanding(self):
        """Command from the next control step on (the control timer, or each actual_pose)."""
        self._commanding = True
        self._make_control_timer(self._config.control_rate)

    def _publish_zero(self):
        """Publish one zero command and forget the pi-hysteresis side."""
        self._publish_command(_ZERO, self.get_clock().now().nanoseconds)
        self._axis = None

    def _stop_commanding(self):
        """Send no further command; the control timer is gone."""
        self._commanding = False
        if self._control_timer is not None:
            self.destroy_timer(self._control_timer)
            self._control_timer = None

    def _input_events(self, topic):
        """Return event callbacks that warn about a publisher this input cannot hear."""
        def incompatible(kind, detail):
            self._incompatible[f'{topic}/{kind}'] += 1
            self.get_logger().warning(
                f'{topic}: a publisher offers {detail}, so nothing it sends arrives '
                f'({self._incompatible[f"{topic}/{kind}"]} so far)', throttle_duration_sec=1.0)

        return SubscriptionEventCallbacks(
            incompatible_qos=lambda info: incompatible('qos', 'an incompatible QoS ({})'.format(
                qos_policy_name_from_kind(info.last_policy_kind))),
            incompatible_type=lambda info: incompatible('type', 'another message type'),
            use_default_callbacks=False)

    # Parameters -------------------------------------------------------------------------

    def _validate_parameters(self, parameters):
        try:
            values = values_with_changes(self, PARAMETERS, parameters)
            config = ControllerConfig.from_values(values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        if self._cmd_pub is not None and config.stamped_command != self._config.stamped_command:
            # Done here rather than after the change so that a failure can refuse it: one
            # process cannot hold cmd_vel with two message types (Fast DDS refuses it).
            try:
                self._make_command_publisher(config.stamped_command)
            except _rclpy.RCLError as error:
                self._make_command_publisher(self._config.stamped_command)
                return SetParametersResult(
                    successful=False, reason=f'cannot change the type of cmd_vel: {error}')
        self._pending = config
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        old, self._config = self._config, self._pending
        for parameter in parameters:
            self._refused_at_startup.pop(parameter.name, None)
        if self._cmd_pub is None:
            # Not configured: the endpoints will be made from the new config.
            return
        if self._commanding and old.control_rate != self._config.control_rate:
            self._make_control_timer(self._config.control_rate)
        self._warn_stability()

    def _make_command_publisher(self, stamped):
        if self._cmd_pub is not None:
            self.destroy_publisher(self._cmd_pub)
            self._cmd_pub = None
        msg_type = TwistStamped if stamped else Twist
        self._cmd_pub = self.create_publisher(
            msg_type, 'cmd_vel', 10, event_callbacks=_NO_PUBLISHER_EVENTS)
        self._cmd_msg = msg_type()
        self._cmd_twist = self._cmd_msg.twist if stamped else self._cmd_msg

    def _make_control_timer(self, rate):
        if self._control_timer is not None:
            self.destroy_timer(self._control_timer)
        if rate > 0.0:
            self._control_timer = self.create_timer(1.0 / rate, argument_free(self._tick))
        else:
            self._control_timer = self.create_timer(
                WATCHDOG_PERIOD, argument_free(self._watchdog))

    def _warn_stability(self, settings_changed=True):
        """
        Log the stability hint at start-up and on each change of the settings, or of its verdict.

        From the diagnostics timer (settings_changed False) the text alone, which quotes the
        measured pose interval, changes with its jitter: only a new verdict is logged then.
        """
        config = self._config
        hint = control_law.stability_hint(config.control, config.control_rate,
                                          self._pose_interval)
        if hint and (settings_changed or _verdict(hint) != _verdict(self._hint)):
            self.get_logger().warning(hint)
        self._hint = hint

    # Inputs -----------------------------------------------------------------------------

    def _reject(self, topic, error):
        self._rejected[f'{topic}/{error.reason}'] += 1
        self.get_logger().warning(
            f'rejected {topic}: {error} ({self._rejected[f"{topic}/{error.reason}"]} so far)',
            throttle_duration_sec=1.0)

    def _accept_orientation(self, topic, other, msg):
        """Return the unit quaternion of a message on topic, or None when rejected."""
        try:
            q, frame_id, body_frame_id = conversions.orientation_from_msg(msg)
            conversions.check_frame_id(frame_id, self._config.frame_id or self._frames[other])
        except conversions.RejectedMessage as error:
            self._reject(topic, error)
            return None
        self._frames[topic] = frame_id
        if topic == 'actual_pose':
            self._frames['body'] = body_frame_id
        return q

    def _on_actual_pose(self, msg):
        now = self.get_clock().now().nanoseconds
        q = self._accept_orientation('actual_pose', 'desired_pose', msg)
        if q is None:
            return
        self._actual = q
        previous = self._received['actual_pose']
        if previous is not None and now > previous:
            interval = (now - previous) * 1e-9
            mean = self._pose_interval
            self._pose_interval = interval if mean is None else (
                mean + POSE_INTERVAL_WEIGHT * (interval - mean))
        self._received['actual_pose'] = now
        if self._commanding and self._config.control_rate == 0.0:
            self._step(now)

    def _on_desired_pose(self, msg):
        q = self._accept_orientation('desired_pose', 'actual_pose', msg)
        if q is not None:
            self._desired = q
            self._received['desired_pose'] = self.get_clock().now().nanoseconds

    def _on_desired_twist(self, msg):
        try:
            conversions.check_frame_id(msg.header.frame_id, self._config.frame_id)
            self._twist = conversions.angular_velocity_from_twist_msg(msg.twist)
        except conversions.RejectedMessage as error:
            self._reject('desired_twist', error)
            return
        self._received['desired_twist'] = self.get_clock().now().nanoseconds

    # Control ----------------------------------------------------------------------------

    def _tick(self):
        self._step(self.get_clock().now().nanoseconds)

    def _watchdog(self):
        problem = self._input_problem(self.get_clock().now().nanoseconds)
        if problem is not None:
            self._halt(*problem)

    def _age(self, topic, now):
        """Return the age in s of the latest input on topic, which must have arrived."""
        received = self._received[topic]
        if received > now:
            # The clock stepped back (a simulator reset, a bag played in a loop): the input
            # counts as received at the jump, so it goes stale a timeout later, not never.
            self._received[topic] = received = now
        return (now - received) * 1e-9

    def _input_problem(self, now):
        """Return None when both poses are fresh, else (state, what is wrong)."""
        received = self._received
        missing = [topic for topic in ('actual_pose', 'desired_pose') if received[topic] is None]
        if missing:
            return WAITING, 'waiting for ' + ', '.join(missing)
        config = self._config
        stale = []
        for topic, timeout in (('actual_pose', config.pose_timeout),
                               ('desired_pose', config.desired_pose_timeout)):
            if timeout > 0.0:
                age = self._age(topic, now)
                if age > timeout:
                    stale.append(f'{topic} ({age:.3g} s old)')
        if stale:
            return STALE, 'stale: ' + ', '.join(stale)
        return None

    def _step(self, now):
        problem = self._input_problem(now)
        if problem is not None:
            self._halt(*problem)
            return
        config = self._config
        twist_fresh = self._received['desired_twist'] is not None and (
            config.twist_timeout == 0.0
            or self._age('desired_twist', now) <= config.twist_timeout)
        try:
            command = control_law.control_step(
                config.control, self._actual, self._desired,
                self._twist if twist_fresh else _ZERO, self._axis)
        except ValueError as error:
            self._rejected[f'command/{NON_FINITE_COMMAND}'] += 1
            self.get_logger().error(f'no command: {error}', throttle_duration_sec=1.0)
            self._halt(FAULT, str(error))
            return
        self._state, self._detail = ACTIVE, 'active'
        self._axis = command.axis
        self._last = command
        self._publish_command(command.angular_velocity, now)
        # ~/error is for plotting: with nobody listening, one count saves a serialisation
        # and a publish per step.
        if self._error_pub.get_subscription_count():
            error_msg = self._error_msg
            _set_stamp(error_msg.header.stamp, now)
            error_msg.header.frame_id = config.world_frame_id(self._frames)
            error_msg.vector.x, error_msg.vector.y, error_msg.vector.z = command.error
            self._error_pub.publish(error_msg)

    def _halt(self, state, detail):
        """Enter a state without output; leaving ACTIVE publishes one zero command."""
        if self._state == ACTIVE:
            self._publish_zero()
            self.get_logger().warning(f'halted: {detail}')
        self._state, self._detail = state, detail

    def _publish_command(self, w, now):
        twist = self._cmd_twist
        twist.angular.x, twist.angular.y, twist.angular.z = w
        if self._config.stamped_command:
            _set_stamp(self._cmd_msg.header.stamp, now)
            self._cmd_msg.header.frame_id = self._config.command_frame_id(self._frames)
        self._cmd_pub.publish(self._cmd_msg)
        self._published += 1

    def halt_for_shutdown(self, timeout_sec=1.0):
        """
        Stop commanding with one zero command; wait until reliable subscribers acknowledge it.

        A node that is not commanding (a managed one that is not active) sends nothing.
        """
        if not self._commanding:
            return
        self._stop_commanding()
        self._publish_zero()
        self._state, self._detail = WAITING, 'shut down'
        self._cmd_pub.wait_for_all_acked(Duration(seconds=timeout_sec))

    # Diagnostics ------------------------------------------------------------------------

    def diagnostic_status(self):
        """
        Return the DiagnosticStatus that /diagnostics carries once a second.

        Rejections raise the level to WARN when they rose since the last published status.
        """
        config = self._config
        hint = self._hint
        rejected = sum(self._rejected.values())
        publishers = self.count_publishers(self._cmd_pub.topic_name)
        level, message = DiagnosticStatus.OK, self._detail
        if self._state in (STALE, FAULT):
            level = DiagnosticStatus.ERROR
        elif self._state == WAITING:
            level = DiagnosticStatus.WARN
        if publishers > 1:
            level = max(level, DiagnosticStatus.WARN)
            message += f'; {publishers} publishers on {self._cmd_pub.topic_name}'
        if rejected > self._rejected_reported:
            level = max(level, DiagnosticStatus.WARN)
            message += f'; {rejected - self._rejected_reported} inputs rejected'
        if hint:
            level = max(level, DiagnosticStatus.WARN)
            message += '; gains too high for the sampled loop (see stability_hint)'
        unmatched = self.unmatched_publishers()
        for topic, count in unmatched.items():
            if count > 0:
                level = max(level, DiagnosticStatus.WARN)
                message += f'; {count} incompatible publishers on {topic}'
        last = self._last
        values = {
            'state': self._state,
            'error_angle': f'{last.error_angle:.6g}' if last else 'none',
            'saturated': str(bool(last and last.saturated)),
            'actual_pose_type': config.actual_pose_type,
            'command_frame': config.control.command_frame,
            'gains': ', '.join(f'{k:g}' for k in config.control.gains),
            'control_rate': f'{config.control_rate:g}',
            'stability_hint': hint or 'ok',
            'pose_interval': 'none' if self._pose_interval is None else (
                f'{self._pose_interval:.6g}'),
            'commands_published': str(self._published),
            'cmd_vel_publishers': str(publishers),
        }
        for topic in INPUT_TOPICS:
            for reason in conversions.REASONS:
                values[f'rejected/{topic}/{reason}'] = str(self._rejected[f'{topic}/{reason}'])
        values[f'rejected/command/{NON_FINITE_COMMAND}'] = str(
            self._rejected[f'command/{NON_FINITE_COMMAND}'])
        for sub, topic in zip(self._inputs, INPUT_TOPICS):
            values[f'unmatched_publishers/{topic}'] = str(unmatched[sub.topic_name])
            for kind in ('qos', 'type'):
                values[f'incompatible/{topic}/{kind}'] = str(self._incompatible[f'{topic}/{kind}'])
        return DiagnosticStatus(
            level=level, name=f'{self.get_name()}: orientation control', message=message,
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def unmatched_publishers(self):
        """
        Return {input topic: publishers in the graph that its subscription cannot match}.

        Such a publisher offers another message type, or best effort where this node needs
        reliable delivery (the only QoS policy in which its inputs can disagree: they request
        volatile durability and no deadline or liveliness). Decided from what the graph
        says each publisher offers, so a publisher not matched yet does not count.
        """
        counts = {}
        for sub in self._inputs:
            reliable = sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            counts[sub.topic_name] = sum(
                info.topic_type != _type_name(sub.msg_type) or (
                    reliable and info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT)
                for info in self.get_publishers_info_by_topic(sub.topic_name))
        return counts

    def _publish_diagnostics(self):
        self._warn_stability(settings_changed=False)
        for topic, count in self.unmatched_publishers().items():
            if count > 0:
                # Fast DDS raises no incompatible-type event, so the graph is what tells.
                self.get_logger().warning(
                    f'{count} publishers on {topic} are not connected to this node: another '
                    'message type or an incompatible QoS', throttle_duration_sec=1.0)
        msg = DiagnosticArray(status=[self.diagnostic_status()])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(msg)
        self._rejected_reported = sum(self._rejected.values())


class OrientationController(ControllerBehaviour, NamedRefusals, Node):
    """Orientation feedback w = w_d + K eps (eq. 21) between pose topics and cmd_vel."""

    def __init__(self, **kwargs):
        """Declare the parameters, validate them, and create topics and timers."""
        super().__init__('orientation_controller', **kwargs)
        self._config = ControllerConfig.from_values(declare_from_specs(self, PARAMETERS))
        self._init_behaviour()
        self._create_endpoints()
        self._start_commanding()


def _verdict(hint):
    """Return the verdict of a stability hint ('oscillatory', 'unstable', ...), or None."""
    return None if hint is None else hint.split('the sampled loop is ', 1)[-1].split()[0]


def _set_stamp(stamp, now):
    """Set a builtin_interfaces/Time in place to now, in ns: no new message per command."""
    stamp.sec, stamp.nanosec = divmod(now, 1_000_000_000)


def _type_name(msg_type):
    """Return the ROS type name of a message class: 'geometry_msgs/msg/PoseStamped'."""
    return f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"


def main(args=None):
    """Run the orientation_controller node."""
    sys.exit(run_node(
        OrientationController, args, before_exit=OrientationController.halt_for_shutdown))


if __name__ == '__main__':
    main()
