"""
The installed executables on simulated time: a /clock of the test's own drives them.

The test publishes rosgraph_msgs/Clock, actual_pose and desired_pose, and reads cmd_vel as
TwistStamped, whose stamps are the controller's clock. Each step of the clock waits for
the command that step must give, so no check depends on how fast the machine is.
"""

import math
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from helpers import (angular, CLOCK_REPEAT, Executables, pose_msg, ProbeNode,
                     quaternion_about, stamp_ns, stamp_of, stop, WAIT, ZERO)
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

PERIOD_NS = 10_000_000  # the control period at control_rate 100
POSE_TIMEOUT = 0.5
AXIS = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])


@pytest.fixture
def executables(ros_env, tmp_path):
    """Return an Executables logging to tmp_path; what still runs at the end is killed."""
    with Executables(ros_env, tmp_path) as executables:
        yield executables


def start(executables, executable, *arguments):
    """Start an installed executable on simulated time, with its shipped YAML and arguments."""
    return executables.start(executable, '-p', 'use_sim_time:=true', *arguments)


class ClockProbe(ProbeNode):
    """The test's side: /clock, the poses, and what the controller publishes."""

    def __init__(self, context):
        """Create the publishers and subscriptions on a node of the test's own."""
        super().__init__(context, 'sim_time_probe')
        node = self.node
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.clock_pub = node.create_publisher(Clock, '/clock', 10)
        self.actual_pub = node.create_publisher(PoseStamped, 'actual_pose', reliable)
        self.desired_pub = node.create_publisher(PoseStamped, 'desired_pose', reliable)
        self.commands = []
        self.diagnostics = []
        self.command_sub = node.create_subscription(
            TwistStamped, 'cmd_vel', self.commands.append,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.diagnostics_sub = node.create_subscription(
            DiagnosticArray, '/diagnostics', self.diagnostics.append, 100)
        self.poses = []
        self.now_ns = 0
        self._clock_sent = 0.0  # time.monotonic() of the last /clock message

    def spin_until(self, condition, timeout=WAIT, process=None):
        """
        Spin until condition() holds or timeout wall s pass; return condition().

        /clock is best effort (rclpy's time source reads it so), and a message can be lost,
        the first one in particular, before the reader has matched the writer. The clock is
        therefore published again while waiting, CLOCK_REPEAT s after the last copy: the
        same time again moves nothing. Never sooner: the EventsExecutor can run a timer twice
        on a clock message and then skip its next period (runtime.executor_name_for), which
        a copy at once after every step would provoke at every step. process, if given, must
        not exit meanwhile.
        """
        def repeat_clock():
            if self.now_ns and time.monotonic() - self._clock_sent >= CLOCK_REPEAT:
                self.set_clock(self.now_ns)

        def running():
            if process is not None and process.poll() is not None:
                raise AssertionError(f'exited with {process.returncode}:\n{process.log()}')

        return super().spin_until(condition, timeout, feed=repeat_clock, feed_period=0.0,
                                  check=running)

    def settle(self, t_ns, process):
        """
        Move the clock to t_ns, or on by whole seconds, until the node has run its timers.

        The first clock message jumps the node's time from 0, which makes every timer due
        once; the diagnostics one stamps its message with the new time. That one message can
        be lost while the node's writer has not matched the probe yet (it is volatile), so
        after a second of wall time without it the clock moves on by one diagnostics period,
        which makes the timer due again. Returns the time the node settled at.
        """
        for _ in range(10):
            self.set_clock(t_ns)
            if self.spin_until(lambda: any(
                    stamp_ns(d.header.stamp) >= t_ns for d in self.diagnostics), 1.0, process):
                return t_ns
            t_ns += 1_000_000_000
        raise AssertionError('no /diagnostics at the new time')

    def set_clock(self, t_ns):
        """Publish /clock = t_ns."""
        self.now_ns = t_ns
        self._clock_sent = time.monotonic()
        self.clock_pub.publish(Clock(clock=stamp_of(t_ns)))

    def publish_poses(self, q_actual=None, q_desired=None):
        """Publish actual_pose and/or desired_pose, stamped with the probe's clock."""
        for q, pub in ((q_actual, self.actual_pub), (q_desired, self.desired_pub)):
            if q is not None:
                pub.publish(pose_msg(q, stamp=stamp_of(self.now_ns)))

    def command_at(self, t_ns, process):
        """Wait for the command stamped t_ns and return its angular part."""
        def found():
            return next((c for c in self.commands if stamp_ns(c.header.stamp) == t_ns), None)
        if not self.spin_until(lambda: found() is not None, process=process):
            last = [stamp_ns(c.header.stamp) for c in self.commands[-3:]]
            raise AssertionError(f'no command stamped {t_ns} ns; the last were {last}')
        return angular(found())


# The executors the tests run the controller on. auto is the SingleThreadedExecutor on
# simulated time; the EventsExecutor runs the forward-only cases too, but not the backward
# jump, after which it can fire a timer twice and skip its next period (runtime.py).
BOTH = pytest.mark.parametrize('controller', ['auto', 'events'], indirect=True)


@pytest.fixture
def controller(make_context, executables, request):
    """Start the controller on simulated time (100 Hz, stamped) and its probe; stop both."""
    probe = ClockProbe(make_context())
    # request.param: the executor, or (the executor, control_rate).
    executor, control_rate = (getattr(request, 'param', 'auto'), '100.0')
    if isinstance(executor, tuple):
        executor, control_rate = executor
    process = start(executables, 'orientation_controller', '-p', 'stamped_command:=true',
                    '-p', f'pose_timeout:={POSE_TIMEOUT}', '-p', f'executor:={executor}',
                    '-p', f'control_rate:={control_rate}')
    try:
        assert probe.spin_until(lambda: all(
            pub.get_subscription_count() >= 1
            for pub in (probe.clock_pub, probe.actual_pub, probe.desired_pub)) and all(
            sub.get_publisher_count() >= 1
            for sub in (probe.command_sub, probe.diagnostics_sub)), process=process), \
            'the controller was not discovered'
        yield probe, process
    finally:
        try:
            stop(process, signum=signal.SIGTERM, timeout=WAIT)
        finally:
            probe.destroy()


Q_ACTUAL = quaternion_about(AXIS, 0.2)
Q_DESIRED = quaternion_about(AXIS, 0.7)


def run_clock(probe, process, start_ns, steps, poses=True):
    """Step the clock by one control period `steps` times; return the commands at each."""
    commands = []
    for i in range(steps):
        t = start_ns + i * PERIOD_NS
        probe.set_clock(t)
        if poses:
            probe.publish_poses(Q_ACTUAL)
        commands.append(probe.command_at(t, process))
    return commands


def until_commanding(probe, process, t):
    """
    Step the clock from t, a pose each step, until the node commands; return that step's time.

    desired_pose (sent once) and actual_pose come on two topics, so the first steps may see
    only one of them and give no command. Each step waits half a second of wall time for the
    first one before the clock moves on, which a slow machine can only make longer.
    """
    limit = t + 20 * PERIOD_NS
    while not probe.commands:
        assert t < limit, 'the node never commanded'
        t += PERIOD_NS
        probe.set_clock(t)
        probe.publish_poses(Q_ACTUAL)
        probe.spin_until(lambda: bool(probe.commands), 0.5, process)
    return t


def run_active(probe, process, t0, steps):
    """Settle at t0, send both poses, then run `steps` commanding steps; return the last one."""
    t = probe.settle(t0, process)
    probe.publish_poses(Q_ACTUAL, Q_DESIRED)
    t = until_commanding(probe, process, t)
    run_clock(probe, process, t + PERIOD_NS, steps)
    return t + steps * PERIOD_NS


def first_zero_command(probe, process, start_ns, limit_s=3 * POSE_TIMEOUT):
    """
    Step the clock from start_ns without poses; return the stamp of the first zero command.

    Every step before it gives a command (the node is active), so each step waits for its
    own command; the zero one is the halt.
    """
    t = start_ns
    while t < start_ns + int(limit_s * 1e9):
        probe.set_clock(t)
        if probe.command_at(t, process) == ZERO:
            return t
        t += PERIOD_NS
    raise AssertionError(f'no zero command within {limit_s} s of simulated time')


def first_step_after_jump(probe, process, jump, before):
    """
    Step the clock on from a backward jump; return the stamp of the first command after it.

    rcl restarts a timer on a backward jump, a period after the time the node saw. Two
    clock messages can reach it as one (depth 1), so the first step is a period or two after
    the jump: each step waits half a second for it before the clock moves on, which a slow
    machine can only make wait longer, never miss.
    """
    t = jump
    while t < jump + 10 * PERIOD_NS:
        t += PERIOD_NS
        probe.set_clock(t)
        if probe.spin_until(lambda: any(
                stamp_ns(c.header.stamp) < before for c in probe.commands), 0.5, process):
            return next(stamp_ns(c.header.stamp) for c in probe.commands
                        if stamp_ns(c.header.stamp) < before)
    raise AssertionError('no command after the jump')


@BOTH
def test_a_paused_clock_gives_no_commands_and_stamps_follow_the_clock(controller):
    """Paused: no command however long the wall waits; stepped: one command a step."""
    probe, process = controller
    t0 = probe.settle(10 * 1_000_000_000, process)
    probe.publish_poses(Q_ACTUAL, Q_DESIRED)
    # A timer on the wall clock would fire 50 times in this half second; a stall only
    # lowers that number, so the check cannot fail for a slow machine.
    probe.spin_until(lambda: False, timeout=0.5)
    assert probe.commands == []
    commands = run_clock(probe, process, t0 + PERIOD_NS, 20)
    assert all(c != ZERO for c in commands)
    stamps = [stamp_ns(c.header.stamp) for c in probe.commands]
    assert stamps == sorted(set(stamps)), 'one command per step, in the order of the clock'
    assert all(s % PERIOD_NS == 0 for s in stamps)


@BOTH
def test_paused_clock_makes_nothing_stale_and_the_timeout_runs_on_simulated_time(controller):
    """Poses stop: nothing goes stale while the clock stands; pose_timeout later it does."""
    probe, process = controller
    last_pose = run_active(probe, process, 20 * 1_000_000_000, 10)
    # Twice the pose timeout of wall time with the clock standing still.
    probe.spin_until(lambda: False, timeout=2 * POSE_TIMEOUT)
    assert all(c.twist.angular.x != 0.0 for c in probe.commands)
    zero = first_zero_command(probe, process, last_pose + PERIOD_NS)
    # Stale at the first step whose age exceeds the timeout. The last pose and the clock
    # reach the node on two topics, so the pose was received at last_pose or a period
    # before it.
    timeout = int(POSE_TIMEOUT * 1e9)
    assert last_pose - PERIOD_NS + timeout < zero <= last_pose + timeout + PERIOD_NS


def test_inputs_that_stop_right_after_a_backward_jump_go_stale_a_timeout_after_it(controller):
    """Clock back from 100 s to 1 s and no more poses: stale at 1 s + pose_timeout."""
    probe, process = controller
    t0 = 100 * 1_000_000_000
    run_active(probe, process, t0, 5)
    jump = 1_000_000_000
    probe.set_clock(jump)
    first = first_step_after_jump(probe, process, jump, before=t0)
    assert first <= jump + 2 * PERIOD_NS
    zero = first_zero_command(probe, process, first + PERIOD_NS)
    # The pose counts as received at the first step after the jump, and goes stale at the
    # first step more than pose_timeout after it.
    timeout = int(POSE_TIMEOUT * 1e9)
    assert first + timeout < zero <= first + timeout + PERIOD_NS


def closed_loop_on_simulated_time(make_context, executables, wall_per_step, steps=400):
    """
    Run mock_plant (200 Hz) and the controller (100 Hz, K = 2 I) on the test's clock.

    The clock moves in steps of one plant period, each at least wall_per_step wall seconds
    long, and only once the plant's pose of that step, and on a control step the command,
    have arrived. Returns {ns since the first command: error angle} of ~/error.
    """
    probe = ClockProbe(make_context())
    poses = []
    errors = {}
    pose_sub = probe.node.create_subscription(
        PoseStamped, 'actual_pose', poses.append,
        QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    probe.node.create_subscription(
        Vector3Stamped, 'orientation_controller/error',
        lambda m: errors.__setitem__(stamp_ns(m.header.stamp), math.hypot(
            m.vector.x, m.vector.y, m.vector.z)), 1000)
    processes = [start(executables, 'mock_plant', '-p', 'stamped_command:=true'),
                 start(executables, 'orientation_controller', '-p', 'stamped_command:=true',
                       '-p', 'gains:=[2, 2, 2]')]
    step = 5_000_000
    try:
        assert probe.spin_until(lambda: all(
            pub.get_subscription_count() >= n
            for pub, n in ((probe.clock_pub, 2), (probe.desired_pub, 1))) and all(
            sub.get_publisher_count() >= 1
            for sub in (probe.command_sub, probe.diagnostics_sub, pose_sub)
        ) and probe.node.count_subscribers('/cmd_vel') >= 2), 'not discovered'
        t = probe.settle(1_000_000_000, processes[1])
        probe.publish_poses(q_desired=quaternion_about(AXIS, 1.0))

        def step_to(t, timeout=WAIT):
            probe.set_clock(t)
            return probe.spin_until(lambda: any(
                stamp_ns(p.header.stamp) == t for p in poses[-3:]), timeout)

        # Until the controller has both poses a control step gives no command, and a pose
        # (best effort) sent before its writer has matched the probe is lost: each step waits
        # half a second of wall time for both before the clock moves on (a slow machine can
        # only make it wait longer). From then on every control step must give its command
        # (reliable), and each step waits for its pose a second of wall time: the plant's
        # poses are best effort, and the step goes on without one that is lost.
        while not probe.commands:
            t += step
            step_to(t, 0.5)
            probe.spin_until(lambda: bool(probe.commands), 0.5, processes[1])
        first = stamp_ns(probe.commands[0].header.stamp)
        t = max(t, first)
        for _ in range(steps):
            started = time.monotonic()
            t += step
            step_to(t, 1.0)
            if t % PERIOD_NS == 0:
                probe.command_at(t, processes[1])
            remaining = wall_per_step - (time.monotonic() - started)
            if remaining > 0.0:
                time.sleep(remaining)
    finally:
        try:
            stop(*processes, signum=signal.SIGTERM, timeout=WAIT)
        finally:
            probe.destroy()
    return {stamp - first: angle for stamp, angle in errors.items() if stamp >= first}


def test_a_clock_ten_times_faster_than_the_wall_gives_the_same_loop_per_simulated_second(
        make_context, executables):
    """The installed nodes on a clock at 1x and at 10x the wall give the same error curve."""
    slow = closed_loop_on_simulated_time(make_context, executables, 0.005)
    fast = closed_loop_on_simulated_time(make_context, executables, 0.0005)
    common = sorted(set(slow) & set(fast))
    assert len(common) >= 190
    assert slow[0] == pytest.approx(1.0, abs=1e-6)
    assert fast[0] == pytest.approx(1.0, abs=1e-6)
    # Processes that are not in lockstep: a step sees the plant's pose of its instant or
    # of the one before, and the plant may take a command a plant period late. Each moves
    # the error by at most k * 5 ms of itself, 1 % at k = 2: 2 % together, and 3 % allowed
    # for the rounding of those two bounds.
    for t in common:
        assert abs(slow[t] - fast[t]) <= 0.03 * max(slow[t], fast[t]), t
    # 2 s of exp(-2 t) sampled at 100 Hz, 1.0 (1 - 0.02)^n, with the same delays as above.
    n = common[-1] // PERIOD_NS
    for errors in (slow, fast):
        assert errors[common[-1]] == pytest.approx(0.98 ** n, rel=0.05)


@pytest.mark.parametrize('controller', [('auto', '0.0')], indirect=True)
def test_the_event_driven_watchdog_runs_on_simulated_time(controller):
    """control_rate 0: poses stop, and the watchdog halts pose_timeout later in /clock time."""
    probe, process = controller
    t = probe.settle(30 * 1_000_000_000, process)
    probe.publish_poses(q_desired=Q_DESIRED)
    t = until_commanding(probe, process, t)
    for _ in range(4):
        t += PERIOD_NS
        probe.set_clock(t)
        commands = len(probe.commands)
        # Event-driven: one command per pose received. The node reads poses best effort, so
        # one that is lost is sent again after half a second of wall time.
        for _ in range(20):
            probe.publish_poses(Q_ACTUAL)
            if probe.spin_until(lambda: len(probe.commands) > commands, 0.5, process):
                break
        assert len(probe.commands) > commands, f'no command for the pose at {t}'
    last_pose = t
    commands = len(probe.commands)
    # Standing still for twice the timeout of wall time changes nothing.
    probe.spin_until(lambda: False, timeout=2 * POSE_TIMEOUT)
    assert len(probe.commands) == commands
    # The watchdog ticks every 50 ms of simulated time. Up to the timeout no zero command
    # can be due, so the clock moves on at once; from there each step waits half a second of
    # wall time for it before the clock moves on.
    watchdog_ns = 50_000_000
    timeout = int(POSE_TIMEOUT * 1e9)
    while t < last_pose + 3 * timeout:
        t += watchdog_ns
        probe.set_clock(t)
        wait = 0.5 if t > last_pose + timeout else 0.0
        if probe.spin_until(lambda: len(probe.commands) > commands, wait, process):
            break
    zero = probe.commands[-1]
    assert angular(zero) == ZERO
    assert last_pose + timeout < stamp_ns(zero.header.stamp) <= (
        last_pose + timeout + 2 * watchdog_ns)
