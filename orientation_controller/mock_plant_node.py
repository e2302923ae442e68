"""
The mock_plant node: a rigid body that integrates the commanded angular velocity.

It subscribes to cmd_vel and publishes actual_pose (a PoseStamped, Odometry or Imu),
closing the loop around the orientation_controller for the tests and the demo. Time is the
node clock, so with use_sim_time it follows /clock; when that clock steps back (a simulator
reset, a looping bag) the body keeps its orientation and integrates on from the new time.
See config/mock_plant.yaml.
"""

from collections import Counter
import math
import sys

from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from orientation_controller import conversions, parameters, so3
from orientation_controller.parameters import check_choice, check_value
from orientation_controller.ros_parameters import (
    declare_from_specs, name_parameter_refusals, values_with_changes)
from orientation_controller.runtime import run_node
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import ClockChange, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

_ZERO = (0.0, 0.0, 0.0)

# rcl calls a clock's jump callbacks on every backward step of ROS time (1 ns and more) and
# when ROS time is switched on or off; a forward step is simulated time passing, integrated
# as such by the next event.
_JUMPS = JumpThreshold(
    min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=True)
_CLOCK_CHANGES = (ClockChange.ROS_TIME_ACTIVATED, ClockChange.ROS_TIME_DEACTIVATED)


def integrate(q, w, dt, command_frame):
    """
    Return q after holding the angular velocity w for dt seconds (zero-order hold, eq. 6).

    world: R <- exp(S(w dt)) R; body: R <- R exp(S(w dt)). Renormalised, so rounding
    cannot accumulate in the norm.
    """
    step = so3.quaternion_from_rotation_vector(w[0] * dt, w[1] * dt, w[2] * dt)
    if command_frame == 'world':
        q = so3.quaternion_multiply(step, q)
    else:
        q = so3.quaternion_multiply(q, step)
    return so3.unit_quaternion_from_floats(*q)


def _set_quaternion(msg, q):
    msg.x, msg.y, msg.z, msg.w = q


def _set_vector3(msg, v):
    msg.x, msg.y, msg.z = v


def check_plant_values(values):
    """Return the mock plant's {parameter: value}, or raise ValueError naming what is wrong."""
    for name, value in values.items():
        check_value(name, value)
    try:
        so3.check_quaternion(list(values['initial_orientation']))
    except ValueError as error:
        raise ValueError(f'initial_orientation: {error}') from None
    check_choice('executor', values['executor'], parameters.EXECUTOR_NAMES)
    check_choice('command_frame', values['command_frame'], ('world', 'body'))
    conversions.check_orientation_type(values['actual_pose_type'])
    return values


NODE_NAME = 'mock_plant'


class MockPlant(Node):
    """A body whose orientation follows the commanded angular velocity exactly."""

    def __init__(self, **kwargs):
        """Declare the parameters, then start publishing actual_pose."""
        super().__init__(NODE_NAME, **kwargs)
        name_parameter_refusals(self)
        values = declare_from_specs(self, parameters.MOCK_PLANT)
        check_plant_values(values)
        self._values = values
        self.add_on_set_parameters_callback(self._validate_parameters)
        self._rng = np.random.default_rng(values['seed'])
        self._q = so3.unit_quaternion_from_floats(*values['initial_orientation'])
        self._w = _ZERO
        now = self.get_clock().now().nanoseconds
        self._t_state = now
        self._t_command = None
        self._rejected = Counter()

        msg_type = TwistStamped if values['stamped_command'] else Twist
        self.create_subscription(msg_type, 'cmd_vel', self._on_command, 10)
        pose_type = values['actual_pose_type']
        self._pose_msg = conversions.MESSAGE_TYPES[pose_type]()
        self._fill_pose = {
            conversions.POSE_STAMPED: self._fill_pose_stamped,
            conversions.ODOMETRY: self._fill_odometry,
            conversions.IMU: self._fill_imu,
        }[pose_type]
        if pose_type == conversions.IMU:
            # REP-145: -1 in element 0 of a covariance says the field is not provided; the
            # orientation and angular velocity are, so theirs stay all zero (known).
            self._pose_msg.linear_acceleration_covariance[0] = -1.0
        self._pose_pub = self.create_publisher(
            type(self._pose_msg), 'actual_pose',
            QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_timer(1.0 / values['rate'], self._tick)
        self._jump_handle = self.get_clock().create_jump_callback(
            _JUMPS, pre_callback=self._before_jump, post_callback=self._after_jump)

    def destroy_node(self):
        """Remove the clock-jump callbacks, then destroy the node."""
        self._jump_handle.unregister()
        super().destroy_node()

    def orientation_at(self, now_ns):
        """
        Return the true orientation (x, y, z, w) at now_ns on the node clock, without noise.

        The held command is integrated from the last update to now_ns; the state is not
        changed. Call it from the thread that spins the node.
        """
        return self._integrated(now_ns)[0]

    def _applied_angular_velocity(self):
        """Return the held command limited to the current max_angular_velocity."""
        w, limit = self._w, self._values['max_angular_velocity']
        norm = math.hypot(*w)
        if 0.0 < limit < norm:
            w = tuple(c * limit / norm for c in w)
        return w

    def _body_angular_velocity(self):
        """Return the angular velocity being applied, in the body frame: w or R^T w."""
        w = self._applied_angular_velocity()
        if self._values['command_frame'] == 'body':
            return w
        x, y, z, qw = self._q
        # R^T w, as the controller's body-frame command: the rotation of the conjugate.
        return so3.rotate((-x, -y, -z, qw), w)

    def _integrated(self, now):
        """
        Return (q, expired): the state integrated to now, and whether the command expired.

        The command is held until now or until command_timeout after it arrived, whichever
        is first, and limited to the current max_angular_velocity.
        """
        start = self._t_state
        if self._w == _ZERO or now <= start:
            return self._q, False
        end, expired = now, False
        timeout = self._values['command_timeout']
        if timeout > 0.0:
            expiry = self._t_command + int(timeout * 1e9)
            if expiry <= now:
                end, expired = max(start, expiry), True
        q = integrate(self._q, self._applied_angular_velocity(), (end - start) * 1e-9,
                      self._values['command_frame'])
        return q, expired

    def _validate_parameters(self, changes):
        try:
            values = values_with_changes(self, parameters.MOCK_PLANT, changes)
            check_plant_values(values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._advance(self.get_clock().now().nanoseconds)
        self._values = values
        return SetParametersResult(successful=True)

    def _advance(self, now):
        """
        Move the state to now.

        A clock that stepped back (a simulator reset, ros2 bag play --loop) re-anchors the
        integration at now: the state stays what it was at the jump, and a command received
        after now counts as received at now, so its timeout runs from the jump.
        """
        if now < self._t_state:
            self._reanchor(now)
            return
        self._q, expired = self._integrated(now)
        self._t_state = now
        if expired:
            self._w = _ZERO

    def _reanchor(self, now):
        self._t_state = now
        if self._t_command is not None:
            self._t_command = min(self._t_command, now)

    def _before_jump(self):
        """Bring the state up to the last time of the clock before it jumps."""
        self._advance(self.get_clock().now().nanoseconds)

    def _after_jump(self, jump):
        """
        Re-anchor at the new time as soon as the clock has jumped, not at the next tick.

        Switching ROS time on or off changes the time base, so its step is no time the body
        lived through, in either direction.
        """
        now = self.get_clock().now().nanoseconds
        if jump.clock_change in _CLOCK_CHANGES:
            self._reanchor(now)
        else:
            self._advance(now)

    def _on_command(self, msg):
        now = self.get_clock().now().nanoseconds
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        try:
            w = conversions.angular_velocity_from_twist_msg(twist)
        except conversions.RejectedMessage as error:
            self._rejected[error.reason] += 1
            self.get_logger().warning(
                f'rejected cmd_vel: {error} ({self._rejected[error.reason]} so far)',
                throttle_duration_sec=1.0)
            return
        self._advance(now)
        self._w, self._t_command = w, now

    def _on_reset(self, request, response):
        self._advance(self.get_clock().now().nanoseconds)
        self._q = so3.unit_quaternion_from_floats(*self._values['initial_orientation'])
        self._w = _ZERO
        response.success, response.message = True, 'orientation reset'
        return response

    def _tick(self):
        now = self.get_clock().now()
        self._advance(now.nanoseconds)
        q = self._q
        sigma = self._values['orientation_noise']
        if sigma > 0.0:
            noise = so3.quaternion_from_rotation_vector(*self._rng.normal(0.0, sigma, 3))
            q = so3.quaternion_multiply(noise, q)
        msg = self._pose_msg
        msg.header.stamp = now.to_msg()
        self._fill_pose(msg, q)
        self._pose_pub.publish(msg)

    def _fill_pose_stamped(self, msg, q):
        msg.header.frame_id = self._values['frame_id']
        _set_quaternion(msg.pose.orientation, q)

    def _fill_odometry(self, msg, q):
        msg.header.frame_id = self._values['frame_id']
        msg.child_frame_id = self._values['child_frame_id']
        _set_quaternion(msg.pose.pose.orientation, q)
        _set_vector3(msg.twist.twist.angular, self._body_angular_velocity())

    def _fill_imu(self, msg, q):
        # REP-145: an Imu is expressed in the sensor's own frame, here the body's.
        msg.header.frame_id = self._values['child_frame_id']
        _set_quaternion(msg.orientation, q)
        _set_vector3(msg.angular_velocity, self._body_angular_velocity())


def main(args=None):
    """Run the mock_plant node."""
    sys.exit(run_node(MockPlant, NODE_NAME, args))


if __name__ == '__main__':
    main()
