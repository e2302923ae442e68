"""
Soak test of the controller at 1 kHz (make soak): memory, CPU and missed periods.

    .venv/bin/python benchmarks/soak.py [--duration SECONDS] [--json PATH]

It starts mock_plant (rate 1000 Hz) and orientation_controller (control_rate 1000 Hz), both
with stamped_command, from the shipped YAML files, and a probe in this process
(common.Probe) that publishes a slowly rotating target (testing.TargetPublisher) and
records every command. The run lasts --duration seconds from the first command; how the
figures are taken is in benchmarks/README.md. It exits 0 unless a process crashed (ended
before the run did, or did not exit 0 on SIGINT), no command arrived, or the RSS of either
process grew by more than --max-growth-mib between the warm-up and the end.
"""

import argparse
import json
import math
import os
from pathlib import Path
import sys
import tempfile
import time

import common
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from orientation_controller.testing import TargetPublisher
from orientation_controller.testing.processes import Executables, stop
from orientation_controller.testing.spin import WAIT
import psutil
from rclpy.qos import QoSProfile, ReliabilityPolicy

MIB = 1024.0 * 1024.0
RATE = 1000.0
NODES = {'mock_plant': {'rate': RATE, 'stamped_command': True},
         'orientation_controller': {'control_rate': RATE, 'stamped_command': True,
                                    'gains': [3.0, 3.0, 3.0]}}
# The target turns at 0.2 rad/s about a tilted axis and is republished at the target
# publisher's 50 Hz, well inside the controller's 0.5 s pose_timeout: the controller always
# has work to do.
TARGET_ANGULAR_VELOCITY = (0.2 / math.sqrt(3.0),) * 3
# A step is late when its stamp is more than this many periods after the previous one.
LATE_STEP_PERIODS = 1.5


class CommandRecorder:
    """The probe's subscriptions: counts commands and gaps from their stamps, keeps diagnostics."""

    def __init__(self, probe, namespace):
        """Subscribe to cmd_vel and /diagnostics on the probe's node."""
        self.period_ns = round(1e9 / RATE)
        self.commands, self.late_steps, self.longest_gap_ns = 0, 0, 0
        self.first_stamp = self.last_stamp = None
        self.diagnostics = {}
        self._controller = f'{namespace}/orientation_controller'
        # Depth 1000: a second of commands may wait while the probe samples the processes.
        probe.node.create_subscription(
            TwistStamped, f'{namespace}/cmd_vel', self._on_command,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        probe.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)

    def _on_command(self, msg):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.commands += 1
        if self.last_stamp is None:
            self.first_stamp = stamp
        else:
            gap = stamp - self.last_stamp
            self.late_steps += gap > LATE_STEP_PERIODS * self.period_ns
            self.longest_gap_ns = max(self.longest_gap_ns, gap)
        self.last_stamp = stamp

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.hardware_id == self._controller:
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def expected_periods(self):
        """Return the number of control periods from the first to the last stamp."""
        if self.first_stamp is None:
            return 0
        return round((self.last_stamp - self.first_stamp) / self.period_ns) + 1

    def figures(self):
        """Return the command figures of the run."""
        expected = self.expected_periods()
        span = expected * self.period_ns * 1e-9
        return {'commands': self.commands, 'expected_periods': expected,
                'missed_periods': max(0, expected - self.commands),
                'late_steps': self.late_steps,
                'command_rate_hz': round(self.commands / span, 1) if span else 0.0,
                'longest_gap_ms': round(self.longest_gap_ns * 1e-6, 3),
                'diagnostics': self.diagnostics}


def warm_up_seconds(duration):
    """Return the warm-up of a run: a tenth of it, at least 5 s and at most 30 s."""
    return min(30.0, max(5.0, 0.1 * duration))


def sample(processes):
    """Return {name: (RSS bytes, CPU s of user and system)} of the processes still running."""
    figures = {}
    for name, process in processes.items():
        try:
            cpu = process.cpu_times()
            figures[name] = (process.memory_info().rss, cpu.user + cpu.system)
        except psutil.Error:
            continue
    return figures


def summarise(samples, warm_up_index):
    """Return {process name: RSS (MiB) and CPU (% of a core) figures} of [(t, sample)]."""
    summary = {}
    (_, first), (t_warm, warm), (t_end, end) = samples[0], samples[warm_up_index], samples[-1]
    for name in first:
        rss = [s[name][0] / MIB for _, s in samples if name in s]
        if name not in warm or name not in end:
            summary[name] = {'rss_samples': len(rss)}
            continue
        summary[name] = {
            'rss_start_mib': round(rss[0], 3), 'rss_warm_mib': round(warm[name][0] / MIB, 3),
            'rss_end_mib': round(rss[-1], 3), 'rss_max_mib': round(max(rss), 3),
            'rss_growth_mib': round((end[name][0] - warm[name][0]) / MIB, 3),
            'cpu_percent': round(100.0 * (end[name][1] - warm[name][1])
                                 / max(t_end - t_warm, 1e-9), 1)}
    return summary


def run_soak(probe, executables, duration, namespace, result, failures):
    """Start the nodes, run until duration s after the first command; fill result."""
    processes = {name: executables.start(name, '-r', f'__ns:={namespace}',
                                         *common.parameter_arguments(parameters))
                 for name, parameters in NODES.items()}
    result['logs'] = {name: str(process.log_path) for name, process in processes.items()}
    recorder = CommandRecorder(probe, namespace)
    target = TargetPublisher(namespace=namespace, context=probe.context)
    probe.executor.add_node(target)
    target.set_target((0.0, 0.0, 0.0, 1.0), TARGET_ANGULAR_VELOCITY, feed_forward=False)
    samples, warm_up_index = [], None
    try:
        if not probe.spin_until(lambda: recorder.commands > 0, WAIT, processes.values()):
            failures.append(f'no command within {WAIT:g} s')
            return
        watched = {name: psutil.Process(p.pid) for name, p in processes.items()}
        t0, warm_up = time.monotonic(), warm_up_seconds(duration)
        samples.append((0.0, sample(watched)))
        report_every = max(5.0, duration / 10.0)
        next_report = report_every
        print(f'soak: {duration:g} s at {RATE:g} Hz in {namespace} (ROS_DOMAIN_ID='
              f'{os.environ["ROS_DOMAIN_ID"]}), warm-up {warm_up:g} s', flush=True)
        while samples[-1][0] < duration:
            t = samples[-1][0]
            probe.spin_for(t0 + min(math.floor(t) + 1.0, duration) - time.monotonic(),
                           processes.values())
            samples.append((time.monotonic() - t0, sample(watched)))
            if warm_up_index is None and samples[-1][0] >= warm_up:
                warm_up_index = len(samples) - 1
            if samples[-1][0] >= next_report:
                next_report += report_every
                rss = ', '.join(f'{n} {v[0] / MIB:.1f} MiB' for n, v in samples[-1][1].items())
                figures = recorder.figures()
                print(f'  t = {samples[-1][0]:6.1f} s: RSS {rss}; {figures["commands"]} '
                      f'commands, {figures["missed_periods"]} missed periods', flush=True)
    except RuntimeError as error:
        failures.append(f'a process ended during the run: {error}')
    finally:
        try:
            stop(*processes.values(), returncode=None, wait=probe.spin_until)
        except AssertionError:
            failures.append('a process did not exit on SIGINT')
        result['exit_status'] = {name: p.returncode for name, p in processes.items()}
        failures.extend(f'{name} exited with {p.returncode}'
                        for name, p in processes.items() if p.returncode != 0)
        result.update(recorder.figures())
    if samples:
        result['processes'] = summarise(samples, warm_up_index or len(samples) - 1)
        result['rss_timeline_mib'] = [(round(t, 1), {n: round(v[0] / MIB, 3)
                                                     for n, v in s.items()})
                                      for t, s in samples]


def soak(duration, namespace, max_growth_mib, log_dir=None):
    """Run the soak; return (exit status, result dict)."""
    common.ros_environment()
    log_dir = Path(log_dir or tempfile.mkdtemp(prefix='orientation_controller_soak_'))
    log_dir.mkdir(parents=True, exist_ok=True)
    result = {'duration_s': duration, 'rate_hz': RATE, 'namespace': namespace,
              'ros_domain_id': os.environ['ROS_DOMAIN_ID'],
              'load_average_start': os.getloadavg()}
    failures = result['failures'] = []
    with common.Probe('soak_probe') as probe, Executables(
            dict(os.environ), log_dir) as executables:
        run_soak(probe, executables, duration, namespace, result, failures)
    result['load_average_end'] = os.getloadavg()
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
              f'{result["late_steps"]} late steps (over {LATE_STEP_PERIODS:g} periods after '
              f'the previous one), longest gap {result["longest_gap_ms"]:.1f} ms')
        diagnostics = result['diagnostics']
        if diagnostics:
            print(f'  last diagnostics: state {diagnostics.get("state")}, error angle '
                  f'{diagnostics.get("error_angle")} rad, commands_published '
                  f'{diagnostics.get("commands_published")}')
    print('  result: ' + ('; '.join(result['failures']) or 'ok'), flush=True)


def main(argv=None):
    """Run the soak; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n', 1)[0])
    parser.add_argument('--duration', type=float, default=600.0,
                        help='seconds from the first command (default 600)')
    parser.add_argument('--namespace', default='/soak')
    parser.add_argument('--max-growth-mib', type=float, default=5.0,
                        help='largest RSS growth after the warm-up (default 5 MiB)')
    parser.add_argument('--json', help='also write the figures to this file')
    parser.add_argument('--log-dir', help='where the processes log (default: a new temp dir)')
    args = parser.parse_args(argv)
    status, result = soak(args.duration, args.namespace, args.max_growth_mib, args.log_dir)
    print_report(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return status


if __name__ == '__main__':
    sys.exit(main())
