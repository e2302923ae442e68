"""
The targets beside desired_pose, on a node: desired_direction, desired_point, desired_trajectory.

``TargetInputs`` turns their messages into the values ``core.ControllerCore.accept_target``
stores (conversions, trajectory), and counts and warns about the ones it refuses, as the
controller does for its other inputs. The subscriptions themselves are the endpoints'.
"""

from orientation_controller import conversions, targets, trajectory


class TargetInputs:
    """The callbacks of the target topics of one controller: node, its core and counters."""

    def __init__(self, node, core, counters):
        """Keep the node (its clock and log), the core and the InputCounters."""
        self._node, self._core, self._counters = node, core, counters

    @property
    def callbacks(self):
        """Return {topic: subscription callback} for conversions.TARGET_TOPICS."""
        return {'desired_direction': self._on_direction, 'desired_point': self._on_point,
                'desired_trajectory': self._on_trajectory}

    def _on_direction(self, msg):
        self._accept('desired_direction', msg, lambda now: conversions.direction_from_vector3_msg(
            msg.vector))

    def _on_point(self, msg):
        self._accept('desired_point', msg, lambda now: conversions.point_from_msg(msg.point))

    def _on_trajectory(self, msg):
        core = self._core

        def followed(now):
            start, points = conversions.trajectory_points_from_msg(msg, targets.NOT_ONE_JOINT)
            config = core.config
            return trajectory.trajectory_from_points(
                start, now, points, config.max_trajectory_points, core.inputs.actual,
                config.control.desired_twist_frame)
        self._accept('desired_trajectory', msg, followed)

    def _accept(self, topic, msg, value_at):
        """Hand the value_at(now) of a message on topic to the core; count it if refused."""
        now = self._node.get_clock().now().nanoseconds
        try:
            self._core.accept_target(
                topic, value_at(now), msg.header.frame_id,
                conversions.nanoseconds_from_stamp(msg.header.stamp), now)
        except conversions.RejectedMessage as error:
            self._counters.warn_rejected(self._node.get_logger(), topic, error)
