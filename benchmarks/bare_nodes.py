"""
The bare-rclpy floors the controller is compared with: a relay and a timer node.

    python benchmarks/bare_nodes.py relay --ros-args -r __ns:=/relay
    python benchmarks/bare_nodes.py timer --ros-args -p rate:=1000.0 -p stamped:=true

Both have the controller's topics, message types and QoS and do no math. The relay
republishes one constant Twist on cmd_vel for each actual_pose. The timer node publishes one
constant Twist (or a TwistStamped with the clock's time, like the controller's
stamped_command) from a timer at `rate` Hz, which can be changed live (0 = no timer), and
keeps the latest actual_pose without reading it, so that it receives the same pose stream
as the controller it is compared with. Both spin in orientation_controller.runtime.run_node,
the controller's own loop, so the only difference left is the node.
"""

import sys

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from orientation_controller.runtime import run_node
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

BEST_EFFORT = QoSProfile(
    depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
COMMAND_DEPTH = 10


class BareRelay(Node):
    """Republish a constant Twist on cmd_vel for each PoseStamped on actual_pose."""

    def __init__(self):
        """Create the subscription and the publisher."""
        super().__init__('bare_relay')
        self._msg = Twist()
        self._msg.angular.z = 0.1
        self._pub = self.create_publisher(Twist, 'cmd_vel', COMMAND_DEPTH)
        self.create_subscription(PoseStamped, 'actual_pose', self._on_pose, BEST_EFFORT)

    def _on_pose(self, msg):
        self._pub.publish(self._msg)


class BareTimer(Node):
    """Publish a constant command on cmd_vel at `rate` Hz; keep the latest actual_pose."""

    def __init__(self):
        """Declare rate and stamped, and create the topics and the timer."""
        super().__init__('bare_timer')
        rate = self.declare_parameter('rate', 100.0).value
        stamped = self.declare_parameter('stamped', False).value
        self._stamped = stamped
        self._msg = TwistStamped() if stamped else Twist()
        (self._msg.twist if stamped else self._msg).angular.z = 0.1
        self._pub = self.create_publisher(
            TwistStamped if stamped else Twist, 'cmd_vel', COMMAND_DEPTH)
        self.create_subscription(PoseStamped, 'actual_pose', self._on_pose, BEST_EFFORT)
        self._pose = None
        self._timer = None
        self._make_timer(rate)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _make_timer(self, rate):
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if rate > 0.0:
            self._timer = self.create_timer(1.0 / rate, self._tick)

    def _on_set_parameters(self, parameters):
        for parameter in parameters:
            if parameter.name == 'rate':
                self._make_timer(parameter.value)
            elif parameter.name == 'stamped':
                return SetParametersResult(successful=False, reason='stamped is fixed')
        return SetParametersResult(successful=True)

    def _on_pose(self, msg):
        self._pose = msg

    def _tick(self):
        if self._stamped:
            self._msg.header.stamp = self.get_clock().now().to_msg()
        self._pub.publish(self._msg)


NODES = {'relay': BareRelay, 'timer': BareTimer}


def main():
    """Run the node named by the first argument: relay or timer."""
    if len(sys.argv) < 2 or sys.argv[1] not in NODES:
        sys.exit(f'usage: {sys.argv[0]} relay|timer [--ros-args ...]')
    sys.exit(run_node(NODES[sys.argv[1]], sys.argv))


if __name__ == '__main__':
    main()
