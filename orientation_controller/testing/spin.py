"""One way to wait while spinning: bounded turns of executors until a condition holds."""

import threading
import time

# s: the bound on waiting for what takes milliseconds (discovery, a message, a service
# call), with room for a loaded 2-core machine; the wait ends at the event.
WAIT = 30.0
FEED_PERIOD = 0.02  # s, between two calls of a feed while spinning
SPIN_TIMEOUT = 0.002  # s, of one turn of an executor


def spin_until(executors, condition, timeout=WAIT, feed=None, feed_period=FEED_PERIOD,
               check=None):
    """
    Give each executor a turn until condition() holds or timeout s pass; return condition().

    feed, if given, is called at once and then every feed_period s, to publish meanwhile;
    check, if given, is called before each turn and may raise (a process that exited).
    """
    deadline = time.monotonic() + timeout
    next_feed = time.monotonic()
    while not condition():
        if check is not None:
            check()
        now = time.monotonic()
        if now >= deadline:
            return bool(condition())
        if feed is not None and now >= next_feed:
            feed()
            next_feed = now + feed_period
        for executor in executors:
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
    return True


def release_context(context):
    """
    Shut an rclpy Context down and destroy it, releasing its DDS participant now.

    rclpy's shutdown keeps the participant, and its threads, until the context is destroyed
    or garbage collected; a process that makes many contexts (a test session, the demo run
    in it) would otherwise hold them all on its domain.
    """
    context.try_shutdown()
    context.destroy()


def wait_until(condition, timeout, poll=SPIN_TIMEOUT):
    """Poll condition() without spinning until it holds or timeout s pass; return its value."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(poll)


class BackgroundSpinner:
    """An executor that spins nodes in a daemon thread until stop()."""

    def __init__(self, executor, nodes):
        """Add the nodes to executor and start spinning them."""
        self.executor = executor
        for node in nodes:
            executor.add_node(node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, name='spinner', daemon=True)
        self._thread.start()

    def _spin(self):
        while self._running and self.executor.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def stop(self):
        """End the thread and shut the executor down."""
        self._running = False
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
