"""
What the benchmarks share: the ROS environment, server processes, the probe and statistics.

Every process a benchmark starts gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the
random ROS_DOMAIN_ID that ros_environment() chose for the run; it is started and stopped by
the package's own orientation_controller.testing.processes. The probe that talks to the
servers lives in the benchmark's own process, on a private rclpy Context with a
SingleThreadedExecutor, and waits with orientation_controller.testing.spin.spin_until.
"""

import contextlib
import importlib.metadata
import math
import os
from pathlib import Path
import platform
import random
import sys

from geometry_msgs.msg import PoseStamped
import numpy as np
from orientation_controller.testing.processes import Executables, ros_arguments, stop
from orientation_controller.testing.spin import FEED_PERIOD, release_context, spin_until, WAIT
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

BENCHMARKS = Path(__file__).resolve().parent
BARE_NODES = BENCHMARKS / 'bare_nodes.py'
ROS_DOMAIN_ID_RANGE = (1, 101)

# Parameters every benchmarked controller gets on top of the shipped file: run.py's
# --controller-executor sets 'executor' here, to measure one executor against the other.
CONTROLLER_PARAMETERS = {}


def ros_environment():
    """
    Set the ROS environment of this process, which the processes it starts inherit.

    Discovery stays on this machine, on a random domain in 1..101, so that benchmark runs,
    test runs and any other ROS graph on the machine do not see each other. Must be called
    before any rclpy Context is initialised.
    """
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(*ROS_DOMAIN_ID_RANGE))
    for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
        os.environ.pop(name, None)


def parameter_arguments(parameters):
    """Return the -p name:=value arguments of a {name: value} dict."""
    arguments = []
    for name, value in parameters.items():
        text = ('true' if value else 'false') if isinstance(value, bool) else repr(value)
        arguments += ['-p', f'{name}:={text}']
    return arguments


def controller_command(namespace, **parameters):
    """Return the command line of the installed controller with the shipped parameter file."""
    return ros_arguments('orientation_controller', '-r', f'__ns:={namespace}',
                         *parameter_arguments({**CONTROLLER_PARAMETERS, **parameters}))


def bare_node_command(kind, namespace, **parameters):
    """Return the command line of a node of benchmarks/bare_nodes.py: relay or timer."""
    return [sys.executable, str(BARE_NODES), kind, '--ros-args',
            '-r', f'__ns:={namespace}'] + parameter_arguments(parameters)


def check_running(processes):
    """Raise RuntimeError when one of the processes has exited."""
    for process in processes:
        if process.poll() is not None:
            raise RuntimeError(f'{process.args[0]} exited with status {process.returncode}')


class Probe:
    """A node on a private Context and its executor, spun until something holds."""

    def __init__(self, name):
        """Initialise a Context and create the node and its executor."""
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients = {}

    def spin_until(self, condition, timeout=WAIT, processes=(), feed=None,
                   feed_period=FEED_PERIOD):
        """Spin until condition() holds or timeout s pass; raise if a process exited."""
        return spin_until([self.executor], condition, timeout, feed=feed,
                          feed_period=feed_period, check=lambda: check_running(processes))

    def spin_for(self, duration, processes=()):
        """Spin for duration s."""
        self.spin_until(lambda: False, duration, processes)

    def wait_for_discovery(self, publishers, subscriptions, processes=()):
        """Wait until every publisher and subscription has matched one peer, or raise."""
        if not self.spin_until(lambda: all(p.get_subscription_count() for p in publishers)
                               and all(s.get_publisher_count() for s in subscriptions),
                               processes=processes):
            raise TimeoutError('the benchmark probe did not discover the server processes')

    def set_parameters(self, node_name, processes=(), **values):
        """Set parameters of the node node_name through its service; raise when refused."""
        client = self._clients.get(node_name)
        if client is None:
            client = self._clients[node_name] = self.node.create_client(
                SetParameters, f'{node_name}/set_parameters')
        if not self.spin_until(client.service_is_ready, processes=processes):
            raise TimeoutError(f'no parameter service of {node_name}')
        future = client.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        if not self.spin_until(future.done, processes=processes):
            raise TimeoutError(f'no answer from the parameter service of {node_name}')
        for result in future.result().results:
            if not result.successful:
                raise RuntimeError(f'{node_name} refused {values}: {result.reason}')

    def __enter__(self):
        """Return the probe."""
        return self

    def __exit__(self, *exc):
        """Destroy the node and shut the Context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        release_context(self.context)
        return False


@contextlib.contextmanager
def probe_and_servers(probe_name, commands, side, log_dir):
    """
    Start the server processes and a probe; yield (probe, processes, sides) once matched.

    commands is [(log name, namespace, command)], the controller first. side(probe,
    namespace) returns the probe's side of one server (actual_pub, desired_pub,
    command_sub); sides holds one per server. The yield waits until every actual_pub and
    command_sub has matched, and the controller's desired_pub: the bare nodes do not
    subscribe to desired_pose. At the end the servers get SIGINT and must exit 0 while the
    probe spins, so that it acknowledges the controller's last (zero) command at once; on
    an error they are killed.
    """
    Path(log_dir).mkdir(parents=True, exist_ok=True)
    with Probe(probe_name) as probe, Executables(dict(os.environ), log_dir) as executables:
        processes = [executables.run(command, name) for name, _, command in commands]
        sides = [side(probe, namespace) for _, namespace, _ in commands]
        probe.wait_for_discovery([sides[0].desired_pub] + [s.actual_pub for s in sides],
                                 [s.command_sub for s in sides], processes)
        yield probe, processes, sides
        stop(*processes, wait=probe.spin_until)


def percentile(values, q):
    """Return the percentile q (0 to 100) of values, interpolated linearly."""
    return float(np.percentile(np.asarray(values, dtype=float), q))


def machine_info():
    """Return [(name, value)] of the machine and software the figures were taken on."""
    model = 'unknown'
    with contextlib.suppress(OSError):
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    versions = []
    for package in ('ros-jazzy-rclpy', 'numpy', 'scipy'):
        try:
            versions.append(f'{package} {importlib.metadata.version(package)}')
        except importlib.metadata.PackageNotFoundError:
            versions.append(f'{package} not installed')
    return [
        ('CPU', model),
        ('cores', str(os.cpu_count())),
        ('load average at start', ', '.join(f'{x:.2f}' for x in os.getloadavg())),
        ('Python', platform.python_version()),
        ('packages', ', '.join(versions)),
        ('RMW', os.environ.get('RMW_IMPLEMENTATION', 'default (rmw_fastrtps_cpp)')),
    ]


# The axis of every pose of pose_msg: off every plane of the frame.
POSE_AXIS = (1.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0)


def pose_msg(angle):
    """Return a PoseStamped in frame world, rotated by angle about POSE_AXIS."""
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    s = math.sin(0.5 * angle)
    o = msg.pose.orientation
    o.x, o.y, o.z = (s * a for a in POSE_AXIS)
    o.w = math.cos(0.5 * angle)
    return msg
