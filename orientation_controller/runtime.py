"""Process entry point shared by the nodes: signals, spinning and the exit status."""

import gc
import signal

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
import rclpy.logging
from rclpy.signals import SignalHandlerOptions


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
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            # A bounded wait returns to Python, where the signal handlers run.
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
