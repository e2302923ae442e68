"""package.xml declares every import by rosdep key; what ros2 run starts needs no matplotlib."""

import ast
import re
import sys
import xml.etree.ElementTree as ET

from helpers import ROOT

PACKAGE = 'orientation_controller'
LOCAL = {PACKAGE} | {path.stem for path in ROOT.glob('[bt]*/*.py')}  # imported by file


def imported(path, top_level_only=False):
    """Return the full names of the modules (and of the names in them) a file imports."""
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in tree.body if top_level_only else ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.update([node.module] + [f'{node.module}.{a.name}' for a in node.names])
    return names


def third_party(*paths, top_level_only=False):
    """Return the top-level names, neither stdlib nor local, that the files import."""
    names = {n.split('.')[0] for path in paths for n in imported(path, top_level_only)}
    return names - set(sys.stdlib_module_names) - LOCAL


def keys(*tags):
    root = ET.parse(ROOT / 'package.xml').getroot()
    return {element.text.strip() for tag in tags for element in root.iter(tag)}


def undeclared(names, *tags):
    """Return the names whose rosdep key (a ROS package's own, or python3-NAME) is not there."""
    declared = keys(*tags)
    return sorted(n for n in names if n not in declared and f'python3-{n}' not in declared)


def run_modules():
    """Return the files of every package module that a console_scripts entry point reaches."""
    todo = re.findall(rf'({PACKAGE}[\w.]*):main', (ROOT / 'setup.py').read_text())
    files = set()
    while todo:
        parts = todo.pop().split('.')
        # Importing a module runs the __init__ of every package above it too.
        for n in range(1, len(parts) + 1):
            path = ROOT.joinpath(*parts[:n])
            for candidate in (path.with_suffix('.py'), path / '__init__.py'):
                if candidate.is_file() and candidate not in files:
                    files.add(candidate)
                    todo.extend(m for m in imported(candidate) if m.startswith(PACKAGE))
    return files


def test_what_ros2_run_starts_needs_only_exec_depends_and_matplotlib_only_the_plots():
    """No module the executables reach imports matplotlib, a test_depend for the two plots."""
    files = run_modules()
    assert ROOT / PACKAGE / 'runtime.py' in files and ROOT / PACKAGE / 'demo.py' not in files
    assert 'matplotlib' not in third_party(*files)
    assert not undeclared(third_party(*files), 'exec_depend', 'depend')
    assert 'python3-matplotlib' in keys('test_depend') - keys('exec_depend', 'depend')
    # The demo and the stability map import it in the function that plots, never at the top.
    for path in (ROOT / PACKAGE / 'demo.py', ROOT / 'doc' / 'stability_map.py'):
        assert 'matplotlib' in third_party(path), path
        assert 'matplotlib' not in third_party(path, top_level_only=True), path


def test_every_import_is_declared_and_ros2launch_is_run_but_never_imported():
    """What the code, tests, benchmarks and doc scripts import is in package.xml; no launch."""
    imports = third_party(*(path for folder in (PACKAGE, 'test', 'benchmarks', 'doc')
                            for path in (ROOT / folder).rglob('*.py')))
    assert not undeclared(imports, 'exec_depend', 'depend', 'test_depend')
    # ros2 launch runs launch/*.launch.xml, which no module imports.
    assert list((ROOT / 'launch').glob('*.launch.xml')) and 'ros2launch' in keys('exec_depend')
    assert not imports & {'launch', 'launch_ros', 'ros2launch'}
