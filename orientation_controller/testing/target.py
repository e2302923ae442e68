"""The target publisher of the harness: desired_pose, and desired_twist when it rotates."""

from geometry_msgs.msg import PoseStamped, TwistStamped
from orientation_controller import so3
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

# The target is republished at this rate, well inside the controller's default 0.5 s
# pose_timeout. A rotating target is a staircase at this rate, which sets a floor under
# the tracking error: measured in lockstep at 0.3 rad/s with feed-forward, 1.5e-3 rad at
# 50 Hz and 1.5e-8 rad at 500 Hz (the Harness's target_rate; doc/testing.md).
TARGET_RATE = 50.0


class TargetPublisher(Node):
    """
    Publishes desired_pose, and desired_twist when asked, from a timer.

    The target may rotate: with angular velocity w_d (world frame), it is
    q_d(t) = exp(S(w_d (t - t0))) q_d0, and w_d is what desired_twist carries.
    """

    def __init__(self, frame_id='world', rate=TARGET_RATE, **kwargs):
        """Create the publishers; nothing is published until set_target."""
        kwargs.setdefault('start_parameter_services', False)
        super().__init__('target_publisher', **kwargs)
        self._frame_id = frame_id
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.pose_publisher = self.create_publisher(PoseStamped, 'desired_pose', reliable)
        self.twist_publisher = self.create_publisher(TwistStamped, 'desired_twist', reliable)
        self._target = None
        self.create_timer(1.0 / rate, self._publish)

    def set_target(self, q, angular_velocity=None, feed_forward=True):
        """Publish q from now on, rotating at angular_velocity (rad/s, world) if given."""
        q = tuple(so3.check_quaternion(q).tolist())
        w = None if angular_velocity is None else tuple(float(c) for c in angular_velocity)
        self._target = (q, w, feed_forward, self.get_clock().now().nanoseconds)
        self._publish()

    def stop(self):
        """Stop publishing the target."""
        self._target = None

    def desired_orientation(self, now_ns=None):
        """Return the target's quaternion at now_ns (node clock), or None without a target."""
        target = self._target
        if target is None:
            return None
        q, w, _, t0 = target
        if w is None:
            return q
        if now_ns is None:
            now_ns = self.get_clock().now().nanoseconds
        dt = (now_ns - t0) * 1e-9
        step = so3.quaternion_from_rotation_vector(w[0] * dt, w[1] * dt, w[2] * dt)
        return so3.unit_quaternion_from_floats(*so3.quaternion_multiply(step, q))

    def _publish(self):
        target = self._target
        if target is None:
            return
        now = self.get_clock().now()
        msg = PoseStamped()
        msg.header.stamp = now.to_msg()
        msg.header.frame_id = self._frame_id
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = self.desired_orientation(now.nanoseconds)
        self.pose_publisher.publish(msg)
        _, w, feed_forward, _ = target
        if w is not None and feed_forward:
            twist = TwistStamped()
            twist.header = msg.header
            twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = w
            self.twist_publisher.publish(twist)
