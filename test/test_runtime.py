"""runtime.run_node: start-up errors exit 1 untraced; a signal ends the process in time."""

import signal
import subprocess
import sys

from orientation_controller.installation import executable_path
import pytest

# A node spun by run_node on an executor that never returns from spin_once (the main thread
# never gets back to the loop that would see the stop request) or from shutdown (teardown
# hangs after the node stopped), with a 1 s deadline.
HANGING_NODE = """
import sys, threading
import rclpy
from orientation_controller import runtime
where = sys.argv[1]
runtime.EXIT_DEADLINE = 1.0
class Hanging:
    def __init__(self, executor):
        self.executor, self.add_node = executor, executor.add_node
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


# (where it hangs, exit status, when the deadline passed, the frame the stack dump names)
HANGS = [('teardown', 0, 'after the node stopped', 'shutdown'),
         ('spin', 1, 'before the node stopped', 'spin_once')]


def test_a_hang_after_the_signal_ends_the_process_with_a_stack_dump(ros_env, tmp_path):
    """A hang in teardown exits 0 (the node had stopped), in spin_once 1; both say where."""
    # The two run side by side, each waiting out its own deadline.
    procs = {}
    try:
        for where, *_ in HANGS:
            with open(tmp_path / f'{where}.log', 'w') as log:
                procs[where] = subprocess.Popen(
                    [sys.executable, '-c', HANGING_NODE, where], env=ros_env,
                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=log, text=True,
                    cwd=tmp_path)
        for where, proc in procs.items():
            assert proc.stdout.readline() == 'spinning\n', (tmp_path / f'{where}.log').read_text()
            proc.send_signal(signal.SIGINT)
        for where, status, when, frame in HANGS:
            exit_status, log = procs[where].wait(timeout=EXIT_WAIT), (
                tmp_path / f'{where}.log').read_text()
            assert exit_status == status, log
            assert f'the process did not end within 1 s of the signal ({when})' in log, log
            # The stack dump names where the main thread hung.
            assert f' in {frame}\n' in log, log
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()


@pytest.mark.parametrize('arguments, message', [
    (['-p', 'gains:=[3.0,', '3.0,', '3.0]'],
     '[orientation_controller]: cannot parse the command line: '),
    (['-p', 'control_rate:=1e9'],
     '[orientation_controller]: invalid parameters: control_rate: start-up value '
     '1000000000.0 refused: outside its range 0.0 to 5000.0'),
], ids=['unquoted_list', 'out_of_range'])
def test_a_start_up_error_exits_1_under_the_node_name_without_a_traceback(
        ros_env, arguments, message):
    """An unparsable line says what to quote, a refused value its range: fatal, no traceback."""
    result = subprocess.run(
        [str(executable_path('orientation_controller')), '--ros-args', *arguments],
        env=ros_env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
        timeout=EXIT_WAIT)
    output = result.stdout + result.stderr
    assert result.returncode == 1, output
    assert message in output, output
    assert 'Traceback' not in output and '[startup]' not in output, output
    if arguments[1].startswith('gains'):
        assert "quoted whole, e.g. -p 'gains:=[3.0, 3.0, 3.0]'" in output, output
