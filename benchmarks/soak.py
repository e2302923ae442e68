"""
Soak test of the controller at 1 kHz (``make soak``): memory, CPU and missed periods.

    .venv/bin/python benchmarks/soak.py [--duration SECONDS] [--json PATH]

It starts ``mock_plant`` (``rate:=1000.0``) and ``orientation_controller``
(``control_rate:=1000.0``), both with ``stamped_command:=true``, from the shipped YAML files,
and runs a monitor node in this process (its own rclpy Context, SingleThreadedExecutor) that
publishes a slowly rotating target and records every command. The run lasts --duration
seconds from the first command. It reports:

- RSS (VmRSS of /proc/<pid>/status) of both processes at the first command, after the
  warm-up, at the end, and the largest sample (sampled once a second);
- CPU of both processes (utime + stime of /proc/<pid>/stat) after the warm-up, in per cent
  of one core;
- missed periods: each command carries the time of its control step (TwistStamped). Over
  the span from the first to the last stamp, (span / period + 1) steps were due; missed
  periods = due steps - commands received. A missed period is a step that did not run (a
  timer callback late by more than a period: rcl skips the calls it missed) or a command
  lost on the way (cmd_vel is reliable, so only a monitor too slow for the writer's depth
  of 10 loses one). Also reported: late steps (consecutive stamps more than 1.5 periods
  apart) and the longest gap.

It exits 0 unless a process crashed (ended before the run did, or did not exit 0 on
SIGINT), no command arrived, or the RSS of either process grew by more than
--max-growth-mib between the warm-up and the end.

    .venv/bin/python benchmarks/soak.py pose-publisher --rate 5000 --namespace /load ...

publishes actual_pose at a high rate for the load test (test/test_load.py): a rotation
about z whose angle encodes the send time, theta = theta0 + omega (t - t0).
"""

import argparse
import array
import json
import math
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from orientation_controller.installation import config_path, executable_path
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

ROOT = Path(__file__).resolve().parents[1]
ROS_DOMAIN_ID_RANGE = (1, 101)
MIB = 1024.0 * 1024.0

RATE = 1000.0
GAINS = '[3.0,3.0,3.0]'
# The target turns at 0.2 rad/s about a tilted axis and is republished at 50 Hz, well
# inside the controller's 0.5 s pose_timeout, so the controller always has work to do.
TARGET_RATE = 50.0
TARGET_AXIS = (1.0 / math.sqrt(3.0),) * 3
TARGET_SPEED = 0.2
# Discovery and start-up take about a second here; the deadline leaves room for a busy
# machine.
START_DEADLINE = 30.0
STOP_DEADLINE = 10.0


def ros_environment():
    """
    Give this process and its children their own ROS graph, unless the caller chose one.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random ROS_DOMAIN_ID in 1..101 are set
    when not set already (a test run sets its own). Return the environment.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault(
        'ROS_DOMAIN_ID', str(random.SystemRandom().randint(*ROS_DOMAIN_ID_RANGE)))
    return dict(os.environ)


def rss_bytes(pid):
    """Return the resident set size of the process pid (VmRSS), in bytes."""
    with open(f'/proc/{pid}/status') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f'no VmRSS for process {pid}')


def cpu_seconds(pid):
    """Return the CPU time (user + system) the process pid has used, in seconds."""
    with open(f'/proc/{pid}/stat') as stat:
        # The command name in parentheses may hold spaces; the fields after it do not.
        fields = stat.read().rsplit(')', 1)[1].split()
    utime, stime = int(fields[11]), int(fields[12])
    return (utime + stime) / os.sysconf('SC_CLK_TCK')


def start_node(executable, namespace, overrides, env, log):
    """Start an installed executable with its shipped YAML file and -p overrides."""
    config = config_path('mock_plant.yaml' if executable == 'mock_plant'
                         else 'orientation_controller.yaml')
    args = [str(executable_path(executable)), '--ros-args', '--params-file', str(config),
            '-r', f'__ns:={namespace}']
    for override in overrides:
        args += ['-p', override]
    return subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT)


def theta_at(t_ns, theta0, omega, t0_ns):
    """Return the angle about z that the pose publisher sends at t_ns (system clock)."""
    return theta0 + omega * (t_ns - t0_ns) * 1e-9


def publish_poses(namespace, rate, duration, theta0, omega, t0_ns, record=None):
    """
    Publish actual_pose (best effort) at rate Hz for duration s, or until SIGINT or SIGTERM.

    The orientation is a rotation about z by theta_at(send time), so a receiver can tell
    when the pose it used was sent. Poses are sent in small bursts between 0.5 ms sleeps;
    after a stall the missed ones are dropped, not sent late. With record, a file path, the
    send times (int64 ns, system clock) are written there at the end. Return the number
    sent.
    """
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda signum, frame: stop.append(signum))
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('pose_publisher', namespace=namespace, context=context,
                             start_parameter_services=False)
    publisher = node.create_publisher(PoseStamped, 'actual_pose', QoSProfile(
        depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT))
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    orientation = msg.pose.orientation
    period_ns = int(1e9 / rate)
    # At most 10 ms of poses in one burst: a longer stall is not made up for.
    max_burst = max(1, int(rate * 0.01))
    start = time.monotonic_ns()
    end = start + int(duration * 1e9)
    sent = published = 0
    times = array.array('q')
    try:
        while not stop:
            now = time.monotonic_ns()
            if now >= end:
                break
            due = (now - start) // period_ns + 1
            burst = min(due - sent, max_burst)
            for _ in range(burst):
                t = time.time_ns()
                half = 0.5 * theta_at(t, theta0, omega, t0_ns)
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
                orientation.z, orientation.w = math.sin(half), math.cos(half)
                publisher.publish(msg)
                times.append(t)
            published += burst
            sent = due
            time.sleep(0.0005)
        elapsed = (time.monotonic_ns() - start) * 1e-9
        if record is not None:
            with open(record, 'wb') as out:
                times.tofile(out)
        print(f'published {published} poses in {elapsed:.3f} s', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return published


class Monitor:
    """The soak's own node: publishes the target, records command stamps and diagnostics."""

    def __init__(self, namespace, rate):
        """Create the node in a Context of its own."""
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('soak_monitor', namespace=namespace,
                                      context=self.context, start_parameter_services=False)
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self._target_pub = self.node.create_publisher(PoseStamped, 'desired_pose', reliable)
        self._target_t0 = None
        self._next_target = 0.0
        self.period_ns = int(round(1e9 / rate))
        self.commands = 0
        self.first_stamp = self.last_stamp = None
        self.late_steps = 0
        self.longest_gap_ns = 0
        self.diagnostics = {}
        self._controller = namespace.rstrip('/') + '/orientation_controller'
        # Depth 1000: a second of commands may wait while the monitor is busy sampling.
        self.node.create_subscription(
            TwistStamped, 'cmd_vel', self._on_command,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_command(self, msg):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.commands += 1
        if self.last_stamp is None:
            self.first_stamp = stamp
        else:
            gap = stamp - self.last_stamp
            if 2 * gap > 3 * self.period_ns:
                self.late_steps += 1
            self.longest_gap_ns = max(self.longest_gap_ns, gap)
        self.last_stamp = stamp

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.hardware_id == self._controller:
                self.diagnostics = {kv.key: kv.value for kv in status.values}
                self.diagnostics['level'] = int.from_bytes(status.level, 'little')
                self.diagnostics['message'] = status.message

    def _publish_target(self):
        now = time.monotonic()
        if now < self._next_target:
            return
        self._next_target = now + 1.0 / TARGET_RATE
        if self._target_t0 is None:
            self._target_t0 = now
        half = 0.5 * TARGET_SPEED * (now - self._target_t0)
        msg = PoseStamped()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = 'world'
        o = msg.pose.orientation
        o.x, o.y, o.z = (math.sin(half) * c for c in TARGET_AXIS)
        o.w = math.cos(half)
        self._target_pub.publish(msg)

    def spin_until(self, condition, deadline):
        """Spin, publishing the target, until condition() or time.monotonic() >= deadline."""
        while not condition() and time.monotonic() < deadline:
            self._publish_target()
            self.executor.spin_once(timeout_sec=0.002)
        return condition()

    def expected_periods(self):
        """Return the number of control periods between the first and the last stamp."""
        if self.first_stamp is None:
            return 0
        return round((self.last_stamp - self.first_stamp) / self.period_ns) + 1

    def missed_periods(self):
        """Return the due control steps for which no command arrived."""
        return max(0, self.expected_periods() - self.commands)

    def close(self):
        """Destroy the node and shut its context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def warm_up_seconds(duration):
    """Return the warm-up of a run: a tenth of it, at least 5 s and at most 30 s."""
    return min(30.0, max(5.0, 0.1 * duration))


class Sampler:
    """RSS and CPU samples of the processes by name, once a second."""

    def __init__(self, processes):
        """Take the first sample now."""
        self.processes = processes
        self.samples = []
        self.take(0.0)

    def take(self, t):
        """Record (t, {name: (rss bytes, cpu seconds)}) of the processes still running."""
        sample = {}
        for name, process in self.processes.items():
            try:
                sample[name] = (rss_bytes(process.pid), cpu_seconds(process.pid))
            except (OSError, RuntimeError):
                continue
        self.samples.append((t, sample))
        return sample


def _mib(value):
    return round(value / MIB, 3)


def summarise(sampler, warm_up_index, processes):
    """Return {process name: RSS and CPU figures} from the samples."""
    summary = {}
    t_warm, warm = sampler.samples[warm_up_index]
    t_end, end = sampler.samples[-1]
    _, first = sampler.samples[0]
    for name in processes:
        rss = [s[name][0] for _, s in sampler.samples if name in s]
        if name not in warm or name not in end or name not in first:
            summary[name] = {'rss_samples': len(rss)}
            continue
        cpu = (end[name][1] - warm[name][1]) / max(t_end - t_warm, 1e-9)
        summary[name] = {
            'rss_start_mib': _mib(first[name][0]),
            'rss_warm_mib': _mib(warm[name][0]),
            'rss_end_mib': _mib(end[name][0]),
            'rss_max_mib': _mib(max(rss)),
            'rss_growth_mib': _mib(end[name][0] - warm[name][0]),
            'cpu_percent': round(100.0 * cpu, 1),
        }
    return summary


def soak(duration, namespace, max_growth_mib, log_dir=None):
    """Run the soak; return (exit status, result dict)."""
    env = ros_environment()
    logs = {}
    processes = {}
    result = {'duration_s': duration, 'rate_hz': RATE, 'namespace': namespace,
              'ros_domain_id': env['ROS_DOMAIN_ID'], 'load_average_start': os.getloadavg()}
    failures = []
    monitor = None
    try:
        for name, overrides in (
                ('mock_plant', ['rate:=1000.0', 'stamped_command:=true']),
                ('orientation_controller', ['control_rate:=1000.0', 'stamped_command:=true',
                                            f'gains:={GAINS}'])):
            path = Path(log_dir or '/tmp') / f'soak-{os.getpid()}-{name}.log'
            logs[name] = path.open('w')
            processes[name] = start_node(name, namespace, overrides, env, logs[name])
        monitor = Monitor(namespace, RATE)
        if not monitor.spin_until(lambda: monitor.commands > 0,
                                  time.monotonic() + START_DEADLINE):
            failures.append(f'no command within {START_DEADLINE:g} s')
            return 1, result
        t0 = time.monotonic()
        sampler = Sampler(processes)
        warm_up = warm_up_seconds(duration)
        warm_up_index = None
        report_every = max(5.0, duration / 10.0)
        next_report = report_every
        print(f'soak: {duration:g} s at {RATE:g} Hz in {namespace} '
              f'(ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}), warm-up {warm_up:g} s', flush=True)
        while True:
            t = time.monotonic() - t0
            crashed = [name for name, p in processes.items() if p.poll() is not None]
            if crashed:
                failures.append(f'{", ".join(crashed)} ended during the run')
                break
            if t >= duration:
                sampler.take(t)
                break
            monitor.spin_until(lambda: False, t0 + min(math.floor(t) + 1.0, duration))
            t = time.monotonic() - t0
            sample = sampler.take(t)
            if warm_up_index is None and t >= warm_up:
                warm_up_index = len(sampler.samples) - 1
            if t >= next_report:
                next_report += report_every
                rss = ', '.join(f'{n} {_mib(v[0]):.1f} MiB' for n, v in sample.items())
                print(f'  t = {t:6.1f} s: RSS {rss}; {monitor.commands} commands, '
                      f'{monitor.missed_periods()} missed periods', flush=True)
        if warm_up_index is None:
            warm_up_index = len(sampler.samples) - 1
        result['processes'] = summarise(sampler, warm_up_index, processes)
        result['rss_timeline_mib'] = [
            (round(t, 1), {n: _mib(v[0]) for n, v in s.items()}) for t, s in sampler.samples]
    finally:
        for name, process in processes.items():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for name, process in processes.items():
            try:
                process.wait(timeout=STOP_DEADLINE)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
                failures.append(f'{name} did not exit on SIGINT')
            result.setdefault('exit_status', {})[name] = process.returncode
            if process.returncode != 0:
                failures.append(f'{name} exited with {process.returncode}')
        for log in logs.values():
            log.close()
        if monitor is not None:
            result['commands'] = monitor.commands
            result['expected_periods'] = monitor.expected_periods()
            result['missed_periods'] = monitor.missed_periods()
            result['late_steps'] = monitor.late_steps
            span = monitor.expected_periods() * monitor.period_ns * 1e-9
            result['command_rate_hz'] = round(monitor.commands / span, 1) if span else 0.0
            result['longest_gap_ms'] = round(monitor.longest_gap_ns * 1e-6, 3)
            result['diagnostics'] = monitor.diagnostics
            monitor.close()
        result['load_average_end'] = os.getloadavg()
        result['logs'] = {name: str(log.name) for name, log in logs.items()}
        result['failures'] = failures
    for name, figures in result.get('processes', {}).items():
        growth = figures.get('rss_growth_mib')
        if growth is None:
            failures.append(f'no RSS of {name} after the warm-up')
        elif growth > max_growth_mib:
            failures.append(f'RSS of {name} grew by {growth:.3f} MiB after the warm-up '
                            f'(bound {max_growth_mib:g} MiB)')
    return (1 if failures else 0), result


def print_report(result):
    """Print the figures of a soak run."""
    print(f'soak of {result["duration_s"]:g} s at {result["rate_hz"]:g} Hz '
          f'(load average {result["load_average_start"][0]:.2f} at the start, '
          f'{result["load_average_end"][0]:.2f} at the end)')
    for name, f in result.get('processes', {}).items():
        if 'rss_growth_mib' not in f:
            print(f'  {name}: only {f["rss_samples"]} RSS samples')
            continue
        print(f'  {name}: RSS {f["rss_start_mib"]:.1f} MiB at the start, '
              f'{f["rss_warm_mib"]:.1f} after the warm-up, {f["rss_end_mib"]:.1f} at the end, '
              f'max {f["rss_max_mib"]:.1f}; growth after the warm-up '
              f'{f["rss_growth_mib"]:+.3f} MiB; CPU {f["cpu_percent"]:.1f} % of a core')
    if 'commands' in result:
        expected = result['expected_periods']
        share = result['missed_periods'] / expected if expected else math.nan
        print(f'  commands: {result["commands"]} received over {expected} periods '
              f'({result["command_rate_hz"]:.1f} Hz); '
              f'missed periods {result["missed_periods"]} ({100.0 * share:.2f} %); '
              f'{result["late_steps"]} late steps (over 1.5 periods after the previous '
              f'one), longest gap {result["longest_gap_ms"]:.1f} ms')
        diagnostics = result.get('diagnostics', {})
        if diagnostics:
            print(f'  last diagnostics: state {diagnostics.get("state")}, error angle '
                  f'{diagnostics.get("error_angle")} rad, commands_published '
                  f'{diagnostics.get("commands_published")}')
    print('  result: ' + ('; '.join(result['failures']) or 'ok'), flush=True)


def main(argv=None):
    """Run the soak, or the pose publisher of the load test; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=600.0,
                        help='seconds from the first command (default 600)')
    parser.add_argument('--namespace', default='/soak')
    parser.add_argument('--max-growth-mib', type=float, default=5.0,
                        help='largest RSS growth after the warm-up (default 5 MiB)')
    parser.add_argument('--json', help='also write the figures to this file')
    parser.add_argument('--log-dir', help='where the processes log (default /tmp)')
    commands = parser.add_subparsers(dest='command')
    poses = commands.add_parser('pose-publisher', help='publish actual_pose for the load test')
    poses.add_argument('--namespace', default='/load')
    poses.add_argument('--rate', type=float, default=5000.0)
    poses.add_argument('--duration', type=float, default=60.0)
    poses.add_argument('--theta0', type=float, default=0.0)
    poses.add_argument('--omega', type=float, default=0.1)
    poses.add_argument('--t0-ns', type=int, default=None)
    poses.add_argument('--record', help='write the send times (int64 ns) to this file')
    args = parser.parse_args(argv)
    if args.command == 'pose-publisher':
        ros_environment()
        t0_ns = time.time_ns() if args.t0_ns is None else args.t0_ns
        publish_poses(args.namespace, args.rate, args.duration, args.theta0, args.omega, t0_ns,
                      args.record)
        return 0
    status, result = soak(args.duration, args.namespace, args.max_growth_mib, args.log_dir)
    print_report(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return status


if __name__ == '__main__':
    sys.exit(main())
