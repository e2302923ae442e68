"""
The closed-loop demo behind ``make demo``.

It starts ``mock_plant`` and ``orientation_controller`` as separate processes with the
shipped YAML files (plus a higher gain and plant rate on the command line, as ``ros2 run``
would take them), commands five phases, prints the error against the theory of eq. (22),
and plots it (``make demo`` writes build/demo.png). Three steps of desired_pose come first;
then one trajectory on desired_trajectory, and a look-at: the controller's pointing_axis is
set through its parameter service and desired_point passes the body on a line. It exits 0
only when every phase converged and both nodes exited 0 on SIGINT. matplotlib is imported
only to plot: no executable of the package needs it.
"""

import argparse
import math
import os
from pathlib import Path
import random
import sys
import tempfile
import time

from geometry_msgs.msg import PointStamped, PoseStamped, Transform, Vector3Stamped
from orientation_controller import so3
from orientation_controller.testing.processes import Executables, stop
from orientation_controller.testing.spin import release_context, spin_until, WAIT
from orientation_controller.testing.target import TargetPublisher
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

GAIN = 3.0
CONTROL_RATE = 100.0  # Hz, the shipped control_rate, given on the command line all the same
PLANT_RATE = 1000.0
CONVERGED = 1e-3
TARGET_RATE = 500.0
TRACKING_RATE = (0.0, 0.18, 0.24)
# s the trajectory's start (its receipt) and its points' commands may come late: 1 to 3 ms
# on an idle machine, 9 to 23 ms seen with a load average of 9 on two cores.
LOOP_DELAY = 0.03
# The look-at's bound on its lag |v| / (k r) = 0.05 rad: from pi the initial error is below
# 2e-3 rad after the settling time, and the point reaches the controller late by its
# staircase (2 ms) and its way there (1 ms), 5e-4 rad at 0.15 rad/s; the rest, 1e-2 rad, is
# room for a stall of the demo's point of about 70 ms.
LAG_MARGIN = 1.25


def vector_angle(u, v):
    """Return the angle between vectors u and v, atan2(|u x v|, u . v): acos loses it near 0."""
    cross = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    return math.atan2(math.hypot(*cross), sum(a * b for a, b in zip(u, v)))


def orientation_angle(p, q):
    """Return the angle of the rotation between unit quaternions p and q, in [0, pi]."""
    x, y, z, w = so3.quaternion_multiply(p, (-q[0], -q[1], -q[2], q[3]))
    return 2.0 * math.atan2(math.hypot(x, y, z), abs(w))


def rotated(angle, axis, q):
    """Return the quaternion of the world-frame rotation angle (rad) about axis, after q."""
    n = math.hypot(*axis)
    step = so3.quaternion_from_rotation_vector(*(angle * c / n for c in axis))
    return so3.unit_quaternion_from_floats(*so3.quaternion_multiply(step, q))


class Phase:
    """One step of the scenario: a target relative to where the body is, held for a while."""

    columns = ('error [rad]', 'theory [rad]')
    theory_label = 'alpha(0) exp(-k t)'

    def __init__(self, name, angle, axis, duration, angular_velocity=None):
        """Store the step: angle (rad) about axis, and the target's angular velocity."""
        self.name = name
        self.angle = angle
        self.axis = [c / math.hypot(*axis) for c in axis]
        self.duration = duration
        self.angular_velocity = angular_velocity
        self.times, self.angles = [], []

    @property
    def origin(self):
        """Return the time (s) the phase's records count from: its first sample."""
        return self.times[0]

    def target_from(self, q):
        """Return the target: this phase's rotation applied to the orientation q."""
        return rotated(self.angle, self.axis, q)

    def start(self, demo):
        """Step the target publisher's pose from the body's measured orientation."""
        demo.target.set_target(self.target_from(demo.actual), self.angular_velocity)

    def record_error(self, stamp, angle):
        """Record the error angle at stamp (s), from the step on."""
        # Errors computed before the new target reached the controller belong to the last
        # phase; the step shows as the first error above half its angle.
        if self.angles or angle >= 0.5 * self.angle:
            self.times.append(stamp)
            self.angles.append(angle)

    def record_pose(self, stamp, q, position):
        """Ignore the pose: a step is judged on ~/error."""

    def theory(self, t):
        """Return alpha(0) exp(-k t), eq. (22), for t seconds after the first sample."""
        return self.angles[0] * math.exp(-GAIN * t)

    @property
    def final_error(self):
        """Return the median error of the phase's last 0.5 s: one late sample is no verdict."""
        if not self.angles:
            return math.nan
        last = sorted(a for t, a in zip(self.times, self.angles) if t > self.times[-1] - 0.5)
        return last[len(last) // 2]

    @property
    def converged(self):
        """Whether the final error is below CONVERGED."""
        return self.final_error < CONVERGED

    def summary(self):
        """Return the verdict line of the phase."""
        verdict = 'converged' if self.converged else 'NOT converged'
        return (f'{self.name}: {verdict}, final error {self.final_error:.2e} rad '
                f'(median of the last 0.5 s; threshold {CONVERGED:g} rad)')

    def plot(self, ax):
        """Draw the error and the theory on ax."""
        if self.times:
            t = [s - self.origin for s in self.times]
            ax.semilogy(t, self.angles, label='measured |eps|')
            ax.semilogy(t, [self.theory(s) for s in t], 'k--', label=self.theory_label)
        ax.axhline(CONVERGED, color='tab:red', lw=0.8, label='converged')


class TrajectoryPhase(Phase):
    """
    One desired_trajectory of slerps between points, sent once; its last point is then held.

    Between points the feed-forward is the slerp's exact, constant rate w, so the error stays
    put; at a point the rate jumps by dw, and the command computed before the jump holds the
    old rate for up to a control period T: the error grows by at most |dw| T, then decays as
    exp(-k t) (eq. 22). Judged is the body's angle from the reference R_ref(t), from
    actual_pose at its stamps: the controller's ~/error also counts the turn since its pose
    was taken, |w| a for a pose of age a, which a loaded machine makes tens of ms. The start
    is the trajectory's receipt, which the demo takes for its publication, and the commands
    at the points reach the plant late: the bound allows LOOP_DELAY for both,
    max |dw| T + max |w| LOOP_DELAY. The phase passes when the angle stays below it while the
    points last, then ~/error converges and the body is at the last point.
    """

    theory_label = 'sum |dw_i| T exp(-k (t - t_i))'

    def __init__(self, name, turns, hold):
        """Store the turns (seconds, angle in rad, world axis), one per slerp; hold in s."""
        super().__init__(name, 0.0, (0.0, 0.0, 1.0), sum(turn[0] for turn in turns) + hold)
        self.turns = turns
        self.start_time = self.first_point = None
        self.pose_times, self.path_errors = [], []

    @property
    def origin(self):
        """Return the time (s) the trajectory was sent: its header.stamp 0 means then."""
        return self.start_time

    @property
    def point_times(self):
        """Return time_from_start (s) of each point, the first at 0."""
        times = [0.0]
        for seconds, _, _ in self.turns:
            times.append(times[-1] + seconds)
        return times

    @property
    def rates(self):
        """Return w (rad/s, world) of each slerp, angle axis / seconds, with rest around them."""
        rest = (0.0, 0.0, 0.0)
        return [rest] + [tuple(angle * c / math.hypot(*axis) / seconds for c in axis)
                         for seconds, angle, axis in self.turns] + [rest]

    @property
    def rate_jumps(self):
        """Return |dw| (rad/s) at each point, from rest and back to it."""
        rates = self.rates
        return [math.dist(a, b) for a, b in zip(rates, rates[1:])]

    @property
    def bound(self):
        """Return the bound on the angle while the points last: max |dw| T + max |w| delay."""
        return (max(self.rate_jumps) / CONTROL_RATE
                + max(math.hypot(*w) for w in self.rates) * LOOP_DELAY)

    def reference_at(self, t):
        """Return R_ref t s after the start: the first point until 0, the slerps, the last."""
        q = self.first_point
        for seconds, angle, axis in self.turns:
            if t <= 0.0:
                break
            q = rotated(angle * min(t / seconds, 1.0), axis, q)
            t -= seconds
        return q

    def trajectory_from(self, q):
        """Return the trajectory message whose first point is q, each next one a turn on."""
        msg = MultiDOFJointTrajectory()
        msg.header.frame_id = 'world'
        msg.joint_names = ['body']
        orientations = [q]
        for _, angle, axis in self.turns:
            orientations.append(rotated(angle, axis, orientations[-1]))
        for seconds, orientation in zip(self.point_times, orientations):
            transform = Transform()
            r = transform.rotation
            r.x, r.y, r.z, r.w = orientation
            msg.points.append(MultiDOFJointTrajectoryPoint(
                transforms=[transform], time_from_start=Duration(seconds=seconds).to_msg()))
        return msg

    def start(self, demo):
        """Stop the target publisher and send the trajectory, from the measured orientation."""
        demo.target.stop()
        self.first_point = demo.actual
        self.start_time = demo.node.get_clock().now().nanoseconds * 1e-9
        demo.trajectory_publisher.publish(self.trajectory_from(self.first_point))

    def record_error(self, stamp, angle):
        """Record the error angle at stamp (s), from the trajectory's start on."""
        if stamp >= self.start_time:
            self.times.append(stamp)
            self.angles.append(angle)

    def record_pose(self, stamp, q, position):
        """Record the body's angle from R_ref at stamp (s)."""
        if self.first_point is not None:
            self.pose_times.append(stamp)
            self.path_errors.append(orientation_angle(q, self.reference_at(stamp - self.origin)))

    def theory(self, t):
        """Return the kicks' decay: the sum of |dw| T exp(-k (t - t_i)) over passed points."""
        return sum(jump / CONTROL_RATE * math.exp(-GAIN * (t - t_point))
                   for jump, t_point in zip(self.rate_jumps, self.point_times) if t >= t_point)

    def largest_while_following(self, times, angles):
        """Return the largest of angles at times (s) from the start to the last point."""
        end = self.origin + self.point_times[-1]
        return max((a for t, a in zip(times, angles) if t <= end), default=math.nan)

    @property
    def tracking_error(self):
        """Return the largest angle from R_ref while the points last."""
        return self.largest_while_following(self.pose_times, self.path_errors)

    @property
    def offset(self):
        """Return the body's last angle from R_ref: from the last point, once there."""
        return self.path_errors[-1] if self.path_errors else math.nan

    @property
    def converged(self):
        """Whether the angle stayed below the bound, then converged, with the body at the end."""
        return (self.tracking_error < self.bound and self.final_error < CONVERGED
                and self.offset < CONVERGED)

    def summary(self):
        """Return the verdict lines of the phase."""
        largest_error = self.largest_while_following(self.times, self.angles)
        return (f'{self.name}: largest angle from R_ref while the points last '
                f'{self.tracking_error:.2e} rad (bound max |dw| T + max |w| {LOOP_DELAY:g} s = '
                f'{self.bound:.2e} rad; largest ~/error {largest_error:.2e} rad); body '
                f'{self.offset:.2e} rad from the last point\n' + super().summary())

    def plot(self, ax):
        """Draw ~/error, the kicks' decay, the angle from R_ref and the bound; the points."""
        super().plot(ax)
        if self.pose_times:
            ax.semilogy([s - self.origin for s in self.pose_times], self.path_errors,
                        color='tab:green', lw=0.8, label='angle(R, R_ref), actual_pose')
        ax.axhline(self.bound, color='tab:orange', lw=0.8, label='tracking bound')
        for t_point in self.point_times:
            ax.axvline(t_point, color='0.6', lw=0.6, ls=':')
        ax.legend(loc='upper right', fontsize='small')


class LookAtPhase(Phase):
    """
    Aim the body axis b at desired_point, moving on a line past the body, without feed-forward.

    With eps the angle between b_w = R b and the direction d to the point, the law w = K eps
    turns b_w at k eps while d turns at |w_d| = |p x v| / |p|^2 for the point p (relative
    to the body) moving at v: d eps/dt = |w_d| - k eps, so once the initial error has decayed
    the angle lags the point by |w_d| / k, at most |v| / (k r) for the line's distance r.
    """

    columns = ('angle [rad]', 'theory [rad]')
    theory_label = 'alpha(0) exp(-k t) + |w_d| / k'

    def __init__(self, name, axis, start_point, velocity, duration, settle):
        """Store b (body frame), the point's line (m, m/s, world) and the settling time (s)."""
        super().__init__(name, 0.0, axis, duration)
        self.start_point, self.velocity, self.settle = start_point, velocity, settle
        self.start_time = None
        self.refusal = ''

    @property
    def origin(self):
        """Return the time (s) the point started moving."""
        return self.start_time

    def point_at(self, t):
        """Return the point's position t s after the phase started."""
        return tuple(p + v * t for p, v in zip(self.start_point, self.velocity))

    def rate_at(self, t):
        """Return |w_d| = |p x v| / |p|^2 (rad/s) of the direction to the point at t s."""
        p, v = self.point_at(t), self.velocity
        cross = (p[1] * v[2] - p[2] * v[1], p[2] * v[0] - p[0] * v[2], p[0] * v[1] - p[1] * v[0])
        return math.hypot(*cross) / math.hypot(*p) ** 2

    @property
    def bound(self):
        """Return LAG_MARGIN |v| / (k r), r the line's distance from mock_plant's origin."""
        p, v = self.start_point, self.velocity
        speed = math.hypot(*v)
        along = sum(a * b for a, b in zip(p, v)) / speed
        distance = math.sqrt(max(sum(a * a for a in p) - along * along, 0.0))
        return LAG_MARGIN * speed / (GAIN * distance)

    def start(self, demo):
        """Set the controller's pointing_axis, then publish the moving point from the demo."""
        self.refusal = demo.set_controller_parameters(pointing_axis=list(self.axis))
        if self.refusal:
            print(f'pointing_axis refused: {self.refusal}')
            return
        self.start_time = demo.node.get_clock().now().nanoseconds * 1e-9
        demo.start_moving_point(self)

    def record_error(self, stamp, angle):
        """Ignore ~/error: the angle is measured from actual_pose."""

    def record_pose(self, stamp, q, position):
        """Record the angle between b_w and the direction to the point at stamp (s)."""
        if self.start_time is None or stamp < self.start_time:
            return
        p = self.point_at(stamp - self.start_time)
        self.times.append(stamp)
        self.angles.append(vector_angle(so3.rotate(q, self.axis),
                                        [a - b for a, b in zip(p, position)]))

    def theory(self, t):
        """Return alpha(0) exp(-k t) + |w_d(t)| / k: the initial error's decay and the lag."""
        return self.angles[0] * math.exp(-GAIN * t) + self.rate_at(t) / GAIN

    @property
    def final_error(self):
        """Return the largest angle after the settling time."""
        return max((a for t, a in zip(self.times, self.angles)
                    if t >= self.origin + self.settle), default=math.nan)

    @property
    def converged(self):
        """Whether the angle stayed below the bound after the settling time."""
        return self.final_error < self.bound

    def summary(self):
        """Return the verdict line of the phase."""
        verdict = 'converged' if self.converged else 'NOT converged'
        return (f'{self.name}: {verdict}, largest angle after {self.settle:g} s '
                f'{self.final_error:.2e} rad (lag |v| / (k r) = {self.bound / LAG_MARGIN:.2e} '
                f'rad, bound {LAG_MARGIN:g} times that){self.refusal and ": " + self.refusal}')

    def plot(self, ax):
        """Draw the pointing angle, the lag and the bound on ax."""
        if self.times:
            t = [s - self.origin for s in self.times]
            ax.semilogy(t, self.angles, label='measured angle(R b, d)')
            ax.semilogy(t, [self.theory(s) for s in t], 'k--', label=self.theory_label)
        ax.axhline(self.bound, color='tab:orange', lw=0.8, label='lag bound')
        ax.axvline(self.settle, color='0.6', lw=0.6, ls=':')
        ax.legend(loc='upper right', fontsize='small')


PHASES = (
    Phase('90 deg step', math.radians(90.0), (1.0, -2.0, 0.5), 3.0),
    Phase('179 deg step', math.radians(179.0), (0.0, 0.6, 0.8), 3.5),
    Phase('rotating target, feed-forward', math.radians(45.0), (1.0, 0.0, 0.0), 4.0,
          TRACKING_RATE),
    TrajectoryPhase('trajectory, 3 slerps', (
        (1.2, math.radians(90.0), (0.0, 0.0, 1.0)),
        (1.2, math.radians(90.0), (1.0, 0.0, 0.0)),
        (1.2, math.radians(60.0), (0.0, -1.0, 0.0))), hold=1.7),
    LookAtPhase('look-at, point passing at 2 m', (1.0, 0.0, 0.0), (2.0, -0.8, 0.0),
                (0.0, 0.3, 0.0), duration=4.5, settle=2.5),
)


class Demo:
    """The demo's own nodes: the target publishers, and a recorder of ~/error and actual_pose."""

    def __init__(self):
        """Create the nodes on a private context."""
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('demo', context=self.context)
        self.target = TargetPublisher(rate=TARGET_RATE, context=self.context)
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.trajectory_publisher = self.node.create_publisher(
            MultiDOFJointTrajectory, 'desired_trajectory', reliable)
        self.point_publisher = self.node.create_publisher(PointStamped, 'desired_point', reliable)
        self.parameter_client = self.node.create_client(
            SetParameters, 'orientation_controller/set_parameters')
        self.error_subscription = self.node.create_subscription(
            Vector3Stamped, 'orientation_controller/error', self.on_error, 100)
        self.node.create_subscription(PoseStamped, 'actual_pose', self.on_pose, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.target)
        self.actual = None
        self.phase = self.moving_point = self.point_timer = None

    def on_error(self, msg):
        """Hand the error angle to the current phase."""
        if self.phase is not None:
            self.phase.record_error(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                                    math.hypot(msg.vector.x, msg.vector.y, msg.vector.z))

    def on_pose(self, msg):
        """Keep the latest measured orientation, and hand the pose to the current phase."""
        o, p = msg.pose.orientation, msg.pose.position
        self.actual = (o.x, o.y, o.z, o.w)
        if self.phase is not None:
            self.phase.record_pose(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                                   self.actual, (p.x, p.y, p.z))

    def start_moving_point(self, phase):
        """Publish phase.point_at at TARGET_RATE from now until the phase ends."""
        # A timer of its own, so that the phases before do not pay for its callbacks.
        self.moving_point = phase
        self.point_timer = self.node.create_timer(1.0 / TARGET_RATE, self.publish_point)

    def publish_point(self):
        """Publish the moving point of the look-at phase."""
        phase = self.moving_point
        now = self.node.get_clock().now()
        msg = PointStamped()
        msg.header.stamp = now.to_msg()
        msg.header.frame_id = 'world'
        msg.point.x, msg.point.y, msg.point.z = phase.point_at(
            now.nanoseconds * 1e-9 - phase.start_time)
        self.point_publisher.publish(msg)

    def set_controller_parameters(self, **values):
        """Set the controller's parameters as ros2 param set does; return '' or the refusal."""
        client = self.parameter_client
        if not self.spin_until(client.service_is_ready, WAIT):
            return 'no parameter service'
        future = client.call_async(SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        if not self.spin_until(future.done, WAIT):
            return 'no answer from the parameter service'
        return '; '.join(r.reason for r in future.result().results if not r.successful)

    def spin_until(self, condition, timeout):
        """Spin the nodes until condition() holds or timeout s pass; return condition()."""
        return spin_until([self.executor], condition, timeout)

    def run_phase(self, phase):
        """Start the phase, then print its error against the theory as it goes."""
        self.phase = phase
        phase.start(self)
        print(f'\n{phase.name}: k = {GAIN:g} 1/s')
        print(f'{"t [s]":>7} {phase.columns[0]:>12} {phase.columns[1]:>13}')
        printed = 0.0
        end = time.monotonic() + phase.duration
        while time.monotonic() < end:
            self.spin_until(lambda: False, min(0.05, end - time.monotonic()))
            if phase.times and phase.times[-1] - phase.origin >= printed:
                t = phase.times[-1] - phase.origin
                print(f'{t:7.2f} {phase.angles[-1]:12.3e} {phase.theory(t):13.3e}')
                printed += 0.5
        if self.point_timer is not None:
            self.node.destroy_timer(self.point_timer)
            self.point_timer = self.moving_point = None
        print(phase.summary())

    def close(self):
        """Destroy the nodes and shut the context down."""
        self.executor.shutdown()
        self.target.destroy_node()
        self.node.destroy_node()
        release_context(self.context)


def plot(phases, path):
    """Plot each phase's error on a log scale, with the theory overlaid, to path."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    columns = 3
    rows = -(-len(phases) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.6 * rows), sharey=True,
                             squeeze=False)
    for ax, phase in zip(axes.flat, phases):
        phase.plot(ax)
        ax.set_title(phase.name)
        ax.set_xlabel('t [s]')
        ax.grid(True, which='both', alpha=0.3)
    for ax in axes.flat[len(phases):]:
        ax.set_axis_off()
    for ax in axes[:, 0]:
        ax.set_ylabel('error angle [rad]')
    axes[0, 0].legend(loc='lower left')
    fig.suptitle(f'orientation_controller closing the loop around mock_plant, K = {GAIN:g} I')
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run(log_dir):
    """Run the nodes and the phases; return the names of what failed (phases, exits)."""
    with Executables(dict(os.environ), log_dir) as executables:
        processes = [executables.start('mock_plant', '-p', f'rate:={PLANT_RATE}'),
                     executables.start('orientation_controller',
                                       '-p', f'gains:=[{GAIN}, {GAIN}, {GAIN}]',
                                       '-p', f'control_rate:={CONTROL_RATE}')]
        demo = Demo()
        try:
            # The first phase needs the pose, the target's reader and the error's writer all
            # matched: until then DDS drops what is sent, and the phase would record nothing.
            # The trajectory is sent once, so its reader must be matched too.
            if not demo.spin_until(lambda: demo.actual is not None and (
                    demo.target.pose_publisher.get_subscription_count() > 0) and (
                    demo.trajectory_publisher.get_subscription_count() > 0) and (
                    demo.error_subscription.get_publisher_count() > 0), 30.0):
                return ['the nodes did not connect within 30 s']
            print(f'mock_plant and orientation_controller are up (ROS_DOMAIN_ID='
                  f'{os.environ["ROS_DOMAIN_ID"]})')
            for phase in PHASES:
                demo.run_phase(phase)
        finally:
            demo.close()
            try:
                stop(*processes)
                failed = []
            except AssertionError as error:
                print(f'a node did not exit 0 on SIGINT: {error}')
                failed = ['exit on SIGINT']
    return [phase.name for phase in PHASES if not phase.converged] + failed


def main(argv=None):
    """Run the demo; return 0 when every phase converged and both nodes exited cleanly."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--plot', type=Path, default=Path('demo.png'),
                        help='where to write the plot (default: demo.png)')
    args = parser.parse_args(argv)
    # Like the tests, keep to this machine and to a domain of its own.
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
    try:
        with tempfile.TemporaryDirectory(prefix='orientation_controller_demo_') as log_dir:
            failed = run(log_dir)
    except FileNotFoundError as error:
        print(error)
        return 1
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    plot(PHASES, args.plot)
    print(f'\nplot written to {args.plot}')
    if failed:
        print('FAILED: ' + ', '.join(failed))
        return 1
    print('every phase converged')
    return 0


if __name__ == '__main__':
    sys.exit(main())
