"""
A launch-free harness: a controller and a mock plant in one process, for tests and demos.

    from orientation_controller.testing import Harness

    with Harness(controller={'gains': [2.0, 2.0, 2.0]}, sim_time=True) as h:
        h.set_target((0.0, 0.0, 1.0, 0.0))          # 180 degrees about z
        assert h.wait_for(lambda: h.error_angle() < 1e-3, timeout=10.0)
        times, angles = h.error_history()

The nodes run on a private rclpy Context, so a harness neither needs nor disturbs
``rclpy.init()``. That context is isolated: a ROS domain of its own, picked at random from
ISOLATED_DOMAINS, with discovery on this machine only, so the harness neither hears nor
moves any other ROS graph (a robot's included). ``isolated=False`` joins the shell's graph
(ROS_DOMAIN_ID and the discovery settings of the environment) instead, and
``context=`` runs on a context the caller made.

Two ways to run:

- Real time (the default): an executor spins all nodes in a background thread, and
  ``wait_for`` polls on the wall clock.
- Lockstep (``sim_time=True``): a lockstep.LockstepScheduler owns ``/clock`` and fires each
  timer at its due simulated time; ``wait_for`` advances simulated time, and its timeout is
  simulated seconds. The same scenario gives bit-identical records in every run.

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
import os
import random
import threading

from orientation_controller.controller_node import OrientationController
from orientation_controller.mock_plant_node import MockPlant
from orientation_controller.runtime import check_executor, make_executor
from orientation_controller.testing.lockstep import LockstepScheduler
from orientation_controller.testing.recorder import LoopRecorder, TRUE_ERROR_RATE  # noqa: F401
from orientation_controller.testing.spin import BackgroundSpinner, release_context, wait_until
from orientation_controller.testing.target import TARGET_RATE, TargetPublisher
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

# The domains an isolated harness picks from: apart from the 0 that most ROS graphs use and
# the 1 to 101 this package's tests pick from, and of those that Fast DDS's port mapping
# allows (0 to 232) the ones whose ports lie above Linux's ephemeral range (32768 to 60999),
# so that no socket of another program can hold them. Two harnesses that run at once on one
# machine draw the same domain once in 18 times, and then hear each other: pass domain_id
# to pin one apart.
ISOLATED_DOMAINS = (215, 232)

_ENVIRONMENT_LOCK = threading.Lock()


class ParameterRefused(ValueError):
    """A harness's set_parameters was refused by the node; the message is the node's reason."""


def isolated_context(domain_id=None):
    """
    Return an initialised Context on domain_id (random in ISOLATED_DOMAINS) and localhost.

    rcl reads the discovery range from the environment when a context is initialised, so
    ROS_AUTOMATIC_DISCOVERY_RANGE is LOCALHOST (and ROS_STATIC_PEERS unset) for that call
    alone; the process's environment is as it was afterwards.
    """
    if domain_id is None:
        domain_id = random.SystemRandom().randint(*ISOLATED_DOMAINS)
    context = Context()
    with _ENVIRONMENT_LOCK:
        saved = {name: os.environ.get(name)
                 for name in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS')}
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.pop('ROS_STATIC_PEERS', None)
        try:
            rclpy.init(context=context, domain_id=domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
    return context


def _overrides(values, sim_time=False):
    overrides = [Parameter(name, value=value) for name, value in (values or {}).items()]
    if sim_time:
        overrides.append(Parameter('use_sim_time', value=True))
    return overrides


def _publisher(node, topic):
    """Return the node's publisher on topic (a name relative to the node, or absolute)."""
    name = node.resolve_topic_name(topic)
    return next(pub for pub in node.publishers if pub.topic_name == name)


def _call_set_parameters(client, values, spin_until, nodes):
    """Call a set_parameters service with values; spin_until(condition, nodes) waits."""
    if not spin_until(client.service_is_ready, nodes[-1:]):
        raise TimeoutError('no parameter service')
    request = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    future = client.call_async(request)
    if not spin_until(future.done, nodes):
        raise TimeoutError('no answer from the parameter service')
    return future.result().results


class Harness:
    """
    A controller, a mock plant and a target publisher, in real time or in lockstep.

    controller, plant: {parameter: value} overrides for each node; namespace: of all the
    nodes (in lockstep each harness then has its own <namespace>/clock); sim_time,
    pose_first, isolated, domain_id, context: see the module docstring; executor: 'events'
    or 'single_threaded'. A recorder.LoopRecorder keeps what the loop did.
    """

    def __init__(self, controller=None, plant=None, namespace='', frame_id='world',
                 target_rate=TARGET_RATE, context=None, sim_time=False, pose_first=True,
                 executor='events', isolated=True, domain_id=None):
        """Store the configuration; the nodes start in __enter__."""
        self._executor_name = check_executor(executor)
        self._controller_values = dict(controller or {})
        self._plant_values = dict(plant or {})
        self._namespace, self._frame_id, self._target_rate = namespace, frame_id, target_rate
        self._shared_context = context
        self._isolated, self._domain_id = isolated, domain_id
        self.sim_time = sim_time
        self._pose_first = pose_first
        self.spinner = self.lockstep = None
        self.controller = self.plant = self.target = self._probe = None

    def __enter__(self):
        """Create the context and the nodes, and start spinning."""
        if self._shared_context is not None:
            self.context = self._shared_context
        elif self._isolated:
            self.context = isolated_context(self._domain_id)
        else:
            self.context = Context()
            rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self._start()
        except BaseException:
            self._shutdown()
            raise
        return self

    def _start(self):
        kwargs = {'context': self.context, 'namespace': self._namespace}
        sim = self.sim_time
        clock_topic = f'{self._namespace}/clock' if self._namespace else '/clock'
        if sim:
            kwargs['cli_args'] = ['--ros-args', '-r', f'/clock:={clock_topic}']
        self.controller = OrientationController(
            parameter_overrides=_overrides(self._controller_values, sim), **kwargs)
        self.plant = MockPlant(parameter_overrides=_overrides(self._plant_values, sim), **kwargs)
        self.target = TargetPublisher(frame_id=self._frame_id, rate=self._target_rate,
                                      parameter_overrides=_overrides({}, sim), **kwargs)
        self._probe = Node('harness_probe', start_parameter_services=False,
                           parameter_overrides=_overrides({}, sim), **kwargs)
        self.recorder = LoopRecorder(self._probe, self.plant, self.target,
                                     self._controller_values.get('stamped_command', False))
        self._parameter_clients = {
            node: self._probe.create_client(
                SetParameters, f'{node.get_fully_qualified_name()}/set_parameters')
            for node in (self.controller, self.plant)}
        # As in runtime.run_node: the test process's objects are kept out of the collections
        # that would otherwise stall the loop's thread.
        gc.freeze()
        if sim:
            executors = {node: make_executor(self._executor_name, self.context)
                         for node in self.nodes}
            for node, executor in executors.items():
                executor.add_node(node)
            self.lockstep = LockstepScheduler(self.context, executors, clock_topic, self._order)
            self.lockstep.instrument()
        else:
            self.spinner = BackgroundSpinner(
                make_executor(self._executor_name, self.context), self.nodes)
        self._wait_for_connections()

    def _order(self):
        c, p, t = self.controller, self.plant, self.target
        return (p, t, c, self._probe) if self._pose_first else (c, p, t, self._probe)

    def _wait_for_connections(self, timeout=10.0):
        """Wait until every publisher of the loop has matched its subscribers."""
        c, p, t = self.controller, self.plant, self.target
        links = [(_publisher(c, 'cmd_vel'), 2), (_publisher(c, '~/error'), 1),
                 (_publisher(p, 'actual_pose'), 1), (t.pose_publisher, 1),
                 (t.twist_publisher, 1)]
        if self.sim_time:
            links.append((self.lockstep.clock_publisher, len(self.nodes)))
        # Until discovery has matched them, DDS drops what is published, and the first
        # commands of a step would be lost.
        if not self._spin_until(
                lambda: all(pub.get_subscription_count() >= n for pub, n in links), timeout):
            raise TimeoutError('the harness nodes did not discover each other')

    def _spin_until(self, condition, timeout, nodes=None):
        """Wait up to timeout wall seconds for condition(), without moving simulated time."""
        if not self.sim_time:
            return wait_until(condition, timeout)
        return self.lockstep.spin_until(condition, timeout, nodes)

    def advance(self, seconds):
        """Move simulated time forward by seconds, instant by instant (lockstep only)."""
        if not self.sim_time:
            raise RuntimeError('advance() needs Harness(sim_time=True)')
        self.lockstep.advance(seconds)

    def __exit__(self, *exc):
        """Stop the thread, destroy the nodes and shut the private context down."""
        self._shutdown()
        return False

    @property
    def nodes(self):
        """Return the harness's nodes: controller, plant, target publisher and probe."""
        return [n for n in (self.controller, self.plant, self.target, self._probe)
                if n is not None]

    def _shutdown(self):
        if self.spinner is not None:
            self.spinner.stop()
            self.spinner = None
        if self.lockstep is not None:
            self.lockstep.destroy()
            self.lockstep = None
        for node in self.nodes:
            node.destroy_node()
        self.controller = self.plant = self.target = self._probe = None
        if self._shared_context is None:
            release_context(self.context)

    def now(self):
        """Return the harness clock in seconds."""
        return self._probe.get_clock().now().nanoseconds * 1e-9

    def set_target(self, q, angular_velocity=None, feed_forward=True):
        """Command the target orientation q (x, y, z, w); see TargetPublisher.set_target."""
        self.target.set_target(q, angular_velocity, feed_forward)
        if self.sim_time:
            self.lockstep.deliver()

    def clear(self):
        """Forget the recorded errors and commands."""
        self.recorder.clear()

    def error_history(self):
        """Return (times, angles) of the recorded error: stamps in s and |eps| in rad."""
        errors = self.recorder.errors()
        return [t for t, _ in errors], [math.hypot(*e) for _, e in errors]

    def errors(self):
        """Return the recorded [(stamp in s, eps)] of the controller's ~/error."""
        return self.recorder.errors()

    def true_errors(self):
        """
        Return [(time in s, eps)] of the true error, sampled at TRUE_ERROR_RATE.

        eps = log(R_d(t) R(t)^T) with the plant's noise-free orientation and the target's
        exact value at the same instant t: what the body really is off by, where ~/error
        is what the controller measured from sampled, possibly noisy, inputs.
        """
        return self.recorder.true_errors()

    def commands(self):
        """Return the recorded [(receive time in s, w)] of cmd_vel."""
        return self.recorder.commands()

    def error_angle(self):
        """Return the latest recorded error angle, or inf before the first."""
        return self.recorder.error_angle()

    def wait_for(self, condition, timeout):
        """
        Poll condition() until it is true or timeout seconds pass; return its last value.

        In lockstep the timeout is simulated time, and condition() is checked after every
        instant.
        """
        if self.sim_time:
            return self.lockstep.advance_until(condition, timeout)
        return wait_until(condition, timeout, poll=0.005)

    def set_parameters(self, node, check=True, **values):
        """
        Set parameters of the controller or the plant through its parameter service.

        This is what ros2 param set does. Raises ParameterRefused with the node's reason
        when a value is refused; with check=False returns the list of SetParametersResult,
        one a parameter, instead. Raises TimeoutError without an answer.
        """
        results = _call_set_parameters(
            self._parameter_clients[node], values,
            lambda condition, nodes: self._spin_until(condition, 5.0, nodes),
            [node, self._probe])
        if self.sim_time:
            self.lockstep.instrument()
        refused = [result.reason for result in results if not result.successful]
        if check and refused:
            raise ParameterRefused('; '.join(refused))
        return results
