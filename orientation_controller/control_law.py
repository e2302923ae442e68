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

# The largest pi_hysteresis: a band wider than this would hold the long way round for
# errors that are nowhere near the ambiguity at pi.
MAX_PI_HYSTERESIS = 0.5

# Relative asymmetry accepted in a 9-number K: what a YAML file that prints its numbers
# to 10 significant digits can introduce. The accepted K is symmetrised.
_SYMMETRY_TOLERANCE = 1e-9

Vector3 = Tuple[float, float, float]
Quaternion = Tuple[float, float, float, float]


def gain_matrix_from_values(values):
    """
    Return K as a row-major 9-tuple from 3 numbers (a diagonal) or 9 (a row-major matrix).

    K must be symmetric positive definite (eq. 21). Raises ValueError with the reason: wrong
    length, non-finite, not symmetric, not positive definite.
    """
    if isinstance(values, str):
        raise ValueError('gains must be a list of 3 or 9 numbers, not a string')
    try:
        k = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError('gains must be a list of 3 or 9 numbers') from None
    if len(k) not in (3, 9):
        raise ValueError(f'gains must have 3 (diagonal) or 9 (row-major) entries, got {len(k)}')
    if not all(map(math.isfinite, k)):
        raise ValueError('gains must be finite')
    if len(k) == 3:
        if min(k) <= 0.0:
            raise ValueError(f'diagonal gains must be positive, got {k}')
        return (k[0], 0.0, 0.0, 0.0, k[1], 0.0, 0.0, 0.0, k[2])
    K = np.array(k).reshape(3, 3)
    asymmetry = np.abs(K - K.T).max()
    if asymmetry > _SYMMETRY_TOLERANCE * np.abs(K).max():
        raise ValueError(
            f'gains: the gain matrix is not symmetric: max |K - K^T| = {asymmetry:.3g}')
    K = 0.5 * (K + K.T)
    smallest = np.linalg.eigvalsh(K)[0]
    if smallest <= 0.0:
        raise ValueError(
            f'gains: the gain matrix is not positive definite: smallest eigenvalue '
            f'{smallest:.3g}')
    return tuple(K.ravel().tolist())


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
        below pi - pi_hysteresis.
    pi_hysteresis: rad; above pi - pi_hysteresis the error axis keeps the previous side.
    command_frame: 'world' publishes w, 'body' publishes R^T w.
    desired_twist_frame: 'world' uses w_d as given, 'body' means it is expressed in the
        desired frame and becomes R_d w_d.
    """

    gains: Tuple[float, ...] = (1.0, 1.0, 1.0)
    max_angular_velocity: float = 0.0
    error_deadband: float = 0.0
    pi_hysteresis: float = 0.05
    command_frame: str = 'world'
    desired_twist_frame: str = 'world'
    lambda_max: float = field(init=False)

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
        # A deadband reaching into the band would give feedback to an error held the long way
        # round (angle 2 pi - alpha > pi) and none to the same rotation the short way.
        if self.error_deadband >= math.pi - hysteresis:
            raise ValueError(
                f'error_deadband must be below pi - pi_hysteresis = {math.pi - hysteresis:.6g}, '
                f'got error_deadband = {self.error_deadband} with pi_hysteresis = {hysteresis}')
        for name in ('command_frame', 'desired_twist_frame'):
            if getattr(self, name) not in FRAMES:
                raise ValueError(
                    f'{name} must be one of {FRAMES}, got {getattr(self, name)!r}')
        object.__setattr__(
            self, 'lambda_max',
            float(np.linalg.eigvalsh(np.array(gains).reshape(3, 3))[-1]))


class Command(NamedTuple):
    """
    The result of one control step.

    angular_velocity: the command, in command_frame.
    error: eps, the orientation error vector in the world frame; its norm exceeds pi only
        while the hysteresis holds the long way round.
    error_angle: |error|.
    saturated: whether max_angular_velocity limited the command.
    axis: the unit error axis used while the error is within pi_hysteresis of pi, to pass
        to the next step; None outside that band.
    """

    angular_velocity: Vector3
    error: Vector3
    error_angle: float
    saturated: bool
    axis: Optional[Vector3]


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


def _saturated(w_desired, feedback, limit):
    """
    Return the command of norm limit for |w_d + K eps| > limit, see doc/theory.md, Saturation.

    With |w_d| < limit it is w_d + s K eps with the s in (0, 1) that gives |w| = limit, so
    dV/dt = -s eps^T K eps < 0 still holds for V = |eps|^2 / 2. With |w_d| >= limit it is
    w_d limit / |w_d|: the feedback is dropped, and dV/dt is not guaranteed negative.
    """
    dx, dy, dz = w_desired
    d = math.hypot(dx, dy, dz)
    if not d < limit:
        return _scaled_to(w_desired, limit)
    # In units of the limit: a = w_d / limit (|a| < 1) and the unit feedback direction h.
    # |a + t h| = 1 is t^2 + 2 p t - g = 0 with p = a . h and g = 1 - |a|^2 >= 0; its root
    # t >= 0 is formed without the cancellation of -p + sqrt(p^2 + g) for p > 0. All terms
    # are at most 2 in magnitude, whatever the size of the command.
    ax, ay, az = dx / limit, dy / limit, dz / limit
    hx, hy, hz = _scaled_to(feedback, 1.0)
    p = ax * hx + ay * hy + az * hz
    a = d / limit
    g = (1.0 - a) * (1.0 + a)
    root = math.sqrt(p * p + g)
    t = g / (p + root) if p > 0.0 else root - p
    return ((ax + t * hx) * limit, (ay + t * hy) * limit, (az + t * hz) * limit)


def control_step(settings, q_actual, q_desired, w_desired=(0.0, 0.0, 0.0), axis=None):
    """
    Return the Command w = w_d + K eps of eq. (21) for one control cycle.

    q_actual, q_desired: unit quaternions (x, y, z, w) of R and R_d.
    w_desired: the feed-forward w_d, in settings.desired_twist_frame.
    axis: Command.axis of the previous step, or None.

    Near pi the log map jumps from eps to -eps (doc/theory.md, The pi hysteresis). When the
    error angle exceeds pi - pi_hysteresis and the new axis points against the one the
    previous step used in that band, the step keeps the previous side: it uses the same
    rotation the long way round, eps' = (alpha - 2 pi) a_hat, so noise cannot reverse the
    command.
    Above max_angular_velocity the feedback is scaled down first, so the error keeps
    decreasing: w = w_d + s K eps, s in (0, 1), while |w_d| is within the limit, and
    w_d limit / |w_d| otherwise (doc/theory.md, Saturation).
    Raises ValueError when the command is not finite (inputs of absurd magnitude).
    """
    ex, ey, ez = error_vector_from_quaternions(q_desired, q_actual)
    alpha = math.hypot(ex, ey, ez)
    if alpha > math.pi - settings.pi_hysteresis:
        if axis is not None and ex * axis[0] + ey * axis[1] + ez * axis[2] < 0.0:
            f = (alpha - 2.0 * math.pi) / alpha
            ex, ey, ez = f * ex, f * ey, f * ez
            alpha = 2.0 * math.pi - alpha
        axis = (ex / alpha, ey / alpha, ez / alpha)
    else:
        # Outside the band there is no side to keep: a later step that lands near pi from
        # a small error (a new target) must not be sent the long way round.
        axis = None

    if settings.desired_twist_frame == 'body':
        w_desired = so3.rotate(q_desired, w_desired)
    dx, dy, dz = w_desired
    ux = uy = uz = 0.0
    if alpha >= settings.error_deadband:
        k = settings.gains
        ux = k[0] * ex + k[1] * ey + k[2] * ez
        uy = k[3] * ex + k[4] * ey + k[5] * ez
        uz = k[6] * ex + k[7] * ey + k[8] * ez
    wx, wy, wz = dx + ux, dy + uy, dz + uz

    norm = math.hypot(wx, wy, wz)
    if not math.isfinite(norm):
        raise ValueError('command is not finite')
    limit = settings.max_angular_velocity
    saturated = 0.0 < limit < norm
    if saturated:
        wx, wy, wz = _saturated((dx, dy, dz), (ux, uy, uz), limit)

    w = (wx, wy, wz)
    if settings.command_frame == 'body':
        x, y, z, qw = q_actual
        w = so3.rotate((-x, -y, -z, qw), w)
        # The rotation keeps the norm, which is finite, but rounding can carry a component
        # of a command at the very limit of the doubles past it.
        if not (math.isfinite(w[0]) and math.isfinite(w[1]) and math.isfinite(w[2])):
            raise ValueError('command is not finite')
    return Command(w, (ex, ey, ez), alpha, saturated, axis)
