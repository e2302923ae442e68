"""
Rate and CPU in timer mode: the controller against a bare timer node, at several rates.

Both servers start once, with stamped_command (TwistStamped with the node clock's time of
each step), and idle until their turn: the controller in event-driven mode with no pose
coming, the bare node without a timer. For each rate, the probe sets the rate of one server
through its parameter service (the controller's control_rate, as `ros2 param set` would),
feeds it actual_pose at POSE_RATE and desired_pose at TARGET_RATE, and after a warm-up counts
the commands that arrive and reads the server's CPU time (utime + stime of the process, all
threads, from psutil) over the window; then it idles that server again and does the same
with the other. Each rate is measured in blocks in ABBA order, so that a load that drifts
affects both alike.

The achieved rate is from the header stamps of the commands received in the window: (count -
1) / (last stamp - first stamp), which has no error from where the window starts and ends;
a tick the node skipped (rcl drops the ticks of a timer that is late by a period or more)
and a command lost on the way both lower it. The period jitter is from the same stamps: the
p99 of |t[i+1] - t[i] - 1 / rate|, the node's own scheduling without the transport.

benchmarks/plain_loop.py, a loop without ROS that skips late ticks the same way, runs in the
same order as a third participant: what it achieves is the ceiling that the machine's
scheduler leaves to any node at that rate.

At PREDICTION_RATE the controllers of VARIANTS run in the same order beside the first, each
with a few parameters changed: 'predicting' (pose_prediction and input_age_source stamp, fed
poses stamped POSE_LATENCY before they are sent, so that each step carries the pose forward
by the commands since its stamp), 'unwatched' (the divergence watchdog off), and those of
FEATURE_VARIANTS: one for each of FEATURES (a feature that is off by default, on), TRAJECTORY
(fed one long desired_trajectory in place of the desired_pose stream, sampled at every step)
and 'features' (those of ALL_AT_ONCE at once), which share one process whose parameters are
set before each of its blocks. The CPU per command of each over the first controller's is
what its change costs. A controller that leaves the active state in a block, or is fed a
trajectory that its /diagnostics do not say it follows, stops the run.
"""

import json
import math
import os
import subprocess
import sys
import time

import common
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Transform, Twist, TwistStamped, Vector3
import numpy as np
import psutil
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

RATES = (100.0, 500.0, 1000.0, 2000.0)

# The rate of the row with prediction on, and the age of each pose's stamp when it is sent:
# two pose periods, a motion-capture or visual odometry pipeline's latency, so that a step
# applies 10 to 15 commands on a fresh pose and one on a pose it has predicted before.
PREDICTION_RATE = 1000.0
POSE_LATENCY = 0.01

# The controllers beside the first at PREDICTION_RATE: {name: (parameters on top of the
# first's, age of each pose's stamp when it is sent or None)}. The values of 'features' make
# each feature act on the fed stream: the reference chases the turning target at its
# acceleration limit part of the time; the box of 3 rad/s, below the 3.8 rad/s that the
# command reaches on an axis without it, binds on about a fifth of the steps; the integral
# runs up to max_integral; the error passes within goal_tolerance at each zero crossing,
# too briefly for the hold. With 'pointing' the body's z axis is to point along the
# target's: both circle POSE_AXIS, so the angle between them sweeps 0 to 96 degrees.
# Each feature that is off by default, with a value that makes it act on the fed streams.
FEATURES = {
    'shaping': {'max_angular_acceleration': 20.0},
    'box': {'max_body_rates': [3.0, 3.0, 3.0]},
    'body_gains': {'gain_frame': 'body'},
    'integral': {'integral_gains': [0.5, 0.5, 0.5]},
    'goal': {'goal_tolerance': 0.01},
    'pointing': {'pointing_axis': [0.0, 0.0, 1.0]},
}
# Each feature off, as the default has it.
FEATURES_OFF = {'max_angular_acceleration': 0.0, 'max_body_rates': [0.0, 0.0, 0.0],
                'gain_frame': 'world', 'integral_gains': [0.0, 0.0, 0.0], 'goal_tolerance': 0.0,
                'pointing_axis': [0.0, 0.0, 0.0]}
# The controller refuses a pointing_axis beside max_angular_acceleration, so 'features' (all
# at once) leaves pointing out.
ALL_AT_ONCE = ('shaping', 'box', 'body_gains', 'integral', 'goal')
# The variants of a process of their own: (parameters at start, the age of the poses' stamps).
VARIANTS = {
    'predicting': ({'pose_prediction': True, 'input_age_source': 'stamp'}, POSE_LATENCY),
    'unwatched': ({'divergence_time': 0.0}, None),
}


def _turning_on(values):
    """
    Return FEATURES_OFF with values in place, the values that turn a feature off first.

    A parameter service sets the parameters of a request one by one, in order: from
    'shaping' to 'pointing', max_angular_acceleration must be 0 before pointing_axis is set,
    and the other way round from 'pointing' to 'shaping'.
    """
    return {**{k: v for k, v in FEATURES_OFF.items() if k not in values}, **values}


# The variant fed, at the start of each of its blocks, ONE desired_trajectory in place of the
# desired_pose stream: the turning target of the stream as TRAJECTORY_POINTS points, the
# angular velocity given at each (the tangent-space cubic, the dearer of the two
# interpolations), over the warm-up, the block and TRAJECTORY_MARGIN, so that every step
# of the block samples it between two points (2000 over 9 s: 4 or 5 steps between two).
TRAJECTORY = 'trajectory'
TRAJECTORY_POINTS = {'full': 2000, 'smoke': 100}
# s after the block: room for the /diagnostics status that says 'following' (one a second).
TRAJECTORY_MARGIN = 3.0
# The variants that share one process, 'featured': the parameters set before each block.
# A process each would start seven more servers for figures that need only a parameter set.
FEATURE_VARIANTS = {
    **{name: _turning_on(values) for name, values in FEATURES.items()},
    TRAJECTORY: FEATURES_OFF,
    'features': _turning_on({k: v for name in ALL_AT_ONCE for k, v in FEATURES[name].items()}),
}
# The parameters of the 'featured' process at its start: room for the trajectory's points.
FEATURED_START = {'max_trajectory_points': TRAJECTORY_POINTS['full']}

PLAIN_LOOP = common.BENCHMARKS / 'plain_loop.py'

# The pose stream of a plant like mock_plant at its default rate; the same for both
# servers and every control rate, so that the control rate is the only thing that changes.
POSE_RATE = 200.0

# The target is republished at the rate the README asks for (10 Hz or more), well inside
# the shipped pose_timeout of 0.5 s.
TARGET_RATE = 10.0

# Seconds per block, blocks per server and rate, and warm-up after each rate change.
BLOCK_TIME = {'full': 5.0, 'smoke': 0.1}
BLOCKS = {'full': 2, 'smoke': 1}
# At PREDICTION_RATE the variants' CPU per command differs from the first controller's by a
# few per cent, where two blocks of each scatter by 5 to 10 % (five runs of make bench): four
# blocks halve the variance of each ratio.
VARIANT_BLOCKS = {'full': 4, 'smoke': 1}
WARM_UP = {'full': 1.0, 'smoke': 0.05}

# The body turns at this rate about a fixed axis, and the target about the same axis at
# twice it, so that the error turns at this rate too and sweeps all angles, through the
# hysteresis band at pi included. The target runs ahead of the body: while the error grows
# the body turns the way it is commanded, and the rotation commanded since the error was
# least never points against the body's, so the divergence watchdog stays quiet. A body
# that turned away from a fixed target would be a diverging loop to it, and the controller
# would halt in FAULT within seconds.
BODY_ANGULAR_VELOCITY = 1.0
TARGET_ANGULAR_VELOCITY = 2.0 * BODY_ANGULAR_VELOCITY


class Feeder:
    """
    The probe side of one server: pose publishers on timers, and a command recorder.

    The timers run only while the feeder is active, so that the idle feeders of the other
    servers do not wake the probe. With trajectory set to (points, seconds), activating
    publishes one desired_trajectory in place of the desired_pose stream. statuses holds
    the /diagnostics values of the namespace's controller.
    """

    def __init__(self, probe, namespace, stamped=True, pose_latency=None):
        """Create the publishers, the subscriptions and the timers, inactive."""
        node = probe.node
        self._clock, self._pose_latency = node.get_clock(), pose_latency
        self._hardware_id = f'{namespace}/orientation_controller'
        self.actual_pub = node.create_publisher(
            PoseStamped, f'{namespace}/actual_pose',
            QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.BEST_EFFORT))
        self.desired_pub = node.create_publisher(
            PoseStamped, f'{namespace}/desired_pose',
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        # A deep queue, so that a probe that falls behind for a moment loses nothing.
        self.command_sub = node.create_subscription(
            TwistStamped, f'{namespace}/cmd_vel', self._on_command,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.trajectory_pub = node.create_publisher(
            MultiDOFJointTrajectory, f'{namespace}/desired_trajectory',
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self._start = time.monotonic()
        self.stamps, self.statuses, self.trajectory = [], [], None
        self._timers = (node.create_timer(1.0 / POSE_RATE, self._publish_actual),
                        node.create_timer(1.0 / TARGET_RATE, self._publish_desired))
        self.active = False

    @property
    def active(self):
        """Whether the poses are being published."""
        return self._active

    @active.setter
    def active(self, active):
        self._active = active
        for timer in self._timers:
            timer.cancel()
        if active:
            self._timers[0].reset()
            if self.trajectory is None:
                self._timers[1].reset()
            else:
                self.trajectory_pub.publish(self._trajectory_msg(*self.trajectory))

    def _angle(self, angular_velocity):
        return math.fmod(angular_velocity * (time.monotonic() - self._start), 2.0 * math.pi)

    def _on_diagnostics(self, msg):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.statuses += [{'stamp': stamp, **{v.key: v.value for v in status.values}}
                          for status in msg.status if status.hardware_id == self._hardware_id]

    def _on_command(self, msg):
        stamp = msg.header.stamp
        self.stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)

    def _publish_actual(self):
        msg = common.pose_msg(self._angle(BODY_ANGULAR_VELOCITY))
        if self._pose_latency is not None:
            msg.header.stamp = (self._clock.now() - Duration(
                nanoseconds=round(self._pose_latency * 1e9))).to_msg()
        self.actual_pub.publish(msg)

    def _publish_desired(self):
        self.desired_pub.publish(common.pose_msg(self._angle(TARGET_ANGULAR_VELOCITY)))

    def _trajectory_msg(self, points, seconds):
        """Return the target of _publish_desired from now on for seconds, as points."""
        start = time.monotonic() - self._start
        msg = MultiDOFJointTrajectory(joint_names=['body'])  # stamp 0: from its receipt on
        msg.header.frame_id = 'world'
        velocity = Twist(angular=Vector3(
            **dict(zip('xyz', (TARGET_ANGULAR_VELOCITY * a for a in common.POSE_AXIS)))))
        for i in range(points):
            t = seconds * i / (points - 1)
            msg.points.append(MultiDOFJointTrajectoryPoint(
                transforms=[Transform(rotation=common.pose_msg(
                    TARGET_ANGULAR_VELOCITY * (start + t)).pose.orientation)],
                velocities=[velocity], time_from_start=Duration(seconds=t).to_msg()))
        return msg


class _Server:
    """A server process, its Feeder, and how to set its rate (0 = idle) and its variant."""

    def __init__(self, probe, process, feeder, node_name, parameter, values=None,
                 trajectory=None):
        """
        Keep the parts; parameter is the node's rate parameter, values set with a rate.

        trajectory: the Feeder's trajectory (points, seconds) during the blocks, or None.
        """
        self.probe, self.process, self.feeder = probe, psutil.Process(process.pid), feeder
        self.node_name, self.parameter, self.values = node_name, parameter, values or {}
        self.trajectory = trajectory

    def set_rate(self, rate, processes):
        """Set the node's rate, and with a rate > 0 its values, through its parameter service."""
        values = self.values if rate > 0.0 else {}
        self.probe.set_parameters(self.node_name, processes,
                                  **{**values, self.parameter: float(rate)})


def _block(server, rate, mode, processes):
    """
    Run one server at rate for one block; return (CPU s, wall s, stamps in ns).

    The CPU time is that of the whole process, all threads, DDS's included. A controller
    must stay active throughout (a halt would make its figures those of another loop), and
    one fed a trajectory must say in /diagnostics that it follows it.
    """
    probe, feeder = server.probe, server.feeder
    server.set_rate(rate, processes)
    feeder.trajectory = server.trajectory
    if server.trajectory is not None and not probe.spin_until(
            feeder.trajectory_pub.get_subscription_count, processes=processes):
        raise TimeoutError(f'{server.node_name} does not subscribe to desired_trajectory')
    feeder.active = True
    try:
        probe.spin_for(WARM_UP[mode])
        common.check_running(processes)
        feeder.stamps, feeder.statuses = [], []
        # A status stamped before the block (the one a waiting controller sent as the feed
        # began) can arrive in it: the node clock is the wall clock, so it is told apart.
        block_start = time.time_ns()
        cpu, start = server.process.cpu_times(), time.monotonic()
        probe.spin_for(BLOCK_TIME[mode])
        cpu_end, end = server.process.cpu_times(), time.monotonic()
        stamps = list(feeder.stamps)
        common.check_running(processes)
        if server.trajectory is not None and not probe.spin_until(
                lambda: any(s.get('trajectory') == 'following' for s in feeder.statuses),
                TRAJECTORY_MARGIN, processes):
            raise RuntimeError(f'{server.node_name} did not follow the trajectory: ' + ', '.join(
                f'{k} {v}' for status in feeder.statuses[-1:] for k, v in status.items()
                if k == 'target' or 'trajectory' in k))
        halted = [s for s in feeder.statuses
                  if s['stamp'] >= block_start and s['state'] != 'active']
        if halted:
            raise RuntimeError(f'{server.node_name} was {halted[0]["state"]} in the block '
                               f'(divergence_faults {halted[0].get("divergence_faults")})')
    finally:
        feeder.active, feeder.trajectory = False, None
        server.set_rate(0.0, processes)
    used = (cpu_end.user - cpu.user) + (cpu_end.system - cpu.system)
    return used, end - start, stamps


def _plain_loop(rate, seconds):
    """Run benchmarks/plain_loop.py for seconds at rate; return (ticks, seconds)."""
    result = subprocess.run(
        [sys.executable, str(PLAIN_LOOP), repr(float(rate)), repr(float(seconds))],
        capture_output=True, text=True, check=True, stdin=subprocess.DEVNULL)
    figures = json.loads(result.stdout)
    return figures['ticks'], figures['seconds']


def _summary(rate, blocks):
    """Return the figures of the blocks of one server at one rate."""
    intervals, spans, cpu, wall = 0, 0.0, 0.0, 0.0
    deviations = []
    for used, seconds, stamps in blocks:
        cpu, wall = cpu + used, wall + seconds
        if len(stamps) >= 2:
            intervals += len(stamps) - 1
            spans += (stamps[-1] - stamps[0]) * 1e-9
            periods = np.diff(np.asarray(stamps, dtype=np.int64)) * 1e-9
            deviations.extend(np.abs(periods - 1.0 / rate).tolist())
    commands = sum(len(stamps) for _, _, stamps in blocks)
    return {
        'rate': intervals / spans if spans > 0.0 else 0.0,
        'cpu': cpu / wall,
        'cpu_per_command': cpu / commands if commands else math.nan,
        'jitter_p99': common.percentile(deviations, 99.0) if deviations else math.nan,
        'commands': commands,
        'seconds': wall,
    }


def run(log_dir, smoke=False):
    """
    Return [{'setting': rate, 'controller': figures, 'bare': figures, 'loop': rate}].

    The figures are those of _summary; loop is the rate that benchmarks/plain_loop.py, run
    in the same ABBA order as a third participant, achieved. The entry of PREDICTION_RATE
    also has the figures of each controller of VARIANTS under its name.
    """
    mode = 'smoke' if smoke else 'full'
    prefix = f'/bench_rate_{os.getpid()}'
    # The controller first, as probe_and_servers wants.
    names = ('controller', 'bare') + tuple(VARIANTS) + ('featured',)
    changes = {'controller': ({}, None), **VARIANTS, 'featured': (FEATURED_START, None)}

    def server(name):
        """Return the namespace, command line, node name and rate parameter of a server."""
        namespace = f'{prefix}/{name}'
        if name == 'bare':
            return (namespace, common.bare_node_command(
                'timer', namespace, rate=0.0, stamped=True), f'{namespace}/bare_timer', 'rate')
        return (namespace, common.controller_command(
            namespace, control_rate=0.0, stamped_command=True, **changes[name][0]),
            f'{namespace}/orientation_controller', 'control_rate')

    specs = {name: server(name) for name in names}
    latencies = {specs[name][0]: latency for name, (_, latency) in changes.items()}

    def feeder(probe, namespace):
        return Feeder(probe, namespace, pose_latency=latencies.get(namespace))

    commands = [(f'rate_{name}', namespace, command)
                for name, (namespace, command, _, _) in specs.items()]
    with common.probe_and_servers('rate_probe', commands, feeder, log_dir) as (
            probe, processes, feeders):
        servers = {name: _Server(probe, process, side, *specs[name][2:])
                   for name, process, side in zip(names, processes, feeders)}
        featured = servers.pop('featured')
        trajectory = (TRAJECTORY_POINTS[mode],
                      WARM_UP[mode] + BLOCK_TIME[mode] + TRAJECTORY_MARGIN)
        servers.update({name: _Server(
            probe, processes[-1], featured.feeder, featured.node_name, featured.parameter,
            values, trajectory if name == TRAJECTORY else None)
            for name, values in FEATURE_VARIANTS.items()})
        results = []
        for i, rate in enumerate(RATES):
            # The variants run beside the first controller, so that they alternate ABBA too.
            order = ('controller',) + tuple(VARIANTS) + tuple(FEATURE_VARIANTS) + ('bare',) if (
                rate == PREDICTION_RATE) else ('controller', 'bare')
            blocks = {name: [] for name in order}
            loop_ticks, loop_seconds = 0, 0.0
            if i % 2:
                order = order[::-1]
            for j in range((VARIANT_BLOCKS if rate == PREDICTION_RATE else BLOCKS)[mode]):
                for name in (order + ('loop',) if j % 2 == 0 else ('loop',) + order[::-1]):
                    if name == 'loop':
                        ticks, seconds = _plain_loop(rate, BLOCK_TIME[mode])
                        loop_ticks, loop_seconds = loop_ticks + ticks, loop_seconds + seconds
                    else:
                        blocks[name].append(_block(servers[name], rate, mode, processes))
            results.append({'setting': rate, 'loop': loop_ticks / loop_seconds, **{
                name: _summary(rate, b) for name, b in blocks.items()}})
        return results
