"""package.xml names, by rosdep key, every package that the code, tests and benchmarks import."""

import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ET

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'orientation_controller'
# rosdep keys of the Python packages imported here, by import name; a ROS package's key is
# its own name.
PYTHON_KEYS = {
    'hypothesis': 'python3-hypothesis', 'matplotlib': 'python3-matplotlib',
    'numpy': 'python3-numpy', 'psutil': 'python3-psutil', 'pytest': 'python3-pytest',
    'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
}
# Modules of this repository that the benchmarks and tests import by file (their folders are
# on sys.path).
LOCAL = {PACKAGE} | {path.stem for folder in ('benchmarks', 'test')
                     for path in (ROOT / folder).glob('*.py')}


def _imports(folder):
    """Return the top-level module names that the Python files under folder import."""
    names = set()
    for path in (ROOT / folder).rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split('.')[0])
    return names - set(sys.stdlib_module_names) - LOCAL


def _keys(*tags):
    """Return the dependency keys of package.xml under the given tags."""
    root = ET.parse(ROOT / 'package.xml').getroot()
    return {element.text.strip() for tag in tags for element in root.iter(tag)}


def test_every_import_of_the_package_is_an_exec_depend():
    """What an installed node imports is an exec_depend, so that rosdep brings it."""
    missing = {PYTHON_KEYS.get(name, name) for name in _imports(PACKAGE)} - _keys(
        'exec_depend', 'depend')
    assert not missing, f'not an exec_depend of package.xml: {sorted(missing)}'


def test_every_import_of_the_tests_and_benchmarks_is_a_dependency():
    """What colcon test and the benchmarks import is an exec_depend or a test_depend."""
    imported = _imports('test') | _imports('benchmarks') | _imports('doc')
    missing = {PYTHON_KEYS.get(name, name) for name in imported} - _keys(
        'exec_depend', 'depend', 'test_depend')
    assert not missing, f'not a dependency in package.xml: {sorted(missing)}'


def test_colcon_is_a_test_depend_for_the_nested_build():
    """test_colcon_build.py runs colcon, which is not imported: its key is named."""
    assert 'python3-colcon-common-extensions' in _keys('test_depend')
