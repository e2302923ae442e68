"""The installed executables as ros2 run starts them: start, signals, exit status, the graph."""

import signal

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Quaternion, Transform, Twist
from helpers import (
    angular, Executables, IDENTITY, key_values, parameter_msg, pose_msg, Probe, ProbeNode,
    Q_ACTUAL, Q_DESIRED, quaternion_about, stop, TILTED)
import numpy as np
from orientation_controller.control_law import error_vector_from_quaternions
from orientation_controller.core import ZERO
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

SIGNALS = {'/sigint': signal.SIGINT, '/sigterm': signal.SIGTERM}
BEST_EFFORT = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


@pytest.mark.parametrize('name', ['orientation_controller', 'mock_plant'])
def test_executable_starts_and_exits_0_on_sigint_and_on_sigterm(
        make_context, ros_env, tmp_path, name):
    """Two processes start and exit 0, on SIGINT and SIGTERM; the controller's last: one zero."""
    probe = ProbeNode(make_context(), 'signal_probe')
    node = probe.node
    commands, poses, inputs = {ns: [] for ns in SIGNALS}, {ns: [] for ns in SIGNALS}, []
    for ns in SIGNALS:
        node.create_subscription(Twist, f'{ns}/cmd_vel', commands[ns].append, 100)
        if name == 'mock_plant':
            node.create_subscription(PoseStamped, f'{ns}/actual_pose', poses[ns].append,
                                     BEST_EFFORT)
        else:
            inputs += [(node.create_publisher(PoseStamped, f'{ns}/{topic}', qos), q)
                       for topic, qos, q in (('actual_pose', BEST_EFFORT, Q_ACTUAL),
                                             ('desired_pose', 10, IDENTITY))]

    def feed():
        for publisher, q in inputs:
            publisher.publish(pose_msg(q))

    def started(ns):
        return bool(poses[ns]) if name == 'mock_plant' else len(commands[ns]) >= 3
    with Executables(ros_env, tmp_path) as executables:
        processes = {ns: executables.start(name, '-r', f'__ns:={ns}') for ns in SIGNALS}

        def alive():
            for process in processes.values():
                assert process.poll() is None, f'exited early:\n{process.log()}'
        try:
            assert probe.spin_until(lambda: all(map(started, SIGNALS)), feed=feed, check=alive)
            for ns, signum in SIGNALS.items():
                before = len(commands[ns])
                stop(processes[ns], signum=signum,
                     wait=lambda condition, timeout: probe.spin_until(condition, timeout, feed))
                if name == 'orientation_controller':
                    # The zero command was acknowledged before the exit: it is queued here.
                    assert probe.spin_until(lambda: angular(commands[ns][-1]) == ZERO)
                    assert [angular(c) for c in commands[ns]].count(ZERO) == 1, before
        finally:
            probe.destroy()


def test_stamped_command_switched_live_warns_about_cmd_vel_subscribers_of_the_other_type(
        make_context, ros_env, tmp_path):
    """After stamped_command true, a Twist reader of cmd_vel is counted, warned and logged."""
    probe = Probe(make_context(), name='twist_reader')

    def statuses():
        return [status for _, status in probe.diagnostics]

    def warned():
        return any(key_values(s)['cmd_vel_subscribers_of_other_type'] == '1' for s in statuses())
    with Executables(ros_env, tmp_path) as executables:
        process = executables.start('orientation_controller')
        try:
            assert probe.spin_until(lambda: probe.command_sub.get_publisher_count() == 1
                                    and probe.diagnostics)
            assert key_values(statuses()[-1])['cmd_vel_subscribers_of_other_type'] == '0'
            request = SetParameters.Request(parameters=[parameter_msg('stamped_command', True)])
            # Setting the same value again changes nothing: the call may be repeated.
            [result] = probe.call(probe.set_client, request, repeat=True).results
            assert result.successful, result.reason
            assert probe.spin_until(warned), [s.message for s in statuses()[-3:]]
            status = next(s for s in statuses() if key_values(s)[
                'cmd_vel_subscribers_of_other_type'] == '1')
            assert status.level == DiagnosticStatus.WARN
            assert ('1 subscriber of /cmd_vel expects another message type (stamped_command)'
                    in status.message), status.message
            assert probe.spin_until(lambda: 'expects another message type than this node '
                                    'publishes (see stamped_command)' in process.log())
            stop(process, wait=probe.spin_until)
        finally:
            probe.destroy()


def test_a_trajectory_published_once_takes_the_mock_plant_to_its_last_point(
        make_context, ros_env, tmp_path):
    """Sent as `ros2 topic pub --once` does, 3 points in 1.8 s: 'done', 1e-3 rad from the last."""
    # A namespace of its own: a test run that drew the same ROS_DOMAIN_ID cannot take the one
    # message.
    namespace = '/trajectory_once'
    probe = Probe(make_context(), namespace, name='trajectory_sender')
    poses = []
    probe.node.create_subscription(PoseStamped, 'actual_pose', poses.append, BEST_EFFORT)
    sender = probe.node.create_publisher(
        MultiDOFJointTrajectory, 'desired_trajectory',
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    # Three turns about three axes from the plant's identity; stamp 0 is the receipt.
    points = ((0.6, quaternion_about((0.0, 0.0, 1.0), 0.8)), (1.2, quaternion_about(TILTED, 1.5)),
              (1.8, Q_DESIRED))
    msg = MultiDOFJointTrajectory(joint_names=['body'], points=[MultiDOFJointTrajectoryPoint(
        transforms=[Transform(rotation=Quaternion(**dict(zip('xyzw', q))))],
        time_from_start=Duration(seconds=t).to_msg()) for t, q in points])

    def angle_to_last():
        o = poses[-1].pose.orientation
        return np.linalg.norm(error_vector_from_quaternions(Q_DESIRED, (o.x, o.y, o.z, o.w)))

    def done():
        return probe.diagnostics and key_values(probe.diagnostics[-1][1])['trajectory'] == 'done'
    with Executables(ros_env, tmp_path) as executables:
        processes = [executables.start('mock_plant', '-r', f'__ns:={namespace}'),
                     executables.start('orientation_controller', '-r', f'__ns:={namespace}', '-p',
                                       'gains:=[4.0, 4.0, 4.0]', '-p', 'control_rate:=100.0')]
        try:
            # --once's --wait-matching-subscriptions: the one message goes to a match.
            assert probe.spin_until(lambda: sender.get_subscription_count() == 1 and poses)
            sender.publish(msg)
            assert probe.spin_until(lambda: done() and angle_to_last() < 1e-3), (
                angle_to_last(), [s.message for _, s in probe.diagnostics[-1:]])
            stop(*processes, wait=probe.spin_until)
        finally:
            probe.destroy()
