"""Goal reached: the error within goal_tolerance for goal_hold_time, on a latched topic."""

from helpers import EVENT_DRIVEN, IDENTITY, MS, quaternion_about, TILTED
from orientation_controller.supervision import GoalMonitor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_the_goal_is_reached_after_the_hold_time_and_lost_above_the_tolerance():
    """Reached 200 ms after the error went below 0.01 rad; lost above it; the hold restarts."""
    goal = GoalMonitor()
    assert not goal.update(0.005, 0, 0.01, 0.2)
    assert not goal.update(0.009, 199 * MS, 0.01, 0.2) and not goal.reached
    assert goal.update(0.009, 200 * MS, 0.01, 0.2) and goal.reached
    assert goal.update(0.01, 210 * MS, 0.01, 0.2) and not goal.reached
    assert not goal.update(0.005, 220 * MS, 0.01, 0.2)
    assert not goal.update(0.005, 410 * MS, 0.01, 0.2) and goal.update(0.005, 420 * MS, 0.01, 0.2)


def test_goal_reached_is_latched_false_until_both_poses_and_the_hold_then_true(make_rig):
    """A late subscriber reads the latest: false, true after 0.2 s within, false on a new goal."""
    rig = make_rig({**EVENT_DRIVEN, 'goal_tolerance': 0.01, 'goal_hold_time': 0.2})
    for t in (1000, 1500):  # no target yet: however long, not reached
        rig.set_clock(t * MS)
        rig.send('actual_pose', rig.probe.actual_msg(IDENTITY))

    def latest():
        heard = []
        sub = rig.probe.node.create_subscription(
            Bool, '/orientation_controller/goal_reached', heard.append, LATCHED)
        assert rig.spin_until(lambda: heard)
        rig.probe.node.destroy_subscription(sub)
        return heard[-1].data
    assert latest() is False and rig.status_values()['goal_reached'] == 'False'
    rig.send_desired(quaternion_about(TILTED, 0.005))
    for t in (1600, 1799, 1800):
        rig.set_clock(t * MS)
        rig.send_actual(IDENTITY)
        assert rig.controller.core.goal_reached is (t == 1800)
    assert latest() is True and rig.status_values()['goal_reached'] == 'True'
    rig.send_desired(quaternion_about(TILTED, 1.0))
    rig.send_actual(IDENTITY)
    assert latest() is False
