"""
A load generator: actual_pose at a high rate, each pose telling when it was sent.

    python -m orientation_controller.testing.load --namespace /load --rate 5000 ...

The orientation is a rotation about z by ``angle_at(send time)``, theta0 + omega (t - t0),
so a receiver (the controller's ``~/error``) tells from a pose which send it came from.
``pose_publisher_arguments`` gives the command line for ``processes.Executables.run``;
``publish_poses`` is the loop itself.
"""

import argparse
import array
import math
import signal
import sys
import time

from geometry_msgs.msg import PoseStamped
from orientation_controller.testing.spin import release_context
import rclpy
from rclpy.context import Context
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

# s: at most this long of poses goes out in one burst; a longer stall is not made up for.
LONGEST_BURST = 0.01
# s, slept between bursts.
BURST_GAP = 0.0005


def angle_at(t_ns, theta0, omega, t0_ns):
    """Return the angle about z (rad) of the pose sent at t_ns (system clock, ns)."""
    return theta0 + omega * (t_ns - t0_ns) * 1e-9


def publish_poses(namespace, rate, duration, theta0, omega, t0_ns, record=None):
    """
    Publish actual_pose (best effort) at rate Hz for duration s, or until SIGINT or SIGTERM.

    Poses go out in bursts between short sleeps; after a stall the missed ones are dropped,
    not sent late. With record (a path), the send times (int64 ns, system clock, in order)
    are written there at the end. Print and return the number published.
    """
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda signum, frame: stop.append(signum))
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('pose_publisher', namespace=namespace, context=context,
                             start_parameter_services=False)
    publisher = node.create_publisher(PoseStamped, 'actual_pose', QoSProfile(
        depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT))
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    orientation = msg.pose.orientation
    period_ns = int(1e9 / rate)
    longest_burst = max(1, int(rate * LONGEST_BURST))
    start = time.monotonic_ns()
    end = start + int(duration * 1e9)
    due_before = 0
    times = array.array('q')
    try:
        while not stop and time.monotonic_ns() < end:
            due = (time.monotonic_ns() - start) // period_ns + 1
            for _ in range(min(due - due_before, longest_burst)):
                t = time.time_ns()
                half = 0.5 * angle_at(t, theta0, omega, t0_ns)
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
                orientation.z, orientation.w = math.sin(half), math.cos(half)
                publisher.publish(msg)
                times.append(t)
            due_before = due
            time.sleep(BURST_GAP)
        if record is not None:
            with open(record, 'wb') as out:
                times.tofile(out)
        print(f'published {len(times)} poses in {(time.monotonic_ns() - start) * 1e-9:.3f} s',
              flush=True)
    finally:
        node.destroy_node()
        release_context(context)
    return len(times)


def pose_publisher_arguments(namespace, rate, duration, theta0, omega, t0_ns, record=None):
    """Return the command line that runs publish_poses with these arguments in a process."""
    arguments = [sys.executable, '-m', __name__, '--namespace', namespace, '--rate', rate,
                 '--duration', duration, '--theta0', theta0, '--omega', omega,
                 '--t0-ns', t0_ns]
    return [str(a) for a in arguments + (['--record', record] if record else [])]


def main(argv=None):
    """Publish poses as the command line says; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--namespace', default='/load')
    parser.add_argument('--rate', type=float, default=5000.0, help='poses per s')
    parser.add_argument('--duration', type=float, default=60.0, help='s')
    parser.add_argument('--theta0', type=float, default=0.0, help='rad, the angle at t0')
    parser.add_argument('--omega', type=float, default=0.1, help='rad/s')
    parser.add_argument('--t0-ns', type=int, help='system clock, ns (default: now)')
    parser.add_argument('--record', help='write the send times (int64 ns) to this file')
    args = parser.parse_args(argv)
    publish_poses(args.namespace, args.rate, args.duration, args.theta0, args.omega,
                  time.time_ns() if args.t0_ns is None else args.t0_ns, args.record)
    return 0


if __name__ == '__main__':
    sys.exit(main())
