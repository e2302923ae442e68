"""
The divergence watchdog: a loop that is wrong halts in FAULT; a correct one never does.

Wrong loops on the lockstep harness and through the executables; correct ones on the
harness and, by the dozen, on the core with an exact delayed plant (doc/theory.md, The
divergence watchdog).
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from helpers import (
    core_with, Executables, key_values, pose_msg, ProbeNode, quaternion_about, stop, TILTED)
import numpy as np
from orientation_controller import sampled_loop, so3
from orientation_controller.core import ZERO
from orientation_controller.testing import Harness
import pytest

UPSIDE_DOWN = (1.0, 0.0, 0.0, 0.0)  # 180 degrees about x
TILT = quaternion_about((1.0, 0.0, 0.0), math.radians(150.0))
# (controller, plant, start, target): a consumer that negates every axis, an FRD autopilot
# under FLU commands, world-frame commands read as body ones with the body tilted 150
# degrees, an IMU mounted upside down that the controller is not told of.
WRONG = {
    'inverted': ({}, {'command_signs': [-1.0] * 3}, None, quaternion_about(TILTED, 0.5)),
    'FRD under FLU': ({}, {'command_signs': [1.0, -1.0, -1.0]}, None,
                      quaternion_about(TILTED, 0.5)),
    'world read as body': ({'command_frame': 'world'}, {}, TILT, so3.quaternion_multiply(
        quaternion_about((0.0, 1.0, 0.0), 0.5), TILT)),
    'IMU upside down': ({}, {'sensor_mounting': list(UPSIDE_DOWN)}, None,
                        so3.quaternion_multiply(quaternion_about(TILTED, 0.5), UPSIDE_DOWN)),
}


def wrong_loop(case):
    """Return a lockstep Harness of a WRONG case, K = I at 100 Hz, and its target."""
    values, plant, start, target = WRONG[case]
    return Harness(controller={'gains': [1.0] * 3, **values},
                   plant={'rate': 100.0, **plant, **(
                       {'initial_orientation': list(start)} if start else {})},
                   sim_time=True), target


@pytest.mark.parametrize('case', sorted(WRONG))
def test_a_wrong_loop_halts_with_one_zero_command_and_says_why(case, capfd):
    """In FAULT within divergence_time + 0.3 s, one zero command last, the causes logged."""
    harness, target = wrong_loop(case)
    with harness as h:
        h.set_target(target)
        core = h.controller.controller.core
        assert h.wait_for(lambda: core.divergence is not None, timeout=1.3)
        start = h.commands()[0][0]
        h.advance(0.3)
        times, commands = zip(*h.commands())
        status = key_values(h.controller.controller.diagnostic_status())
        assert core.state.value == status['state'] == 'fault' and core.divergence_faults == 1
        assert status['divergence_faults'] == '1'
    assert 1.0 <= times[-1] - start <= 1.3  # detected in, at K = I from 0.5 rad
    assert commands[-1] == ZERO and ZERO not in commands[:-1]
    log = [line for line in capfd.readouterr().err.splitlines() if 'diverging' in line]
    for cause in ('command_frame', 'sign of some axes', 'sensor_mounting'):
        assert cause in core.divergence[0] and len(log) == 1 and cause in log[0], log


@pytest.mark.parametrize('resume', ['new target', 'parameter change', 'same target'])
def test_the_fault_ends_on_a_new_target_or_a_parameter_change_only(resume):
    """After the fault, commands come again on either, not on the same target republished."""
    harness, target = wrong_loop('inverted')
    with harness as h:
        h.set_target(target)
        core = h.controller.controller.core
        assert h.wait_for(lambda: core.divergence is not None, timeout=1.3)
        count = len(h.commands())
        if resume == 'new target':
            h.set_target(quaternion_about(TILTED, 0.2))
        elif resume == 'parameter change':
            h.set_parameters(h.controller, gains=[2.0] * 3)
        h.advance(0.2)
        assert (len(h.commands()) > count + 10) == (resume != 'same target')


def lockstep_quiet(controller, plant, angle=1.0, seconds=2.0, w_d=None, feed_forward=True):
    """Run a correct loop on the lockstep harness, angle about TILTED; return its core."""
    with Harness(controller=controller, plant={'rate': 100.0, **plant}, sim_time=True) as h:
        h.set_target(quaternion_about(TILTED, angle), w_d, feed_forward)
        h.advance(seconds)
        return h.controller.controller.core


# (controller, plant[, angle, seconds, w_d, feed forward]): noise, the pi band under noise,
# saturation with a turning target, a 0.31 s dropout, a rate loop that lags, a late pose, a
# bias with no integral, a turning target without feed-forward.
CORRECT = {
    'noise': ({'gains': [3.0] * 3}, {'orientation_noise': 0.05}),
    'pi band': ({'max_angular_velocity': 0.2}, {'orientation_noise': 0.03}, math.pi - 1e-3),
    'saturation with w_d': ({'gains': [2.0] * 3, 'max_angular_velocity': 0.6}, {}, 2.5, 4.0,
                            (0.0, 0.0, 0.3)),
    'dropout': ({'gains': [3.0] * 3}, {'publish_pattern': [1.0] * 20 + [31.0]}),
    'lag': ({'gains': [8.0] * 3}, {'rate_loop_lag': 0.05}),
    'latency': ({'gains': [20.0] * 3}, {'pose_latency': 0.02}),
    'bias': ({'gains': [2.0] * 3}, {'body_rate_bias': [0.1, -0.1, 0.05]}),
    'no feed-forward': ({'gains': [2.0] * 3}, {}, 0.3, 3.0, (0.4, 0.0, 0.3), False),
}


@pytest.mark.parametrize('case', sorted(CORRECT))
def test_the_watchdog_is_silent_in_correct_loops(case):
    """Each runs its whole time without a fault, and is not unstable by the hint."""
    core = lockstep_quiet(*CORRECT[case])
    assert core.divergence_faults == 0 and core.state.value == 'active'
    hint = sampled_loop.stability_hint(core.config.control, core.loop_timing())
    assert hint is None or hint.verdict.name != 'UNSTABLE', hint.message


def faults_with_delay(k, delay, axis, angle, steps=400, turn=lambda w: w):
    """Step core_of(k) on an exact plant whose poses are delay periods old; return faults."""
    core, q = core_with(gains=[k] * 3, command_frame='world'), (0.0, 0.0, 0.0, 1.0)
    poses, target = [q] * (delay + 1), quaternion_about(axis, angle)
    for n in range(steps):
        core.accept_actual_pose(poses[-1 - delay], '', '', n * 10_000_000)
        core.accept_desired_pose(target, '', n * 10_000_000)
        result = core.step(n * 10_000_000)
        w = turn(getattr(result, 'world_velocity', ZERO))
        q = so3.quaternion_multiply(so3.quaternion_from_rotation_vector(
            *(0.01 * c for c in w)), q)
        poses.append(q)
    return core.divergence_faults


def largest_stable_k(delay):
    """Return the largest K = k I the sampled loop with poses delay periods old keeps stable."""
    low, high = 0.1, 500.0
    for _ in range(50):
        middle = 0.5 * (low + high)
        unstable = sampled_loop.delayed_loop_behaviour(middle, 0.01, 0.01 * delay)
        low, high = (low, middle) if unstable.name == 'UNSTABLE' else (middle, high)
    return low


@pytest.mark.parametrize('delay', [0, 1, 2, 3, 4])
def test_no_stable_delayed_loop_trips_the_watchdog_and_every_inverted_one_does(delay):
    """Up to 99 % of the stable gain, from 0.05 to 1.5 rad: silent; negated: a fault."""
    k_max = largest_stable_k(delay)
    for fraction in (0.3, 0.6, 0.8, 0.9, 0.95, 0.98, 0.99):
        for axis, angle in (((0.0, 1.0, 0.0), 0.5), ((0.6, 0.0, 0.8), 1.5), (TILTED, 0.05)):
            assert faults_with_delay(fraction * k_max, delay, axis, angle) == 0, (
                fraction, axis, angle)
    assert faults_with_delay(1.0, delay, TILTED, 0.3, turn=np.negative) == 1


def test_the_installed_nodes_report_an_inverted_consumer(make_context, ros_env, tmp_path):
    """ros2 run of both, the plant negating cmd_vel: FAULT in diagnostics and in the log."""
    probe = ProbeNode(make_context(), 'watchdog_probe')
    target = probe.node.create_publisher(PoseStamped, 'desired_pose', 10)
    statuses = []
    probe.node.create_subscription(
        DiagnosticArray, '/diagnostics', lambda msg: statuses.extend(msg.status), 10)
    with Executables(ros_env, tmp_path) as executables:
        plant = executables.start('mock_plant', '-p', 'command_signs:=[-1.0, -1.0, -1.0]')
        controller = executables.start('orientation_controller')
        try:
            assert probe.spin_until(lambda: any(
                key_values(s).get('divergence_faults') == '1' for s in statuses), timeout=20.0,
                feed=lambda: target.publish(pose_msg(quaternion_about(TILTED, 0.5))))
            assert 'diverging' in controller.log() and 'sensor_mounting' in controller.log()
            stop(plant, controller, wait=probe.spin_until)
        finally:
            probe.destroy()
