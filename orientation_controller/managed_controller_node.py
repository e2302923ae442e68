"""
The managed_orientation_controller executable: the controller as a lifecycle (managed) node.

The same node name, topics, parameters, diagnostics and control law as orientation_controller
(both own a controller.Controller), driven through the standard lifecycle services
(~/change_state, ~/get_state, ~/get_available_transitions; ~/transition_event is published):

- unconfigured: parameters declared and tunable, no endpoints. A start-up value that the
  plain node would exit on is held back (the default stands in) and fails configure.
- configuring: the parameters are validated; an invalid set fails the transition, with the
  reason logged, and the node stays unconfigured.
- inactive: inputs are received and diagnostics published (state inactive), no command.
- active: commands as the plain node does, from the next control step.
- deactivating: exactly one zero command, then none; the pi-hysteresis side is forgotten.
- cleaning up, shutting down: the endpoints are destroyed; from active, after the zero
  command.
"""

import sys

from orientation_controller import conversions, parameters
from orientation_controller.controller import Controller
from orientation_controller.controller_node import NODE_NAME
from orientation_controller.core import ControllerConfig, ControllerState
from orientation_controller.ros_parameters import (
    declare_from_specs, name_parameter_refusals, values_with_changes)
from orientation_controller.runtime import check_executor, run_node
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn


class ManagedOrientationController(LifecycleNode):
    """OrientationController as a lifecycle node: it commands only while active."""

    def __init__(self, **kwargs):
        """Declare the parameters; start-up values are validated by configure."""
        super().__init__(NODE_NAME, **kwargs)
        name_parameter_refusals(self)
        # The read-only parameters have no range that rclpy checks, and a wrong executor
        # would stop the process from spinning: both are checked before they are declared.
        refused = {}
        declare_from_specs(self, parameters.CONTROLLER, refused=refused, checks={
            'executor': check_executor,
            'actual_pose_type': conversions.check_orientation_type})
        self.controller = Controller(self, refused_at_startup=refused)
        self.controller.core.set_state(ControllerState.UNCONFIGURED)
        read_only = {spec.name for spec in parameters.CONTROLLER if spec.read_only}
        for name, reason in refused.items():
            until = (f'the node is restarted with a valid {name} (read-only)'
                     if name in read_only else f'{name} is set')
            self.get_logger().error(
                f'start-up value of {name} refused, the default stands in and configure '
                f'fails until {until}: {reason}')

    def on_configure(self, state):
        """Validate the parameters; make the endpoints, or fail and stay unconfigured."""
        refused = self.controller.refused_at_startup
        try:
            if refused:
                raise ValueError('; '.join(
                    f'{name} (start-up value refused: {reason})'
                    for name, reason in refused.items()))
            config = ControllerConfig.from_values(
                values_with_changes(self, parameters.CONTROLLER, []))
        except ValueError as error:
            self.get_logger().error(f'configure failed, invalid parameters: {error}')
            return TransitionCallbackReturn.FAILURE
        self.controller.configure(config)
        self.controller.core.set_state(ControllerState.INACTIVE)
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Command from the next control step on."""
        self.controller.core.set_state(
            ControllerState.WAITING, 'activated, waiting for the first control step')
        self.controller.activate()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state):
        """Send exactly one zero command, then none until activated again."""
        self.controller.deactivate(ControllerState.INACTIVE)
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        """Destroy the endpoints; the parameters stay as they are."""
        self.controller.cleanup()
        self.controller.core.set_state(ControllerState.UNCONFIGURED)
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """From active, the zero command first; then destroy the endpoints."""
        return self._release(ControllerState.FINALIZED)

    def on_error(self, state):
        """Stop, release the endpoints and go back to unconfigured: a transition raised."""
        self.get_logger().error(f'a transition from {state.label} raised; cleaning up')
        return self._release(ControllerState.UNCONFIGURED)

    def _release(self, final_state):
        self.controller.halt_for_shutdown()
        self.controller.cleanup()
        self.controller.core.set_state(final_state)
        return TransitionCallbackReturn.SUCCESS

    def halt_for_shutdown(self):
        """Send one zero command, if active, and wait until reliable subscribers have it."""
        self.controller.halt_for_shutdown()


def main(args=None):
    """Run the managed orientation_controller node."""
    sys.exit(run_node(ManagedOrientationController, NODE_NAME, args,
                      before_exit=ManagedOrientationController.halt_for_shutdown))


if __name__ == '__main__':
    main()
