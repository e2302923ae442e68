"""launch/closed_loop.launch.xml names what the package installs; read without launch."""

import ast
from fnmatch import fnmatch
from pathlib import Path
import re
import xml.etree.ElementTree as ET

from helpers import console_scripts, ROOT, setup_keywords

PACKAGE = 'orientation_controller'
LAUNCH_FILE = Path('launch', 'closed_loop.launch.xml')
# $(name argument), the form of every substitution of launch_xml.
SUBSTITUTION = re.compile(r'\$\((\S+)\s+([^)]*)\)')


def _launch():
    return ET.parse(ROOT / LAUNCH_FILE).getroot()


def _declared_defaults():
    """Return {name: default} of the launch arguments (None where there is no default)."""
    return {arg.get('name'): arg.get('default') for arg in _launch().iter('arg')}


def _resolve(text, defaults):
    """Return text with $(var) replaced by its default and this package's share by ROOT."""
    def replace(match):
        kind, argument = match.groups()
        if kind == 'var':
            return _resolve(defaults[argument], defaults)
        assert (kind, argument) == ('find-pkg-share', PACKAGE), match.group(0)
        return str(ROOT)
    return SUBSTITUTION.sub(replace, text)


def test_every_node_runs_a_console_script_of_the_package():
    """Each node is an executable that setup.py installs; together they close the loop."""
    nodes = list(_launch().iter('node'))
    assert {node.get('pkg') for node in nodes} == {PACKAGE}
    assert {node.get('exec') for node in nodes} <= set(console_scripts())
    assert sorted(node.get('exec') for node in nodes) == ['mock_plant', PACKAGE]


def test_every_parameter_file_is_a_shipped_config_file():
    """Each <param from=...> resolves, by the argument defaults, to a file in config/."""
    defaults = _declared_defaults()
    files = [Path(_resolve(param.get('from'), defaults))
             for param in _launch().iter('param') if 'from' in param.attrib]
    assert sorted(path.name for path in files) == ['mock_plant.yaml', f'{PACKAGE}.yaml']
    assert all(path.parent == ROOT / 'config' and path.is_file() for path in files), files


def test_every_substituted_argument_is_declared_and_used():
    """$(var NAME) names a declared <arg>, each <arg> is used; use_sim_time is off."""
    used = {argument for element in _launch().iter() for value in element.attrib.values()
            for kind, argument in SUBSTITUTION.findall(value) if kind == 'var'}
    assert used == set(_declared_defaults())
    assert _declared_defaults()['use_sim_time'] == 'false'


def test_setup_py_installs_the_launch_file():
    """A glob of setup.py's data_files matches the launch file, so colcon installs it."""
    patterns = [call.args[0].value for call in ast.walk(setup_keywords()['data_files'])
                if isinstance(call, ast.Call) and getattr(call.func, 'id', '') == 'glob']
    assert any(fnmatch(str(LAUNCH_FILE), pattern) for pattern in patterns), patterns
