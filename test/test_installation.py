"""The tests exercise the installed package: from the ament index when it is there."""

from pathlib import Path
import sys

from helpers import console_scripts, ROOT
import orientation_controller
from orientation_controller.installation import config_path, executable_path, package_prefix
import pytest

EXECUTABLES = ['managed_orientation_controller', 'mock_plant', 'orientation_controller']


@pytest.mark.parametrize('name', EXECUTABLES)
def test_each_executable_is_declared_and_comes_from_the_index_when_it_has_the_package(name):
    """setup.py declares the three the docs run; in a workspace in lib/ of the prefix, else bin."""
    assert sorted(console_scripts()) == EXECUTABLES
    prefix = package_prefix()
    if prefix is None:
        assert executable_path(name) == Path(sys.executable).parent / name
    else:
        assert executable_path(name) == prefix / 'lib' / 'orientation_controller' / name
    assert executable_path(name).is_file(), f'{executable_path(name)} is not installed'


def test_every_shipped_file_is_installed_where_the_package_finds_it():
    """config/*.yaml, launch/*.launch.xml and package.xml: in share/ of a workspace."""
    prefix = package_prefix()
    configs = sorted(p.name for p in (ROOT / 'config').glob('*.yaml'))
    assert configs, 'no config/*.yaml in the source'
    for name in configs:
        expected = (ROOT / 'config' if prefix is None
                    else prefix / 'share' / 'orientation_controller' / 'config') / name
        assert config_path(name) == expected
        assert expected.is_file(), expected
    if prefix is not None:
        share = prefix / 'share' / 'orientation_controller'
        assert (share / 'package.xml').is_file()
        launch_files = sorted(p.name for p in (ROOT / 'launch').glob('*.launch.xml'))
        assert sorted(p.name for p in (share / 'launch').glob('*.launch.xml')) == launch_files


def test_the_imported_package_is_the_installed_one():
    """In a workspace the tests import the package from its prefix, not the source tree."""
    prefix = package_prefix()
    module = Path(orientation_controller.__file__).absolute()
    if prefix is None:
        # make venv: the editable install of this tree.
        assert module.parent == ROOT / 'orientation_controller'
    else:
        assert prefix.absolute() in module.parents, f'{module} is not under {prefix}'
