"""The README says what the code does: its example runs, its tables match the declarations."""

from pathlib import Path
import re
import runpy

from orientation_controller import controller_node, mock_plant_node
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()


def _table_rows(heading):
    """Return {name: default cell} of the parameter table under a README heading."""
    section = README.split(heading, 1)[1].split('\n###', 1)[0].split('\n## ', 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) == 5 and cells[0].startswith('`'):
            rows[cells[0].strip('`')] = cells[2].strip('`')
    return rows


@pytest.mark.parametrize('heading, specs', [
    ('### The `orientation_controller` node', parameters.CONTROLLER),
    ('### The `mock_plant` node', parameters.MOCK_PLANT),
])
def test_readme_parameter_tables_list_every_parameter_with_its_default(heading, specs):
    """Each README parameter table names exactly the declared parameters, with their defaults."""
    rows = _table_rows(heading)
    assert set(rows) == {spec.name for spec in specs}
    for spec in specs:
        assert yaml.safe_load(rows[spec.name]) == spec.default, spec.name


def test_readme_harness_example_runs():
    """The harness example in the README is a passing test."""
    code = re.search(r'```python\n(.*?)```', README, re.S).group(1)
    namespace = {}
    exec(compile(code, 'README.md', 'exec'), namespace)
    tests = [f for name, f in namespace.items() if name.startswith('test_')]
    assert tests
    for test in tests:
        test()


def test_stability_map_script_draws_the_figure(tmp_path):
    """doc/stability_map.py (make stability-map) runs and writes its figure."""
    script = runpy.run_path(str(ROOT / 'doc' / 'stability_map.py'))
    out = tmp_path / 'map.png'
    script['main'](['--out', str(out), '--duration', '0.1'])
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_every_test_the_readme_names_exists():
    """Each test_<file>.py::<test> that the README cites as evidence is a test of that file."""
    cited = set(re.findall(r'(test_\w+\.py)::(test_\w+)', README))
    assert cited
    missing = sorted(
        f'{name}::{test}' for name, test in cited
        if not re.search(rf'^def {test}\(', (ROOT / 'test' / name).read_text(), re.M))
    assert not missing, f'the README cites tests that do not exist: {missing}'
