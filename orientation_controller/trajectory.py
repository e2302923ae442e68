"""
Orientation trajectories: time-stamped waypoints, sampled as an orientation and a rate.

A ``Trajectory`` goes from waypoint to waypoint the shortest way. Without velocities it is a
slerp, R(t) = exp(s S(phi)) R_i, at the constant rate phi / h; with velocities it is a cubic
Hermite curve v(t) in the tangent space at R_i, R(t) = exp(S(v)) R_i, whose rate is the
exact derivative J_l(v) dv/dt, J_l the left Jacobian of SO(3). Before its first time it
holds the first waypoint, after its last time the last one, both at rest.
``trajectory_from_points`` validates the points of a message and builds one.
Conventions are those of ``so3``; times are integer nanoseconds on the node clock, rates
rad/s in the world frame. The reasoning is in doc/theory.md, Trajectories.
"""

import bisect
from enum import StrEnum
import math

from orientation_controller import so3
from orientation_controller.control_law import error_vector_from_quaternions, FRAMES, ZERO
from orientation_controller.conversions import NON_FINITE, RejectedMessage, ZERO_NORM_QUATERNION

TIMES_NOT_INCREASING = 'times_not_increasing'
TOO_MANY_POINTS = 'too_many_points'
NO_POINTS = 'no_points'
PARTIAL_VELOCITIES = 'partial_velocities'
TRAJECTORY_REASONS = (NON_FINITE, ZERO_NORM_QUATERNION, TIMES_NOT_INCREASING, TOO_MANY_POINTS,
                      NO_POINTS, PARTIAL_VELOCITIES)

_NS = 1e9

# Below 1 rad the Taylor series of (a - sin a) / a^3 = sum (-1)^k a^2k / (2k + 3)! and of
# (sin x - x cos x) / x^3 = sum (-1)^k 2 (k + 1) x^2k / (2k + 3)! (x = a / 2) replace the
# closed forms, which cancel (a - sin a keeps a relative accuracy of only 6 eps / a^2) and
# divide by an a^3 that underflows to 0 below 1e-103. With nine terms the first omitted one
# is below 2e-19 of the sum at 1 rad (1 / 21! against 1/6).
_SERIES_BOUND = 1.0
_SERIES_TERMS = 9
_A_MINUS_SIN_SERIES = tuple((-1) ** k / math.factorial(2 * k + 3)
                            for k in reversed(range(_SERIES_TERMS)))
_SIN_MINUS_X_COS_SERIES = tuple((-1) ** k * 2 * (k + 1) / math.factorial(2 * k + 3)
                                for k in reversed(range(_SERIES_TERMS)))


class TrajectoryState(StrEnum):
    """Where the clock is on a trajectory: its string values are the diagnostics' words."""

    WAITING = 'waiting'
    FOLLOWING = 'following'
    DONE = 'done'


def _horner(coefficients, x):
    total = 0.0
    for c in coefficients:
        total = total * x + c
    return total


def _plus_skew_terms(u, v, first, second):
    """Return (I + first S(v) + second S(v)^2) u = u + first v x u + second v x (v x u)."""
    ux, uy, uz = u
    vx, vy, vz = v
    ax, ay, az = vy * uz - vz * uy, vz * ux - vx * uz, vx * uy - vy * ux
    bx, by, bz = vy * az - vz * ay, vz * ax - vx * az, vx * ay - vy * ax
    return (ux + first * ax + second * bx, uy + first * ay + second * by,
            uz + first * az + second * bz)


def left_jacobian_times(v, u):
    """
    Return J_l(v) u, J_l(v) = I + (1 - cos a) / a^2 S(v) + (a - sin a) / a^3 S(v)^2, a = |v|.

    J_l is the left Jacobian of SO(3): the rate of R(t) = exp(S(v(t))) R_0 is J_l(v) dv/dt.
    (1 - cos a) / a^2 is formed as (sin(a/2) / (a/2))^2 / 2, exact to rounding at any a > 0.
    """
    a = math.hypot(*v)
    if a == 0.0:
        return tuple(u)
    half = 0.5 * a
    sinc = math.sin(half) / half
    if a < _SERIES_BOUND:
        second = _horner(_A_MINUS_SIN_SERIES, a * a)
    else:
        second = (a - math.sin(a)) / (a * a * a)
    return _plus_skew_terms(u, v, 0.5 * sinc * sinc, second)


def inverse_left_jacobian_times(v, u):
    """
    Return J_l(v)^-1 u, J_l^-1 = I - S(v) / 2 + (1 / a^2 - (1 + cos a) / (2 a sin a)) S(v)^2.

    The coefficient of S(v)^2 is written with x = a / 2 as (sin x - x cos x) / (4 x^2 sin x),
    which is finite at a = pi, where (1 + cos a) / sin a is 0 / 0 in floating point; the
    only singularity is at a = 2 pi, beyond the |v| <= pi of a shortest rotation.
    """
    a = math.hypot(*v)
    if a == 0.0:
        return tuple(u)
    x = 0.5 * a
    if a < _SERIES_BOUND:
        cubed_ratio = _horner(_SIN_MINUS_X_COS_SERIES, x * x)
    else:
        cubed_ratio = (math.sin(x) - x * math.cos(x)) / (x * x * x)
    return _plus_skew_terms(u, v, -0.5, cubed_ratio * x / (4.0 * math.sin(x)))


class Trajectory:
    """
    Waypoints at strictly increasing times (int ns), sampled as (q, w) by ``sample(now)``.

    quaternions are unit (x, y, z, w); velocities is None (a slerp between waypoints) or one
    world-frame angular velocity per waypoint (a cubic in the tangent space that meets them).
    """

    def __init__(self, times, quaternions, velocities=None):
        if len(times) != len(quaternions) or not times:
            raise ValueError('a trajectory needs one quaternion per time, and a time')
        if velocities is not None and len(velocities) != len(times):
            raise ValueError('a trajectory needs one velocity per time, or none')
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError('trajectory times must be strictly increasing')
        self._times = list(times)
        self._quaternions = [tuple(q) for q in quaternions]
        self._has_velocities = velocities is not None
        self._segments = [
            self._segment(i, velocities) for i in range(len(self._times) - 1)]

    def _segment(self, i, velocities):
        """Return the constants of segment i: (t_i, h in ns, q_i, phi, rate terms)."""
        q_i = self._quaternions[i]
        h_ns = self._times[i + 1] - self._times[i]
        h = h_ns / _NS
        phi = error_vector_from_quaternions(self._quaternions[i + 1], q_i)
        if velocities is None:
            return (self._times[i], h_ns, q_i, phi, tuple(p / h for p in phi))
        # v(s) = c1 s + c2 s^2 + c3 s^3, the Hermite cubic with v(0) = 0, v(1) = phi,
        # dv/ds(0) = h m0 and dv/ds(1) = h m1 (s = (t - t_i) / h).
        m0 = tuple(velocities[i])
        m1 = inverse_left_jacobian_times(phi, velocities[i + 1])
        c1 = tuple(h * a for a in m0)
        c2 = tuple(3.0 * p - h * (2.0 * a + b) for p, a, b in zip(phi, m0, m1))
        c3 = tuple(h * (a + b) - 2.0 * p for p, a, b in zip(phi, m0, m1))
        # dv/dt = (c1 + 2 c2 s + 3 c3 s^2) / h, its coefficients divided by h once here.
        rate = (m0, tuple(2.0 * c / h for c in c2), tuple(3.0 * c / h for c in c3))
        return (self._times[i], h_ns, q_i, (c1, c2, c3), rate)

    @property
    def start(self):
        """Return the time of the first waypoint, ns."""
        return self._times[0]

    @property
    def end(self):
        """Return the time of the last waypoint, ns: from it on the last one is held."""
        return self._times[-1]

    @property
    def has_velocities(self):
        """Return whether the waypoints carry velocities (a cubic) or not (a slerp)."""
        return self._has_velocities

    def sample(self, now):
        """Return (q, w) at now in ns: before start the first waypoint at rest, at end the last."""
        if now < self._times[0]:
            return self._quaternions[0], ZERO
        if now >= self._times[-1]:
            return self._quaternions[-1], ZERO
        t_i, h_ns, q_i, shape, rate = self._segments[bisect.bisect_right(self._times, now) - 1]
        s = (now - t_i) / h_ns
        if not self._has_velocities:
            step = so3.quaternion_from_rotation_vector(s * shape[0], s * shape[1], s * shape[2])
            return so3.quaternion_multiply(step, q_i), rate
        (c1, c2, c3), (d1, d2, d3) = shape, rate
        v = (s * (c1[0] + s * (c2[0] + s * c3[0])), s * (c1[1] + s * (c2[1] + s * c3[1])),
             s * (c1[2] + s * (c2[2] + s * c3[2])))
        v_rate = (d1[0] + s * (d2[0] + s * d3[0]), d1[1] + s * (d2[1] + s * d3[1]),
                  d1[2] + s * (d2[2] + s * d3[2]))
        q = so3.quaternion_multiply(so3.quaternion_from_rotation_vector(*v), q_i)
        return q, left_jacobian_times(v, v_rate)

    def state(self, now):
        """Return WAITING before start, FOLLOWING until end, DONE from end on."""
        if now >= self._times[-1]:
            return TrajectoryState.DONE
        if now < self._times[0]:
            return TrajectoryState.WAITING
        return TrajectoryState.FOLLOWING

    def time_left(self, now):
        """Return the seconds from now to end, 0 once done."""
        return max(self._times[-1] - now, 0) / _NS


def trajectory_from_points(start, now, points, max_points, q_now=None, velocity_frame='world'):
    """
    Return the Trajectory of points [(time_from_start ns, (x, y, z, w), velocity or None)].

    start is the header stamp in ns, 0 for now. Raises RejectedMessage: NO_POINTS or
    TOO_MANY_POINTS for fewer than 1 or more than max_points; TIMES_NOT_INCREASING for a
    negative or not strictly increasing time_from_start; NON_FINITE for a NaN or inf in a
    quaternion or velocity; ZERO_NORM_QUATERNION below so3.QUATERNION_MIN_NORM;
    PARTIAL_VELOCITIES when some points have a velocity and others not. Velocities are in
    velocity_frame: 'world', or 'body', the frame of their own waypoint (R_i w).
    When the first point comes after max(now, start) and q_now is given, the trajectory
    begins with (max(now, start), q_now, at rest): it starts from the measured orientation.
    """
    if velocity_frame not in FRAMES:
        raise ValueError(f'velocity_frame must be one of {FRAMES}, got {velocity_frame!r}')
    if not points:
        raise RejectedMessage(NO_POINTS, 'trajectory has no points')
    if len(points) > max_points:
        raise RejectedMessage(
            TOO_MANY_POINTS, f'trajectory has {len(points)} points, more than {max_points}')
    with_velocity = sum(velocity is not None for _, _, velocity in points)
    if 0 < with_velocity < len(points):
        raise RejectedMessage(
            PARTIAL_VELOCITIES,
            f'{with_velocity} of {len(points)} trajectory points have a velocity: all or none')
    begin = now if start == 0 else start
    times, quaternions, velocities = [], [], []
    previous = -1
    for index, (time_from_start, raw, velocity) in enumerate(points):
        if time_from_start <= previous:
            raise RejectedMessage(
                TIMES_NOT_INCREASING,
                f'time_from_start of point {index}, {time_from_start} ns, is '
                + ('negative' if index == 0 else f'not after {previous} ns'))
        previous = time_from_start
        if not all(map(math.isfinite, raw)):
            raise RejectedMessage(NON_FINITE, f'quaternion of point {index} is not finite')
        try:
            q = so3.unit_quaternion_from_floats(*raw)
        except ValueError as error:
            raise RejectedMessage(ZERO_NORM_QUATERNION, f'point {index}: {error}') from None
        if velocity is not None:
            if not all(map(math.isfinite, velocity)):
                raise RejectedMessage(NON_FINITE, f'velocity of point {index} is not finite')
            velocities.append(so3.rotate(q, velocity) if velocity_frame == 'body'
                              else tuple(velocity))
        times.append(begin + time_from_start)
        quaternions.append(q)
    first = max(now, begin)
    if q_now is not None and times[0] > first:
        times.insert(0, first)
        quaternions.insert(0, tuple(q_now))
        if with_velocity:
            velocities.insert(0, ZERO)
    return Trajectory(times, quaternions, velocities if with_velocity else None)
