"""The installed controller on the test's /clock: each step waits for its command."""

import time

from helpers import (angular, CLOCK_REPEAT, Executables, pose_msg, Probe, quaternion_about,
                     stamp_ns, stamp_of, TILTED, WAIT, ZERO)
import pytest
from rclpy.qos import ReliabilityPolicy

PERIOD_NS = 10_000_000  # the control period at control_rate 100
POSE_TIMEOUT = 0.5
Q_ACTUAL, Q_DESIRED = quaternion_about(TILTED, 0.2), quaternion_about(TILTED, 0.7)


class ClockProbe(Probe):
    """The test's side (helpers.Probe, reliable poses) driving /clock; process runs meanwhile."""

    def __init__(self, context, process):
        super().__init__(context, stamped=True, actual_reliability=ReliabilityPolicy.RELIABLE,
                         name='sim_time_probe')
        self.process = process
        self.now_ns = 0
        self._clock_sent = 0.0  # time.monotonic() of the last /clock message

    def spin_until(self, condition, timeout=WAIT):
        """Spin until condition() holds or timeout wall s pass, the process running."""
        # /clock is best effort: it is published again CLOCK_REPEAT s after the last copy (the
        # same time moves nothing), never sooner: the EventsExecutor can run a timer twice on
        # one clock message (runtime.executor_name_for).
        def repeat_clock():
            if self.now_ns and time.monotonic() - self._clock_sent >= CLOCK_REPEAT:
                self.set_clock(self.now_ns)

        def running():
            assert self.process.poll() is None, self.process.log()
        return super().spin_until(condition, timeout, feed=repeat_clock, feed_period=0.0,
                                  check=running)

    def set_clock(self, t_ns):
        self.now_ns = t_ns
        self._clock_sent = time.monotonic()
        self.publish_clock(t_ns)

    def step(self, t_ns, pose=True):
        """Move the clock to t_ns (with an actual_pose) and return the command stamped t_ns."""
        self.set_clock(t_ns)
        if pose:
            self.actual_pub.publish(pose_msg(Q_ACTUAL, stamp=stamp_of(t_ns)))

        def found():
            return next((c for c in self.commands if stamp_ns(c.header.stamp) == t_ns), None)
        assert self.spin_until(lambda: found() is not None), f'no command stamped {t_ns} ns'
        return angular(found())


@pytest.fixture
def probe(make_context, ros_env, tmp_path):
    """Start the controller on simulated time (100 Hz, stamped) and its probe."""
    with Executables(ros_env, tmp_path) as executables:
        process = executables.start(
            'orientation_controller', '-p', 'use_sim_time:=true', '-p', 'stamped_command:=true',
            '-p', f'pose_timeout:={POSE_TIMEOUT}', '-p', 'control_rate:=100.0')
        probe = ClockProbe(make_context(), process)
        assert probe.spin_until(lambda: probe.connected() and (
            probe.clock_pub.get_subscription_count() >= 1)), 'not discovered'
        yield probe
        probe.destroy()


def test_the_clock_alone_steps_the_controller_and_times_its_inputs_out(probe):
    """One command a step, stamped with the step's time; stale pose_timeout of /clock later."""
    # The clock moves to 10 s until the node's diagnostics report at it; that report can be
    # lost before the writer matched, so a second of wall time later it tries 1 s further.
    for t in range(10 * 1_000_000_000, 20 * 1_000_000_000, 1_000_000_000):
        probe.set_clock(t)
        if probe.spin_until(lambda: any(stamp >= t for stamp, _ in probe.diagnostics), 1.0):
            break
    else:
        raise AssertionError('no /diagnostics at the new time')
    while not probe.commands:  # the first steps may see one of the two poses only
        assert t < 11 * 1_000_000_000, 'the node never commanded'
        t += PERIOD_NS
        probe.set_clock(t)
        # Both poses each step: one desired_pose sent before the loop gave a fresh-clone CI
        # run no command in 100 steps.
        probe.desired_pub.publish(pose_msg(Q_DESIRED, stamp=stamp_of(t)))
        probe.actual_pub.publish(pose_msg(Q_ACTUAL, stamp=stamp_of(t)))
        probe.spin_until(lambda: bool(probe.commands), 0.5)
    steps = [stamp_ns(probe.commands[0].header.stamp) + i * PERIOD_NS for i in range(1, 21)]
    assert all(probe.step(t) != ZERO for t in steps)
    stamps = [stamp_ns(c.header.stamp) for c in probe.commands]
    assert stamps == sorted(set(stamps)) and all(s % PERIOD_NS == 0 for s in stamps)
    assert stamps[-20:] == steps
    # No more poses: every step commands until the zero command. The last pose and the clock
    # come on two topics: the pose was received at steps[-1] or a period before.
    timeout, t = int(POSE_TIMEOUT * 1e9), steps[-1] + PERIOD_NS
    while probe.step(t, pose=False) != ZERO:
        assert t < steps[-1] + 3 * timeout, 'no zero command'
        t += PERIOD_NS
    assert steps[-1] - PERIOD_NS + timeout < t <= steps[-1] + timeout + PERIOD_NS
