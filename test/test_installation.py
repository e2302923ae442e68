"""The tests exercise the installed package: from the ament index when it is there."""

from pathlib import Path
import sys

import orientation_controller
from orientation_controller.installation import config_path, executable_path, package_prefix
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLES = ('orientation_controller', 'managed_orientation_controller', 'mock_plant')


@pytest.mark.parametrize('name', EXECUTABLES)
def test_executables_and_parameter_files_come_from_the_index_when_it_has_the_package(name):
    """In a workspace, lib/ and share/ of the package's prefix; else the virtualenv's bin."""
    prefix = package_prefix()
    if prefix is None:
        assert executable_path(name) == Path(sys.executable).parent / name
        assert config_path('mock_plant.yaml') == ROOT / 'config' / 'mock_plant.yaml'
    else:
        assert executable_path(name) == prefix / 'lib' / 'orientation_controller' / name
        assert config_path('mock_plant.yaml') == (
            prefix / 'share' / 'orientation_controller' / 'config' / 'mock_plant.yaml')
    assert executable_path(name).is_file(), f'{executable_path(name)} is not installed'
    assert config_path('orientation_controller.yaml').is_file()


def test_the_imported_package_is_the_installed_one():
    """In a workspace the tests import the package from its prefix, not the source tree."""
    prefix = package_prefix()
    module = Path(orientation_controller.__file__).absolute()
    if prefix is None:
        # make venv: the editable install of this tree.
        assert module.parent == ROOT / 'orientation_controller'
    else:
        assert prefix.absolute() in module.parents, f'{module} is not under {prefix}'
