"""
The docs say what the code does.

The parameter tables of doc/parameters.md, config/*.yaml and the nodes' ParameterDescriptors
are made from the specs in orientation_controller/parameters.py; the README's harness example runs;
the README stays short and cites no test; every test that doc/ cites exists.
"""

import math
from pathlib import Path
import re

from orientation_controller import parameters
from orientation_controller.controller_node import OrientationController
from orientation_controller.managed_controller_node import ManagedOrientationController
from orientation_controller.mock_plant_node import MockPlant
from orientation_controller.ros_parameters import descriptor_from_spec
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()
README_LIMIT = 10 * 1024
REGENERATE = 'run: python -m orientation_controller.parameters'
TEST_ID = re.compile(r'(test_\w+\.py)::(test_\w+)')
# Parameters that rclpy declares on every node.
ROS_PARAMETERS = {'use_sim_time', 'start_type_description_service'}


@pytest.mark.parametrize('node', sorted(parameters.TABLES))
def test_parameter_table_is_the_one_generated_from_the_specs(node):
    """The table of each node in doc/parameters.md is markdown_table of its specs, exactly."""
    name = parameters.TABLE_FILES[node]
    match = re.search(rf'<!-- parameters of {node} -->\n(.*?)<!-- end of parameters -->',
                      (ROOT / name).read_text(), re.S)
    assert match, f'{name} has no <!-- parameters of {node} --> table; {REGENERATE}'
    assert match.group(1) == parameters.markdown_table(parameters.TABLES[node]), (
        f'the table of {node} differs from parameters.py; {REGENERATE}')


@pytest.mark.parametrize('node', sorted(parameters.TABLES))
def test_yaml_file_is_the_one_generated_from_the_specs(node):
    """config/<node>.yaml is yaml_text of the node's specs, character for character."""
    text = (ROOT / 'config' / f'{node}.yaml').read_text()
    assert text == parameters.yaml_text(node, parameters.TABLES[node]), (
        f'config/{node}.yaml differs from parameters.py; {REGENERATE}')


@pytest.mark.parametrize('node', sorted(parameters.TABLES))
def test_yaml_file_sets_every_parameter_to_its_default_with_its_type(node):
    """Read as a params file, config/<node>.yaml gives each spec's default, typed."""
    text = (ROOT / 'config' / f'{node}.yaml').read_text()
    values = yaml.safe_load(text)['/**']['ros__parameters']
    defaults = {spec.name: spec.default for spec in parameters.TABLES[node]}
    assert values == defaults
    assert {name: repr(value) for name, value in values.items()} == {
        name: repr(value) for name, value in defaults.items()}


def test_generator_makes_the_tables_from_any_table_text():
    """with_tables replaces a stale table between the markers and leaves the rest."""
    text = (ROOT / 'doc' / 'parameters.md').read_text()
    stale = re.sub(r'\| `(gains|rate)` \|[^\n]*\n', '', text)
    assert stale.count('\n') == text.count('\n') - 2
    assert parameters.with_tables(stale, ['orientation_controller', 'mock_plant']) == text


def _assert_descriptor_says_what_the_spec_says(descriptor, spec):
    assert descriptor.name == spec.name
    assert descriptor.description == spec.description != ''
    assert descriptor.additional_constraints == spec.constraints, spec.name
    assert descriptor.read_only == spec.read_only, spec.name
    ranges = list(descriptor.floating_point_range) + list(descriptor.integer_range)
    assert [(r.from_value, r.to_value) for r in ranges] == (
        [spec.value_range] if spec.value_range else []), spec.name
    if isinstance(spec.default, float):
        assert not descriptor.integer_range, spec.name
    if isinstance(spec.default, int) and not isinstance(spec.default, bool):
        assert not descriptor.floating_point_range, spec.name
        assert spec.value_range is None or descriptor.integer_range, spec.name


@pytest.mark.parametrize('spec', [s for specs in parameters.TABLES.values() for s in specs],
                         ids=lambda s: s.name)
def test_descriptor_from_spec_says_what_the_spec_says(spec):
    """Each spec's descriptor has its name, description, constraints, read_only and range."""
    _assert_descriptor_says_what_the_spec_says(descriptor_from_spec(spec), spec)


@pytest.mark.parametrize('node_class, specs', [
    (OrientationController, parameters.CONTROLLER),
    (ManagedOrientationController, parameters.CONTROLLER),
    (MockPlant, parameters.MOCK_PLANT),
], ids=['orientation_controller', 'managed_orientation_controller', 'mock_plant'])
def test_nodes_declare_the_descriptors_of_the_specs(make_context, node_class, specs):
    """What ros2 param describe shows of each node is what its specs say, and nothing more."""
    node = node_class(context=make_context())
    try:
        declared = set(node.list_parameters([], 0).names) - ROS_PARAMETERS
        assert declared == {spec.name for spec in specs}
        for spec in specs:
            _assert_descriptor_says_what_the_spec_says(node.describe_parameter(spec.name), spec)
            assert node.get_parameter(spec.name).value == spec.default, spec.name
    finally:
        node.destroy_node()


def test_readme_harness_example_runs():
    """The harness example in the README is a passing test (lockstep, about a second)."""
    blocks = re.findall(r'```python\n(.*?)```', README, re.S)
    assert len(blocks) == 1
    namespace = {}
    exec(compile(blocks[0], 'README.md', 'exec'), namespace)
    tests = [f for name, f in namespace.items() if name.startswith('test_')]
    assert tests
    for test in tests:
        test()


def test_readme_is_at_most_10_kb():
    """The README is an entry page; what does not fit belongs in doc/."""
    size = len(README.encode())
    assert size <= README_LIMIT, f'README.md is {size} bytes, the limit is {README_LIMIT}'


def test_readme_cites_no_test():
    """The README names no test IDs: the robustness matrix in doc/testing.md does."""
    assert not TEST_ID.findall(README)


def test_every_test_the_docs_cite_exists():
    """Each test_<file>.py::<test> that a file in doc/ cites is a test of that file."""
    cited = {(doc.name, file, test) for doc in sorted((ROOT / 'doc').glob('*.md'))
             for file, test in TEST_ID.findall(doc.read_text())}
    assert cited
    missing = sorted(
        f'{doc}: {file}::{test}' for doc, file, test in cited
        if not (ROOT / 'test' / file).is_file() or not re.search(
            rf'^\s*(?:async )?def {test}\(', (ROOT / 'test' / file).read_text(), re.M))
    assert not missing, f'doc/ cites tests that do not exist: {missing}'


def test_markdown_table_escapes_a_pipe_in_a_cell():
    """A description with |w_d| stays one cell of its row."""
    spec = parameters.ParameterSpec('x', 0.0, 'while |w_d| is small', (0.0, math.pi))
    row = parameters.markdown_table([spec]).splitlines()[-1]
    assert row == r'| `x` | double | `0.0` | 0.0 to pi | while \|w_d\| is small |'
