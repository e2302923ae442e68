"""
The mock_plant node: a rigid body that integrates the commanded angular velocity.

It subscribes to cmd_vel and publishes actual_pose (a PoseStamped, Odometry or Imu),
closing the loop around the orientation_controller for the tests and the demo. Time is the
node clock, so with use_sim_time it follows /clock; when that clock steps back (a simulator
reset, a looping bag) the body keeps its orientation and integrates on from the new time.
See config/mock_plant.yaml.
"""

from collections import Counter, deque
import math
import sys

from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from orientation_controller import conversions, parameters, plant_model, so3
from orientation_controller.parameters import check_choice, check_present_and_finite
from orientation_controller.ros_parameters import (
    declare_from_specs, name_parameter_refusals, values_with_changes)
from orientation_controller.runtime import run_node
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import ClockChange, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

IDENTITY = (0.0, 0.0, 0.0, 1.0)

# rcl calls a clock's jump callbacks on every backward step of ROS time (1 ns and more) and
# when ROS time is switched on or off; a forward step is simulated time passing, integrated
# as such by the next event.
_JUMPS = JumpThreshold(
    min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=True)
_CLOCK_CHANGES = (ClockChange.ROS_TIME_ACTIVATED, ClockChange.ROS_TIME_DEACTIVATED)


def _set_quaternion(msg, q):
    msg.x, msg.y, msg.z, msg.w = q


def _set_vector3(msg, v):
    msg.x, msg.y, msg.z = v


def check_plant_values(values):
    """Return the mock plant's {parameter: value}, or raise ValueError naming what is wrong."""
    for name, value in values.items():
        check_present_and_finite(name, value)
    for name in ('initial_orientation', 'sensor_mounting'):
        try:
            so3.check_quaternion(list(values[name]))
        except ValueError as error:
            raise ValueError(f'{name}: {error}') from None
    pattern, bias = list(values['publish_pattern']), list(values['body_rate_bias'])
    if not pattern or not all(math.isfinite(f) and f > 0.0 for f in pattern):
        raise ValueError(f'publish_pattern: entries must be finite and > 0, got {pattern}')
    if len(bias) != 3 or not all(map(math.isfinite, bias)):
        raise ValueError(f'body_rate_bias must be 3 finite numbers, got {bias}')
    signs = list(values['command_signs'])
    if len(signs) != 3 or not all(s in (1.0, -1.0) for s in signs):
        raise ValueError(f'command_signs must be 3 numbers, each 1 or -1, got {signs}')
    check_choice('executor', values['executor'], parameters.EXECUTOR_NAMES)
    check_choice('command_frame', values['command_frame'], ('world', 'body'))
    conversions.check_orientation_type(values['actual_pose_type'])
    return values


NODE_NAME = 'mock_plant'


class MockPlant(Node):
    """A body whose orientation follows the commanded angular velocity through a rate loop."""

    def __init__(self, **kwargs):
        """Declare the parameters, then start publishing actual_pose."""
        super().__init__(NODE_NAME, **kwargs)
        name_parameter_refusals(self)
        values = declare_from_specs(self, parameters.MOCK_PLANT)
        check_plant_values(values)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self._rng = np.random.default_rng(values['seed'])
        self._body = plant_model.Body(
            so3.unit_quaternion_from_floats(*values['initial_orientation']),
            self.get_clock().now().nanoseconds, plant_model.RateLoop.from_values(values))
        self._rejected = Counter()
        self._pending, self._next_sample, self._phase, self._timed = deque(), 0, 0, False
        self._apply(values)

        msg_type = TwistStamped if values['stamped_command'] else Twist
        self.create_subscription(msg_type, 'cmd_vel', self._on_command, 10)
        pose_type = values['actual_pose_type']
        self._pose_msg = conversions.MESSAGE_TYPES[pose_type]()
        self._fill_pose = {
            conversions.POSE_STAMPED: self._fill_pose_stamped,
            conversions.ODOMETRY: self._fill_odometry,
            conversions.IMU: self._fill_imu,
        }[pose_type]
        self._carries_rate = pose_type != conversions.POSE_STAMPED
        if pose_type == conversions.IMU:
            # REP-145: -1 in element 0 of a covariance says the field is not provided; the
            # orientation and angular velocity are, so theirs stay all zero (known).
            self._pose_msg.linear_acceleration_covariance[0] = -1.0
        self._pose_pub = self.create_publisher(
            type(self._pose_msg), 'actual_pose',
            QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._timer = self.create_timer(1.0 / values['rate'], self._tick)
        self._jump_handle = self.get_clock().create_jump_callback(
            _JUMPS, pre_callback=self._before_jump, post_callback=self._after_jump)

    def destroy_node(self):
        """Remove the clock-jump callbacks, then destroy the node."""
        self._jump_handle.unregister()
        super().destroy_node()

    def orientation_at(self, now_ns):
        """
        Return the true orientation (x, y, z, w) of the body at now_ns on the node clock.

        Without noise or sensor mounting; the state is integrated to now_ns but not changed.
        Call it from the thread that spins the node.
        """
        return self._body.state_at(now_ns)[0]

    def _apply(self, values):
        """Take values from the state's time on: the rate loop, the mounting, the timing."""
        self._values = values
        self._body.configure(plant_model.RateLoop.from_values(values))
        self._mounting = so3.unit_quaternion_from_floats(*values['sensor_mounting'])
        self._mounted = self._mounting != IDENTITY
        pattern, period_ns = values['publish_pattern'], 1e9 / values['rate']
        mean = sum(pattern) / len(pattern)
        self._intervals = [max(1, round(f / mean * period_ns)) for f in pattern]
        self._latency_ns = round(values['pose_latency'] * 1e9)
        timed = self._latency_ns > 0 or len(set(self._intervals)) > 1
        if self._timed and not timed:  # back to the periodic timer: publish what is queued
            while self._pending:
                self._publish(*self._pending.popleft())
            self._timer.timer_period_ns = round(period_ns)
            self._timer.reset()
        self._timed = timed

    def _validate_parameters(self, changes):
        try:
            values = values_with_changes(self, parameters.MOCK_PLANT, changes)
            check_plant_values(values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._body.advance(self.get_clock().now().nanoseconds)
        self._apply(values)
        return SetParametersResult(successful=True)

    def _reanchor(self, now):
        """
        Go on from now after the clock stepped back (a simulator reset, a looping bag).

        The state stays, a command's timeout runs from the jump, unpublished poses are dropped.
        """
        self._body.reanchor(now)
        self._pending.clear()
        self._next_sample = min(self._next_sample, now)

    def _before_jump(self):
        """Bring the state up to the last time of the clock before it jumps."""
        self._body.advance(self.get_clock().now().nanoseconds)

    def _after_jump(self, jump):
        """
        Re-anchor at the new time as soon as the clock has jumped, not at the next tick.

        Switching ROS time on or off changes the time base, so its step is no time the body
        lived through, in either direction.
        """
        now = self.get_clock().now().nanoseconds
        if jump.clock_change in _CLOCK_CHANGES or now < self._body.t:
            self._reanchor(now)
        else:
            self._body.advance(now)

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
        sx, sy, sz = self._values['command_signs']
        self._body.hold((sx * w[0], sy * w[1], sz * w[2]), now)

    def _on_reset(self, request, response):
        self._body.reset(so3.unit_quaternion_from_floats(*self._values['initial_orientation']),
                         self.get_clock().now().nanoseconds)
        response.success, response.message = True, 'orientation reset'
        return response

    def _sample(self):
        """Return (q, w) to publish: the sensor's orientation and body rate (or None), noisy."""
        q = self._body.q
        w = self._body.body_angular_velocity() if self._carries_rate else None
        if self._mounted:  # q_world_sensor = q_world_body q_body_sensor, w in the sensor frame
            q = so3.quaternion_multiply(q, self._mounting)
            if w is not None:
                x, y, z, qw = self._mounting
                w = so3.rotate((-x, -y, -z, qw), w)
        sigma = self._values['orientation_noise']
        if sigma > 0.0:
            noise = so3.quaternion_from_rotation_vector(*self._rng.normal(0.0, sigma, 3))
            q = so3.quaternion_multiply(noise, q)
        return q, w

    def _tick(self):
        now = self.get_clock().now()
        self._body.advance(now.nanoseconds)
        if self._timed:
            self._timed_tick(now)
            return
        msg = self._pose_msg
        msg.header.stamp = now.to_msg()
        self._fill_pose(msg, *self._sample())
        self._pose_pub.publish(msg)

    def _timed_tick(self, now):
        """Sample as the pattern says, publish pose_latency after; time the next of the two."""
        t = now.nanoseconds
        if t >= self._next_sample:
            self._pending.append((now, *self._sample()))
            interval = self._intervals[self._phase % len(self._intervals)]
            self._phase += 1
            self._next_sample += interval
            if self._next_sample <= t:
                self._next_sample = t + interval
        while self._pending and self._pending[0][0].nanoseconds + self._latency_ns <= t:
            self._publish(*self._pending.popleft())
        due = self._next_sample
        if self._pending:
            due = min(due, self._pending[0][0].nanoseconds + self._latency_ns)
        self._timer.timer_period_ns = due - t
        self._timer.reset()

    def _publish(self, taken, q, w):
        msg = self._pose_msg
        msg.header.stamp = taken.to_msg()
        self._fill_pose(msg, q, w)
        self._pose_pub.publish(msg)

    def _fill_pose_stamped(self, msg, q, w):
        msg.header.frame_id = self._values['frame_id']
        _set_quaternion(msg.pose.orientation, q)

    def _fill_odometry(self, msg, q, w):
        msg.header.frame_id = self._values['frame_id']
        msg.child_frame_id = self._values['child_frame_id']
        _set_quaternion(msg.pose.pose.orientation, q)
        _set_vector3(msg.twist.twist.angular, w)

    def _fill_imu(self, msg, q, w):
        # REP-145: an Imu is expressed in the sensor's own frame, child_frame_id.
        msg.header.frame_id = self._values['child_frame_id']
        _set_quaternion(msg.orientation, q)
        _set_vector3(msg.angular_velocity, w)


def main(args=None):
    """Run the mock_plant node."""
    sys.exit(run_node(MockPlant, NODE_NAME, args))


if __name__ == '__main__':
    main()
