"""The harness's contract: isolated from the shell's ROS graph, loud on a refusal."""

import threading

from geometry_msgs.msg import PoseStamped, Twist, Vector3Stamped
from helpers import ProbeNode, quaternion_about, TILTED
from orientation_controller.testing import Harness, ParameterRefused
import pytest

FOREIGN_RATE = 200.0  # Hz, of each foreign message
MARKER = (7.0, -7.0, 7.0)  # the foreign error and command: no loop of the harness gives it
TOPIC_TYPES = {'cmd_vel': Twist, 'orientation_controller/error': Vector3Stamped,
               'actual_pose': PoseStamped}
ALL_TOPICS = tuple(TOPIC_TYPES)


class ForeignTraffic(ProbeNode):
    """A node of the shell's graph publishing MARKER on the loop's topics, spun in a thread."""

    def __init__(self, context, topics):
        super().__init__(context, 'foreign_loop')
        self.published = 0
        # MARKER as error and command, and a body turned half a turn.
        command, error, pose = Twist(), Vector3Stamped(), PoseStamped()
        command.angular.x, command.angular.y, command.angular.z = MARKER
        error.vector.x, error.vector.y, error.vector.z = MARKER
        pose.pose.orientation.x, pose.pose.orientation.w = 1.0, 0.0
        messages = dict(zip(ALL_TOPICS, (command, error, pose)))
        self._publishers = [(self.node.create_publisher(TOPIC_TYPES[t], t, 10), messages[t])
                            for t in topics]
        self.node.create_timer(1.0 / FOREIGN_RATE, self._publish)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def _publish(self):
        for publisher, msg in self._publishers:
            publisher.publish(msg)
        self.published += 1

    def destroy(self):
        self.executor.shutdown()
        self._thread.join(timeout=5.0)
        self.node.destroy_node()


@pytest.fixture
def foreign(make_context):
    """Return start(topics): foreign traffic on this run's domain, stopped after the test."""
    started = []

    def start(topics=ALL_TOPICS):
        started.append(ForeignTraffic(make_context(), topics))
        return started[-1]
    yield start
    for traffic in started:
        traffic.destroy()


def wait_until_heard(context, topics=ALL_TOPICS):
    """Wait until a node created now on the shell's graph (as a harness on it) hears topics."""
    witness = ProbeNode(context, 'witness')
    heard = set()
    for topic in topics:
        witness.node.create_subscription(
            TOPIC_TYPES[topic], topic, lambda msg, topic=topic: heard.add(topic), 10)
    try:
        assert witness.spin_until(lambda: heard == set(topics)), f'heard only {heard}'
    finally:
        witness.destroy()


def lockstep_records(witness_context=None):
    """Return the records of a noisy lockstep run, started once witness_context hears traffic."""
    with Harness(controller={'gains': [3.0] * 3}, plant={'orientation_noise': 1e-3},
                 sim_time=True) as h:
        if witness_context is not None:
            wait_until_heard(witness_context)
        h.set_target(quaternion_about(TILTED, 1.0))
        h.advance(0.5)
        return h.errors(), h.commands(), h.true_errors()


def test_a_default_harness_records_nothing_of_foreign_traffic_and_is_not_moved_by_it(foreign):
    """Real time beside a foreign loop: every error and command is its own, the body at rest."""
    traffic = foreign()
    with Harness() as h:
        h.set_target((0.0, 0.0, 0.0, 1.0))
        published = traffic.published
        # The wait ends on the foreign node's own count: it has published meanwhile.
        assert h.wait_for(lambda: len(h.errors()) >= 50
                          and traffic.published > published + 20, timeout=30.0)
        errors, commands = h.errors(), h.commands()
        orientation = h.plant.orientation_at(h.plant.get_clock().now().nanoseconds)
    assert {e for _, e in errors} == {(0.0, 0.0, 0.0)}
    assert commands and {w for _, w in commands} == {(0.0, 0.0, 0.0)}
    assert orientation == (0.0, 0.0, 0.0, 1.0)


def test_lockstep_records_are_bit_identical_with_and_without_foreign_traffic(
        foreign, make_context):
    """The same lockstep scenario beside a foreign loop records exactly what it does alone."""
    alone = lockstep_records()
    traffic = foreign()
    beside = lockstep_records(make_context())
    assert traffic.published > 0
    assert beside == alone
    assert len(alone[0]) == 50


def test_a_harness_not_isolated_joins_the_shell_graph(foreign):
    """Harness(isolated=False) is on the shell's domain: it records the foreign ~/error."""
    foreign(['orientation_controller/error'])
    with Harness(isolated=False) as h:
        assert h.wait_for(lambda: any(e == MARKER for _, e in h.errors()), timeout=30.0)
        assert h.controller.count_publishers('/orientation_controller/error') == 2


def test_set_parameters_raises_the_node_reason_on_a_refusal_or_returns_the_results():
    """A refused value raises ParameterRefused with the reason; check=False returns it."""
    with Harness(sim_time=True) as h:
        results = h.set_parameters(h.controller, check=False, control_rate=1e9)
        assert [r.successful for r in results] == [False]
        reason = results[0].reason
        assert 'control_rate' in reason
        with pytest.raises(ParameterRefused) as refused:
            h.set_parameters(h.controller, control_rate=1e9)
        assert str(refused.value) == reason
        with pytest.raises(ParameterRefused, match='command_frame'):
            h.set_parameters(h.plant, command_frame='sideways')
        assert h.controller.get_parameter('control_rate').value == 100.0
