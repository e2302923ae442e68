"""Process entry point shared by the nodes: signals, spinning and the exit status."""

import faulthandler
import gc
import inspect
import os
import signal
import sys
import threading
import time

from orientation_controller.parameters import check_choice, EXECUTOR_NAMES
from orientation_controller.rclpy_private import RCLError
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

# From the first SIGINT or SIGTERM, the process ends within this many seconds whatever hangs.
# Teardown takes well under a second here (one zero command acknowledged, then the endpoints
# destroyed); a supervisor that escalates to SIGKILL usually waits 10 s or more.
EXIT_DEADLINE = 5.0


def check_executor(name, allow_auto=True):
    """Return name when it names an executor of EXECUTORS (or auto), else raise ValueError."""
    return check_choice('executor', name, EXECUTOR_NAMES if allow_auto else tuple(EXECUTORS))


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


def without_timer_info(method):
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


def exit_after_signal(deadline, stopped):
    """
    From the first signal on, end the process within deadline s, whatever does not return.

    A thread learns of the signal from the C-level handler's wakeup fd, so it also fires when
    the main thread never returns to Python to run the Python handler. If the process is
    still there at the deadline, it dumps every thread's stack to stderr (where it hung) and
    exits: status 0 when stopped() says the node stopped (its zero command is out), else 1.
    """
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)

    def watch():
        # The wakeup fd carries the number of each signal that has a Python handler.
        while os.read(read_fd, 1)[0] not in (signal.SIGINT, signal.SIGTERM):
            pass
        time.sleep(deadline)
        status = 0 if stopped() else 1
        sys.stderr.write(
            f'[FATAL] the process did not end within {deadline:g} s of the signal '
            f'({"after" if status == 0 else "before"} the node stopped); exiting with status '
            f'{status}. Where each thread was:\n')
        faulthandler.dump_traceback(all_threads=True)
        sys.stderr.flush()
        os._exit(status)

    threading.Thread(target=watch, name='exit_after_signal', daemon=True).start()


def run_node(node_factory, node_name, args=None, before_exit=None):
    """
    Spin the node that node_factory() makes until SIGINT or SIGTERM; return the exit status.

    rclpy's own signal handlers shut the context down before anything can be published, so
    they are replaced by ones that only end the loop, after which before_exit(node), if given,
    can still publish. A command line that rcl cannot parse, or a node that cannot start (a
    bad parameter), is logged under node_name, without a traceback, and returns 1. From the
    signal on, the process ends within EXIT_DEADLINE s (see exit_after_signal).
    """
    logger = rclpy.logging.get_logger(node_name)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:
        logger.fatal(
            f'cannot parse the command line: {error}. A value with spaces must be quoted '
            "whole, e.g. -p 'gains:=[3.0, 3.0, 3.0]'")
        return 1
    stop = []
    stopped = []

    def request_stop(signum, frame):
        stop.append(signum)

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, request_stop)
    exit_after_signal(EXIT_DEADLINE, lambda: bool(stopped))
    try:
        node = node_factory()
    except (ParameterException, ValueError) as error:
        logger.fatal(f'invalid parameters: {error}')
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
        stopped.append(True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
