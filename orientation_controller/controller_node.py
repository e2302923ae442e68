"""
The orientation_controller executable: the controller on a plain rclpy Node.

Subscribes to actual_pose (PoseStamped, Odometry or Imu), desired_pose and desired_twist,
publishes cmd_vel, ~/error and /diagnostics; parameters.CONTROLLER declares its parameters.
The README lists the topics, doc/behaviour.md what the node does with them.
"""

import sys

from orientation_controller import parameters
from orientation_controller.controller import Controller
from orientation_controller.core import ControllerConfig
from orientation_controller.ros_parameters import declare_from_specs, name_parameter_refusals
from orientation_controller.runtime import run_node
from rclpy.node import Node

NODE_NAME = 'orientation_controller'


class OrientationController(Node):
    """Orientation feedback w = w_d + K eps (eq. 21) between pose topics and cmd_vel."""

    def __init__(self, **kwargs):
        """Declare and validate the parameters, then command from the first control step."""
        super().__init__(NODE_NAME, **kwargs)
        name_parameter_refusals(self)
        config = ControllerConfig.from_values(declare_from_specs(self, parameters.CONTROLLER))
        self.controller = Controller(self, config)
        self.controller.configure(config)
        self.controller.activate()

    def halt_for_shutdown(self):
        """Send one zero command and wait until reliable subscribers have it."""
        self.controller.halt_for_shutdown()


def main(args=None):
    """Run the orientation_controller node."""
    sys.exit(run_node(OrientationController, NODE_NAME, args,
                      before_exit=OrientationController.halt_for_shutdown))


if __name__ == '__main__':
    main()
