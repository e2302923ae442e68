"""
Reference shaping: an acceleration-limited orientation that approaches the target.

With max_angular_acceleration a, the control law does not track the target R_d but a
reference R_r that the node integrates, with the rate w_r = w_d + u. Toward the target, u
follows the square-root law along the reference's error axis e_hat (``approach_speed``),
and it changes by at most a dt per step, whatever dt the steps are apart. The law tracks the
reference, w = w_r + K vee(log(R_r R^T)), and dV/dt = -eps^T K eps holds for any w_r: shaping
the reference keeps the guarantee that slew-limiting the command would lose (doc/theory.md,
Reference shaping). No rclpy, plain floats: it runs in every control step.
"""

import math

from orientation_controller import control_law, so3

ZERO = control_law.ZERO
_HALF_SQRT2 = math.sqrt(0.5)


def approach_speed(angle, gain, acceleration):
    """
    Return f(angle), the rate toward the target of the square-root law.

    f = k angle below angle_s = a / k^2 and sqrt(2 a (angle - angle_s / 2)) above: continuous
    with a continuous slope (k at angle_s), and f f' <= a everywhere, so following it never
    needs a deceleration above a; the naive min(k angle, sqrt(2 a angle)) needs up to 2 a.
    """
    switch = acceleration / (gain * gain)
    if angle <= switch:
        return gain * angle
    return math.sqrt(2.0 * acceleration * (angle - 0.5 * switch))


class ReferenceShaper:
    """
    The reference orientation and its feedback rate u, from one step to the next.

    Each step first carries the reference over the time since the previous step by the rate
    it had (held, as the plant holds a command), then turns u toward the square-root law by
    at most a dt. The pi band applies to the reference's error as to the controller's.
    """

    def __init__(self):
        """Start unset: the first step starts the reference at the measured orientation."""
        self.reset()

    def reset(self):
        """Forget the reference; the next step starts it anew."""
        self.orientation = None
        self.feedback_rate = ZERO
        self.rate = ZERO
        self.axis = None

    @property
    def started(self):
        """Whether the reference exists."""
        return self.orientation is not None

    def start(self, orientation, rate, w_desired):
        """Start the reference at orientation, turning at the world rate (its u = rate - w_d)."""
        self.orientation = orientation
        self.rate = rate
        self.feedback_rate = tuple(r - d for r, d in zip(rate, w_desired))
        self.axis = None

    def step(self, settings, acceleration, target, w_desired, dt):
        """
        Return (R_r, w_r): the reference carried over dt s and its new world rate.

        settings: the control_law.ControlSettings (K, gain_frame, the pi band); target: the
        unit quaternion of R_d; w_desired: w_d in the world frame.
        """
        q = self.orientation
        if dt > 0.0:
            wx, wy, wz = self.rate
            x, y, z, w = so3.quaternion_multiply(
                so3.quaternion_from_rotation_vector(wx * dt, wy * dt, wz * dt), q)
            # Normalised at each step, so that a long chain of products cannot drift.
            n = math.sqrt(x * x + y * y + z * z + w * w)
            q = self.orientation = (x / n, y / n, z / n, w / n)
        error, angle, self.axis = control_law.error_with_side(settings, target, q, self.axis)
        ux, uy, uz = self.feedback_rate
        tx = ty = tz = 0.0
        if angle > 0.0:
            f = _speed_toward(settings, acceleration, q, error, angle, w_desired) / angle
            tx, ty, tz = f * error[0], f * error[1], f * error[2]
        # u turns toward the law's rate by at most a dt.
        cx, cy, cz = tx - ux, ty - uy, tz - uz
        change = math.hypot(cx, cy, cz)
        largest = acceleration * dt
        if change > largest:
            f = largest / change
            cx, cy, cz = f * cx, f * cy, f * cz
        self.feedback_rate = (ux + cx, uy + cy, uz + cz)
        dx, dy, dz = w_desired
        self.rate = (dx + ux + cx, dy + uy + cy, dz + uz + cz)
        return q, self.rate


def _speed_toward(settings, acceleration, q_reference, error, angle, w_desired):
    """
    Return the rate toward the target: the square-root law within the budgets.

    A w_d across the error axis turns the axis at about |w_d x e_hat|, and u must turn with
    it: the law then brakes with a / sqrt(2), and the speed is capped at
    a / (sqrt(2) |w_d x e_hat|), so that braking and turning together stay within a. The
    speed is also capped at max_angular_velocity - |w_d|, so that the reference stays one
    the limited command can follow (doc/theory.md, Reference shaping).
    """
    ex, ey, ez = error
    dx, dy, dz = w_desired
    turn = math.hypot(dy * ez - dz * ey, dz * ex - dx * ez, dx * ey - dy * ex) / angle
    brake = acceleration if turn == 0.0 else acceleration * _HALF_SQRT2
    speed = approach_speed(angle, _gain_along(settings, q_reference, error, angle), brake)
    if turn > 0.0:
        speed = min(speed, brake / turn)
    limit = settings.max_angular_velocity
    if limit > 0.0:
        speed = min(speed, max(0.0, limit - math.hypot(dx, dy, dz)))
    return speed


def _gain_along(settings, q_reference, error, angle):
    """Return k = e_hat^T K e_hat, the gain along the error axis in settings.gain_frame."""
    if settings.gain_ratios == (1.0, 1.0, 1.0):  # K = k I: the same along every axis
        return settings.lambda_max
    if settings.gain_frame == 'body':
        x, y, z, w = q_reference
        error = so3.rotate((-x, -y, -z, w), error)
    ex, ey, ez = error
    k = settings.gains
    return (ex * (k[0] * ex + k[1] * ey + k[2] * ez) + ey * (k[3] * ex + k[4] * ey + k[5] * ez)
            + ez * (k[6] * ex + k[7] * ey + k[8] * ez)) / (angle * angle)
