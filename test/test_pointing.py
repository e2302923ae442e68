"""Pointing one body axis: the reduced-attitude error, and its loops in lockstep."""

from decimal import Decimal, getcontext
from fractions import Fraction
import math
import random

from geometry_msgs.msg import PointStamped, Vector3, Vector3Stamped
from helpers import core_with, pose_msg, quaternion_about
from orientation_controller import control_law, conversions, pointing, so3
from orientation_controller.core import ControllerState
from orientation_controller.testing import Harness
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

EPS = 2.0 ** -52
Z = (0.0, 0.0, 1.0)
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _exact_error(b, d):
    """Return (angle, axis) of the least rotation from b to d, from exact sums of the doubles."""
    getcontext().prec = 60
    b, d = [Fraction(v) for v in b], [Fraction(v) for v in d]
    u = (b[1] * d[2] - b[2] * d[1], b[2] * d[0] - b[0] * d[2], b[0] * d[1] - b[1] * d[0])
    s = (Decimal((u[0] ** 2 + u[1] ** 2 + u[2] ** 2).numerator)
         / Decimal((u[0] ** 2 + u[1] ** 2 + u[2] ** 2).denominator)).sqrt()
    angle = math.atan2(float(s), float(sum(x * y for x, y in zip(b, d))))
    return angle, [float(Decimal(c.numerator) / Decimal(c.denominator) / s) for c in u]


@pytest.mark.parametrize('angle', [1e-15, 1e-8, 1e-3, 1.0, 3.0, math.pi - 1e-6,
                                   math.pi - 1e-12])
def test_the_error_is_exact_to_rounding_near_0_and_near_pi(angle):
    """Angle within 4 eps absolute; axis within 4 eps / sin(angle), its conditioning at pi."""
    rng = random.Random(7)
    settings = control_law.ControlSettings(pi_hysteresis=0.0)
    for _ in range(50):
        b = pointing.unit_vector([rng.gauss(0.0, 1.0) for _ in range(3)], 'b')
        n = pointing.unit_vector(pointing.without_component(
            [rng.gauss(0.0, 1.0) for _ in range(3)], b), 'n')
        d = so3.rotate(so3.quaternion_from_rotation_vector(*(angle * c for c in n)), b)
        d = pointing.unit_vector(d, 'd')
        error, alpha, _ = pointing.pointing_error(settings, (0.0, 0.0, 0.0, 1.0), b, d)
        exact_angle, exact_axis = _exact_error(b, d)
        assert abs(alpha - exact_angle) <= 4 * EPS * max(1.0, exact_angle)
        axis_error = max(abs(e / alpha - a) for e, a in zip(error, exact_axis))
        assert axis_error <= 4 * EPS / math.sin(exact_angle) + 4 * EPS


def test_at_the_antipode_the_axis_is_defined_and_the_held_side_is_kept():
    """b_w = -d: a fixed normal, or the held side; the band then keeps that side."""
    settings = control_law.ControlSettings(pi_hysteresis=0.05)
    error, alpha, side = pointing.pointing_error(settings, (0.0, 0.0, 0.0, 1.0), Z, (0, 0, -1.0))
    assert alpha == math.pi and side is not None and abs(side[2]) < 1e-15
    held = (0.6, 0.8, 0.0)
    _, _, side = pointing.pointing_error(settings, (0.0, 0.0, 0.0, 1.0), Z, (0, 0, -1.0), held)
    assert side == held
    tilted = quaternion_about((1.0, 0.0, 0.0), 0.01)  # n is +x: against a held -x
    error, alpha, side = pointing.pointing_error(settings, tilted, Z, (0, 0, -1.0), (-1.0, 0, 0))
    assert side[0] == pytest.approx(-1.0) and alpha == pytest.approx(math.pi + 0.01)


def test_twist_weight_1_is_the_full_law_and_0_frees_the_axis():
    """w_t = 1: the command of the full law, bit for bit; w_t = 0: none along b_w."""
    rng = random.Random(3)
    full = core_with(gains=[1.0, 2.0, 3.0])
    weighted = core_with(gains=[1.0, 2.0, 3.0], pointing_axis=[0.0, 0.0, 2.0], twist_weight=1.0)
    free = core_with(gains=[1.0, 2.0, 3.0], pointing_axis=[0.0, 0.0, 2.0])
    for i in range(20):
        q, qd = (so3.unit_quaternion_from_floats(*[rng.gauss(0, 1) for _ in range(4)])
                 for _ in range(2))
        w = []
        for core in (full, weighted, free):
            core.accept_actual_pose(q, 'world', '', i)
            core.accept_desired_pose(qd, 'world', i)
            w.append(core.step(i).world_velocity)
        assert w[0] == w[1]
        assert abs(sum(a * b for a, b in zip(w[2], so3.rotate(q, Z)))) <= 1e-14


def test_pointing_and_max_angular_acceleration_are_refused_together():
    with pytest.raises(ValueError, match='pointing_axis'):
        core_with(pointing_axis=[1.0, 0.0, 0.0], max_angular_acceleration=2.0)


def _pointed(k, rate=100.0, controller=None, plant=None):
    return Harness(controller={'gains': k, 'control_rate': rate, 'command_frame': 'world',
                               'pointing_axis': list(Z), **(controller or {})},
                   plant={'rate': rate, 'command_frame': 'world', **(plant or {})},
                   sim_time=True)


def _publisher(h, msg_type, topic):
    pub = h.target.create_publisher(
        msg_type, topic, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    assert h.lockstep.spin_until(lambda: pub.get_subscription_count() >= 1, 5.0)
    return pub


def _aim(h, axis=Z):
    """Return the plant's true b_w and the angle of its rotation about itself so far."""
    q = h.plant.orientation_at(h.plant.get_clock().now().nanoseconds)
    return so3.rotate(q, axis), q


def test_a_body_spinning_about_its_axis_keeps_pointing_on_the_exact_sampled_model():
    """Spin about b does not move b_w: theta_n = (1 - kT)^n theta_0 to 1e-9, spin and all."""
    k, period, start = 2.0, 0.01, quaternion_about((1.0, 0.0, 0.0), 1.0)
    with _pointed([k] * 3, plant={'body_rate_bias': [0.0, 0.0, 0.5],
                                  'initial_orientation': list(start)}) as h:
        msg = Vector3Stamped()
        msg.header.frame_id, msg.vector.z = 'world', 1.0
        _publisher(h, Vector3Stamped, 'desired_direction').publish(msg)
        h.lockstep.deliver()
        for n in range(1, 301):
            h.advance(period)
            b, q = _aim(h)
            theta = math.atan2(math.hypot(b[0], b[1]), b[2])
            assert theta == pytest.approx((1.0 - k * period) ** (n - 1), rel=1e-9)
        x = so3.rotate(q, (1.0, 0.0, 0.0))
        assert abs(math.atan2(x[1], x[0])) > 1.0  # it spun: the twist is left free


def test_the_free_twist_commands_nothing_along_the_axis_with_k_and_w_d_along_it():
    """K = diag(2, 4, 6), a target turning about d with feed-forward: w . b_w = 0, b_w -> d."""
    with _pointed([2.0, 4.0, 6.0], plant={
            'initial_orientation': list(quaternion_about((0.6, 0.8, 0.0), 1.0))}) as h:
        h.set_target((0.0, 0.0, 0.0, 1.0), angular_velocity=(0.0, 0.0, 0.5))
        for _ in range(400):
            h.advance(0.01)
            (_, w), (b, _) = h.commands()[-1], _aim(h)  # the step of this instant, its b_w
            assert abs(sum(x * y for x, y in zip(w, b))) <= 1e-12 * (1.0 + math.hypot(*w))
        assert math.acos(min(1.0, b[2])) < 1e-3  # exp(-2 * 4) of 1 rad


def test_a_point_moving_past_the_body_is_followed_with_the_lag_w_over_k():
    """At closest approach the direction turns at v / r = 0.15 rad/s: the lag is 0.15 / k."""
    k, speed, distance, period = 4.0, 0.3, 2.0, 0.01
    start = quaternion_about(Z, math.atan2(-0.6, distance))  # x aimed at the point's start
    with _pointed([k] * 3, controller={'pointing_axis': [1.0, 0.0, 0.0]},
                  plant={'initial_orientation': list(start)}) as h:
        pub = _publisher(h, PointStamped, 'desired_point')
        msg = PointStamped()
        msg.header.frame_id, msg.point.x = 'world', distance
        lags = []
        for n in range(300):
            msg.point.y = -0.6 + speed * n * period
            pub.publish(msg)
            h.lockstep.deliver()
            h.advance(period)
            b, _ = _aim(h, (1.0, 0.0, 0.0))
            d = pointing.direction_to((0.0, 0.0, 0.0), (msg.point.x, msg.point.y, 0.0))
            lags.append(math.atan2(math.hypot(*pointing.without_component(d, b)),
                                   sum(x * y for x, y in zip(b, d))))
        assert lags[199] == pytest.approx(speed / distance / k, rel=0.05)
        assert max(lags[100:]) <= 1.05 * speed / distance / k


@pytest.mark.parametrize('hysteresis, reverses', [(0.05, False), (0.0, True)])
def test_at_the_antipode_noise_cannot_reverse_the_command(hysteresis, reverses):
    """Noise 0.02 rad at b_w = -d, 1 kHz: with the pi band no command opposes the one before."""
    with _pointed([1.0] * 3, rate=1000.0, controller={'pi_hysteresis': hysteresis}, plant={
            'initial_orientation': [1.0, 0.0, 0.0, 0.0], 'orientation_noise': 0.02,
            'seed': 5}) as h:
        msg = Vector3Stamped()
        msg.header.frame_id, msg.vector.z = 'world', 1.0
        _publisher(h, Vector3Stamped, 'desired_direction').publish(msg)
        h.lockstep.deliver()
        h.advance(0.3)
        w = [w for _, w in h.commands()]
        dots = [sum(a * b for a, b in zip(u, v)) for u, v in zip(w, w[1:])]
        assert (min(dots) < 0.0) is reverses
        if not reverses:
            assert _aim(h)[0][2] > math.cos(math.pi - 0.5)  # it left the antipode


def test_a_point_at_the_body_keeps_the_last_direction_and_an_imu_cannot_look_at_one():
    """No direction from a point at the body; an Imu has no position; axis off: waiting."""
    core = core_with(pointing_axis=[1.0, 0.0, 0.0])
    core.accept_actual_pose(IDENTITY, 'world', '', 0)
    core.inputs.latest_messages['actual_pose'] = pose_msg(IDENTITY, position=(1.0, 2.0, 3.0))
    core.accept_target('desired_point', (1.0, 2.0, 3.0), 'world', 0, 0)
    assert core.step(1).world_velocity == (0.0, 0.0, 0.0)  # the axis held where it points
    core.accept_target('desired_point', (1.0, 3.0, 3.0), 'world', 0, 2)
    w = core.step(3).world_velocity
    core.inputs.latest_messages['actual_pose'] = pose_msg(IDENTITY, position=(1.0, 3.0, 3.0))
    assert core.step(4).world_velocity == w  # the last direction, +y
    core.config = core_with().config  # pointing_axis [0, 0, 0]: the point is dropped
    assert core.step(5).state is ControllerState.WAITING
    imu = core_with(pointing_axis=[1.0, 0.0, 0.0], actual_pose_type='imu')
    with pytest.raises(conversions.RejectedMessage, match='position') as refused:
        imu.accept_target('desired_point', (1.0, 2.0, 3.0), '', 0, 0)
    assert refused.value.reason == 'no_position'


@pytest.mark.parametrize('v, reason', [((0.0, 0.0, 0.0), 'zero_norm_vector'),
                                       ((math.nan, 0.0, 1.0), 'non_finite')])
def test_a_zero_or_non_finite_direction_is_refused_and_any_other_is_normalised(v, reason):
    with pytest.raises(conversions.RejectedMessage) as refused:
        conversions.direction_from_vector3_msg(Vector3(x=v[0], y=v[1], z=v[2]))
    assert refused.value.reason == reason
    for big in (1e-320, 1e308):
        assert conversions.direction_from_vector3_msg(Vector3(x=big, y=big)) == pytest.approx(
            (2 ** -0.5, 2 ** -0.5, 0.0), rel=1e-15)
