"""
The package's installed executables, started as ros2 run would and stopped by a signal.

Used by the tests, the benchmarks and the demo: ``Executables`` starts each process with
its shipped parameter file and a log of its own, ``stop`` signals and waits for them.
"""

from pathlib import Path
import signal
import subprocess

from orientation_controller.installation import config_path, executable_path
from orientation_controller.testing.spin import wait_until

# The shipped parameter file of each installed executable.
CONFIG_FILES = {'mock_plant': 'mock_plant.yaml',
                'orientation_controller': 'orientation_controller.yaml',
                'managed_orientation_controller': 'orientation_controller.yaml'}

# s, from a signal until the process has exited (the executables take well under a second;
# the rest is room for a loaded machine).
EXIT_WAIT = 15.0


def ros_arguments(name, *arguments, config=None):
    """Return the command line of the installed executable name with its parameter file."""
    exe = executable_path(name)
    if not exe.is_file():
        raise FileNotFoundError(f'{exe} is not installed: run make venv, or colcon build')
    params = config_path(config or CONFIG_FILES[name])
    return [str(exe), '--ros-args', '--params-file', str(params), *map(str, arguments)]


class Executables:
    """
    Processes, each logging to a file of its own; on exit, kills what is left.

    env: the environment of every process (the ROS graph it joins); log_dir: where the logs
    go. Used as a context manager.
    """

    def __init__(self, env, log_dir):
        """Start nothing yet."""
        self.env = env
        self.log_dir = Path(log_dir)
        self.processes = []

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, *exc_info):
        """Kill and wait for every process still running."""
        for process in self.processes:
            if process.poll() is None:
                process.kill()
                process.wait()

    def run(self, args, name, cwd=None, env=None):
        """
        Start args as a process whose output goes to <log_dir>/<n>-<name>.log; return it.

        The process gets log_path and log(), which returns what it has logged so far.
        """
        path = self.log_dir / f'{len(self.processes)}-{name}.log'
        with open(path, 'w') as log:
            process = subprocess.Popen(
                [str(arg) for arg in args], env=self.env if env is None else env, cwd=cwd,
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        process.log_path = path
        process.log = path.read_text
        self.processes.append(process)
        return process

    def start(self, name, *arguments, config=None):
        """
        Start the installed executable name with its shipped parameter file; return it.

        arguments: more --ros-args arguments (-p name:=value, -r __ns:=/ns, ...); config:
        another shipped parameter file than CONFIG_FILES[name].
        """
        return self.run(ros_arguments(name, *arguments, config=config), name)


def stop(*processes, signum=signal.SIGINT, returncode=0, timeout=EXIT_WAIT, wait=None):
    """
    Signal each process, wait until all have exited, assert each exit status; kill the rest.

    wait(condition, timeout) -> bool, if given, waits meanwhile (a probe that spins, so
    that it goes on recording); by default the processes are waited for alone. A process
    that does not exit within timeout s is killed and fails the assertion, with its log.
    """
    try:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signum)
        exited = (wait or wait_until)(
            lambda: all(process.poll() is not None for process in processes), timeout)
        for process in processes:
            assert exited and process.poll() is not None, (
                f'no exit within {timeout} s of {signum!r}:\n{_log_of(process)}')
            if returncode is not None:
                assert process.returncode == returncode, (
                    f'exit status {process.returncode}:\n{_log_of(process)}')
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait()


def _log_of(process):
    log = getattr(process, 'log', None)
    return log() if log is not None else ''
