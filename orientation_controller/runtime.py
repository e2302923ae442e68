"""Process entry point shared by the nodes: signals, spinning and the exit status."""

import gc
import inspect
import signal

from orientation_controller.parameters import ParameterSpec
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
import rclpy.logging
from rclpy.signals import SignalHandlerOptions

# The executors a node can be spun with (its read-only executor parameter). rclpy's
# SingleThreadedExecutor walks every entity of the node in Python on each spin; the
# EventsExecutor (C++) dispatches what rmw reports ready, and costs about a third of the
# CPU per command at 1 kHz (benchmarks/results.md). It is experimental in Jazzy, so the
# default one stays available.
EXECUTORS = {'events': EventsExecutor, 'single_threaded': SingleThreadedExecutor}
AUTO = 'auto'

# The default stays rclpy's own: a node on the EventsExecutor once failed to exit within 15 s
# of SIGINT (1 run in about 10 of a closed-loop test, not reproduced in 22 tries alone), and
# no cause is known yet.
EXECUTOR_PARAMETER = ParameterSpec(
    'executor', 'single_threaded',
    'rclpy executor that spins the node: events (rclpy.experimental.EventsExecutor, the '
    'cheapest), single_threaded (rclpy.executors.SingleThreadedExecutor, the default of '
    "rclpy's own spin), or auto: events on the wall clock, single_threaded with "
    'use_sim_time', constraints=', '.join((AUTO, *EXECUTORS)), read_only=True)


def check_executor(name, allow_auto=True):
    """Return name when it names an executor of EXECUTORS (or auto), else raise ValueError."""
    names = (AUTO, *EXECUTORS) if allow_auto else tuple(EXECUTORS)
    if name not in names:
        raise ValueError(f'executor must be one of {names}, got {name!r}')
    return name


def executor_name_for(node):
    """
    Return the executor the node's executor parameter chooses, auto resolved.

    auto takes the EventsExecutor on the wall clock and the SingleThreadedExecutor with
    use_sim_time: on simulated time the EventsExecutor's timers manager re-reads its timers
    on every clock jump and can dispatch one twice, after which rcl skips its next period
    (seen here after a backward jump: two commands at 1.01 s and none at 1.02 s).
    """
    if not node.has_parameter('executor'):
        # A node without the parameter (the benchmarks' bare nodes) gets rclpy's default.
        return 'single_threaded'
    name = check_executor(node.get_parameter('executor').value)
    if name != AUTO:
        return name
    return 'single_threaded' if node.get_parameter('use_sim_time').value else 'events'


def argument_free(method):
    """
    Return a timer callback that calls method() and says up front that it takes nothing.

    The EventsExecutor asks inspect.signature() of a timer callback on every call, to know
    whether to pass a TimerInfo: 10 us for a bound method here, 2 us for a function that
    carries its __signature__, which at 1 kHz is 3 % of the controller's CPU.
    """
    def call():
        return method()
    call.__signature__ = inspect.Signature()
    return call


def make_executor(name, context=None):
    """Return a new executor of the kind name (a key of EXECUTORS) on context."""
    return EXECUTORS[check_executor(name, allow_auto=False)](context=context)


def run_node(node_factory, args=None, before_exit=None):
    """
    Spin the node that node_factory() makes until SIGINT or SIGTERM; return the exit status.

    rclpy's own signal handlers shut the context down before anything can be published, so
    they are replaced by ones that only end the loop, after which before_exit(node), if given,
    can still publish. A node that cannot start (a bad parameter) logs why and returns 1.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []

    def request_stop(signum, frame):
        stop.append(signum)

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, request_stop)
    try:
        node = node_factory()
    except (ParameterException, ValueError) as error:
        rclpy.logging.get_logger('startup').fatal(f'invalid parameters: {error}')
        rclpy.try_shutdown()
        return 1
    # What start-up allocated lives as long as the process: moved out of the collector's
    # reach, it no longer lengthens the collections that would stall the control loop.
    gc.freeze()
    executor = make_executor(executor_name_for(node))
    executor.add_node(node)
    try:
        while not stop:
            # A bounded wait returns to Python, where the signal handlers run. A context shut
            # down from elsewhere raises ExternalShutdownException from spin_once.
            executor.spin_once(timeout_sec=0.1)
        if before_exit is not None:
            before_exit(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
