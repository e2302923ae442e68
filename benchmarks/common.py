"""
What the benchmarks share: the ROS environment, server processes, probes and statistics.

Every process a benchmark starts gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the
random ROS_DOMAIN_ID that ros_environment() chose for the run, and is stopped in a finally.
The probe that talks to the servers lives in the benchmark's own process, on a private
rclpy Context with a SingleThreadedExecutor.
"""

import contextlib
import importlib.metadata
import math
import os
from pathlib import Path
import platform
import random
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped
import numpy as np
from orientation_controller.installation import config_path, executable_path
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / 'benchmarks'
CONFIG = config_path('orientation_controller.yaml')
CONTROLLER = executable_path('orientation_controller')
BARE_NODES = BENCHMARKS / 'bare_nodes.py'

ROS_DOMAIN_ID_RANGE = (1, 101)

# Discovery of a process that was just started takes well under a second on an idle
# machine; the deadline leaves room for a machine that other test runs keep busy.
DISCOVERY_TIMEOUT = 30.0

# A node that ignores SIGINT for this long is killed.
STOP_TIMEOUT = 5.0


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


# Parameters every benchmarked controller gets on top of the shipped file: run.py's
# --controller-executor sets 'executor' here, to measure one executor against the other.
CONTROLLER_PARAMETERS = {}


def controller_command(namespace, **parameters):
    """Return the command line of the installed controller with the shipped parameter file."""
    return [str(CONTROLLER), '--ros-args', '--params-file', str(CONFIG),
            '-r', f'__ns:={namespace}'] + _parameter_arguments(
                {**CONTROLLER_PARAMETERS, **parameters})


def bare_node_command(kind, namespace, **parameters):
    """Return the command line of a node of benchmarks/bare_nodes.py: relay or timer."""
    return [sys.executable, str(BARE_NODES), kind, '--ros-args',
            '-r', f'__ns:={namespace}'] + _parameter_arguments(parameters)


def _parameter_arguments(parameters):
    arguments = []
    for name, value in parameters.items():
        text = ('true' if value else 'false') if isinstance(value, bool) else repr(value)
        arguments += ['-p', f'{name}:={text}']
    return arguments


@contextlib.contextmanager
def server_processes(named_commands, log_dir):
    """
    Start each (name, command) as a process, yield the list of Popen, stop them on exit.

    stdout and stderr go to <log_dir>/<name>.log. A process is stopped with SIGINT, as a
    user would, and killed when it has not exited after STOP_TIMEOUT.
    """
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    processes = []
    try:
        for name, command in named_commands:
            with open(log_dir / f'{name}.log', 'w') as log:
                processes.append(subprocess.Popen(
                    command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                    cwd=ROOT))
        yield processes
    finally:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in processes:
            try:
                process.wait(timeout=STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


@contextlib.contextmanager
def probe_and_servers(probe_name, commands, side, log_dir):
    """
    Start the server processes and a probe; yield (probe, processes, sides) once matched.

    commands is [(log name, namespace, command)], the controller first. side(probe,
    namespace) returns the probe's side of one server (actual_pub, desired_pub,
    command_sub); sides holds one per server. The yield waits until every actual_pub and
    command_sub has matched, and the controller's desired_pub: the bare nodes do not
    subscribe to desired_pose. The probe outlives the servers, so that it acknowledges the
    controller's last (zero) command at once instead of making it wait for the
    acknowledgement until its timeout.
    """
    with Probe(probe_name) as probe:
        with server_processes([(name, command) for name, _, command in commands],
                              log_dir) as processes:
            sides = [side(probe, namespace) for _, namespace, _ in commands]
            probe.wait_for_discovery([sides[0].desired_pub] + [s.actual_pub for s in sides],
                                     [s.command_sub for s in sides], processes)
            yield probe, processes, sides


def check_running(processes):
    """Raise RuntimeError when one of the processes has exited."""
    for process in processes:
        if process.poll() is not None:
            raise RuntimeError(f'{process.args[0]} exited with status {process.returncode}')


class Probe:
    """A node on a private Context, its executor, and helpers to spin it until something."""

    def __init__(self, name):
        """Initialise a Context and create the node and its executor."""
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients = {}

    def spin_until(self, condition, timeout, processes=()):
        """Spin until condition() holds or timeout s pass; return condition()."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() >= deadline:
                return bool(condition())
            check_running(processes)
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, duration):
        """Spin for duration s."""
        deadline = time.monotonic() + duration
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            self.executor.spin_once(timeout_sec=min(remaining, 0.01))

    def wait_for_discovery(self, publishers, subscriptions, processes=()):
        """Wait until every publisher and subscription has matched one peer, or raise."""
        def matched():
            return (all(p.get_subscription_count() >= 1 for p in publishers)
                    and all(s.get_publisher_count() >= 1 for s in subscriptions))

        if not self.spin_until(matched, DISCOVERY_TIMEOUT, processes):
            raise TimeoutError('the benchmark probe did not discover the server processes')

    def set_parameters(self, node_name, processes=(), **values):
        """Set parameters of the node node_name through its service; raise when refused."""
        client = self._clients.get(node_name)
        if client is None:
            client = self._clients[node_name] = self.node.create_client(
                SetParameters, f'{node_name}/set_parameters')
        if not self.spin_until(client.service_is_ready, DISCOVERY_TIMEOUT, processes):
            raise TimeoutError(f'no parameter service of {node_name}')
        future = client.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        if not self.spin_until(future.done, DISCOVERY_TIMEOUT, processes):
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
        self.context.try_shutdown()
        return False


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


def pose_msg(angle):
    """Return a PoseStamped in frame world, rotated by angle about the axis (1, 2, 2) / 3."""
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    s = math.sin(0.5 * angle) / 3.0
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = s, 2.0 * s, 2.0 * s, math.cos(0.5 * angle)
    return msg
