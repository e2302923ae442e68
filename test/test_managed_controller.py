"""
The managed_orientation_controller executable, driven as a lifecycle manager drives it.

Only through the standard lifecycle services (~/change_state, ~/get_state,
~/get_available_transitions), ~/transition_event, the parameter services and the topics: a
probe node in this process plays the manager, feeds the poses and records every command.
The commands are TwistStamped, so that each one says when it was published: a command
stamped while the node was not active would be a leak, and none is waited for.
"""

import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from helpers import angular, Executables, key_values, pose_msg, ProbeNode, stamp_ns
from helpers import stop as stop_processes
from lifecycle_msgs.msg import Transition, TransitionEvent
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
import numpy as np
from orientation_controller import control_law
import psutil
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation

NODE = '/orientation_controller'

PROCESS_WAIT = 30.0  # s, for the executable to start and be discovered
WAIT = 10.0  # s, for what takes milliseconds: a service call, a command, a graph change
EXIT_WAIT = 15.0  # s, for the exit after a signal (the process ends 5 s after it at most)
FEED_PERIOD = 0.01  # s, between the poses the probe sends while it spins
FIRST_ANSWER_WAIT = 1.0  # s, for the reply to a repeatable first call before another
CYCLES = 100
# RSS a process may gain over CYCLES activate/deactivate cycles after the first ten: an
# endpoint or timer kept per cycle would cost more (a Fast DDS endpoint is tens of KiB).
RSS_GROWTH = 1 << 20

Q_DESIRED = (0.0, 0.0, 0.0, 1.0)
Q_ACTUAL = tuple(Rotation.from_rotvec([0.4, -0.3, 0.2]).as_quat().tolist())
# Rotations about z by pi - 0.01 and pi + 0.01 from the target: inside the 0.05 rad band of
# the shipped pi_hysteresis, on either side of pi.
Q_NEAR_PI = {side: tuple(Rotation.from_rotvec([0.0, 0.0, side * (np.pi - 0.01)]).as_quat())
             for side in (1, -1)}
SETTINGS = control_law.ControlSettings(gains=[1.0, 1.0, 1.0], pi_hysteresis=0.05)
ZERO = (0.0, 0.0, 0.0)

TRANSITIONS = {label: getattr(Transition, f'TRANSITION_{label.upper()}') for label in (
    'configure', 'activate', 'deactivate', 'cleanup')}
TRANSITIONS['shutdown'] = Transition.TRANSITION_UNCONFIGURED_SHUTDOWN


def command_of(q_actual, axis=None):
    """Return control_step's command for q_actual and the target (body frame, K = I)."""
    return control_law.control_step(SETTINGS, q_actual, Q_DESIRED, ZERO, axis)


class Manager(ProbeNode):
    """A probe node: lifecycle and parameter clients, the inputs, every command recorded."""

    def __init__(self, context):
        """Create the clients, publishers and subscriptions on a node of context."""
        super().__init__(context, 'lifecycle_probe')
        self.answered = set()
        self.clients = {
            'change_state': self.node.create_client(ChangeState, f'{NODE}/change_state'),
            'get_state': self.node.create_client(GetState, f'{NODE}/get_state'),
            'get_available_transitions': self.node.create_client(
                GetAvailableTransitions, f'{NODE}/get_available_transitions'),
            'set_parameters': self.node.create_client(
                SetParameters, f'{NODE}/set_parameters'),
        }
        best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.actual_pub = self.node.create_publisher(PoseStamped, 'actual_pose', best_effort)
        self.desired_pub = self.node.create_publisher(PoseStamped, 'desired_pose', 10)
        self.actual = Q_ACTUAL
        # (receive time in ns, stamp in ns, angular velocity) of every command.
        self.commands = []
        self.events = []
        # The diagnostics 'state' value of each /diagnostics message from the node.
        self.diagnosed = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self.node.create_subscription(TwistStamped, 'cmd_vel', self._on_command, 1000)
        self.node.create_subscription(
            TransitionEvent, f'{NODE}/transition_event',
            lambda msg: self.events.append((msg.start_state.label, msg.goal_state.label)), 100)

    def _on_command(self, msg):
        self.commands.append((time.time_ns(), stamp_ns(msg.header.stamp), angular(msg)))

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.hardware_id == NODE:
                self.diagnosed.append(key_values(status)['state'])

    def wait_for_diagnosed(self, state):
        """Spin until a /diagnostics message published from now on says state; return it."""
        count = len(self.diagnosed)
        return self.spin_until(lambda: state in self.diagnosed[count:], 2.0 + WAIT)

    def spin_until(self, condition, timeout=WAIT, feed=True):
        """Spin, sending both poses every FEED_PERIOD when feed, until condition() or timeout."""
        return super().spin_until(condition, timeout, feed=self._feed if feed else None,
                                  feed_period=FEED_PERIOD)

    def _feed(self):
        self.actual_pub.publish(pose_msg(self.actual))
        self.desired_pub.publish(pose_msg(Q_DESIRED))

    def call(self, name, request):
        """Call a service of the node (waiting for it), feeding the poses meanwhile."""
        client = self.clients[name]
        if name not in self.answered:
            self._first_answer(name)
        future = client.call_async(request)
        assert self.spin_until(future.done), f'{name} did not answer'
        return future.result()

    def _first_answer(self, name):
        """
        Call the service with a request that changes nothing until one is answered.

        service_is_ready() says that the server reads the requests; the reply of a first
        call can still be lost while its writer has not matched this client's reader, which
        on a loaded machine takes a while. Only requests that change nothing are repeated.
        """
        client = self.clients[name]
        assert self.spin_until(client.service_is_ready, PROCESS_WAIT), f'no {name} service'
        harmless = client.srv_type.Request()
        if name == 'change_state':
            # A label that names no transition: refused, the state stays as it is.
            harmless.transition.label = 'no_such_transition'
        deadline = time.monotonic() + PROCESS_WAIT
        while time.monotonic() < deadline:
            future = client.call_async(harmless)
            if self.spin_until(future.done, FIRST_ANSWER_WAIT):
                self.answered.add(name)
                return
            client.remove_pending_request(future)
        raise AssertionError(f'{name} never answered')

    def transition(self, label):
        """Request a transition by id; return whether it succeeded."""
        request = ChangeState.Request()
        request.transition.id = TRANSITIONS[label]
        return self.call('change_state', request).success

    def state(self):
        """Return the label of the node's current state."""
        return self.call('get_state', GetState.Request()).current_state.label

    def set_parameter(self, name, value):
        """Set one parameter through the service; return the SetParametersResult."""
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self.call('set_parameters', request).results[0]

    def endpoint_counts(self):
        """Return (cmd_vel publishers, actual_pose subscribers, /diagnostics publishers)."""
        node = self.node
        return (node.count_publishers('/cmd_vel'), node.count_subscribers('/actual_pose'),
                node.count_publishers('/diagnostics'))

    def wait_for_endpoints(self, counts):
        """Spin until endpoint_counts() == counts; return whether it came."""
        return self.spin_until(lambda: self.endpoint_counts() == counts)

    def commands_since(self, t_ns):
        """Return the angular velocities of the commands stamped at or after t_ns."""
        return [w for _, stamp, w in self.commands if stamp >= t_ns]


@pytest.fixture
def manager(make_context):
    """Return a Manager on a new context."""
    manager = Manager(make_context())
    yield manager
    manager.destroy()


@pytest.fixture
def start(ros_env, tmp_path):
    """Return a function that starts the executable with extra -p arguments; stop it after."""
    with Executables(ros_env, tmp_path) as executables:
        def start(*parameters):
            return executables.start(
                'managed_orientation_controller', '-p', 'stamped_command:=true',
                '-p', 'pose_timeout:=0.0', *(arg for p in parameters for arg in ('-p', p)))
        yield start


def stop(manager, proc, signum=signal.SIGINT):
    """Signal proc, spin until it exits; assert exit status 0."""
    stop_processes(proc, signum=signum, timeout=EXIT_WAIT,
                   wait=lambda condition, timeout: manager.spin_until(
                       condition, timeout, feed=False))


def assert_close(w, expected):
    """Assert that two angular velocities agree to rounding."""
    assert np.allclose(w, expected, rtol=0.0, atol=1e-12), (w, expected)


def test_every_transition_tuning_in_every_state_and_shutdown_from_active(manager, start):
    """
    The lifecycle from unconfigured to finalized, with commands only while active.

    Also: live tuning in every state, the same refusal in every state, the available
    transitions, ~/transition_event, the endpoints made by configure and released by cleanup
    and shutdown, one zero command on deactivate and on shutdown from active, and the
    pi-hysteresis side forgotten on deactivate.
    """
    proc = start()
    assert manager.state() == 'unconfigured'
    available = manager.call('get_available_transitions', GetAvailableTransitions.Request())
    assert {t.transition.label for t in available.available_transitions} == {
        'configure', 'shutdown'}
    assert manager.endpoint_counts() == (0, 0, 0)

    refusals = set()
    for label, state in (('configure', 'inactive'), ('activate', 'active')):
        result = manager.set_parameter('gains', [2.0, 2.0, 2.0])
        assert result.successful, result.reason
        refused = manager.set_parameter('gains', [1.0, -1.0, 1.0])
        assert not refused.successful
        refusals.add(refused.reason)
        result = manager.set_parameter('gains', [1.0, 1.0, 1.0])
        assert result.successful, result.reason
        if label == 'activate':
            inactive_until = time.time_ns()
        assert manager.transition(label)
        assert manager.state() == state
        if label == 'configure':
            assert manager.wait_for_endpoints((1, 1, 1)), manager.endpoint_counts()
            # Inactive for at least until the next diagnostics (1 Hz), fed poses throughout.
            assert manager.wait_for_diagnosed('inactive')
    assert len(refusals) == 1 and 'gains' in refusals.pop()
    # Nothing was commanded before the activation.
    assert manager.commands_since(0) == manager.commands_since(inactive_until)
    assert manager.spin_until(lambda: manager.commands_since(inactive_until))
    assert_close(manager.commands[-1][2], command_of(Q_ACTUAL).angular_velocity)

    # Tuning while active changes the command.
    assert manager.set_parameter('gains', [3.0, 3.0, 3.0]).successful
    tuned = control_law.control_step(
        control_law.ControlSettings(gains=[3.0] * 3, pi_hysteresis=0.05), Q_ACTUAL, Q_DESIRED,
        ZERO).angular_velocity
    assert manager.spin_until(lambda: np.allclose(manager.commands[-1][2], tuned, atol=1e-12))
    assert not manager.set_parameter('gains', [1.0, -1.0, 1.0]).successful
    assert manager.set_parameter('gains', [1.0, 1.0, 1.0]).successful

    # Near pi the side of the first step is kept while active, even across pi.
    first = command_of(Q_NEAR_PI[1])
    manager.actual = Q_NEAR_PI[1]
    assert manager.spin_until(lambda: np.allclose(
        manager.commands[-1][2], first.angular_velocity, atol=1e-12))
    kept = command_of(Q_NEAR_PI[-1], first.axis).angular_velocity
    fresh = command_of(Q_NEAR_PI[-1]).angular_velocity
    assert not np.allclose(kept, fresh, atol=1e-3)
    manager.actual = Q_NEAR_PI[-1]
    assert manager.spin_until(lambda: np.allclose(manager.commands[-1][2], kept, atol=1e-12))

    # Deactivate: exactly one zero command, the last; then the side is forgotten.
    deactivated_at = time.time_ns()
    assert manager.transition('deactivate')
    assert manager.state() == 'inactive'
    assert manager.spin_until(lambda: manager.commands[-1][2] == ZERO)
    assert manager.set_parameter('control_rate', 50).successful
    assert manager.wait_for_diagnosed('inactive')
    inactive_until = time.time_ns()
    assert manager.transition('activate')
    assert manager.spin_until(lambda: manager.commands_since(inactive_until))
    assert_close(manager.commands_since(inactive_until)[0], fresh)
    between = [w for _, stamp, w in manager.commands if deactivated_at <= stamp < inactive_until]
    assert between[-1] == ZERO and between.count(ZERO) == 1, between

    # Shutdown from active: one zero command first, the endpoints released.
    count = len(manager.commands)
    request = ChangeState.Request()
    request.transition.id = Transition.TRANSITION_ACTIVE_SHUTDOWN
    assert manager.call('change_state', request).success
    assert manager.state() == 'finalized'
    assert manager.spin_until(lambda: manager.commands[-1][2] == ZERO)
    assert manager.wait_for_endpoints((0, 0, 0)), manager.endpoint_counts()
    after = [w for _, _, w in manager.commands[count:]]
    assert after[-1] == ZERO and after.count(ZERO) == 1
    assert manager.set_parameter('gains', [2.0, 2.0, 2.0]).successful

    assert manager.spin_until(lambda: len(manager.events) >= 10, feed=False)
    assert manager.events == [
        ('unconfigured', 'configuring'), ('configuring', 'inactive'),
        ('inactive', 'activating'), ('activating', 'active'),
        ('active', 'deactivating'), ('deactivating', 'inactive'),
        ('inactive', 'activating'), ('activating', 'active'),
        ('active', 'shuttingdown'), ('shuttingdown', 'finalized')]
    count = len(manager.commands)
    stop(manager, proc)
    assert len(manager.commands) == count, 'a command after the signal in finalized'


@pytest.mark.parametrize('parameter, fix, reason', [
    ('gains:=[1.0, -1.0, 1.0]', ('gains', [1.0, 1.0, 1.0]), 'gains must be positive'),
    ('control_rate:=-5.0', ('control_rate', 100.0), 'control_rate (start-up value refused'),
], ids=['gains_not_positive', 'control_rate_out_of_range'])
def test_an_invalid_parameter_set_fails_configure_until_fixed_then_sigint_exits_0(
        manager, start, parameter, fix, reason):
    """
    A bad start-up value fails configure with the reason; fixed live, configure succeeds.

    Then cleanup and shutdown from unconfigured, and SIGINT in finalized: no command ever.
    """
    proc = start(parameter)
    assert manager.state() == 'unconfigured'
    assert not manager.transition('configure')
    assert manager.state() == 'unconfigured'
    assert proc.poll() is None, proc.log()
    assert manager.spin_until(lambda: 'configure failed, invalid parameters' in proc.log())
    assert reason in proc.log().split('configure failed', 1)[1], proc.log()
    assert manager.endpoint_counts() == (0, 0, 0)
    result = manager.set_parameter(*fix)
    assert result.successful, result.reason
    assert manager.transition('configure')
    assert manager.state() == 'inactive'
    assert manager.transition('cleanup')
    assert manager.transition('shutdown')
    assert manager.state() == 'finalized'
    stop(manager, proc)
    assert manager.commands == []


def test_an_invalid_read_only_start_up_value_fails_configure_until_a_restart(manager, start):
    """An unknown executor: held back, the process spins on the default, configure fails."""
    proc = start('executor:=multi_threaded')
    assert manager.state() == 'unconfigured'
    assert not manager.transition('configure')
    assert manager.spin_until(lambda: 'configure failed' in proc.log())
    assert 'until the node is restarted with a valid executor (read-only)' in proc.log()
    result = manager.set_parameter('executor', 'events')
    assert not result.successful and 'read-only' in result.reason
    assert not manager.transition('configure')
    assert manager.state() == 'unconfigured'
    stop(manager, proc)
    assert manager.commands == []


def test_repeated_cycles_leak_no_command_no_endpoint_and_no_memory(manager, start):
    """
    CYCLES activate/deactivate cycles, then cleanup/configure cycles; SIGTERM when inactive.

    Each active period commands (at least one command stamped inside it); each deactivation
    ends with one zero command; no command is stamped outside an active period; the endpoint
    counts are those of a configured node throughout and zero after each cleanup; RSS grows
    less than RSS_GROWTH after the first ten cycles.
    """
    proc = start()
    assert manager.transition('configure')
    assert manager.wait_for_endpoints((1, 1, 1)), manager.endpoint_counts()
    process = psutil.Process(proc.pid)
    periods = []
    for cycle in range(CYCLES):
        if cycle == 10:
            rss = process.memory_info().rss
        # Tuned while inactive: the timer at 200 Hz, or event-driven (a command per pose).
        result = manager.set_parameter('control_rate', 200.0 if cycle % 2 else 0.0)
        assert result.successful, result.reason
        began = time.time_ns()
        assert manager.transition('activate')
        assert manager.spin_until(lambda: manager.commands_since(began)), f'cycle {cycle}'
        assert manager.transition('deactivate')
        # The zero command is the last one sent before the deactivation answered.
        assert manager.spin_until(lambda: manager.commands[-1][2] == ZERO), f'cycle {cycle}'
        periods.append((began, time.time_ns()))
    growth = process.memory_info().rss - rss
    assert manager.endpoint_counts() == (1, 1, 1)
    for cycle in range(10):
        assert manager.transition('cleanup')
        assert manager.wait_for_endpoints((0, 0, 0)), (cycle, manager.endpoint_counts())
        assert manager.transition('configure')
        assert manager.wait_for_endpoints((1, 1, 1)), (cycle, manager.endpoint_counts())
    stop(manager, proc, signal.SIGTERM)

    assert growth < RSS_GROWTH, f'RSS grew by {growth} bytes over {CYCLES - 10} cycles'
    expected = command_of(Q_ACTUAL).angular_velocity
    zeros = 0
    for _, stamp, w in manager.commands:
        assert any(began <= stamp <= ended for began, ended in periods), 'a leaked command'
        if w == ZERO:
            zeros += 1
        else:
            assert_close(w, expected)
    assert zeros == CYCLES
    for began, ended in periods:
        inside = [w for _, stamp, w in manager.commands if began <= stamp <= ended]
        assert inside[-1] == ZERO and inside.count(ZERO) == 1


@pytest.mark.parametrize('state', ['unconfigured', 'inactive', 'active'])
def test_sigint_in_each_state_exits_0_with_a_zero_command_only_from_active(
        manager, start, state):
    """SIGINT: exit status 0; the zero command is sent when active and only then."""
    proc = start()
    for label in {'unconfigured': [], 'inactive': ['configure'],
                  'active': ['configure', 'activate']}[state]:
        assert manager.transition(label)
    assert manager.state() == state
    if state == 'active':
        assert manager.spin_until(lambda: manager.commands)
    signalled = time.time_ns()
    stop(manager, proc)
    if state == 'active':
        # Steps due before the signal was seen may still command; the zero one is the last.
        assert manager.spin_until(lambda: manager.commands[-1][2] == ZERO, feed=False)
        after = manager.commands_since(signalled)
        assert after[-1] == ZERO and after.count(ZERO) == 1, after
    else:
        assert manager.commands == []
