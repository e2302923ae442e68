"""Shared pytest configuration and fixtures for the orientation_controller tests."""

import os
from pathlib import Path
import random
import sys

from ament_index_python.packages import get_package_prefix, PackageNotFoundError
import pytest
import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

# Under colcon test the source tree on sys.path would shadow the installed package under
# test: when the package is in the ament index it is imported from there.
try:
    get_package_prefix('orientation_controller')
except (PackageNotFoundError, OSError):
    pass
else:
    _SOURCE = Path(__file__).resolve().parents[1]
    sys.path[:] = [p for p in sys.path if Path(p or os.curdir).resolve() != _SOURCE]

# Before any rclpy.init: discovery stays on this machine, and a random domain keeps parallel
# runs (and any other ROS 2 graph on the machine) apart.
ROS_DOMAIN_ID_RANGE = (1, 101)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(*ROS_DOMAIN_ID_RANGE))
# Settings that would widen discovery again or conflict with the two above.
for _name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
    os.environ.pop(_name, None)


def pytest_report_header(config):
    """Show the ROS settings of this run, so that a failure can be reproduced."""
    return 'ROS_DOMAIN_ID={} ROS_AUTOMATIC_DISCOVERY_RANGE={}'.format(
        os.environ['ROS_DOMAIN_ID'], os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'])


@pytest.fixture
def ros_env():
    """Return a copy of the environment for subprocesses that join this run's ROS graph."""
    return dict(os.environ)


def _contexts():
    """Yield a factory of initialised rclpy Contexts, then shut down all it made."""
    contexts = []

    def make(**kwargs):
        context = Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        contexts.append(context)
        return context
    yield make
    for context in reversed(contexts):
        context.try_shutdown()


@pytest.fixture
def make_context():
    """Return a factory of initialised rclpy Contexts, all shut down after the test."""
    yield from _contexts()


@pytest.fixture(scope='module')
def make_module_context():
    """Return a factory of initialised rclpy Contexts, all shut down after the module."""
    yield from _contexts()


def _rigs(make, namespaced=False):
    from helpers import Rig  # here: the package must come from where sys.path above says
    rigs = []

    def make_rig(values=None, **options):
        if namespaced:
            # The rigs of a module live side by side: each in a namespace of its own.
            options.setdefault('namespace', f'/rig_{len(rigs)}')
        rig = Rig(make(), make(), values, **options)
        rigs.append(rig)
        return rig
    yield make_rig
    for rig in reversed(rigs):
        rig.destroy()


@pytest.fixture
def make_rig(make_context):
    """Return a factory of helpers.Rig (parameter values, options), destroyed after the test."""
    yield from _rigs(make_context)


@pytest.fixture(scope='module')
def make_module_rig(make_module_context):
    """Return a factory of helpers.Rig, each in a namespace of its own, for the module."""
    yield from _rigs(make_module_context, namespaced=True)
