"""
Run the benchmarks and write benchmarks/results.md (the entry point of make bench).

    .venv/bin/python benchmarks/run.py                      # the full run, a few minutes
    .venv/bin/python benchmarks/run.py --smoke --output x.md  # seconds, figures meaningless

Five sections, each in a process of its own: the kernel (so3.log and a control step against
scipy), the latency of the event-driven controller against a bare relay, the rate, jitter
and CPU of the controller in timer mode against a bare timer node, the controller's
resident set at 1 kHz, and the cost of a simulated second of the lockstep harness. How each
is taken: benchmarks/README.md.
"""

import argparse
import datetime
import json
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import common
import kernel
import latency
import lockstep
import memory
import numpy as np
from orientation_controller import parameters
import rate_cpu

DEFAULT_OUTPUT = common.BENCHMARKS / 'results.md'

# The targets, named by what they measure. The bare nodes are spun by rclpy's default
# executor: the floor that the controller is to get below.
CONTROL_STEP_OVER_SCIPY_STEP = 0.25
LATENCY_P50_OVER_RELAY = 0.9
LATENCY_P99_OVER_RELAY = 1.0
CPU_PER_COMMAND_OVER_BARE_TIMER = 0.5
CPU_PER_COMMAND_RATE = 1000.0
# Pose prediction on, at rate_cpu.PREDICTION_RATE: CPU per command within 10 % of it off.
PREDICTION_ON_OVER_OFF = 1.1
# The same bound for the divergence watchdog (on by default) and for every feature that is
# off by default, all on at once, against the default.
WATCHDOG_ON_OVER_OFF = 1.1
# Each feature that is off by default, on alone: CPU per command within 10 % of the default.
FEATURE_ON_OVER_DEFAULT = 1.1
CPU_SHARE_RATE = 2000.0
CPU_SHARE_OF_ONE_CORE = 0.5
ACHIEVED_RATE_OVER_PLAIN_LOOP = 0.995
ACHIEVED_RATE_SHARE = 0.995
ACHIEVED_RATE_AT = 1000.0
MEMORY_GROWTH_AFTER_WARM_UP = 1024 * 1024
# Lockstep must run faster than real time at the default rates.
LOCKSTEP_WALL_PER_SIMULATED = 1.0

# The rows and checks of the controllers of rate_cpu.VARIANTS: {variant: row label} and
# (what the ratio compares, numerator, denominator, bound), 'controller' being the first.
FEATURE_LABELS = {'shaping': 'max_angular_acceleration', 'box': 'max_body_rates',
                  'body_gains': 'gain_frame body', 'integral': 'integral_gains',
                  'goal': 'goal_tolerance', 'pointing': 'pointing_axis',
                  rate_cpu.TRAJECTORY: 'desired_trajectory'}
VARIANT_ROWS = {'predicting': 'prediction on', 'unwatched': 'watchdog off',
                **{name: f'{label} on' for name, label in FEATURE_LABELS.items()},
                'features': 'all features on'}
# (what is compared, the variant over, the one under, the bound or None for a figure only)
VARIANT_CHECKS = (
    ('prediction on / off', 'predicting', 'controller', PREDICTION_ON_OVER_OFF),
    ('watchdog on (default) / off', 'controller', 'unwatched', WATCHDOG_ON_OVER_OFF),
    *((f'{label} on / default', name, 'controller', FEATURE_ON_OVER_DEFAULT)
      for name, label in FEATURE_LABELS.items()),
    ('all features on at once / default', 'features', 'controller', None),
)

# Resamples of the bootstrap interval of a latency ratio: enough for the 2.5 % and 97.5 %
# points to two digits, in well under a second.
BOOTSTRAP_RESAMPLES = 1000

# A section that was asked to stop has this long to stop its servers (each has
# orientation_controller.testing.processes.EXIT_WAIT) before it is killed.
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


def _ratio(a, b):
    # psutil's CPU times count in clock ticks of 10 ms: a block of a smoke run can take none.
    return a / b if b else math.nan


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
    targets.check(f'kernel: control_step / scipy step <= {CONTROL_STEP_OVER_SCIPY_STEP}',
                  f'{step / scipy_step:.3f}', step / scipy_step <= CONTROL_STEP_OVER_SCIPY_STEP)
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
    for q, target in ((50.0, LATENCY_P50_OVER_RELAY), (99.0, LATENCY_P99_OVER_RELAY)):
        c, r = (common.percentile(samples[n], q) * 1e-9 for n in ('controller', 'relay'))
        table.add(f'p{q:.0f}', _us(c), _us(r), f'{c / r:.3f}',
                  _ratio_interval(samples['controller'], samples['relay'], q))
        targets.check(f'latency: p{q:.0f} controller / relay <= {target}', f'{c / r:.3f}',
                      c / r <= target)
    return table


def rate_table(figures, targets):
    """Return the table of rate, jitter and CPU of both nodes by rate, and of the variants."""
    table = Table(
        'Rate and CPU, timer mode (c = controller, b = bare timer node)',
        'rate', 'achieved c', 'achieved b', 'achieved, plain loop', 'p99 jitter c',
        'p99 jitter b', 'CPU c', 'CPU b', 'CPU c / b', 'CPU per command c',
        'CPU per command b', 'per command c / b')
    below = [f['setting'] for f in figures
             if f['controller']['rate'] / f['setting'] < ACHIEVED_RATE_SHARE]
    for servers in figures:
        rate, b, loop = (servers[k] for k in ('setting', 'bare', 'loop'))
        rows = [(f'{rate:g} Hz', servers['controller'])] + [
            (f'{rate:g} Hz, {label}', servers[name])
            for name, label in VARIANT_ROWS.items() if name in servers]
        for label, c in rows:
            per_command = _ratio(c['cpu_per_command'], b['cpu_per_command'])
            table.add(
                label, _percent(c['rate'] / rate), _percent(b['rate'] / rate),
                _percent(loop / rate), _us(c['jitter_p99']), _us(b['jitter_p99']),
                _percent(c['cpu']), _percent(b['cpu']), f'{_ratio(c["cpu"], b["cpu"]):.3f}',
                _us(c['cpu_per_command']), _us(b['cpu_per_command']), f'{per_command:.3f}')
        c = servers['controller']
        if rate == ACHIEVED_RATE_AT:
            targets.check(
                f'rate: controller achieves >= {ACHIEVED_RATE_OVER_PLAIN_LOOP:g} x the plain '
                f'loop at {rate:g} Hz', f'{c["rate"] / loop:.3f} ({_percent(c["rate"] / rate)}; '
                f'bare node {_percent(b["rate"] / rate)}, plain loop {_percent(loop / rate)})',
                c['rate'] / loop >= ACHIEVED_RATE_OVER_PLAIN_LOOP)
            targets.add(f'rate: {100.0 * ACHIEVED_RATE_SHARE:g} % of {rate:g} Hz (a figure of '
                        'the machine)', _percent(c['rate'] / rate), '')
    for servers in figures:
        rate, c, b = (servers[k] for k in ('setting', 'controller', 'bare'))
        per_command = _ratio(c['cpu_per_command'], b['cpu_per_command'])
        name = f'CPU per command at {rate:g} Hz: controller / bare'
        if rate == CPU_PER_COMMAND_RATE:
            targets.check(f'{name} <= {CPU_PER_COMMAND_OVER_BARE_TIMER}', f'{per_command:.3f}',
                          per_command <= CPU_PER_COMMAND_OVER_BARE_TIMER)
        else:
            targets.add(name, f'{per_command:.3f}', '')
        if rate == CPU_SHARE_RATE:
            targets.check(f'CPU at {rate:g} Hz: at most {_percent(CPU_SHARE_OF_ONE_CORE)} of '
                          'one core', _percent(c['cpu']), c['cpu'] <= CPU_SHARE_OF_ONE_CORE)
        for compared, over, under, bound in VARIANT_CHECKS:
            if over in servers and under in servers:
                cpu_over, cpu_under = (servers[n]['cpu_per_command'] for n in (over, under))
                ratio = _ratio(cpu_over, cpu_under)
                measured = f'{ratio:.3f} ({_us(cpu_over)} / {_us(cpu_under)})'
                if bound is None:
                    targets.add(f'CPU per command at {rate:g} Hz: {compared}', measured, '')
                else:
                    targets.check(f'CPU per command at {rate:g} Hz: {compared} <= {bound:g}',
                                  measured, ratio <= bound)
    targets.add(f'rate: lowest rate at which the controller is below '
                f'{100.0 * ACHIEVED_RATE_SHARE:g} %', f'{below[0]:g} Hz' if below else 'none', '')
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
                  f'{figures["growth"] / 1024.0:+.0f} KiB',
                  figures['growth'] < MEMORY_GROWTH_AFTER_WARM_UP)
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


def executor_note(controller_executor):
    """Return the sentence of the report that says which executor spun the controller."""
    shipped = parameters.EXECUTOR.default
    chosen = controller_executor or shipped
    how = ('--controller-executor' if controller_executor
           else 'the shipped parameter file')
    return (f'The controller ran on `executor: {chosen}` (from {how}). The shipped default is '
            f'`{shipped}`: the EventsExecutor on the wall clock, as in these benchmarks, and '
            'the SingleThreadedExecutor with use_sim_time.')


def write_report(path, tables, info, smoke, seconds, command, controller_executor):
    """Write results.md: how it was produced, the machine, the executor and the tables."""
    lines = ['# Benchmarks', '']
    if smoke:
        lines += ['**Smoke run: tiny sample counts, the figures mean nothing.**', '']
    lines += [textwrap.fill(
        f'Generated by `{command}` (make bench) on '
        f'{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC in '
        f'{seconds:.0f} s; do not edit. How the figures are taken, what the targets mean '
        'and the earlier runs: [README.md](README.md).', 91), '',
        textwrap.fill(executor_note(controller_executor), 91), '',
    ]
    info = info + [('load average at the end', ', '.join(f'{x:.2f}' for x in os.getloadavg()))]
    lines += [f'- {name}: {value}' for name, value in info]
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
    other; a smoke run runs them at the same time, to stay within seconds, except lockstep,
    which starts once the others have ended: beside a dozen servers starting on two cores,
    a fresh-clone CI run of it stopped on a timer that did not run within its 10 s bound.
    """
    processes = {}
    figures = {}
    try:
        for name in SECTIONS:
            if smoke and name == 'lockstep':
                for process, _ in processes.values():
                    process.wait()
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
    parser.add_argument('--controller-executor', choices=parameters.EXECUTOR_NAMES,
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
    write_report(args.output, tables, info, args.smoke, time.monotonic() - start, command,
                 args.controller_executor)
    for table in tables:
        print(table.markdown(), end='\n\n')
    print(f'written to {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
