"""
The controller's topics and timers on a node: made, replaced and destroyed in one place.

``ControllerEndpoints`` owns the subscriptions, the publishers and the timers; it knows
nothing of the control law. ``controller.Controller`` gives it the callbacks and decides
when each is made.
"""

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, Twist, TwistStamped, Vector3Stamped
from orientation_controller import conversions
from orientation_controller.core import INPUT_TOPICS
from orientation_controller.diagnostics import GraphCounts
from orientation_controller.rclpy_private import RCLError
from orientation_controller.runtime import without_timer_info
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, qos_policy_name_from_kind, QoSProfile, ReliabilityPolicy)
from std_msgs.msg import Bool
from trajectory_msgs.msg import MultiDOFJointTrajectory

# In event-driven mode (control_rate 0) a watchdog notices inputs that stop arriving; at
# 20 Hz the zero command follows the pose timeout within 50 ms.
WATCHDOG_PERIOD = 0.05

DIAGNOSTICS_PERIOD = 1.0

# rclpy gives every publisher and subscription two QoS-event handlers by default (a warning
# on an incompatible QoS or message type), waitables that its executor walks in Python on
# every spin, ready or not. For this node's six endpoints that costs more CPU than the
# control step and both publishes (benchmarks/README.md). The outputs go without them (the
# subscriber on the other side of a mismatch gets the event and warns); the inputs keep the
# incompatible-QoS one, which says why nothing arrives. Fast DDS raises no incompatible-type
# event: the graph tells that (unmatched_publishers).
_NO_PUBLISHER_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


def _set_stamp(stamp, now):
    """Set a builtin_interfaces/Time in place to now, in ns: no new message per command."""
    stamp.sec, stamp.nanosec = divmod(now, 1_000_000_000)


def type_name(msg_type):
    """Return the ROS type name of a message class: 'geometry_msgs/msg/PoseStamped'."""
    return f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"


class ControllerEndpoints:
    """
    The subscriptions, publishers and timers of a controller on one rclpy node.

    inputs: the subscriptions of core.INPUT_TOPICS, targets: of conversions.TARGET_TOPICS.
    """

    def __init__(self, node):
        """Hold nothing yet; create() makes the endpoints."""
        self._node = node
        self.inputs, self.targets = {}, {}
        self.command_publisher = self.error_publisher = self._diagnostics_publisher = None
        self.goal_publisher = None
        self._diagnostics_timer = self._control_timer = None
        self._command_msg = self._command_twist = None
        self._error_msg = Vector3Stamped()

    def create(self, actual_pose_type, stamped_command, callbacks, on_incompatible_qos):
        """
        Create the inputs, the outputs and the diagnostics timer.

        callbacks: {topic: callback} for the inputs, conversions.TARGET_TOPICS included, and
        'diagnostics' for the timer;
        on_incompatible_qos(topic, policy name) is called on such an event of an input.
        """
        node = self._node
        best_effort = QoSProfile(
            depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        types = {'actual_pose': conversions.MESSAGE_TYPES[actual_pose_type],
                 'desired_pose': PoseStamped, 'desired_twist': TwistStamped,
                 'desired_direction': Vector3Stamped, 'desired_point': PointStamped,
                 'desired_trajectory': MultiDOFJointTrajectory}
        for topic in INPUT_TOPICS + conversions.TARGET_TOPICS:
            events = SubscriptionEventCallbacks(
                incompatible_qos=lambda info, topic=topic: on_incompatible_qos(
                    topic, qos_policy_name_from_kind(info.last_policy_kind)),
                use_default_callbacks=False)
            endpoints = self.inputs if topic in INPUT_TOPICS else self.targets
            endpoints[topic] = node.create_subscription(
                types[topic], topic, callbacks[topic],
                best_effort if topic == 'actual_pose' else reliable, event_callbacks=events)
        self.error_publisher = node.create_publisher(
            Vector3Stamped, '~/error', 10, event_callbacks=_NO_PUBLISHER_EVENTS)
        self._diagnostics_publisher = node.create_publisher(
            DiagnosticArray, '/diagnostics', 10, event_callbacks=_NO_PUBLISHER_EVENTS)
        self.goal_publisher = node.create_publisher(
            Bool, '~/goal_reached', QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL),
            event_callbacks=_NO_PUBLISHER_EVENTS)
        self.replace_command_publisher(stamped_command)
        self._diagnostics_timer = node.create_timer(
            DIAGNOSTICS_PERIOD, without_timer_info(callbacks['diagnostics']))

    def destroy(self):
        """Destroy every endpoint and timer that exists."""
        node = self._node
        self.stop_control_timer()
        for sub in (*self.inputs.values(), *self.targets.values()):
            node.destroy_subscription(sub)
        for pub in (self.error_publisher, self._diagnostics_publisher, self.command_publisher,
                    self.goal_publisher):
            if pub is not None:
                node.destroy_publisher(pub)
        if self._diagnostics_timer is not None:
            node.destroy_timer(self._diagnostics_timer)
        self.inputs, self.targets = {}, {}
        self.command_publisher = self.error_publisher = self._diagnostics_publisher = None
        self.goal_publisher = self._diagnostics_timer = None

    def summary(self, command_frame):
        """Return what the endpoints carry: 'commanding Twist on /cmd_vel in the body ...'."""
        actual = self.inputs['actual_pose']
        return (f'commanding {type(self._command_msg).__name__} on '
                f'{self.command_publisher.topic_name} in the {command_frame} frame; reading '
                f'{actual.msg_type.__name__} on {actual.topic_name}')

    @property
    def created(self):
        """Whether create() has made the endpoints."""
        return self.command_publisher is not None

    def replace_command_publisher(self, stamped):
        """Publish cmd_vel as TwistStamped (stamped) or Twist from now on."""
        if self.command_publisher is not None:
            self._node.destroy_publisher(self.command_publisher)
            self.command_publisher = None
        msg_type = TwistStamped if stamped else Twist
        self.command_publisher = self._node.create_publisher(
            msg_type, 'cmd_vel', 10, event_callbacks=_NO_PUBLISHER_EVENTS)
        self._command_msg = msg_type()
        self._command_twist = self._command_msg.twist if stamped else self._command_msg

    def switch_command_type(self, stamped):
        """
        Publish cmd_vel as TwistStamped (stamped) or Twist; return why not, or None.

        One process cannot hold cmd_vel with two message types (Fast DDS refuses it), so the
        old publisher goes first, and comes back when the new one cannot be made.
        """
        try:
            self.replace_command_publisher(stamped)
        except RCLError as error:
            self.replace_command_publisher(not stamped)
            return f'cannot change the type of cmd_vel: {error}'
        return None

    def start_control_timer(self, rate, on_tick, on_watchdog):
        """Call on_tick at rate Hz; at rate 0 call on_watchdog every WATCHDOG_PERIOD instead."""
        self.stop_control_timer()
        if rate > 0.0:
            self._control_timer = self._node.create_timer(1.0 / rate, without_timer_info(on_tick))
        else:
            self._control_timer = self._node.create_timer(
                WATCHDOG_PERIOD, without_timer_info(on_watchdog))

    def stop_control_timer(self):
        """Destroy the control timer, if there is one."""
        if self._control_timer is not None:
            self._node.destroy_timer(self._control_timer)
            self._control_timer = None

    def publish_command(self, w, now, frame_id_of):
        """Publish the angular velocity w; a stamped one carries now and frame_id_of()."""
        twist = self._command_twist
        twist.angular.x, twist.angular.y, twist.angular.z = w
        if twist is not self._command_msg:
            _set_stamp(self._command_msg.header.stamp, now)
            self._command_msg.header.frame_id = frame_id_of()
        self.command_publisher.publish(self._command_msg)

    def publish_error(self, error, now, frame_id_of):
        """Publish eps on ~/error, in frame_id_of(), only while someone listens (plotting)."""
        if self.error_publisher.get_subscription_count():
            msg = self._error_msg
            _set_stamp(msg.header.stamp, now)
            msg.header.frame_id = frame_id_of()
            msg.vector.x, msg.vector.y, msg.vector.z = error
            self.error_publisher.publish(msg)

    def publish_goal_reached(self, reached):
        """Publish whether the goal is reached on the latched ~/goal_reached."""
        self.goal_publisher.publish(Bool(data=reached))

    def publish_diagnostics(self, status):
        """Publish one DiagnosticStatus on /diagnostics."""
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._diagnostics_publisher.publish(msg)

    def graph_counts(self):
        """
        Return the GraphCounts of the node's endpoints.

        An input's unmatched publisher offers another message type, or best effort where
        the input needs reliable delivery (the only QoS policy in which the inputs can
        disagree: they request volatile durability and no deadline or liveliness). A
        cmd_vel subscriber of another type is one that cannot hear a command. Decided from
        what the graph says, so an endpoint not matched yet does not count.
        """
        node = self._node
        unmatched = {}
        for topic, sub in (*self.inputs.items(), *self.targets.items()):
            reliable = sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            unmatched[topic] = sum(
                info.topic_type != type_name(sub.msg_type) or (
                    reliable and info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT)
                for info in node.get_publishers_info_by_topic(sub.topic_name))
        command_topic = self.command_publisher.topic_name
        command_type = type_name(type(self._command_msg))
        other_type = sum(info.topic_type != command_type
                         for info in node.get_subscriptions_info_by_topic(command_topic))
        return GraphCounts(command_topic, node.count_publishers(command_topic), other_type,
                           unmatched)
