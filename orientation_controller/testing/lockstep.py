"""
Lockstep on simulated time: every timer of a set of nodes fired in order, instant by instant.

Every node runs with ``use_sim_time``, and the scheduler owns their ``/clock``.
``advance(seconds)`` steps simulated time from one timer's due time to the next; at each
instant it fires the due timers node by node, in the order given, and delivers every message
they published (and every message those caused) before the clock moves on. Nothing then
depends on the machine's speed: the same scenario gives bit-identical records in every run.

It works through the nodes' public rclpy interface: ``node.timers``, ``node.subscriptions``
and ``node.publishers``, whose callbacks and publish methods it wraps to count what is sent,
taken and called.
"""

import time

from builtin_interfaces.msg import Time
from orientation_controller.testing.spin import spin_until
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

# Wall-clock bound on one lockstep delivery or clock update, which takes microseconds to
# milliseconds: past it a message was lost, which lockstep must not hide.
WALL_TIMEOUT = 10.0


class LockstepScheduler:
    """
    Fires the timers of nodes on simulated time and delivers what they publish.

    context: the nodes' rclpy Context; executors: {node: its executor}; clock_topic: the
    topic the nodes read as /clock; order(): the nodes in the order their timers fire at
    an instant where several are due.
    """

    def __init__(self, context, executors, clock_topic, order):
        """Create the clock publisher; instrument() must follow once the nodes exist."""
        self._executors = executors
        self._order = order
        self.clock_topic = clock_topic
        self._clock_node = Node('harness_clock', context=context, start_parameter_services=False)
        self.clock_publisher = self._clock_node.create_publisher(Clock, clock_topic, 10)
        self.now_ns = 0
        self._sent, self._taken, self._calls = {}, {}, {}
        self._instrumented = set()
        self._deferred = {node: [] for node in executors}
        self._phase = None

    @property
    def nodes(self):
        """Return the scheduled nodes."""
        return list(self._executors)

    def destroy(self):
        """Shut the executors down and destroy the clock's node; the nodes are the caller's."""
        for executor in self._executors.values():
            executor.shutdown()
        self._clock_node.destroy_node()

    def spin_until(self, condition, timeout, nodes=None):
        """Spin the given nodes (all by default) until condition(), without moving time."""
        return spin_until([self._executors[n] for n in (nodes or self.nodes)], condition,
                          timeout)

    def instrument(self):
        """
        Count what the nodes publish and take, per topic, to know what is in flight.

        Each subscription (but the clock's) counts the messages it takes, and each publisher
        on a topic that one of them reads counts what it sends; a topic is delivered when
        every reader has taken all that was sent. Each timer counts its calls, and its
        callback runs only in its node's phase of an instant: an executor spun to deliver a
        message may run a timer that is due already (the EventsExecutor runs timers from a
        thread of its own), and that call is deferred to the node's phase, at the same
        simulated time. Call it again after a parameter change, which can replace a
        publisher or a timer.
        """
        for node in self.nodes:
            for timer in node.timers:
                if timer not in self._instrumented:
                    self._instrumented.add(timer)
                    self._calls[timer] = 0
                    timer.callback = self._phased(node, timer, timer.callback)
            for sub in node.subscriptions:
                if sub in self._instrumented or sub.topic_name == self.clock_topic:
                    continue
                self._instrumented.add(sub)
                key = (node, sub.topic_name)
                self._taken.setdefault(key, 0)
                sub.callback = self._counting_callback(key, sub.callback)
        topics = {topic for _, topic in self._taken}
        for node in self.nodes:
            for pub in node.publishers:
                if pub in self._instrumented or pub.topic_name not in topics:
                    continue
                self._instrumented.add(pub)
                self._sent.setdefault(pub.topic_name, 0)
                pub.publish = self._counting_publish(pub.topic_name, pub.publish)

    def _phased(self, node, timer, callback):
        def phased():
            self._calls[timer] += 1
            if self._phase is node:
                return callback()
            self._deferred[node].append(callback)
        return phased

    def _counting_callback(self, key, callback):
        def counted(msg):
            self._taken[key] += 1
            return callback(msg)
        return counted

    def _counting_publish(self, topic, publish):
        def counted(msg):
            self._sent[topic] += 1
            return publish(msg)
        return counted

    def _behind(self):
        return [(node, topic) for (node, topic), taken in self._taken.items()
                if taken < self._sent.get(topic, 0)]

    def deliver(self):
        """Spin the readers until every message in flight is taken; raise if one is lost."""
        deadline = time.monotonic() + WALL_TIMEOUT
        while True:
            behind = self._behind()
            if not behind:
                return
            if time.monotonic() >= deadline:
                raise RuntimeError('lockstep: messages not delivered: ' + ', '.join(sorted(
                    f'{topic} to {node.get_name()}' for node, topic in behind)))
            for node in {node for node, _ in behind}:
                self._executors[node].spin_once(timeout_sec=0.001)

    def step_to(self, t_ns):
        """Move /clock to t_ns, fire the due timers node by node, deliver what they send."""
        sec, nanosec = divmod(t_ns, 1_000_000_000)
        # The timers due at t_ns, and the calls each will have made once it has run.
        due = {timer: self._calls[timer] + 1 for node in self.nodes for timer in node.timers
               if not timer.is_canceled() and timer.time_until_next_call() <= t_ns - self.now_ns}
        self._phase = None
        self.clock_publisher.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
        for node in self.nodes:
            if not self.spin_until(lambda: node.get_clock().now().nanoseconds == t_ns,
                                   WALL_TIMEOUT, [node]):
                raise RuntimeError(f'lockstep: {node.get_name()} did not receive the clock')
        self.now_ns = t_ns
        order = self._order()
        self._run_phases(order, due)
        # A timer run while a later node was delivered to is deferred to that node's phase;
        # one deferred to a node whose phase had passed gets another round at this instant.
        while any(self._deferred[node] for node in order):
            self._run_phases(order, due)
        self._phase = None

    def _run_phases(self, order, due):
        """
        Run each node's due timer callbacks in turn, delivering after each.

        A timer is done once it has been called as often as due says, which does not depend
        on how the executor finds it ready.
        """
        for node in order:
            self._phase = node
            executor = self._executors[node]
            deadline = time.monotonic() + WALL_TIMEOUT
            deferred = self._deferred[node]
            while True:
                while deferred:
                    deferred.pop(0)()
                    self.deliver()
                if all(self._calls[timer] >= calls for timer, calls in due.items()
                       if timer in node.timers):
                    break
                if time.monotonic() >= deadline:
                    raise RuntimeError(f'lockstep: a timer of {node.get_name()} did not run')
                executor.spin_once(timeout_sec=0.001)
                self.deliver()

    def next_due_ns(self):
        """Return the simulated time of the next timer due on any node."""
        waits = [timer.time_until_next_call() for node in self.nodes for timer in node.timers
                 if not timer.is_canceled()]
        return self.now_ns + max(1, min(w for w in waits if w is not None))

    def advance(self, seconds):
        """Move simulated time forward by seconds, instant by instant."""
        end = self.now_ns + round(seconds * 1e9)
        while self.now_ns < end:
            self.step_to(min(self.next_due_ns(), end))

    def advance_until(self, condition, timeout):
        """Step instants until condition() holds or timeout simulated s pass; return its value."""
        end = self.now_ns + round(timeout * 1e9)
        while True:
            value = condition()
            if value or self.now_ns >= end:
                return value
            self.step_to(min(self.next_due_ns(), end))
