"""
The controller on a node: its core, its endpoints, its parameters and its log, composed.

Both ``OrientationController`` (controller_node) and ``ManagedOrientationController``
(managed_controller_node) own one ``Controller`` and differ only in when they call
configure, activate, deactivate and cleanup. The control law is control_law's, the state
machine core's, the topics controller_endpoints', the status diagnostics'.
"""

from orientation_controller import conversions, parameters
from orientation_controller.controller_endpoints import ControllerEndpoints
from orientation_controller.core import (
    ControllerConfig, ControllerCore, ControllerState, Halt, ZERO)
from orientation_controller.diagnostics import (
    controller_status, InputCounters, NON_FINITE_COMMAND, StatusReporter, THROTTLE)
from orientation_controller.ros_parameters import values_with_changes
from orientation_controller.target_inputs import TargetInputs
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration


class Controller:
    """
    Orientation feedback w = w_d + K eps (eq. 21) between the pose topics and cmd_vel.

    node: the rclpy Node or LifecycleNode, with the parameters of parameters.CONTROLLER
    declared. refused_at_startup: {name: reason} of start-up values held back (a managed
    node's); a successful change of such a parameter removes it.
    """

    def __init__(self, node, config=None, refused_at_startup=None):
        """Install the parameter callbacks; no endpoint exists until configure()."""
        self._node = node
        self._log = node.get_logger()
        self.refused_at_startup = dict(refused_at_startup or {})
        self.core = ControllerCore(config)
        self.counters = InputCounters()
        self.target_inputs = TargetInputs(node, self.core, self.counters)
        self.endpoints = ControllerEndpoints(node)
        self.commands_published = 0
        self.commanding = False
        self.report = StatusReporter(self._log)
        self._pending_config = None
        node.add_on_set_parameters_callback(self._validate_parameters)
        node.add_post_set_parameters_callback(self._apply_parameters)

    # Transitions ------------------------------------------------------------------------

    def configure(self, config):
        """Take config (a ControllerConfig) and make the endpoints; nothing is commanded."""
        self.core.config = config
        self.core.reset()
        self.endpoints.create(
            config.actual_pose_type, config.stamped_command, {
                'actual_pose': self._on_actual_pose, 'desired_pose': self._on_desired_pose,
                'desired_twist': self._on_desired_twist, 'diagnostics': self._on_diagnostics,
                **self.target_inputs.callbacks},
            lambda topic, policy: self.counters.warn_incompatible_qos(self._log, topic, policy))
        self._log.info(self.endpoints.summary(config.control.command_frame))
        self._goal_published = None
        self._report_settings()

    def activate(self):
        """Command from the next control step on (the control timer, or each actual_pose)."""
        self.commanding = True
        self.endpoints.start_control_timer(
            self.core.config.control_rate, self._on_tick, self._on_watchdog)

    def deactivate(self, state=ControllerState.INACTIVE, detail=None):
        """Stop commanding with exactly one zero command, if commanding; enter state."""
        was_commanding = self.commanding
        self.commanding = False
        self.endpoints.stop_control_timer()
        if was_commanding:
            self._publish_zero()
        self.core.set_state(state, detail)
        return was_commanding

    def cleanup(self):
        """Destroy the endpoints and forget the inputs; the parameters stay as they are."""
        self.commanding = False
        self.endpoints.destroy()
        self.core.reset()

    def halt_for_shutdown(self, timeout_sec=1.0):
        """Stop commanding with one zero command; wait until reliable subscribers have it."""
        if self.deactivate(ControllerState.WAITING, 'shut down'):
            self.endpoints.command_publisher.wait_for_all_acked(Duration(seconds=timeout_sec))

    # Parameters -------------------------------------------------------------------------

    def _validate_parameters(self, changes):
        try:
            config = ControllerConfig.from_values(
                values_with_changes(self._node, parameters.CONTROLLER, changes))
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        old = self.core.config
        if self.endpoints.created and config.stamped_command != old.stamped_command:
            # Done here rather than after the change so that a failure can refuse it.
            refused = self.endpoints.switch_command_type(config.stamped_command)
            if refused:
                return SetParametersResult(successful=False, reason=refused)
        self._pending_config = config
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changes):
        old, self.core.config = self.core.config, self._pending_config
        for parameter in changes:
            self.refused_at_startup.pop(parameter.name, None)
        self._log.info('set ' + ', '.join(
            f'{p.name} = {parameters.value_text(p.value)}' for p in changes))
        if not self.endpoints.created:
            return
        if self.commanding and old.control_rate != self.core.config.control_rate:
            self.activate()
        self._report_settings()

    def _report_settings(self):
        self.report.settings_changed(self.core, self._node.get_clock().now().nanoseconds)
        self._publish_goal()

    # Inputs -----------------------------------------------------------------------------

    def _accept(self, topic, msg, now):
        """Hand a message on topic received at now to the core; count it if rejected."""
        core = self.core
        zero_stamped = len(core.inputs.zero_stamped)
        stamp = conversions.nanoseconds_from_stamp(msg.header.stamp)
        try:
            if topic == 'desired_twist':
                w = conversions.angular_velocity_from_twist_msg(msg.twist)
                core.accept_twist(w, msg.header.frame_id, stamp, now)
            else:
                core.accept_orientation(topic, *conversions.orientation_from_msg(msg), stamp, now)
                core.inputs.latest_messages[topic] = msg  # a point target's body position
        except conversions.RejectedMessage as error:
            self.counters.warn_rejected(self._log, topic, error)
            return False
        if len(core.inputs.zero_stamped) > zero_stamped:
            self._log.warning(f'{topic} has a zero header.stamp: its age counts from its '
                              'arrival (input_age_source stamp)')
        return True

    def _on_actual_pose(self, msg):
        now = self._node.get_clock().now().nanoseconds
        if (self._accept('actual_pose', msg, now) and self.commanding
                and self.core.config.control_rate == 0.0):
            self._step(now)

    def _on_desired_pose(self, msg):
        self._accept('desired_pose', msg, self._node.get_clock().now().nanoseconds)

    def _on_desired_twist(self, msg):
        now = self._node.get_clock().now().nanoseconds
        if self._accept('desired_twist', msg, now) and self.core.config.limits_can_exclude:
            self.report.warn_about_limits(self.core.limit_warning(now))

    # Control ----------------------------------------------------------------------------

    def _on_tick(self):
        self._step(self._node.get_clock().now().nanoseconds)

    def _on_watchdog(self):
        self._apply_halt(self.core.check_inputs(self._node.get_clock().now().nanoseconds))

    def _step(self, now):
        result = self.core.step(now)
        if isinstance(result, Halt):
            self._apply_halt(result)
            return
        self._publish(result.angular_velocity, now)
        self.endpoints.publish_error(result.error, now, self.core.world_frame_id)
        if self.core.config.goal_tolerance > 0.0:
            self._publish_goal()

    def _apply_halt(self, halt):
        if halt is None:
            return
        if halt.state is ControllerState.FAULT and self.core.divergence is None:
            self.counters.reject('command', NON_FINITE_COMMAND)
            self._log.error(f'no command: {halt.detail}', throttle_duration_sec=THROTTLE)
        if halt.zero_command:
            self._publish_zero()
            self._log.warning(f'halted: {halt.detail}')
        self._publish_goal()

    def _publish_goal(self):
        """Publish ~/goal_reached when it changed, while goal_tolerance is set."""
        reached = self.core.goal_reached
        if self.core.config.goal_tolerance > 0.0 and reached is not self._goal_published:
            self.endpoints.publish_goal_reached(reached)
            self._goal_published = reached

    def _publish(self, w, now):
        self.endpoints.publish_command(w, now, self.core.command_frame_id)
        self.core.record_command(w, now)
        self.commands_published += 1

    def _publish_zero(self):
        self._publish(ZERO, self._node.get_clock().now().nanoseconds)

    # Diagnostics ------------------------------------------------------------------------

    def diagnostic_status(self, graph=None):
        """Return the DiagnosticStatus that /diagnostics carries once a second."""
        node = self._node
        return controller_status(
            node.get_name(), node.get_fully_qualified_name(), self.core, self.counters,
            self.report.hint, graph or self.endpoints.graph_counts(), self.commands_published)

    def _on_diagnostics(self):
        self.report.update_hint(
            self.core.config.control, self.core.loop_timing(), settings_changed=False)
        self.core.inputs.roll_window()
        graph = self.endpoints.graph_counts()
        self.report.warn_about(graph)
        self.endpoints.publish_diagnostics(self.diagnostic_status(graph))
        self.counters.mark_reported()
