"""Trajectories through the controller node: followed in lockstep against the exact model."""

import math

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Transform, Twist, Vector3Stamped
from helpers import key_values, quaternion_about
from orientation_controller import control_law, so3, trajectory
from orientation_controller.testing import Harness
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def trajectory_msg(points, stamp_ns=0, joints=('body',), frame_id='world'):
    """Return a MultiDOFJointTrajectory of points [(t in s, q, w or None)]."""
    msg = MultiDOFJointTrajectory(joint_names=list(joints))
    msg.header.frame_id = frame_id
    msg.header.stamp = Time(sec=stamp_ns // 10 ** 9, nanosec=stamp_ns % 10 ** 9)
    for t, q, w in points:
        point = MultiDOFJointTrajectoryPoint(time_from_start=Duration(
            sec=int(t), nanosec=round((t - int(t)) * 1e9)))
        transform = Transform()
        r = transform.rotation
        r.x, r.y, r.z, r.w = q
        point.transforms.append(transform)
        if w is not None:
            twist = Twist()
            twist.angular.x, twist.angular.y, twist.angular.z = w
            point.velocities.append(twist)
        msg.points.append(point)
    return msg


def _loop(k=4.0, rate=100.0, controller=None, plant=None):
    return Harness(controller={'gains': [k] * 3, 'control_rate': rate, 'command_frame': 'world',
                               **(controller or {})},
                   plant={'rate': rate, 'command_frame': 'world', **(plant or {})},
                   target_rate=rate, sim_time=True)


def _send(h, msg, topic='desired_trajectory', msg_type=MultiDOFJointTrajectory):
    """Publish msg once, as ros2 topic pub --once does, on a publisher kept for the harness."""
    publishers = h.__dict__.setdefault('test_publishers', {})
    if topic not in publishers:
        publishers[topic] = h.target.create_publisher(
            msg_type, topic, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        assert h.lockstep.spin_until(
            lambda: publishers[topic].get_subscription_count() >= 1, 5.0)
    core, counters = h.controller.controller.core, h.controller.controller.counters

    def seen():
        targets = core.targets
        return (targets.kind, targets.trajectory, targets.direction, targets.point,
                sum(counters.rejected.values()))
    before = seen()
    publishers[topic].publish(msg)
    assert h.lockstep.spin_until(lambda: seen() != before, 5.0, [h.controller])


def _first_step(h):
    """Return the ns of the next control step: a stamp that anchors a trajectory there."""
    return round(h.now() * 1e9) + 10 ** 7


def _status(h):
    return key_values(h.controller.controller.diagnostic_status())


def _sampled_model(path, k, period, steps):
    """Return the path error angles of w_n = w_d(t_n) + k eps_n, held for T: the exact model."""
    q, angles = IDENTITY, []
    for n in range(1, steps + 1):
        q_d, w_d = path.sample(round(n * period * 1e9))
        eps = control_law.error_vector_from_quaternions(q_d, q)
        angles.append(math.hypot(*eps))
        w = [(a + k * e) * period for a, e in zip(w_d, eps)]
        q = so3.quaternion_multiply(so3.quaternion_from_rotation_vector(*w), q)
    return angles


# A slerp about x, then about y: its rate jumps by |dw| at 1.0043 s, inside a control period.
CORNER = 1.0043
TURNED = so3.quaternion_multiply(quaternion_about(Y, 0.5), quaternion_about(X, 0.5))
POINTS = [(0.0, IDENTITY, None), (CORNER, quaternion_about(X, 0.5), None),
          (CORNER + 1.0, TURNED, None)]
JUMP = math.hypot(0.5 / CORNER, 0.5)


def test_a_slerp_is_followed_on_the_exact_sampled_model_and_its_error_vanishes_with_t():
    """Exact between corners; at one, |dw| (the time to the next step); lockstep = model."""
    k, period = 4.0, 0.01
    with _loop(k) as h:
        start = _first_step(h)
        _send(h, trajectory_msg(POINTS, stamp_ns=start))
        h.advance(3.0)
        measured = [math.hypot(*e) for _, e in h.errors()]
    path = trajectory.Trajectory([start + round(t * 1e9) for t, _, _ in POINTS],
                                 [q for _, q, _ in POINTS])
    model = _sampled_model(path, k, period, len(measured))
    assert max(abs(a - b) for a, b in zip(measured, model)) < 1e-9
    assert max(measured[:100]) < 1e-12  # feed-forward: nothing to correct on a segment
    for period in (0.01, 0.001, 0.0001):
        late = math.ceil(CORNER / period) * period - CORNER
        peak = max(_sampled_model(path, k, period, round(2.5 / period)))
        assert peak == pytest.approx(JUMP * late, rel=0.02)


def test_without_feed_forward_the_same_motion_lags_by_w_over_k():
    """A trajectory at 0.3 rad/s: no lag; the same rotation as desired_pose alone: w / k."""
    k, w = 4.0, 0.3
    with _loop(k) as h:
        _send(h, trajectory_msg([(0.0, IDENTITY, None), (2.0, quaternion_about(X, 2 * w), None)],
                                stamp_ns=_first_step(h)))
        h.advance(1.99)
        assert max(math.hypot(*e) for _, e in h.errors()) < 1e-12
        h.set_target(quaternion_about(X, 2 * w), angular_velocity=(w, 0.0, 0.0),
                     feed_forward=False)
        h.advance(2.0)
        assert math.hypot(*h.errors()[-1][1]) == pytest.approx(w / k, rel=1e-3)


def test_a_cubic_meets_its_waypoints_velocities():
    """At each waypoint the feed-forward, the command less K eps, is its velocity."""
    velocities = [(0.2, 0.0, 0.0), (0.0, 0.3, 0.1), (0.0, 0.0, 0.0)]
    points = [(0.0, IDENTITY, velocities[0]), (1.0, quaternion_about(X, 0.3), velocities[1]),
              (2.0, quaternion_about(Y, 0.4), velocities[2])]
    k = 4.0
    with _loop(k) as h:
        start = _first_step(h)
        _send(h, trajectory_msg(points, stamp_ns=start))
        h.advance(2.5)
        commands = {round(t * 1e9) - start: w for t, w in h.commands()}
        errors = {round(t * 1e9) - start: e for t, e in h.errors()}
    assert max(math.hypot(*e) for e in errors.values()) < 2e-3
    for t, _, w in points[:2]:
        at = round(t * 1e9)
        feed_forward = [c - k * e for c, e in zip(commands[at], errors[at])]
        assert math.dist(feed_forward, w) < 1e-12


def test_a_late_start_waits_where_the_body_is_and_a_past_one_joins_where_it_now_is():
    """Stamped 0.5 s ahead: zero commands until then; stamped 1 s back: the point at 1 s."""
    q_b = quaternion_about(Z, 1.0)
    with _loop(4.0) as h:
        h.advance(0.01)  # an actual_pose: where the body is
        now = round(h.now() * 1e9)
        _send(h, trajectory_msg([(0.5, q_b, None)], stamp_ns=now + 5 * 10 ** 8))
        h.advance(0.49)
        assert _status(h)['trajectory'] == 'waiting'
        assert all(w == (0.0, 0.0, 0.0) for _, w in h.commands())
        h.advance(1.5)
        assert _status(h)['trajectory'] == 'done' and h.error_angle() < 1e-3
        now = round(h.now() * 1e9)
        _send(h, trajectory_msg([(0.0, q_b, None), (2.0, IDENTITY, None)],
                                stamp_ns=now - 10 ** 9))
        h.advance(0.01)
        expected = control_law.error_vector_from_quaternions(
            quaternion_about(Z, 0.5 - 0.005), h.plant.orientation_at(now + 10 ** 7))
        assert math.dist(h.errors()[-1][1], expected) < 1e-3


def test_progress_goal_and_path_tolerance():
    """Diagnostics follow it; reached only after the last point; too far off: aborted."""
    with _loop(4.0, controller={'goal_tolerance': 1e-3, 'goal_hold_time': 0.1,
                                'max_angular_velocity': 0.5, 'path_tolerance': 0.2}) as h:
        _send(h, trajectory_msg([(0.0, IDENTITY, None), (1.0, quaternion_about(Z, 0.4), None)]))
        h.advance(0.5)
        status = _status(h)
        assert (status['target'], status['trajectory']) == ('trajectory', 'following')
        assert float(status['trajectory_time_left']) == pytest.approx(0.5, abs=0.011)
        assert not h.controller.controller.core.goal_reached
        h.advance(1.0)
        assert _status(h)['trajectory'] == 'done' and h.controller.controller.core.goal_reached
        _send(h, trajectory_msg([(1.0, quaternion_about(Z, 2.0), None)]))  # 1.6 rad/s: > 0.5
        assert h.wait_for(lambda: _status(h)['trajectory'] == 'aborted', 2.0)
        assert _status(h)['state'] == 'fault' and h.commands()[-1][1] == (0.0, 0.0, 0.0)
        assert 'path_tolerance' in h.controller.controller.diagnostic_status().message
        h.set_target(IDENTITY)
        h.advance(0.05)
        assert _status(h)['state'] == 'active'


BAD = [('not_one_joint', trajectory_msg([(1.0, IDENTITY, None)], joints=('a', 'b'))),
       ('times_not_increasing', trajectory_msg([(1.0, IDENTITY, None), (1.0, IDENTITY, None)])),
       ('too_many_points', trajectory_msg([(t + 1.0, IDENTITY, None) for t in range(4)])),
       ('non_finite', trajectory_msg([(1.0, (math.nan, 0.0, 0.0, 1.0), None)])),
       ('zero_norm_quaternion', trajectory_msg([(1.0, (0.0, 0.0, 0.0, 0.0), None)])),
       ('no_points', trajectory_msg([])),
       ('partial_velocities', trajectory_msg([(1.0, IDENTITY, X), (2.0, IDENTITY, None)])),
       ('frame_mismatch', trajectory_msg([(1.0, IDENTITY, None)], frame_id='map'))]


def test_refused_targets_are_counted_with_their_reason():
    """Each refusal counts under its reason and changes nothing; a direction needs an axis."""
    with _loop(4.0, controller={'max_trajectory_points': 3}) as h:
        h.set_target(IDENTITY)
        h.advance(0.01)  # an actual_pose, whose frame the trajectories must name
        for reason, msg in BAD:
            _send(h, msg)
        direction = Vector3Stamped()
        direction.header.frame_id, direction.vector.z = 'world', 1.0
        _send(h, direction, 'desired_direction', Vector3Stamped)
        h.advance(0.05)
        rejected = h.controller.controller.counters.rejected
        assert {reason: rejected[f'desired_trajectory/{reason}'] for reason, _ in BAD} == {
            reason: 1 for reason, _ in BAD}
        assert rejected['desired_direction/no_pointing_axis'] == 1
        assert _status(h)['target'] == 'pose' and _status(h)['state'] == 'active'
