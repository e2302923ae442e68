"""
The control law w = w_d + K eps of eq. (21), as a pure step function.

``control_step`` reads an immutable ``ControlSettings`` and the inputs of one control cycle,
and returns a ``Command``. The one piece of state it needs, the side of the error axis chosen
on the previous cycle (hysteresis near pi), goes in as an argument and comes back in the
result, so the function stays pure. Conventions are those of ``so3``; the reasoning behind
the hysteresis and the saturation is in doc/theory.md; the sampled loop is in sampled_loop.
"""

from dataclasses import dataclass, field
import math
from typing import NamedTuple, Optional, Tuple

import numpy as np

from orientation_controller import so3

FRAMES = ('world', 'body')
ZERO = (0.0, 0.0, 0.0)
GAIN_FRAMES = FRAMES

# The pi band is a Schmitt band: a side is taken above pi - pi_hysteresis and kept down to
# pi - PI_EXIT_FACTOR pi_hysteresis, so that noise must move the measured angle by
# 2 pi_hysteresis, not by any amount, to let go of a side and take one again
# (doc/theory.md, The pi hysteresis).
PI_EXIT_FACTOR = 3.0
# The largest pi_hysteresis: a held error is at most pi + PI_EXIT_FACTOR pi_hysteresis long,
# here pi + 0.45; an exit edge much further from pi would hold the long way round errors
# nowhere near the ambiguity there. 0.15 tolerates noise of about 0.09 rad per axis
# (sigma = 0.6 pi_hysteresis, doc/theory.md).
MAX_PI_HYSTERESIS = 0.15

# The eigenvalue ratios of K used by the saturation are floored at this: a condition number
# above 1e150 is then not met exactly, but the scaled unknowns of the saturation's secular
# equation stay below 1e150 and their squares below the overflow.
_SMALLEST_GAIN_RATIO = 1e-150
# Newton's iteration on the secular equation converges from below and quadratically: one
# step for a scalar K, at most 9 up to condition number 1e3 and 17 at 1e150 (60000 random
# commands from 0.3 to 1e8 times the limit).
_MAX_NEWTON_STEPS = 40

# Relative asymmetry accepted in a 9-number K: what a YAML file that prints its numbers
# to 10 significant digits can introduce. The accepted K is symmetrised.
_SYMMETRY_TOLERANCE = 1e-9

Vector3 = Tuple[float, float, float]
Quaternion = Tuple[float, float, float, float]


def gain_matrix_from_values(values, name='gains'):
    """
    Return K as a row-major 9-tuple from 3 numbers (a diagonal) or 9 (a row-major matrix).

    K must be symmetric positive definite (eq. 21). Raises ValueError with the reason: wrong
    length, non-finite, not symmetric, not positive definite; name is the parameter it names.
    """
    if isinstance(values, str):
        raise ValueError(f'{name} must be a list of 3 or 9 numbers, not a string')
    try:
        k = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a list of 3 or 9 numbers') from None
    if len(k) not in (3, 9):
        raise ValueError(f'{name} must have 3 (diagonal) or 9 (row-major) entries, got {len(k)}')
    if not all(map(math.isfinite, k)):
        raise ValueError(f'{name} must be finite')
    if len(k) == 3:
        if min(k) <= 0.0:
            raise ValueError(f'diagonal {name} must be positive, got {k}')
        return (k[0], 0.0, 0.0, 0.0, k[1], 0.0, 0.0, 0.0, k[2])
    K = np.array(k).reshape(3, 3)
    asymmetry = np.abs(K - K.T).max()
    if asymmetry > _SYMMETRY_TOLERANCE * np.abs(K).max():
        raise ValueError(
            f'{name}: the gain matrix is not symmetric: max |K - K^T| = {asymmetry:.3g}')
    K = 0.5 * (K + K.T)
    smallest = np.linalg.eigvalsh(K)[0]
    if smallest <= 0.0:
        raise ValueError(
            f'{name}: the gain matrix is not positive definite: smallest eigenvalue '
            f'{smallest:.3g}')
    return tuple(K.ravel().tolist())


def body_rate_limits(values):
    """Return max_body_rates as a 3-tuple of floats >= 0; raise ValueError why not."""
    if isinstance(values, str) or len(values) != 3:
        raise ValueError('max_body_rates must be 3 numbers (x, y, z), 0 for no limit')
    return tuple(_nonnegative('max_body_rates', v) for v in values)


def _nonnegative(name, value):
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f'{name} must be finite and >= 0, got {value}')
    return value


@dataclass(frozen=True)
class ControlSettings:
    """
    Validated, immutable settings of the control law.

    gains: K as 3 (diagonal) or 9 (row-major SPD) numbers, stored as a row-major 9-tuple.
    max_angular_velocity: norm limit of the command in rad/s; 0 means none.
    error_deadband: rad; below this error angle the feedback term K eps is zero; it must be
        below pi - PI_EXIT_FACTOR pi_hysteresis.
    pi_hysteresis: rad; the error axis takes a side above pi - pi_hysteresis and keeps it
        down to pi - PI_EXIT_FACTOR pi_hysteresis.
    command_frame: 'world' publishes w, 'body' publishes R^T w.
    gain_frame: 'world' applies K to eps, 'body' applies it in the body axes, R K R^T eps.
    max_body_rates: rad/s limits on the body-frame components of the command, 0 = none on
        that axis; met by scaling the feedback as a whole (doc/theory.md, Body-rate limits).
    desired_twist_frame: 'world' uses w_d as given, 'body' means it is expressed in the
        desired frame and becomes R_d w_d.
    pi_entry_angle, pi_exit_angle: pi - pi_hysteresis and pi - PI_EXIT_FACTOR pi_hysteresis,
        the error angles above which the pi band takes a side and keeps one.
    lambda_max: the largest eigenvalue of K.
    gain_eigenvectors: an orthonormal eigenbasis Q of K, row-major, the columns the vectors.
    gain_ratios: the eigenvalues of K over lambda_max, in the order of the columns of Q.
    body_box: max_body_rates with 0 as infinity, or None when no axis is limited.
    """

    gains: Tuple[float, ...] = (1.0, 1.0, 1.0)
    max_angular_velocity: float = 0.0
    error_deadband: float = 0.0
    pi_hysteresis: float = 0.05
    command_frame: str = 'world'
    desired_twist_frame: str = 'world'
    gain_frame: str = 'world'
    max_body_rates: Vector3 = (0.0, 0.0, 0.0)
    pi_entry_angle: float = field(init=False)
    pi_exit_angle: float = field(init=False)
    lambda_max: float = field(init=False)
    gain_eigenvectors: Tuple[float, ...] = field(init=False)
    gain_ratios: Vector3 = field(init=False)
    body_box: Optional[Vector3] = field(init=False)

    def __post_init__(self):
        """Validate every field; raise ValueError with the reason."""
        gains = gain_matrix_from_values(self.gains)
        object.__setattr__(self, 'gains', gains)
        object.__setattr__(
            self, 'max_angular_velocity',
            _nonnegative('max_angular_velocity', self.max_angular_velocity))
        object.__setattr__(
            self, 'error_deadband', _nonnegative('error_deadband', self.error_deadband))
        hysteresis = _nonnegative('pi_hysteresis', self.pi_hysteresis)
        if hysteresis > MAX_PI_HYSTERESIS:
            raise ValueError(f'pi_hysteresis must be <= {MAX_PI_HYSTERESIS}, got {hysteresis}')
        object.__setattr__(self, 'pi_hysteresis', hysteresis)
        # A deadband reaching into the band, down to its exit edge where a side is still kept,
        # would give feedback to an error held the long way round (angle 2 pi - alpha > pi)
        # and none to the same rotation the short way.
        exit_angle = math.pi - PI_EXIT_FACTOR * hysteresis
        if self.error_deadband >= exit_angle:
            raise ValueError(
                f'error_deadband must be below pi - 3 pi_hysteresis = {exit_angle:.6g}, where '
                f'the pi band lets go of a held side, got error_deadband = '
                f'{self.error_deadband} with pi_hysteresis = {hysteresis}')
        object.__setattr__(self, 'pi_entry_angle', math.pi - hysteresis)
        object.__setattr__(self, 'pi_exit_angle', exit_angle)
        object.__setattr__(self, 'max_body_rates', body_rate_limits(self.max_body_rates))
        for name in ('command_frame', 'desired_twist_frame', 'gain_frame'):
            if getattr(self, name) not in FRAMES:
                raise ValueError(
                    f'{name} must be one of {FRAMES}, got {getattr(self, name)!r}')
        eigenvalues, eigenvectors = np.linalg.eigh(np.array(gains).reshape(3, 3))
        lambda_max = float(eigenvalues[-1])
        object.__setattr__(self, 'lambda_max', lambda_max)
        object.__setattr__(self, 'gain_eigenvectors', tuple(eigenvectors.ravel().tolist()))
        object.__setattr__(self, 'gain_ratios', tuple(
            max(float(v) / lambda_max, _SMALLEST_GAIN_RATIO) for v in eigenvalues))
        limits = self.max_body_rates
        object.__setattr__(self, 'body_box', tuple(
            b if b > 0.0 else math.inf for b in limits) if any(limits) else None)


class Command(NamedTuple):
    """
    The result of one control step.

    angular_velocity: the command, in command_frame.
    error: eps, the orientation error vector in the world frame; its norm exceeds pi only
        while the hysteresis holds the long way round.
    error_angle: |error|.
    saturated: whether a limit (max_angular_velocity, max_body_rates) changed the command.
    axis: the unit error axis used while the error is within pi_hysteresis of pi, to pass
        to the next step; None outside that band.
    world_velocity: the command in the world frame.
    """

    angular_velocity: Vector3
    error: Vector3
    error_angle: float
    saturated: bool
    axis: Optional[Vector3]
    world_velocity: Vector3 = (0.0, 0.0, 0.0)


def error_vector_from_quaternions(q_desired, q_actual):
    """
    Return eps = vee(log(R_d R^T)), eqs. (19) and (8), from unit quaternions.

    E = R_d R^T is formed as the matrix of the quaternion product q_d q^-1, which is the same
    rotation at one quaternion-to-matrix conversion instead of two and a matrix product.
    """
    x, y, z, w = q_actual
    error = so3.quaternion_multiply(q_desired, (-x, -y, -z, w))
    return so3.rotation_vector_from_flat_matrix(so3.flat_matrix_from_unit_quaternion(*error))


def _scaled_to(v, length):
    """Return v scaled to the given norm; v must not be zero."""
    # Divided by the largest component first: the norm of v / m is in [1, sqrt(3)], so neither
    # it nor the quotient can overflow or underflow, where length / |v| underflows for a v
    # 1e308 times the length.
    x, y, z = v
    m = max(abs(x), abs(y), abs(z))
    x, y, z = x / m, y / m, z / m
    n = math.hypot(x, y, z)
    return (x / n * length, y / n * length, z / n * length)


def _saturated(settings, command):
    """
    Return the command within the limit L nearest to c = w_d + K eps in the K^-1 metric.

    For |c| > L it is the w with (I + mu K) w = c, mu > 0, |w| = L: the maximiser over
    |w| <= L of eps^T w - (w - w_d)^T K^-1 (w - w_d) / 2, whose unconstrained maximiser is c
    (doc/theory.md, Saturation). In the eigenbasis K = Q diag(l) Q^T, with c' = Q^T c, mu is
    the root of the secular equation sum c'_i^2 / (1 + mu l_i)^2 = L^2.
    """
    limit = settings.max_angular_velocity
    q = settings.gain_eigenvectors
    l0, l1, l2 = settings.gain_ratios
    # Scaled so that no quantity overflows or underflows, whatever |c| / L (up to 1e600 in
    # the fuzz tests): c / m has components in [-1, 1], and u = Q^T c / (m n) has its largest
    # component 1. With rho = L / (m n) in [0, sqrt(3)) (0 on underflow, which is the limit
    # |c| / L -> inf) and tau = rho mu lambda_max, the command is w = L Q z with
    # z_i = u_i / (rho + tau l_i / lambda_max), and the equation is |z(tau)| = 1.
    x, y, z = command
    m = max(abs(x), abs(y), abs(z))
    x, y, z = x / m, y / m, z / m
    u0 = q[0] * x + q[3] * y + q[6] * z
    u1 = q[1] * x + q[4] * y + q[7] * z
    u2 = q[2] * x + q[5] * y + q[8] * z
    n = max(abs(u0), abs(u1), abs(u2))
    u0, u1, u2 = u0 / n, u1 / n, u2 / n
    rho = limit / m / n
    # 1 / |z(tau)| is concave and increasing in tau (More and Sorensen's lemma: z is
    # (A + tau I)^-1 b with A diagonal positive), so Newton's method on 1 / |z| = 1 from a
    # tau with |z| >= 1 stays below the root and converges to it monotonically; it is exact
    # in one step for a scalar K. It starts from the largest of the roots of the single terms,
    # |u_i| / (rho + tau l_i) = 1, each a lower bound of the root; it is >= 1 - rho, so every
    # d_i >= min(1, l_i) and the z_i stay below 1e150.
    tau = max(0.0, (abs(u0) - rho) / l0, (abs(u1) - rho) / l1, (abs(u2) - rho) / l2)
    for _ in range(_MAX_NEWTON_STEPS):
        d0, d1, d2 = rho + tau * l0, rho + tau * l1, rho + tau * l2
        z0, z1, z2 = u0 / d0, u1 / d1, u2 / d2
        g = z0 * z0 + z1 * z1 + z2 * z2
        # |z| within 5e-15 of 1 is a few roundings of g; rounding can also put it below 1.
        if not g > 1.0 + 1e-14:
            break
        # (1 - 1 / |z|) / (d(1 / |z|) / dtau), with d|z|^2 / dtau = -2 sum z_i^2 l_i / d_i.
        slope = z0 * z0 * l0 / d0 + z1 * z1 * l1 / d1 + z2 * z2 * l2 / d2
        tau += g * (math.sqrt(g) - 1.0) / slope
    # Scaled to the limit exactly, with the care of _scaled_to against underflow of L / |z|.
    z0, z1, z2 = _scaled_to((z0, z1, z2), limit)
    return (q[0] * z0 + q[1] * z1 + q[2] * z2,
            q[3] * z0 + q[4] * z1 + q[5] * z2,
            q[6] * z0 + q[7] * z1 + q[8] * z2)


def error_with_side(settings, q_desired, q_actual, axis=None):
    """
    Return (eps, alpha, axis): the error of q_actual to q_desired with the pi band applied.

    An error angle above pi - pi_hysteresis takes a side (the returned axis); while the
    previous step's axis is passed in and the angle stays above pi - PI_EXIT_FACTOR
    pi_hysteresis, a new axis that points against it is replaced by the previous side: the
    same rotation the long way round, eps' = (alpha - 2 pi) a_hat, so noise cannot reverse
    the command (doc/theory.md, The pi hysteresis). Outside the band the axis is None.
    """
    ex, ey, ez = error_vector_from_quaternions(q_desired, q_actual)
    alpha = math.hypot(ex, ey, ez)
    if alpha > (settings.pi_entry_angle if axis is None else settings.pi_exit_angle):
        if axis is not None and ex * axis[0] + ey * axis[1] + ez * axis[2] < 0.0:
            f = (alpha - 2.0 * math.pi) / alpha
            ex, ey, ez = f * ex, f * ey, f * ez
            alpha = 2.0 * math.pi - alpha
        return (ex, ey, ez), alpha, (ex / alpha, ey / alpha, ez / alpha)
    # Outside the band there is no side to keep: a later step that lands near pi from a
    # small error (a new target) must not be sent the long way round.
    return (ex, ey, ez), alpha, None


def _axis_scale(s, b, d, c):
    """Return s, lowered to the largest scale of c - d from d that keeps |.| <= b on an axis."""
    if -b <= c <= b:
        return s
    if not -b < d < b:
        return 0.0
    return min(s, ((b if c > d else -b) - d) / (c - d))


def _within_box(box, desired, command):
    """
    Return (w, limited): w = d + s (c - d) with the largest s in [0, 1] that fits the box.

    box, desired d and command c are in the body frame. dV/dt is then s times that of c
    (doc/theory.md, Body-rate limits); a d outside the box leaves s = 0 and is clipped.
    """
    bx, by, bz = box
    dx, dy, dz = desired
    cx, cy, cz = command
    s = _axis_scale(_axis_scale(_axis_scale(1.0, bx, dx, cx), by, dy, cy), bz, dz, cz)
    if s == 1.0:
        return command, False
    # Clipped as well: rounding can put d + s (c - d) an ulp outside, and s = 0 clips d.
    return (max(-bx, min(bx, dx + s * (cx - dx))), max(-by, min(by, dy + s * (cy - dy))),
            max(-bz, min(bz, dz + s * (cz - dz)))), True


def _limited(settings, command):
    """Return (w, limited): the command within max_angular_velocity (_saturated)."""
    wx, wy, wz = command
    norm = math.hypot(wx, wy, wz)
    if not math.isfinite(norm):
        raise ValueError('command is not finite')
    if 0.0 < settings.max_angular_velocity < norm:
        return _saturated(settings, command), True
    return command, False


def command_for_error(settings, q_actual, error, alpha, axis, w_desired, integral=None,
                      free_axis=None):
    """
    Return the Command w = w_d + K eps (+ R xi) for an error eps and a world-frame w_d.

    error, alpha, axis: as error_with_side returns them. integral: xi in the body frame,
    added to the feedback, or None. The norm limit projects w_d + K eps in the K^-1 metric
    (_saturated); max_body_rates then scales the feedback as a whole into the body box.
    free_axis: a world-frame unit vector b_w along which the command, once within the norm
    limit, loses its component (a pointed axis whose twist is free: w_d must come without
    it, pointing.without_component), or None.
    With gain_frame body the law is computed in the body axes, R K R^T eps = R (K R^T eps).
    Raises ValueError when the command is not finite (inputs of absurd magnitude).
    """
    ex, ey, ez = error
    x, y, z, qw = q_actual
    to_body = (-x, -y, -z, qw)
    body = settings.gain_frame == 'body'
    dx, dy, dz = w_desired
    moving = dx or dy or dz
    if body:
        ex, ey, ez = so3.rotate(to_body, error)
        if moving:
            dx, dy, dz = w_desired = so3.rotate(to_body, w_desired)
    ux = uy = uz = 0.0
    if alpha >= settings.error_deadband:
        k = settings.gains
        ux = k[0] * ex + k[1] * ey + k[2] * ez
        uy = k[3] * ex + k[4] * ey + k[5] * ez
        uz = k[6] * ex + k[7] * ey + k[8] * ez
    if integral is not None:
        ix, iy, iz = integral if body else so3.rotate(q_actual, integral)
        ux, uy, uz = ux + ix, uy + iy, uz + iz
    w, saturated = _limited(settings, (dx + ux, dy + uy, dz + uz))
    if free_axis is not None:
        free = so3.rotate(to_body, free_axis) if body else free_axis
        dot = w[0] * free[0] + w[1] * free[1] + w[2] * free[2]
        w = (w[0] - dot * free[0], w[1] - dot * free[1], w[2] - dot * free[2])
    w_body, world = (w, None) if body else (None, w)
    box = settings.body_box
    if box is not None:
        if w_body is None:
            w_body = so3.rotate(to_body, world)
        desired_body = w_desired if body or not moving else so3.rotate(to_body, w_desired)
        w_body, boxed = _within_box(box, desired_body, w_body)
        if boxed:
            world, saturated = None, True
    if world is None:
        world = so3.rotate(q_actual, w_body)
    out = world
    if settings.command_frame == 'body':
        out = w_body if w_body is not None else so3.rotate(to_body, world)
    # The rotations keep the norm, which is finite, but rounding can carry a component of a
    # command at the very limit of the doubles past it.
    if not (math.isfinite(out[0]) and math.isfinite(out[1]) and math.isfinite(out[2])):
        raise ValueError('command is not finite')
    return Command(out, error, alpha, saturated, axis, world)


def control_step(settings, q_actual, q_desired, w_desired=(0.0, 0.0, 0.0), axis=None,
                 integral=None):
    """
    Return the Command w = w_d + K eps of eq. (21) for one control cycle.

    q_actual, q_desired: unit quaternions (x, y, z, w) of R and R_d.
    w_desired: the feed-forward w_d, in settings.desired_twist_frame.
    axis: Command.axis of the previous step, or None (error_with_side: the pi band).
    integral: the integral term xi in the body frame, or None.
    Above max_angular_velocity L the command is the one within the limit nearest to
    c = w_d + K eps in the K^-1 metric, (I + mu K) w = c with |w| = L: continuous in the
    inputs, and with dV/dt < 0 for V = |eps|^2 / 2 while |w_d| < L (doc/theory.md,
    Saturation). Raises ValueError when the command is not finite.
    """
    error, alpha, axis = error_with_side(settings, q_desired, q_actual, axis)
    if settings.desired_twist_frame == 'body':
        w_desired = so3.rotate(q_desired, w_desired)
    return command_for_error(settings, q_actual, error, alpha, axis, w_desired, integral)
