"""Load: the installed controller at 1 kHz under a 5 kHz pose stream (testing.load)."""

import os
import time

from helpers import Executables, IDENTITY, pose_msg, Probe, stamp_ns, stop
import numpy as np
from orientation_controller.testing import load
import psutil
import pytest

# Long and in real time: marked slow, so that a build farm can leave it out (README).
pytestmark = pytest.mark.slow

# The process id keeps another test run that drew the same ROS_DOMAIN_ID off the topics.
NAMESPACE = f'/load_{os.getpid()}'
POSE_RATE = 5000.0
CONTROL_RATE = 1000.0
# The pose turns at 0.1 rad/s from -1 rad: about 2 rad over the test, well away from pi,
# where the log map would fold the angle; 1 ms of age is 1e-4 rad, far above rounding.
OMEGA = 0.1
THETA0 = -1.0
WARM_UP = 1.0
LOAD = 4.0
# Commands the controller must still publish once the LOAD s are over (0.1 s at 1 kHz).
STILL_COMMANDING = 100
# The controller's RSS may grow by this much between the warm-up and the end.
MAX_GROWTH = 3 * 1024 * 1024
START = 30.0
TARGET_PERIOD = 0.05
MIB = 1024.0 * 1024.0


def test_poses_at_5_khz_leave_the_1_khz_controller_commanding_on_sent_poses_with_flat_memory(
        make_context, ros_env, tmp_path):
    """Under 5 kHz of actual_pose the controller keeps commanding on poses sent, and holds RSS."""
    record = tmp_path / 'sent.int64'
    probe = Probe(make_context(), NAMESPACE, name='load_probe')

    def spin_until(condition, timeout):
        return probe.spin_until(condition, timeout, feed=lambda: probe.desired_pub.publish(
            pose_msg(IDENTITY, stamp=probe.node.get_clock().now().to_msg())),
            feed_period=TARGET_PERIOD)
    with Executables(ros_env, tmp_path) as executables:
        controller = executables.start('orientation_controller', '-r', f'__ns:={NAMESPACE}',
                                       '-p', f'control_rate:={CONTROL_RATE}')
        t0_ns = time.time_ns()
        publisher = executables.run(load.pose_publisher_arguments(
            NAMESPACE, POSE_RATE, 60, THETA0, OMEGA, t0_ns, record), 'pose-publisher')
        assert spin_until(lambda: bool(probe.errors), START), 'no ~/error'
        spin_until(lambda: False, WARM_UP)
        controller_process = psutil.Process(controller.pid)
        warm_rss, warm_errors = controller_process.memory_info().rss, len(probe.errors)
        warm_commands = len(probe.commands)
        spin_until(lambda: False, LOAD)
        end_rss, end_commands = controller_process.memory_info().rss, len(probe.commands)
        assert controller.poll() is None and publisher.poll() is None
        # Still commanding under the load: a wait on the commands themselves, which a busy
        # machine can only make longer.
        assert spin_until(
            lambda: len(probe.commands) >= end_commands + STILL_COMMANDING, START), (
            f'{len(probe.commands) - end_commands} commands after {LOAD} s of load')
        assert controller.poll() is None
        stop(publisher)
        published = publisher.log()
        probe.destroy()
    sent_times = np.fromfile(record, dtype=np.int64)
    stamps = np.array([stamp_ns(e.header.stamp) for e in probe.errors[warm_errors:]],
                      dtype=np.int64)
    errors = np.array([(e.vector.x, e.vector.y, e.vector.z) for e in probe.errors[warm_errors:]])
    # The target is the identity, so eps = -theta about z: x and y stay at rounding level.
    assert np.abs(errors[:, :2]).max() < 1e-9
    # load.angle_at inverted: the send time of the pose each step used.
    used = t0_ns + (-errors[:, 2] - THETA0) / OMEGA * 1e9
    # Each decoded send time is one the publisher recorded, to float64 rounding of the ns.
    i = np.clip(np.searchsorted(sent_times, used), 1, len(sent_times) - 1)
    mismatch = np.minimum(np.abs(sent_times[i] - used), np.abs(sent_times[i - 1] - used))
    assert mismatch.max() < 1e4, f'a decoded send time is {mismatch.max():.3g} ns off'
    # Decoded, the same pose agrees with itself to 1e4 ns and the next one is 2e5 ns later:
    # no step takes an older pose than the step before it, and later steps take newer ones.
    assert np.diff(used).min() > -1e4, 'a step used an older pose than the step before'
    assert used[-1] - used[0] > 1e4, 'every step used the same pose'
    newest = sent_times[np.searchsorted(sent_times, stamps, side='right') - 1]
    lags = (newest - used) * 1e-9
    ages = (stamps - used) * 1e-9
    summary = (f'pose used at a step: {np.median(lags) * 1e3:.2f} ms behind the newest one '
               f'sent (median), 99 % {np.percentile(lags, 99) * 1e3:.2f} ms, max '
               f'{lags.max() * 1e3:.1f} ms; sent {np.median(ages) * 1e3:.2f} ms before the step '
               f'(median), max {ages.max() * 1e3:.1f} ms; {published.strip()}')
    assert end_commands > warm_commands, 'no command during the load'
    growth = end_rss - warm_rss
    assert growth < MAX_GROWTH, (
        f'RSS grew by {growth / MIB:.2f} MiB, from {warm_rss / MIB:.1f} MiB')
    print(f'{summary}; {end_commands - warm_commands} commands in {LOAD} s; '
          f'RSS {warm_rss / MIB:.2f} -> {end_rss / MIB:.2f} MiB')
