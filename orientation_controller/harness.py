"""
A launch-free harness: a controller and a mock plant in one process, for tests and demos.

    from orientation_controller.harness import Harness

    with Harness(controller={'gains': [2.0, 2.0, 2.0]}) as h:
        h.set_target((0.0, 0.0, 1.0, 0.0))          # 180 degrees about z
        assert h.wait_for(lambda: h.error_angle() < 1e-3, timeout=10.0)
        times, angles = h.error_history()

The nodes run on a private rclpy Context, so a harness neither needs nor disturbs
``rclpy.init()``; leaving the ``with`` block destroys the nodes and shuts the context down.

Two ways to run:

- Real time (the default): an executor spins all nodes in a background thread, and
  ``wait_for`` polls on the wall clock.
- Lockstep (``sim_time=True``): every node runs with ``use_sim_time``, and the harness owns
  ``/clock``. ``advance(seconds)`` steps simulated time from one timer's due time to the
  next; at each instant it fires the due timers node by node and delivers every message
  they published (and every message those caused) before the clock moves on. Nothing then
  depends on the machine's speed: the same scenario gives bit-identical records in every
  run, faster than real time. ``wait_for`` advances simulated time; its timeout is
  simulated seconds.

Delay structure in lockstep: all timers start at simulated time 0, so a controller at
``control_rate`` f and a plant at ``rate`` g tick at multiples of 1/f and 1/g. At an instant
where both tick, ``pose_first=True`` (the default) publishes and delivers the plant's pose
before the control step, which then sees a pose of age 0; ``pose_first=False`` steps first,
on the pose of the plant's previous tick (age 1/g). Between ticks a step sees the plant's
latest pose. A command is applied by the plant from the instant it is published (zero-order
hold, integrated exactly), and the target publisher ticks after the plant.
"""

import gc
import math
import threading
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from orientation_controller import control_law, so3
from orientation_controller.controller_node import OrientationController
from orientation_controller.mock_plant_node import MockPlant
from orientation_controller.runtime import check_executor, make_executor
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

# The target is republished at this rate, well inside the controller's default 0.5 s
# pose_timeout; a rotating target is a staircase at this rate, which a controller without
# feed-forward lags by half a step.
TARGET_RATE = 50.0

TRUE_ERROR_RATE = 100.0

# Wall-clock bound on one lockstep delivery or clock update, which takes microseconds to
# milliseconds: past it a message was lost, which lockstep must not hide.
LOCKSTEP_WALL_TIMEOUT = 10.0


def sampled_error_model(y0, k, period, pose_age, steps, drift=0.0):
    """
    Return y[0..steps-1] of the sampled loop: y[n+1] = y[n] - k tau y[n-1] - k (T - tau) y[n].

    The model of a lockstep run with K = k I, a target about a fixed axis a and a body that
    starts on it: every command lies along a, and y[n] = eps . a of each control step
    follows this scalar recursion to rounding (doc/theory.md, "The sampled loop").

    A step at t_n sees the error at t_n - tau (tau = pose_age) and commands k y[n] from t_n
    (zero-order hold), so for tau of each period the previous command u[n-1] = k y[n-1]
    still acts; there is none before the first step. drift is the target's angle per
    period that no feed-forward cancels.
    """
    y, previous = [y0], 0.0
    for _ in range(steps - 1):
        y.append(y[-1] + drift - k * pose_age * previous - k * (period - pose_age) * y[-1])
        previous = y[-2]
    return y


def _overrides(values, sim_time=False):
    overrides = [Parameter(name, value=value) for name, value in (values or {}).items()]
    if sim_time:
        overrides.append(Parameter('use_sim_time', value=True))
    return overrides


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

    controller, plant: {parameter: value} overrides for each node.
    namespace: of all the nodes, so several harnesses can share one process (in lockstep
    each then has its own clock topic, <namespace>/clock).
    sim_time, pose_first: lockstep on simulated time, see the module docstring.
    executor: 'events' or 'single_threaded', the executor the nodes are spun with, as the
        executables' executor parameter chooses it.
    The error (from the controller's ~/error) and the command (cmd_vel) are recorded with
    their receive times on the harness clock; the methods read them from any thread.
    """

    def __init__(self, controller=None, plant=None, namespace='', frame_id='world',
                 target_rate=TARGET_RATE, context=None, sim_time=False, pose_first=True,
                 executor='events'):
        """Store the configuration; the nodes start in __enter__."""
        self._executor_name = check_executor(executor)
        self._controller_values = dict(controller or {})
        self._plant_values = dict(plant or {})
        self._namespace = namespace
        self._frame_id = frame_id
        self._target_rate = target_rate
        self._shared_context = context
        self.sim_time = sim_time
        self._pose_first = pose_first
        self._lock = threading.Lock()
        self._errors = []
        self._true_errors = []
        self._commands = []
        self._thread = None
        self._executors = {}
        self._sent = {}
        self._taken = {}
        self._instrumented = set()
        self._phase = None
        self._deferred = {}
        self._calls = {}

    def __enter__(self):
        """Create the context and the nodes, and start spinning."""
        if self._shared_context is None:
            self.context = Context()
            rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        else:
            self.context = self._shared_context
        kwargs = {'context': self.context, 'namespace': self._namespace}
        sim = self.sim_time
        if sim:
            self._clock_topic = f'{self._namespace}/clock' if self._namespace else '/clock'
            kwargs['cli_args'] = ['--ros-args', '-r', f'/clock:={self._clock_topic}']
        try:
            self.controller = OrientationController(
                parameter_overrides=_overrides(self._controller_values, sim), **kwargs)
            self.plant = MockPlant(
                parameter_overrides=_overrides(self._plant_values, sim), **kwargs)
            self.target = TargetPublisher(
                frame_id=self._frame_id, rate=self._target_rate,
                parameter_overrides=_overrides({}, sim), **kwargs)
            self._probe = Node('harness_probe', start_parameter_services=False,
                               parameter_overrides=_overrides({}, sim), **kwargs)
            if sim:
                self._clock_node = Node(
                    'harness_clock', context=self.context, start_parameter_services=False)
                self._clock_pub = self._clock_node.create_publisher(
                    Clock, self._clock_topic, 10)
                self._sim_ns = 0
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
        # As in runtime.run_node: the test process's objects are kept out of the collections
        # that would otherwise stall the loop's thread.
        gc.freeze()
        try:
            if sim:
                for node in self.nodes:
                    self._executors[node] = make_executor(self._executor_name, self.context)
                    self._executors[node].add_node(node)
                self._instrument()
            else:
                self.executor = make_executor(self._executor_name, self.context)
                for node in self.nodes:
                    self.executor.add_node(node)
                self._running = True
                self._thread = threading.Thread(target=self._spin, name='harness', daemon=True)
                self._thread.start()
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
        links = [(c._cmd_pub, 2), (c._error_pub, 1), (p._pose_pub, 1), (t._pose_pub, 1),
                 (t._twist_pub, 1)]
        if self.sim_time:
            links.append((self._clock_pub, len(self.nodes)))
        if not self._spin_until(
                lambda: all(pub.get_subscription_count() >= n for pub, n in links), timeout):
            raise TimeoutError('the harness nodes did not discover each other')

    def _spin_until(self, condition, timeout, nodes=None):
        """
        Wait up to timeout wall seconds for condition(), without moving simulated time.

        In lockstep the given nodes' executors (all by default) are spun meanwhile; in real
        time the background thread spins.
        """
        if not self.sim_time:
            return Harness.wait_for(self, condition, timeout)
        deadline = time.monotonic() + timeout
        executors = [self._executors[n] for n in (nodes or self.nodes)]
        while not condition():
            if time.monotonic() >= deadline:
                return condition()
            for executor in executors:
                executor.spin_once(timeout_sec=0.001)
        return True

    # Lockstep ---------------------------------------------------------------------------

    def _instrument(self):
        """
        Count what the loop's nodes publish and take, per topic, to know what is in flight.

        Each subscription of a harness node (but the clock's) counts the messages it takes,
        and each publisher on a topic that one of them reads counts what it sends; a topic is
        delivered when every reader has taken all that was sent. Each timer counts its calls,
        and its callback runs only in its node's phase of an instant: an executor spun to
        deliver a message may run a timer that is due already (the EventsExecutor runs
        timers from a thread of its own), and that call is deferred to the node's phase, at
        the same simulated time. Called again after a parameter change, which can replace a
        publisher or a timer.
        """
        for node in self.nodes:
            self._deferred.setdefault(node, [])
            for timer in node.timers:
                if timer not in self._instrumented:
                    self._instrumented.add(timer)
                    self._calls[timer] = 0
                    timer.callback = self._phased_callback(node, timer, timer.callback)
            for sub in node.subscriptions:
                if sub in self._instrumented or sub.topic_name == self._clock_topic:
                    continue
                self._instrumented.add(sub)
                key = (node, sub.topic_name)
                self._taken.setdefault(key, 0)
                sub.callback = self._counting_callback(key, sub.callback)
        topics = {topic for _, topic in self._taken}
        for node in self.nodes:
            for pub in node.publishers:
                if pub in self._instrumented or pub.topic_name not in topics:
                    continue
                self._instrumented.add(pub)
                self._sent.setdefault(pub.topic_name, 0)
                pub.publish = self._counting_publish(pub.topic_name, pub.publish)

    def _phased_callback(self, node, timer, callback):
        def phased():
            self._calls[timer] += 1
            if self._phase is node:
                return callback()
            self._deferred[node].append(callback)
        return phased

    def _counting_callback(self, key, callback):
        def counted(msg):
            self._taken[key] += 1
            return callback(msg)
        return counted

    def _counting_publish(self, topic, publish):
        def counted(msg):
            self._sent[topic] += 1
            return publish(msg)
        return counted

    def _deliver(self):
        """Spin the readers until every message in flight is taken; raise if one is lost."""
        deadline = time.monotonic() + LOCKSTEP_WALL_TIMEOUT
        while True:
            behind = {node for (node, topic), taken in self._taken.items()
                      if taken < self._sent.get(topic, 0)}
            if not behind:
                return
            if time.monotonic() >= deadline:
                raise RuntimeError(
                    'lockstep: messages not delivered: ' + ', '.join(sorted(
                        f'{topic} to {node.get_name()}'
                        for (node, topic), taken in self._taken.items()
                        if taken < self._sent.get(topic, 0))))
            for node in behind:
                self._executors[node].spin_once(timeout_sec=0.001)

    def _step_to(self, t_ns):
        """Move /clock to t_ns, fire the due timers node by node, deliver what they send."""
        sec, nanosec = divmod(t_ns, 1_000_000_000)
        # The timers due at t_ns, and the calls each will have made once it has run.
        due = {timer: self._calls[timer] + 1 for node in self.nodes for timer in node.timers
               if not timer.is_canceled() and timer.time_until_next_call() <= t_ns - self._sim_ns}
        self._phase = None
        self._clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
        for node in self.nodes:
            if not self._spin_until(lambda: node.get_clock().now().nanoseconds == t_ns,
                                    LOCKSTEP_WALL_TIMEOUT, [node]):
                raise RuntimeError(f'lockstep: {node.get_name()} did not receive the clock')
        self._sim_ns = t_ns
        order = ((self.plant, self.target, self.controller, self._probe) if self._pose_first
                 else (self.controller, self.plant, self.target, self._probe))
        self._run_phases(order, due)
        # A timer run while a later node was delivered to is deferred to that node's phase;
        # one deferred to a node whose phase had passed gets another round at this instant.
        while any(self._deferred[node] for node in order):
            self._run_phases(order, due)
        self._phase = None

    def _run_phases(self, order, due):
        """
        Run each node's due timer callbacks in turn, delivering after each.

        A timer is done once it has been called as often as due says, which does not depend
        on how the executor finds it ready.
        """
        for node in order:
            self._phase = node
            executor = self._executors[node]
            deadline = time.monotonic() + LOCKSTEP_WALL_TIMEOUT
            deferred = self._deferred[node]
            while True:
                while deferred:
                    deferred.pop(0)()
                    self._deliver()
                if all(self._calls[timer] >= calls for timer, calls in due.items()
                       if timer in node.timers):
                    break
                if time.monotonic() >= deadline:
                    raise RuntimeError(f'lockstep: a timer of {node.get_name()} did not run')
                executor.spin_once(timeout_sec=0.001)
                self._deliver()

    def _next_due_ns(self):
        """Return the simulated time of the next timer due on any node of the harness."""
        waits = [timer.time_until_next_call() for node in self.nodes for timer in node.timers
                 if not timer.is_canceled()]
        return self._sim_ns + max(1, min(w for w in waits if w is not None))

    def advance(self, seconds):
        """Move simulated time forward by seconds, instant by instant (lockstep only)."""
        if not self.sim_time:
            raise RuntimeError('advance() needs Harness(sim_time=True)')
        end = self._sim_ns + round(seconds * 1e9)
        while self._sim_ns < end:
            self._step_to(min(self._next_due_ns(), end))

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
        for executor in self._executors.values():
            executor.shutdown()
        self._executors.clear()
        for node in self.nodes + [getattr(self, '_clock_node', None)]:
            if node is not None:
                node.destroy_node()
        for name in ('controller', 'plant', 'target', '_probe', '_clock_node'):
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
        if self.sim_time:
            self._deliver()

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
        """
        Poll condition() until it is true or timeout seconds pass; return its last value.

        In lockstep the timeout is simulated time, and condition() is checked after every
        instant.
        """
        if self.sim_time:
            end = self._sim_ns + round(timeout * 1e9)
            while True:
                value = condition()
                if value or self._sim_ns >= end:
                    return value
                self._step_to(min(self._next_due_ns(), end))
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
        if not self._spin_until(client.service_is_ready, 5.0, [self._probe]):
            raise TimeoutError('no parameter service')
        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        future = client.call_async(request)
        if not self._spin_until(future.done, timeout=5.0, nodes=[node, self._probe]):
            raise TimeoutError('no answer from the parameter service')
        if self.sim_time:
            self._instrument()
        return future.result().results
