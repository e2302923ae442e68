"""
A launch-free harness: a controller and a mock plant in one process, for tests and demos.

    from orientation_controller.harness import Harness

    with Harness(controller={'gains': [2.0, 2.0, 2.0]}) as h:
        h.set_target((0.0, 0.0, 1.0, 0.0))          # 180 degrees about z
        assert h.wait_for(lambda: h.error_angle() < 1e-3, timeout=10.0)
        times, angles = h.error_history()

The nodes run on a private rclpy Context with their own SingleThreadedExecutor in a
background thread, so a harness neither needs nor disturbs ``rclpy.init()``; leaving the
``with`` block destroys the nodes, stops the thread and shuts the context down.
"""

import gc
import math
import threading
import time

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from orientation_controller import control_law, so3
from orientation_controller.controller_node import OrientationController
from orientation_controller.mock_plant_node import MockPlant
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

# The target is republished at this rate, well inside the controller's default 0.5 s
# pose_timeout; a rotating target is a staircase at this rate, which a controller without
# feed-forward lags by half a step.
TARGET_RATE = 50.0

TRUE_ERROR_RATE = 100.0


def decay_deviation(times, angles, k, duration, max_delay, delay_steps=40):
    """
    Compare a recorded error angle with the decay alpha(0) exp(-k t) of eq. (22).

    times, angles: the record, from the first sample of the step on. The theory is
    alpha(0) exp(-k max(0, t - t0 - d)), with a delay d in [0, max_delay] fitted to minimise
    the largest deviation over t - t0 <= duration. Returns (largest deviation / alpha(0), d).
    """
    t0, a0 = times[0], angles[0]
    window = [(t - t0, a) for t, a in zip(times, angles) if t - t0 <= duration]
    best = None
    for i in range(delay_steps + 1):
        d = max_delay * i / delay_steps
        deviation = max(abs(a - a0 * math.exp(-k * max(0.0, t - d))) for t, a in window)
        if best is None or deviation < best[0]:
            best = (deviation, d)
    return best[0] / a0, best[1]


def _overrides(values):
    return [Parameter(name, value=value) for name, value in (values or {}).items()]


class TargetPublisher(Node):
    """
    Publishes desired_pose, and desired_twist when asked, from a timer.

    The target may rotate: with angular velocity w_d (world frame), it is
    q_d(t) = exp(S(w_d (t - t0))) q_d0, and w_d is what desired_twist carries.
    """

    def __init__(self, frame_id='world', rate=TARGET_RATE, **kwargs):
        """Create the publishers; nothing is published until set_target."""
        super().__init__('target_publisher', start_parameter_services=False, **kwargs)
        self._frame_id = frame_id
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self._pose_pub = self.create_publisher(PoseStamped, 'desired_pose', reliable)
        self._twist_pub = self.create_publisher(TwistStamped, 'desired_twist', reliable)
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
        self._pose_pub.publish(msg)
        _, w, feed_forward, _ = target
        if w is not None and feed_forward:
            twist = TwistStamped()
            twist.header = msg.header
            twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = w
            self._twist_pub.publish(twist)


class Harness:
    """
    A controller, a mock plant and a target publisher, spinning in a background thread.

    controller, plant: {parameter: value} overrides for each node (doubles as floats).
    namespace: of all three nodes, so several harnesses can share one process.
    The error (from the controller's ~/error) and the command (cmd_vel) are recorded with
    their receive times on the harness clock; the methods read them from any thread.
    """

    def __init__(self, controller=None, plant=None, namespace='', frame_id='world',
                 target_rate=TARGET_RATE, context=None):
        """Store the configuration; the nodes start in __enter__."""
        self._controller_values = dict(controller or {})
        self._plant_values = dict(plant or {})
        self._namespace = namespace
        self._frame_id = frame_id
        self._target_rate = target_rate
        self._shared_context = context
        self._lock = threading.Lock()
        self._errors = []
        self._true_errors = []
        self._commands = []
        self._thread = None

    def __enter__(self):
        """Create the context and the nodes, and start spinning."""
        if self._shared_context is None:
            self.context = Context()
            rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        else:
            self.context = self._shared_context
        kwargs = {'context': self.context, 'namespace': self._namespace}
        try:
            self.controller = OrientationController(
                parameter_overrides=_overrides(self._controller_values), **kwargs)
            self.plant = MockPlant(parameter_overrides=_overrides(self._plant_values), **kwargs)
            self.target = TargetPublisher(
                frame_id=self._frame_id, rate=self._target_rate, **kwargs)
            self._probe = Node('harness_probe', start_parameter_services=False, **kwargs)
        except BaseException:
            self._shutdown()
            raise
        stamped = self._controller_values.get('stamped_command', False)
        self._probe.create_subscription(
            TwistStamped if stamped else Twist, 'cmd_vel', self._on_command, 100)
        self._probe.create_subscription(
            Vector3Stamped, 'orientation_controller/error', self._on_error, 100)
        self._parameter_clients = {
            node: self._probe.create_client(
                SetParameters, f'{node.get_fully_qualified_name()}/set_parameters')
            for node in (self.controller, self.plant)}
        self._probe.create_timer(1.0 / TRUE_ERROR_RATE, self._record_true_error)
        self.executor = SingleThreadedExecutor(context=self.context)
        for node in self.nodes:
            self.executor.add_node(node)
        # As in runtime.run_node: the test process's objects are kept out of the collections
        # that would otherwise stall the loop's thread.
        gc.freeze()
        self._running = True
        self._thread = threading.Thread(target=self._spin, name='harness', daemon=True)
        self._thread.start()
        try:
            self._wait_for_connections()
        except BaseException:
            self._shutdown()
            raise
        return self

    def _wait_for_connections(self, timeout=10.0):
        """
        Wait until every publisher of the loop has matched its subscribers.

        Until discovery has matched them, DDS drops what is published, and the first
        commands of a step would be lost.
        """
        c, p, t = self.controller, self.plant, self.target
        links = ((c._cmd_pub, 2), (c._error_pub, 1), (p._pose_pub, 1), (t._pose_pub, 1),
                 (t._twist_pub, 1))
        if not self.wait_for(
                lambda: all(pub.get_subscription_count() >= n for pub, n in links), timeout):
            raise TimeoutError('the harness nodes did not discover each other')

    def __exit__(self, *exc):
        """Stop the thread, destroy the nodes and shut the private context down."""
        self._shutdown()
        return False

    @property
    def nodes(self):
        """Return the harness's nodes: controller, plant, target publisher and probe."""
        return [n for n in (getattr(self, name, None) for name in (
            'controller', 'plant', 'target', '_probe')) if n is not None]

    def _spin(self):
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _shutdown(self):
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if getattr(self, 'executor', None) is not None:
            self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        for name in ('controller', 'plant', 'target', '_probe'):
            setattr(self, name, None)
        if self._shared_context is None and self.context.ok():
            rclpy.shutdown(context=self.context)

    def now(self):
        """Return the harness clock in seconds."""
        return self._probe.get_clock().now().nanoseconds * 1e-9

    def _on_command(self, msg):
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        a = twist.angular
        with self._lock:
            self._commands.append((self.now(), (a.x, a.y, a.z)))

    def _on_error(self, msg):
        v = msg.vector
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self._lock:
            self._errors.append((t, (v.x, v.y, v.z)))

    def _record_true_error(self):
        now = self._probe.get_clock().now().nanoseconds
        q_d = self.target.desired_orientation(now)
        if q_d is None:
            return
        eps = control_law.error_vector_from_quaternions(q_d, self.plant.orientation_at(now))
        with self._lock:
            self._true_errors.append((now * 1e-9, eps))

    def set_target(self, q, angular_velocity=None, feed_forward=True):
        """Command the target orientation q (x, y, z, w); see TargetPublisher.set_target."""
        self.target.set_target(q, angular_velocity, feed_forward)

    def clear(self):
        """Forget the recorded errors and commands."""
        with self._lock:
            self._errors.clear()
            self._true_errors.clear()
            self._commands.clear()

    def error_history(self):
        """Return (times, angles) of the recorded error: stamps in s and |eps| in rad."""
        with self._lock:
            errors = list(self._errors)
        return [t for t, _ in errors], [math.hypot(*e) for _, e in errors]

    def errors(self):
        """Return the recorded [(stamp in s, eps)] of the controller's ~/error."""
        with self._lock:
            return list(self._errors)

    def true_errors(self):
        """
        Return [(time in s, eps)] of the true error, sampled at TRUE_ERROR_RATE.

        eps = log(R_d(t) R(t)^T) with the plant's noise-free orientation and the target's
        exact value at the same instant t: what the body really is off by, where ~/error
        is what the controller measured from sampled, possibly noisy, inputs.
        """
        with self._lock:
            return list(self._true_errors)

    def commands(self):
        """Return the recorded [(receive time in s, w)] of cmd_vel."""
        with self._lock:
            return list(self._commands)

    def error_angle(self):
        """Return the latest recorded error angle, or inf before the first."""
        with self._lock:
            return math.hypot(*self._errors[-1][1]) if self._errors else math.inf

    def wait_for(self, condition, timeout):
        """Poll condition() until it is true or timeout seconds pass; return its last value."""
        deadline = time.monotonic() + timeout
        while True:
            value = condition()
            if value or time.monotonic() >= deadline:
                return value
            time.sleep(0.005)

    def set_parameters(self, node, **values):
        """
        Set parameters of the controller or the plant through its parameter service.

        This is what ros2 param set does. Returns the list of SetParametersResult, one a
        parameter; raises TimeoutError without an answer.
        """
        client = self._parameter_clients[node]
        if not client.wait_for_service(timeout_sec=5.0):
            raise TimeoutError('no parameter service')
        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        future = client.call_async(request)
        if not self.wait_for(future.done, timeout=5.0):
            raise TimeoutError('no answer from the parameter service')
        return future.result().results
