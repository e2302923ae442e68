"""
Latency in event-driven mode: actual_pose in, cmd_vel out, controller against a bare relay.

Both servers run at the same time, on namespaces of their own: the installed controller with
the shipped parameter file, control_rate 0 and pose_timeout 0, and the bare relay of
bare_nodes.py. One probe node publishes a PoseStamped to one of them and times, with
time.perf_counter_ns(), the arrival of the Twist it causes; one message is in flight at a
time. The targets alternate sample by sample, in ABBA order, so that the machine's load,
which drifts, affects both alike; a warm-up of the same kind comes first.
"""

import gc
import os
import time

import common
from geometry_msgs.msg import PoseStamped, Twist
from rclpy.qos import QoSProfile, ReliabilityPolicy

# One sample waits at most this long for its command; a pose that the best-effort link
# lost is then counted and the sample taken again. The first pose after discovery is often
# lost (the server's reader matches after the probe's writer): the smoke run waits less.
SAMPLE_TIMEOUT = {'full': 1.0, 'smoke': 0.1}

# Between samples the probe sleeps this long, so that each pose finds the server idle in
# its wait: back-to-back samples would also time the server's work after its publish (its
# executor rebuilding the wait set), which is throughput, not latency. 2 ms is far longer
# than that work and short enough for 4000 samples in seconds.
SAMPLE_GAP = 0.002

# After a lost sample, a late command would be taken for the next one's: this long is
# drained first.
DRAIN_TIME = 0.05

SAMPLES = {'full': 2000, 'smoke': 40}
WARM_UP = {'full': 200, 'smoke': 10}

# Samples of each target between two republications of desired_pose.
REFRESH = 200


class _Target:
    """The probe's publishers and subscription for one server."""

    def __init__(self, probe, namespace):
        node = probe.node
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.namespace = namespace
        self.actual_pub = node.create_publisher(
            PoseStamped, f'{namespace}/actual_pose',
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.desired_pub = node.create_publisher(
            PoseStamped, f'{namespace}/desired_pose', reliable)
        self.command_sub = node.create_subscription(
            Twist, f'{namespace}/cmd_vel', self._on_command,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.arrival = None
        self.samples = []
        self.lost = 0

    def _on_command(self, msg):
        self.arrival = time.perf_counter_ns()


def _sample(probe, target, msg, timeout):
    """Publish msg to target, spin until its command arrives; return ns, or None if lost."""
    target.arrival = None
    executor = probe.executor
    deadline = time.monotonic() + timeout
    start = time.perf_counter_ns()
    target.actual_pub.publish(msg)
    while target.arrival is None:
        if time.monotonic() > deadline:
            target.lost += 1
            probe.spin_for(DRAIN_TIME)
            return None
        executor.spin_once(timeout_sec=timeout)
    return target.arrival - start


def _take(probe, targets, count, record, processes, timeout):
    """
    Take count samples from each target, alternating ABBA sample by sample.

    Alternating single samples, rather than blocks, lets both targets meet the same load,
    which on a shared machine sets the tail (p99) far more than the nodes do. The samples
    go to target.samples when record.
    """
    for i in range(count):
        if i % REFRESH == 0:
            # Republished away from the timed samples, in case the first one went out
            # before the server's reader had matched.
            for target in targets:
                target.desired_pub.publish(common.pose_msg(0.0))
            probe.spin_for(0.01)
        common.check_running(processes)
        for target in (targets if i % 2 == 0 else targets[::-1]):
            while True:
                time.sleep(SAMPLE_GAP)
                latency = _sample(probe, target, common.pose_msg(1.0 + 0.001 * (i % 1000)),
                                  timeout)
                if latency is not None:
                    break
            if record:
                target.samples.append(latency)


def run(log_dir, smoke=False):
    """Return {'controller': ns samples, 'relay': ns samples, 'lost': {...}}."""
    mode = 'smoke' if smoke else 'full'
    prefix = f'/bench_latency_{os.getpid()}'
    controller_ns, relay_ns = f'{prefix}/controller', f'{prefix}/relay'
    commands = [
        ('latency_controller', controller_ns, common.controller_command(
            controller_ns, control_rate=0.0, pose_timeout=0.0)),
        ('latency_relay', relay_ns, common.bare_node_command('relay', relay_ns)),
    ]
    with common.probe_and_servers('latency_probe', commands, _Target, log_dir) as (
            probe, processes, targets):
        controller, relay = targets
        _take(probe, targets, WARM_UP[mode], False, processes, SAMPLE_TIMEOUT[mode])
        # The probe's own collections would add pauses to either target's figures.
        gc.collect()
        gc.disable()
        try:
            _take(probe, targets, SAMPLES[mode], True, processes, SAMPLE_TIMEOUT[mode])
        finally:
            gc.enable()
        return {'controller': controller.samples, 'relay': relay.samples,
                'lost': {'controller': controller.lost, 'relay': relay.lost}}
