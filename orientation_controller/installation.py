"""
Where the installed package's files are, found the way ros2 run finds them.

In a ROS workspace (colcon build, then source install/setup.bash) the package is in the
ament index: its executables are in <prefix>/lib/orientation_controller and its parameter
files in <prefix>/share/orientation_controller/config. Only where the package is not in the
index (the virtualenv of make venv) do the executables come from beside the interpreter and
the parameter files from the tree of the editable install.
"""

from pathlib import Path
import sys

from ament_index_python.packages import get_package_prefix, PackageNotFoundError

PACKAGE = 'orientation_controller'


def package_prefix():
    """Return the package's install prefix from the ament index, or None when it is not there."""
    try:
        return Path(get_package_prefix(PACKAGE))
    except (PackageNotFoundError, OSError):
        # OSError: AMENT_PREFIX_PATH is not set, so there is no index at all.
        return None


def executable_path(name):
    """Return the path of the package's executable name (it may not exist)."""
    prefix = package_prefix()
    if prefix is None:
        return Path(sys.executable).parent / name
    return prefix / 'lib' / PACKAGE / name


def config_path(name):
    """Return the path of the shipped parameter file config/name (it may not exist)."""
    prefix = package_prefix()
    if prefix is None:
        return Path(__file__).resolve().parents[1] / 'config' / name
    return prefix / 'share' / PACKAGE / 'config' / name
