"""
Run the benchmarks and write benchmarks/results.md (the entry point of make bench).

    .venv/bin/python benchmarks/run.py                      # the full run, a few minutes
    .venv/bin/python benchmarks/run.py --smoke --output x.md  # seconds, figures meaningless

Four sections: the kernel (so3.log and a control step against scipy, in this process), the
latency of the event-driven controller against a bare relay, the achieved rate, period
jitter and CPU of the controller in timer mode against a bare timer node, and the growth of
the controller's resident set at 1 kHz; and the wall-clock cost of a simulated second of the
lockstep harness. Every ratio is of two figures measured in the same
run, interleaved, because the machine is shared and absolute figures drift with its load.
"""

import argparse
import datetime
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import common
import kernel
import latency
import lockstep
import memory
import numpy as np
import rate_cpu

DEFAULT_OUTPUT = common.BENCHMARKS / 'results.md'

# The targets of issue 12 (issue 6's kernel and memory targets stay). The bare nodes are
# spun by rclpy's default executor, the floor that the controller is to get below.
STEP_OVER_SCIPY = 0.25
LATENCY_P50_RATIO = 0.9
LATENCY_P99_RATIO = 1.0
CPU_PER_COMMAND_RATIO = 0.5
CPU_PER_COMMAND_AT = 1000.0
CPU_AT_2KHZ = 0.5
ACHIEVED_OF_PLAIN_LOOP = 0.995
ACHIEVED_FRACTION = 0.995
ACHIEVED_AT = 1000.0
MEMORY_GROWTH = 1024 * 1024
# Lockstep must run faster than real time at the default rates (issue 11).
LOCKSTEP_WALL_PER_SIMULATED = 1.0

# Resamples of the bootstrap interval of a latency ratio: enough for the 2.5 % and 97.5 %
# points to two digits, in well under a second.
BOOTSTRAP_RESAMPLES = 1000

# A section that was asked to stop has this long to stop its servers (each has
# common.STOP_TIMEOUT) before it is killed.
SECTION_STOP_TIMEOUT = 15.0


class Table:
    """A titled Markdown table: a header row and rows of cells."""

    def __init__(self, title, *columns):
        """Start the table with its column names and no rows."""
        self.title, self.columns, self.rows = title, columns, []

    def add(self, *cells):
        """Add a row of cells, one per column."""
        self.rows.append(cells)

    def markdown(self):
        """Return the title and the table as Markdown."""
        lines = [f'### {self.title}', '', f'| {" | ".join(self.columns)} |',
                 '|' + ' --- |' * len(self.columns)]
        lines += [f'| {" | ".join(row)} |' for row in self.rows]
        return '\n'.join(lines)


class Targets(Table):
    """The targets, each with the figure it is judged on and the verdict."""

    def __init__(self):
        """Start with no targets."""
        super().__init__('Targets', 'target', 'measured', 'verdict')

    def check(self, target, measured, met):
        """Add a target, the measured figure and whether it is met."""
        self.add(target, measured, 'met' if met else '**missed**')


def _us(seconds):
    return f'{seconds * 1e6:.1f} us'


def _percent(fraction):
    return f'{100.0 * fraction:.1f} %'


def kernel_table(figures, targets):
    """Return the table of the kernel figures and their ratios."""
    log, step = figures['so3.log'], figures['control_step']
    scipy_log, scipy_step = figures['scipy from_matrix().as_rotvec()'], figures['scipy step']
    table = Table('Kernel (one process, median per call)', 'figure', 'value')
    table.add('so3.log(R)', _us(log))
    table.add('control_law.control_step', _us(step))
    table.add('scipy Rotation.from_matrix(R).as_rotvec()', _us(scipy_log))
    table.add('scipy step: from_quat twice, product, as_rotvec, K eps + w_d', _us(scipy_step))
    table.add('so3.log / scipy from_matrix().as_rotvec()', f'{log / scipy_log:.3f}')
    table.add('control_step / scipy from_matrix().as_rotvec()', f'{step / scipy_log:.3f}')
    table.add('control_step / scipy step', f'{step / scipy_step:.3f}')
    targets.check(f'kernel: control_step / scipy step <= {STEP_OVER_SCIPY}',
                  f'{step / scipy_step:.3f}', step / scipy_step <= STEP_OVER_SCIPY)
    return table


def _ratio_interval(a, b, q, resamples=BOOTSTRAP_RESAMPLES):
    """Return the 95 % bootstrap interval of percentile(a, q) / percentile(b, q)."""
    rng = np.random.default_rng(0)
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ratios = [np.percentile(rng.choice(a, a.size), q) / np.percentile(rng.choice(b, b.size), q)
              for _ in range(resamples)]
    low, high = np.percentile(ratios, [2.5, 97.5])
    return f'{low:.3f} to {high:.3f}'


def latency_table(figures, targets):
    """Return the table of p50 and p99 of both servers and their ratios."""
    table = Table('Latency, event-driven (actual_pose in, cmd_vel out)',
                  'figure', 'controller', 'bare relay', 'controller / relay',
                  '95 % bootstrap interval of the ratio')
    samples = {name: figures[name] for name in ('controller', 'relay')}
    table.add('samples (lost and taken again)',
              *(f'{len(samples[n])} ({figures["lost"][n]})' for n in samples), '', '')
    for q, target in ((50.0, LATENCY_P50_RATIO), (99.0, LATENCY_P99_RATIO)):
        c, r = (common.percentile(samples[n], q) * 1e-9 for n in ('controller', 'relay'))
        table.add(f'p{q:.0f}', _us(c), _us(r), f'{c / r:.3f}',
                  _ratio_interval(samples['controller'], samples['relay'], q))
        targets.check(f'latency: p{q:.0f} controller / relay <= {target}', f'{c / r:.3f}',
                      c / r <= target)
    return table


def rate_table(figures, targets):
    """Return the table of achieved rate, jitter and CPU of both nodes, a row per rate."""
    table = Table(
        'Rate and CPU, timer mode (c = controller, b = bare timer node)',
        'rate', 'achieved c', 'achieved b', 'achieved, plain loop', 'p99 jitter c',
        'p99 jitter b', 'CPU c', 'CPU b', 'CPU c / b', 'CPU per command c',
        'CPU per command b', 'per command c / b')
    stops = None
    for servers in figures:
        rate, c, b = servers['setting'], servers['controller'], servers['bare']
        table.add(
            f'{rate:g} Hz', _percent(c['rate'] / rate), _percent(b['rate'] / rate),
            _percent(servers['loop'] / rate),
            _us(c['jitter_p99']), _us(b['jitter_p99']), _percent(c['cpu']),
            _percent(b['cpu']), f'{c["cpu"] / b["cpu"]:.3f}', _us(c['cpu_per_command']),
            _us(b['cpu_per_command']), f'{c["cpu_per_command"] / b["cpu_per_command"]:.3f}')
        if c['rate'] / rate < ACHIEVED_FRACTION and stops is None:
            stops = rate
        if rate == ACHIEVED_AT:
            of_loop = c['rate'] / servers['loop']
            targets.check(
                f'rate: controller achieves >= {ACHIEVED_OF_PLAIN_LOOP:g} x the plain loop at '
                f'{ACHIEVED_AT:g} Hz', f'{of_loop:.3f} ({_percent(c["rate"] / rate)}; bare '
                f'node {_percent(b["rate"] / rate)}, plain loop '
                f'{_percent(servers["loop"] / rate)})', of_loop >= ACHIEVED_OF_PLAIN_LOOP)
            targets.add(f'rate: {100.0 * ACHIEVED_FRACTION:g} % of {ACHIEVED_AT:g} Hz (a '
                        'figure of the machine)', _percent(c['rate'] / rate), '')
    for servers in figures:
        c, b, rate = servers['controller'], servers['bare'], servers['setting']
        ratio = c['cpu_per_command'] / b['cpu_per_command']
        if rate == CPU_PER_COMMAND_AT:
            targets.check(
                f'CPU per command at {rate:g} Hz: controller / bare <= {CPU_PER_COMMAND_RATIO}',
                f'{ratio:.3f}', ratio <= CPU_PER_COMMAND_RATIO)
        else:
            targets.add(f'CPU per command at {rate:g} Hz: controller / bare', f'{ratio:.3f}',
                        '')
        if rate == 2000.0:
            targets.check(f'CPU at 2000 Hz: at most {_percent(CPU_AT_2KHZ)} of one core',
                          _percent(c['cpu']), c['cpu'] <= CPU_AT_2KHZ)
    targets.add(f'rate: lowest rate at which the controller is below '
                f'{100.0 * ACHIEVED_FRACTION:g} %', 'none' if stops is None else f'{stops:g} Hz',
                '')
    return table


def memory_table(figures, targets):
    """Return the table of the RSS after the warm-up, at the end, the maximum and the growth."""
    mib = 1024.0 * 1024.0
    end = figures['samples'][-1][0]
    table = Table('Memory, controller at 1 kHz', 'figure', 'value')
    table.add(f'RSS at {figures["warm_up"]:g} s (end of warm-up)',
              f'{figures["rss_warm"] / mib:.2f} MiB')
    table.add(f'RSS at {end:.0f} s', f'{figures["rss_end"] / mib:.2f} MiB')
    table.add('largest RSS after warm-up', f'{figures["rss_max"] / mib:.2f} MiB')
    table.add('growth after warm-up', f'{figures["growth"] / 1024.0:+.0f} KiB')
    table.add('slope of a line fitted after warm-up',
              f'{figures["slope"] * 60.0 / 1024.0:+.1f} KiB/min')
    table.add('achieved rate', f'{figures["rate"]:.1f} Hz')
    targets.check('memory: growth after warm-up < 1 MiB',
                  f'{figures["growth"] / 1024.0:+.0f} KiB', figures['growth'] < MEMORY_GROWTH)
    return table


def lockstep_table(figures, targets):
    """Return the table of wall and CPU seconds per simulated second of the lockstep harness."""
    table = Table('Lockstep harness (Harness(sim_time=True), one process)', 'rates',
                  'wall s per simulated s', 'CPU s per simulated s', 'control steps')
    for name, f in figures.items():
        table.add(name, f'{f["wall"]:.3f}', f'{f["cpu"]:.3f}', str(f['steps']))
    default = next(iter(figures.values()))
    targets.check(f'lockstep at the default rates: wall s per simulated s < '
                  f'{LOCKSTEP_WALL_PER_SIMULATED:g}', f'{default["wall"]:.3f}',
                  default['wall'] < LOCKSTEP_WALL_PER_SIMULATED)
    return table


METHOD = """\
How the figures are taken (benchmarks/*.py). Every ratio is of two figures from this run,
interleaved in ABBA order, because the machine is shared and its load drifts; the absolute
figures are only as good as the load averages above. The bare nodes are rclpy nodes as
anyone would write them, with rclpy's default QoS-event handlers; the controller has none on
its own topics (see controller_node.py), so it can come out below its floor.

- Kernel: in one process, timeit repetitions of the four calls round-robin; the median per
  call of each. Inputs: two orientations 1 rad apart, K = diag(2, 3, 4), a norm limit, w_d.
- Latency: the installed `orientation_controller` (shipped parameter file,
  `-p control_rate:=0.0 -p pose_timeout:=0.0`) and `benchmarks/bare_nodes.py relay` (same
  types and QoS, republishes a constant Twist for each pose) run at the same time on their
  own namespaces. One probe publishes a PoseStamped (best effort) to one of them and times
  the Twist that comes back with `time.perf_counter_ns()`: one message in flight, 2 ms
  between samples so that each pose finds the server waiting, the two alternating sample by
  sample in ABBA order, 2000 each after a warm-up of 200 each.
- Rate and CPU: the installed controller (`-p stamped_command:=true`) and
  `bare_nodes.py timer` (a timer that publishes a constant TwistStamped stamped with the
  clock, and subscribes to the same actual_pose stream without reading it) both run
  throughout. For each rate the probe sets one of them to it through its parameter service
  (`control_rate`, as `ros2 param set` would), feeds it actual_pose at 200 Hz and
  desired_pose at 10 Hz, warms up 1 s, and over 5 s records the commands and the CPU time of
  the process (utime + stime, all threads); then idles it and does the other. ABBA, 10 s per
  node and rate. Achieved rate = (commands - 1) / (last stamp - first stamp); jitter = p99
  of abs(period - 1 / rate) from the same stamps; CPU in % of one core, and per command
  received (which a node that skips ticks cannot make look cheaper). The plain loop is
  `benchmarks/plain_loop.py`, Python without ROS that sleeps to its deadlines and skips the
  ticks it is a period late for, as an rcl timer does, run for 5 s in the same ABBA order:
  the share of ticks the machine's scheduler leaves to any periodic task at that rate.
- Memory: a fresh controller at 1 kHz, fed the same way, RSS (psutil) once a second for
  60 s; growth = RSS at the end - RSS after the 10 s warm-up.
- Lockstep: `Harness(sim_time=True)` with a step to 1 rad, `advance(10.0)`, timed with
  `time.perf_counter()` and `time.process_time()` around it, at the default rates and with
  controller and plant at 1 kHz."""


def write_report(path, tables, info, smoke, seconds, command):
    """Write results.md: how it was produced, the machine, the method and the tables."""
    lines = ['# Benchmarks', '']
    if smoke:
        lines += ['**Smoke run: tiny sample counts, the figures mean nothing.**', '']
    lines += [
        f'Produced by `{command}` on '
        f'{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC in '
        f'{seconds:.0f} s.', '',
    ]
    info = info + [('load average at the end', ', '.join(f'{x:.2f}' for x in os.getloadavg()))]
    lines += [f'- {name}: {value}' for name, value in info]
    lines += ['', METHOD]
    for table in tables:
        lines += ['', table.markdown()]
    Path(path).write_text('\n'.join(lines) + '\n')


SECTIONS = {
    'kernel': (kernel.run, kernel_table),
    'latency': (latency.run, latency_table),
    'rate': (rate_cpu.run, rate_table),
    'memory': (memory.run, memory_table),
    'lockstep': (lockstep.run, lockstep_table),
}


def run_sections(smoke, log_dir, controller_executor=None):
    """
    Run each section in a process of its own and return {section: its figures}.

    A full run runs them one after the other, so that they do not load the machine for each
    other; a smoke run runs them at the same time, to stay within seconds.
    """
    processes = {}
    figures = {}
    try:
        for name in SECTIONS:
            output = log_dir / f'{name}.json'
            command = [sys.executable, __file__, '--section', name, '--output', str(output),
                       '--log-dir', str(log_dir)] + (['--smoke'] if smoke else []) + (
                           ['--controller-executor', controller_executor]
                           if controller_executor else [])
            print(f'{name}...', file=sys.stderr, flush=True)
            processes[name] = (subprocess.Popen(command), output)
            if not smoke:
                processes[name][0].wait()
        for name, (process, output) in processes.items():
            if process.wait() != 0:
                raise RuntimeError(f'section {name} failed with status {process.returncode}')
            figures[name] = json.loads(output.read_text())
    finally:
        # SIGINT, so that a section still running stops its servers in its finally.
        for process, _ in processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process, _ in processes.values():
            try:
                process.wait(timeout=SECTION_STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    return figures


def main(argv=None):
    """Run every section, print the tables and write the report; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n', 1)[0])
    parser.add_argument('--smoke', action='store_true',
                        help='a seconds-long run with tiny sample counts, to test the scripts')
    parser.add_argument('--output', default=str(DEFAULT_OUTPUT), help='the report to write')
    parser.add_argument('--section', choices=list(SECTIONS),
                        help='run only this section and write its figures as JSON to --output')
    parser.add_argument('--log-dir', help='where the servers of a --section run write logs')
    parser.add_argument('--controller-executor', choices=['auto', 'events', 'single_threaded'],
                        help="the controller's executor parameter (default: the shipped file's)")
    args = parser.parse_args(argv)
    common.ros_environment()
    if args.controller_executor:
        common.CONTROLLER_PARAMETERS['executor'] = args.controller_executor
    if args.section is not None:
        run_section = SECTIONS[args.section][0]
        figures = run_section(Path(args.log_dir or tempfile.gettempdir()), args.smoke)
        Path(args.output).write_text(json.dumps(figures))
        return 0
    info = common.machine_info()
    start = time.monotonic()
    log_dir = Path(tempfile.mkdtemp(prefix='orientation_controller_bench_'))
    try:
        figures = run_sections(args.smoke, log_dir, args.controller_executor)
    except BaseException:
        print(f'the server logs are in {log_dir}', file=sys.stderr)
        raise
    shutil.rmtree(log_dir, ignore_errors=True)
    targets = Targets()
    tables = [targets] + [table(figures[name], targets)
                          for name, (_, table) in SECTIONS.items()]
    command = ' '.join(['.venv/bin/python benchmarks/run.py']
                       + (argv if argv is not None else sys.argv[1:]))
    write_report(args.output, tables, info, args.smoke, time.monotonic() - start, command)
    for table in tables:
        print(table.markdown(), end='\n\n')
    print(f'written to {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
