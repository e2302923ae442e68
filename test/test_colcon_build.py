"""Build the package with colcon into a temporary workspace and check what it installs."""

import ast
import fnmatch
import importlib.metadata
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

from helpers import Executables, ProbeNode, stop
import pytest
from rcl_interfaces.srv import ListParameters
import yaml

# A nested colcon build: marked slow, so that a build farm can leave it out (README).
pytestmark = pytest.mark.slow

PACKAGE = 'orientation_controller'
SOURCE = Path(__file__).resolve().parents[1]
# Left out of the copy of the source that colcon builds: at the top level only ...
EXCLUDED_AT_TOP = {'.venv', 'build', 'install', 'log', '.git'}
# ... and at any depth.
EXCLUDED_ANYWHERE = ('__pycache__', '*.pyc', '*.egg-info', '.pytest_cache', '.hypothesis')

BUILD_TIMEOUT = 120.0  # s, colcon build of this one package (takes a few seconds)
UP_TIMEOUT = 30.0  # s, from starting an executable until its node answers a service call
EXIT_TIMEOUT = 10.0  # s, from SIGINT until the process has exited


def declared_console_scripts():
    """Return the console script names that setup.py declares, in order."""
    tree = ast.parse((SOURCE / 'setup.py').read_text(), 'setup.py')
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            for keyword in node.keywords:
                if keyword.arg == 'entry_points':
                    entry_points = ast.literal_eval(keyword.value)
                    return [spec.split('=')[0].strip()
                            for spec in entry_points.get('console_scripts', [])]
    return []


def _ignore(directory, names):
    ignored = set()
    if Path(directory) == SOURCE:
        ignored.update(EXCLUDED_AT_TOP.intersection(names))
    for pattern in EXCLUDED_ANYWHERE:
        ignored.update(fnmatch.filter(names, pattern))
    return ignored


class Workspace:
    """Paths of a colcon workspace with this package built in it."""

    def __init__(self, root):
        self.root = root
        self.prefix = root / 'install' / PACKAGE
        self.share = self.prefix / 'share' / PACKAGE
        self.lib = self.prefix / 'lib' / PACKAGE
        site_packages = sorted(self.prefix.glob('lib/python*/site-packages'))
        assert len(site_packages) == 1, site_packages
        self.site_packages = site_packages[0]

    def env(self, base):
        """Return environment `base` with the install space first on PYTHONPATH."""
        env = dict(base)
        env['PYTHONPATH'] = os.pathsep.join(
            [str(self.site_packages)] + [p for p in [base.get('PYTHONPATH')] if p])
        return env


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp('colcon_ws')
    shutil.copytree(SOURCE, root / 'src' / PACKAGE, ignore=_ignore)
    colcon = Path(sys.executable).with_name('colcon')
    assert colcon.is_file(), 'colcon is not installed next to %s' % sys.executable
    env = dict(os.environ, COLCON_HOME=str(root / 'colcon_home'))
    result = subprocess.run(
        [str(colcon), '--log-base', str(root / 'log'),
         'build', '--event-handlers', 'console_direct+',
         '--base-paths', 'src',
         '--build-base', str(root / 'build'),
         '--install-base', str(root / 'install')],
        cwd=root, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, timeout=BUILD_TIMEOUT)
    assert result.returncode == 0, 'colcon build failed:\n' + result.stdout
    return Workspace(root)


def test_ament_index_marker(workspace):
    marker = workspace.prefix / 'share/ament_index/resource_index/packages' / PACKAGE
    assert marker.is_file()


def test_package_xml_installed(workspace):
    assert (workspace.share / 'package.xml').is_file()


def test_config_files_installed(workspace):
    sources = sorted(p.name for p in (SOURCE / 'config').glob('*.yaml'))
    assert sources, 'no config/*.yaml in the source'
    installed = sorted(p.name for p in (workspace.share / 'config').glob('*.yaml'))
    assert installed == sources


def test_imports_from_install_space(workspace, ros_env):
    result = subprocess.run(
        [sys.executable, '-c',
         'import orientation_controller, sys; print(orientation_controller.__file__)'],
        cwd=workspace.root, env=workspace.env(ros_env), stdin=subprocess.DEVNULL,
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    module_file = Path(result.stdout.strip().splitlines()[-1]).resolve()
    assert workspace.site_packages.resolve() in module_file.parents, module_file


def test_installed_console_scripts_match_setup_py(workspace):
    dists = [d for d in importlib.metadata.distributions(path=[str(workspace.site_packages)])
             if d.metadata['Name'].replace('-', '_') == PACKAGE]
    assert len(dists) == 1, dists
    installed = sorted(ep.name for ep in dists[0].entry_points if ep.group == 'console_scripts')
    declared = declared_console_scripts()
    assert declared, 'setup.py declares no console_scripts'
    assert installed == sorted(declared)


class GraphProbe(ProbeNode):
    """A ROS node of its own (on a Context from make_context) that looks at this run's graph."""

    def __init__(self, context):
        """Create the node and its executor."""
        super().__init__(context, 'colcon_build_test_probe')

    def node_names(self):
        """Return the fully qualified names of the other nodes in the graph."""
        own = self.node.get_fully_qualified_name()
        names = set()
        for name, namespace in self.node.get_node_names_and_namespaces():
            fqn = namespace.rstrip('/') + '/' + name
            if fqn != own:
                names.add(fqn)
        return names

    def wait_for_new_nodes(self, known, proc, deadline):
        """Wait until nodes not in `known` are in the graph; return their names."""
        new = set()

        def appeared():
            new.update(self.node_names() - known)
            return bool(new)

        self._wait_for(appeared, proc, deadline, 'no new ROS node appeared')
        return new

    def list_parameters(self, node_fqn, proc, deadline):
        """
        Call the node's list_parameters service and return the parameter names.

        An answer shows that the node is not only up but also spinning.
        """
        client = self.node.create_client(ListParameters, node_fqn + '/list_parameters')
        try:
            self._wait_for(client.service_is_ready, proc, deadline,
                           '%s/list_parameters never came up' % node_fqn)
            future = client.call_async(ListParameters.Request())
            self._wait_for(future.done, proc, deadline,
                           '%s did not answer list_parameters' % node_fqn)
            return set(future.result().result.names)
        finally:
            self.node.destroy_client(client)

    def _wait_for(self, condition, proc, deadline, message):
        """Spin until condition() holds; fail if proc exits first or at the deadline."""
        def running():
            if proc.poll() is not None:
                pytest.fail('process exited early with status %d' % proc.returncode)

        if not self.spin_until(condition, max(0.0, deadline - time.monotonic()),
                               check=running):
            pytest.fail(message + ' in time')


def parameters_for(params_file, node_fqn):
    """Return the dotted parameter names that a ROS params file sets for one node."""
    names = set()

    def flatten(prefix, value):
        if isinstance(value, dict):
            for key, item in value.items():
                flatten(prefix + str(key) + '.', item)
        else:
            names.add(prefix[:-1])

    node_name = node_fqn.rsplit('/', 1)[-1]
    for key, section in (yaml.safe_load(params_file.read_text()) or {}).items():
        key = '/' + str(key).lstrip('/')
        if key in (node_fqn, '/**', '/**/' + node_name) and isinstance(section, dict):
            flatten('', section.get('ros__parameters', {}))
    return names


@pytest.mark.parametrize('executable', declared_console_scripts())
def test_executable_starts_and_stops_on_sigint(workspace, ros_env, executable, make_context,
                                               tmp_path):
    program = workspace.lib / executable
    assert program.is_file() and os.access(program, os.X_OK), program
    # The managed controller is the controller's node and reads the same file.
    params_file = workspace.share / 'config' / (
        executable.replace('managed_', '', 1) + '.yaml')
    assert params_file.is_file(), params_file

    env = workspace.env(ros_env)
    env['PYTHONUNBUFFERED'] = '1'
    probe = GraphProbe(make_context())
    try:
        with Executables(env, tmp_path) as executables:
            known = probe.node_names()
            proc = executables.run([program, '--ros-args', '--params-file', params_file],
                                   executable, cwd=workspace.root)
            try:
                deadline = time.monotonic() + UP_TIMEOUT
                new_nodes = probe.wait_for_new_nodes(known, proc, deadline)
                # Prefer the node named like the executable, if it has several.
                node_fqn = min(new_nodes, key=lambda n: (not n.endswith('/' + executable), n))
                declared = probe.list_parameters(node_fqn, proc, deadline)
                undeclared = parameters_for(params_file, node_fqn) - declared
                assert not undeclared, \
                    '%s sets parameters that %s does not declare: %s' % (
                        params_file.name, node_fqn, sorted(undeclared))
                stop(proc, timeout=EXIT_TIMEOUT)
            except BaseException:
                print('--- output of %s ---\n%s' % (executable, proc.log()))
                raise
    finally:
        probe.destroy()
