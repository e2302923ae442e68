"""
The benchmark scripts run: benchmarks/run.py --smoke exits 0 and writes every row.

No figure is checked against a target here: timing on a shared machine is not a test. The
smoke run takes seconds; make bench runs the full one.
"""

from pathlib import Path
import subprocess
import sys

import pytest

# The benchmark smoke run: marked slow, so that a build farm can leave it out (README).
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / 'benchmarks' / 'run.py'

# The smoke run takes about 10 s on an idle machine; the limit leaves room for a busy one.
SMOKE_TIMEOUT = 120.0

TABLES = {
    'Targets': [
        'kernel: control_step / scipy step', 'latency: p50 controller / relay',
        'latency: p99 controller / relay', 'rate: controller achieves', 'rate: 99.5 % of',
        'CPU per command at 100 Hz', 'CPU per command at 500 Hz',
        'CPU per command at 1000 Hz', 'CPU per command at 2000 Hz', 'CPU at 2000 Hz',
        'rate: lowest rate at which the controller is below', 'memory: growth after warm-up',
        'lockstep at the default rates'],
    'Kernel': [
        'so3.log(R)', 'control_law.control_step', 'scipy Rotation.from_matrix(R).as_rotvec()',
        'scipy step', 'so3.log / scipy from_matrix().as_rotvec()',
        'control_step / scipy from_matrix().as_rotvec()', 'control_step / scipy step'],
    'Latency': ['samples', 'p50', 'p99'],
    'Rate and CPU': ['100 Hz', '500 Hz', '1000 Hz', '2000 Hz'],
    'Memory': ['RSS at', 'RSS at', 'largest RSS after warm-up', 'growth after warm-up',
               'slope of a line fitted after warm-up', 'achieved rate'],
    'Lockstep harness': ['defaults', 'controller and plant at 1 kHz'],
}


def tables_of(report):
    """Return {title: [rows as lists of cells]} of the '### title' tables of a report."""
    tables, title = {}, None
    for line in report.splitlines():
        if line.startswith('### '):
            title = line[4:]
            tables[title] = []
        elif line.startswith('| ') and title is not None:
            tables[title].append([cell.strip() for cell in line.strip().strip('|').split('|')])
    return tables


def test_smoke_run_exits_zero_and_writes_a_table_with_every_row(tmp_path, ros_env):
    """A smoke run writes the report with the machine, and one table row per figure."""
    output = tmp_path / 'results.md'
    result = subprocess.run(
        [sys.executable, str(RUN), '--smoke', '--output', str(output)], cwd=ROOT,
        env=ros_env, capture_output=True, text=True, timeout=SMOKE_TIMEOUT)
    assert result.returncode == 0, result.stdout + result.stderr
    report = output.read_text()
    assert 'Smoke run' in report
    for name in ('- CPU: ', '- cores: ', '- Python: ', 'ros-jazzy-rclpy '):
        assert name in report, name
    tables = tables_of(report)
    for prefix, rows in TABLES.items():
        titles = [t for t in tables if t.startswith(prefix)]
        assert len(titles) == 1, f'no table {prefix!r} in {list(tables)}'
        header, body = tables[titles[0]][0], tables[titles[0]][1:]
        body = [row for row in body if set(''.join(row)) != {'-'}]
        assert len(body) == len(rows), (prefix, body)
        for row, expected in zip(body, rows):
            assert row[0].startswith(expected), (row, expected)
            assert len(row) == len(header) and row[1], row
