"""runtime.run_node: the process ends within its deadline of a signal, whatever hangs."""

import signal
import subprocess
import sys

import pytest

# A node spun by run_node on an executor that never returns from spin_once (the main thread
# never gets back to the loop that would see the stop request) or from shutdown (teardown
# hangs after the node stopped), with a 1 s deadline.
HANGING_NODE = """
import sys
import threading

import rclpy
from orientation_controller import runtime

where = sys.argv[1]
runtime.EXIT_DEADLINE = 1.0


class Hanging:
    def __init__(self, executor):
        self.executor = executor

    def add_node(self, node):
        self.executor.add_node(node)

    def spin_once(self, timeout_sec=None):
        print('spinning', flush=True)
        if where == 'spin':
            threading.Event().wait()
        self.executor.spin_once(timeout_sec=timeout_sec)

    def shutdown(self):
        if where == 'teardown':
            threading.Event().wait()
        self.executor.shutdown()


make_executor = runtime.make_executor
runtime.make_executor = lambda name, context=None: Hanging(make_executor(name, context))
sys.exit(runtime.run_node(lambda: rclpy.create_node('hanging'), sys.argv[:1]))
"""

# Start-up (the interpreter, rclpy, a participant) plus the 1 s deadline, on a loaded machine.
EXIT_WAIT = 30.0


@pytest.mark.parametrize('where, status, when, frame', [
    ('teardown', 0, 'after the node stopped', 'shutdown'),
    ('spin', 1, 'before the node stopped', 'spin_once')])
def test_a_hang_after_the_signal_ends_the_process_with_a_stack_dump(
        ros_env, where, status, when, frame, tmp_path):
    """A hang in teardown exits 0 (the node had stopped), in spin_once 1; both say where."""
    log_path = tmp_path / 'hanging.log'
    with open(log_path, 'w') as log:
        proc = subprocess.Popen(
            [sys.executable, '-c', HANGING_NODE, where], env=ros_env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=log, text=True, cwd=tmp_path)
    try:
        assert proc.stdout.readline() == 'spinning\n', log_path.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=EXIT_WAIT) == status, log_path.read_text()
        log = log_path.read_text()
        assert f'the process did not end within 1 s of the signal ({when})' in log, log
        # The stack dump names where the main thread hung.
        assert f' in {frame}\n' in log, log
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
