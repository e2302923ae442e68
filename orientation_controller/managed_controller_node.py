"""
The managed_orientation_controller executable: the controller as a lifecycle (managed) node.

The same node name, topics, parameters, diagnostics and control law as orientation_controller
(ControllerBehaviour), driven through the standard lifecycle services (~/change_state,
~/get_state, ~/get_available_transitions; ~/transition_event is published):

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

from orientation_controller import conversions
from orientation_controller.controller_node import (
    ControllerBehaviour, ControllerConfig, INACTIVE, PARAMETERS, WAITING)
from orientation_controller.parameters import declare_from_specs, NamedRefusals
from orientation_controller.runtime import check_executor, run_node
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

UNCONFIGURED = 'unconfigured'


class ManagedOrientationController(ControllerBehaviour, NamedRefusals, LifecycleNode):
    """OrientationController as a lifecycle node: it commands only while active."""

    def __init__(self, **kwargs):
        """Declare the parameters; start-up values are validated by configure."""
        super().__init__('orientation_controller', **kwargs)
        # The read-only parameters have no range that rclpy checks, and a wrong executor
        # would stop the process from spinning: both are checked before they are declared.
        refused = {}
        declare_from_specs(self, PARAMETERS, refused=refused, checks={
            'executor': check_executor,
            'actual_pose_type': conversions.check_orientation_type})
        self._config = None
        self._init_behaviour(refused)
        self._state, self._detail = UNCONFIGURED, UNCONFIGURED
        read_only = {spec.name for spec in PARAMETERS if spec.read_only}
        for name, reason in self._refused_at_startup.items():
            until = (f'the node is restarted with a valid {name} (read-only)'
                     if name in read_only else f'{name} is set')
            self.get_logger().error(
                f'start-up value of {name} refused, the default stands in and configure '
                f'fails until {until}: {reason}')

    def on_configure(self, state):
        """Validate the parameters; make the endpoints, or fail and stay unconfigured."""
        try:
            if self._refused_at_startup:
                raise ValueError('; '.join(
                    f'{name} (start-up value refused: {reason})'
                    for name, reason in self._refused_at_startup.items()))
            config = ControllerConfig.from_values(
                {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS})
        except ValueError as error:
            self.get_logger().error(f'configure failed, invalid parameters: {error}')
            return TransitionCallbackReturn.FAILURE
        self._config = config
        self._create_endpoints()
        self._state, self._detail = INACTIVE, INACTIVE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Command from the next control step on."""
        self._axis = None
        self._state, self._detail = WAITING, 'activated, waiting for the first control step'
        self._start_commanding()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state):
        """Send exactly one zero command, then none until activated again."""
        self._stop_commanding()
        self._publish_zero()
        self._state, self._detail = INACTIVE, INACTIVE
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        """Destroy the endpoints; the parameters stay as they are."""
        self._destroy_endpoints()
        self._state, self._detail = UNCONFIGURED, UNCONFIGURED
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """From active, the zero command first; then destroy the endpoints."""
        self.halt_for_shutdown()
        self._destroy_endpoints()
        self._state, self._detail = 'finalized', 'finalized'
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        """Stop, release the endpoints and go back to unconfigured: a transition raised."""
        self.get_logger().error(f'a transition from {state.label} raised; cleaning up')
        self.halt_for_shutdown()
        self._destroy_endpoints()
        self._state, self._detail = UNCONFIGURED, UNCONFIGURED
        return TransitionCallbackReturn.SUCCESS


def main(args=None):
    """Run the managed orientation_controller node."""
    sys.exit(run_node(ManagedOrientationController, args,
                      before_exit=ManagedOrientationController.halt_for_shutdown))


if __name__ == '__main__':
    main()
