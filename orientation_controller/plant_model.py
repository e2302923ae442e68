"""
The mock plant's body without ROS: the held command, a robot's rate loop, their integration.

The applied angular velocity w (in the command frame) moves in a straight line toward the
target, the held command limited to max_angular_velocity: its gap e = w - target shrinks at
|de/dt| = min(|e| / rate_loop_lag, max_angular_acceleration), a ramp at the acceleration
limit while the gap is large, then the first-order decay e(t) = e0 exp(-t / lag); each limit
at 0 is none, and with both at 0 w is the target at once. Both phases are integrated in
closed form, so w and its integral over any interval are exact. body_rate_bias b is added in
the body frame: R <- R exp(S(int w + b dt)) for body-frame commands and
R <- exp(S(int w)) R exp(S(b dt)) for world-frame ones (left and right products commute).
The orientation is exact when the rate (with the bias, for body-frame commands) keeps its
direction over the interval, as a single-axis motion does; otherwise the rotation of the
integral is the first Magnus term, off by the second, about |w| |dw/dt| dt^3 / 12.
"""

import math
from typing import NamedTuple, Tuple

from orientation_controller import so3

ZERO = (0.0, 0.0, 0.0)


def integrate(q, w, dt, command_frame):
    """
    Return q after holding the angular velocity w for dt seconds (zero-order hold, eq. 6).

    world: R <- exp(S(w dt)) R; body: R <- R exp(S(w dt)). Renormalised, so rounding
    cannot accumulate in the norm.
    """
    step = so3.quaternion_from_rotation_vector(w[0] * dt, w[1] * dt, w[2] * dt)
    if command_frame == 'world':
        q = so3.quaternion_multiply(step, q)
    else:
        q = so3.quaternion_multiply(q, step)
    return so3.unit_quaternion_from_floats(*q)


def relaxation(gap, lag, max_acceleration, dt):
    """
    Return (share, area): the share of a gap |e0| > 0 left after dt s, and its integral.

    The gap closes at max_acceleration while gap / lag exceeds it (a linear ramp), then
    decays as exp(-t / lag); a limit at 0 is none, and with no lag the gap is gone once the
    ramp ends (at once without an acceleration limit).
    """
    share, area = 1.0, 0.0
    if max_acceleration > 0.0:
        ramp_end = min(1.0, max_acceleration * lag / gap)  # the share where the decay starts
        ramp = min(dt, (1.0 - ramp_end) * gap / max_acceleration)
        after = 1.0 - max_acceleration * ramp / gap
        area, share, dt = 0.5 * (1.0 + after) * ramp, after, dt - ramp
    if lag > 0.0:
        decay = math.exp(-dt / lag)
        return share * decay, area + share * lag * (1.0 - decay)
    return (0.0 if dt > 0.0 else share), area


class RateLoop(NamedTuple):
    """The robot's rate loop: how the applied angular velocity follows the held command."""

    command_frame: str = 'body'
    command_timeout: float = 0.0
    max_angular_velocity: float = 0.0
    rate_loop_lag: float = 0.0
    max_angular_acceleration: float = 0.0
    body_rate_bias: Tuple[float, float, float] = ZERO

    @classmethod
    def from_values(cls, values):
        """Return the rate loop of the mock plant's {parameter: value}."""
        fields = {name: values[name] for name in cls._fields}
        fields['body_rate_bias'] = tuple(float(b) for b in fields['body_rate_bias'])
        return cls(**fields)

    @property
    def ideal(self):
        """Whether w is the limited command at once, with no bias."""
        return (self.rate_loop_lag == 0.0 and self.max_angular_acceleration == 0.0
                and self.body_rate_bias == ZERO)


class Body:
    """
    A rigid body (orientation q, x y z w) whose angular velocity follows a held command.

    Times are integers in ns. The command is held until replaced, or until command_timeout
    after it arrived, when it becomes zero (and the rate loop brings w to rest).
    """

    def __init__(self, q, now, loop):
        """Start at rest at orientation q at time now."""
        self.q, self.t, self.loop, self.ideal = q, now, loop, loop.ideal
        self.command, self.t_command = ZERO, None
        self.w = ZERO  # applied, bias excluded, in the command frame; the target when ideal

    def target(self):
        """Return the held command limited to max_angular_velocity, direction kept."""
        w, limit = self.command, self.loop.max_angular_velocity
        norm = math.hypot(*w)
        if 0.0 < limit < norm:
            w = tuple(c * limit / norm for c in w)
        return w

    def configure(self, loop):
        """Apply a new rate loop from the state's time on; w is kept, in the new frame."""
        if self.ideal:
            self.w = self.target()
        if loop.command_frame != self.loop.command_frame:
            x, y, z, qw = self.q
            if loop.command_frame == 'body':  # R^T w
                self.w = so3.rotate((-x, -y, -z, qw), self.w)
            else:
                self.w = so3.rotate(self.q, self.w)
        self.loop, self.ideal = loop, loop.ideal

    def hold(self, command, now):
        """Hold command from now on."""
        self.advance(now)
        self.command, self.t_command = command, now

    def reset(self, q, now):
        """Put the body at q at rest from now on."""
        self.advance(now)
        self.q, self.command, self.w = q, ZERO, ZERO

    def reanchor(self, now):
        """Go on from now, the state unchanged (the clock stepped back to now)."""
        self.t = now
        if self.t_command is not None:
            self.t_command = min(self.t_command, now)

    def advance(self, now):
        """Integrate the state to now (re-anchor at now if now is before the state's time)."""
        if now < self.t:
            self.reanchor(now)
            return
        self.q, self.w, expired = self.state_at(now)
        self.t = now
        if expired:
            self.command = ZERO

    def state_at(self, now):
        """Return (q, w, expired) at now >= the state's time, leaving the state unchanged."""
        start, loop = self.t, self.loop
        if now <= start:
            return self.q, self.w, False
        end, expired = now, False
        timeout = loop.command_timeout
        if timeout > 0.0 and self.command != ZERO:
            expiry = self.t_command + int(timeout * 1e9)
            if expiry <= now:
                end, expired = max(start, expiry), True
        if self.ideal:
            if self.command == ZERO:
                return self.q, ZERO, expired
            w = self.target()
            q = integrate(self.q, w, (end - start) * 1e-9, loop.command_frame)
            return q, (ZERO if expired else w), expired
        q, w = self._relaxed(self.q, self.w, self.target(), (end - start) * 1e-9)
        if end < now:
            q, w = self._relaxed(q, w, ZERO, (now - end) * 1e-9)
        return q, w, expired

    def _relaxed(self, q, w0, target, dt):
        """Return (q, w) after dt s of the rate loop from w0 toward target, bias added."""
        loop = self.loop
        gap = tuple(a - b for a, b in zip(w0, target))
        norm = math.hypot(*gap)
        share, area = relaxation(norm, loop.rate_loop_lag, loop.max_angular_acceleration,
                                 dt) if norm > 0.0 else (0.0, 0.0)
        w = tuple(t + share * g for t, g in zip(target, gap))
        turn = tuple(t * dt + area * g for t, g in zip(target, gap))
        bias = loop.body_rate_bias
        if loop.command_frame == 'body':
            q = integrate(q, tuple(a + b * dt for a, b in zip(turn, bias)), 1.0, 'body')
        else:
            q = integrate(integrate(q, turn, 1.0, 'world'), bias, dt, 'body')
        return q, w

    def body_angular_velocity(self):
        """Return the angular velocity being applied, in the body frame: w + b or R^T w + b."""
        w = self.target() if self.ideal else self.w
        if self.loop.command_frame == 'world':
            x, y, z, qw = self.q
            w = so3.rotate((-x, -y, -z, qw), w)  # R^T w: the rotation of the conjugate
        return tuple(a + b for a, b in zip(w, self.loop.body_rate_bias))
