"""
What the controller watches in its own loop: a divergence, and a goal reached.

``DivergenceWatchdog`` tells a loop that is wrong (a command read in another frame or with
the other sign, a sensor mounted otherwise than said) from one that is merely slow: in a
correct loop the plant turns the way it is commanded, so the error cannot grow while the
plant turns against the commands (doc/theory.md, The divergence watchdog). ``GoalMonitor``
says when the error has stayed within a tolerance for a hold time. Plain floats, no rclpy:
both run in every control step.
"""

import math

PROBABLE_CAUSES = (
    'the consumer of cmd_vel reads it in another frame than command_frame, '
    'or with the sign of some axes flipped (an FRD autopilot under FLU commands), '
    'or the sensor is mounted otherwise than sensor_mounting says, '
    'or the loop is unstable with its delay (see the stability hint)')


class DivergenceWatchdog:
    """
    The lowest error angle since a restart, and the rotations measured and commanded since.

    A new lowest angle starts both sums again. The watchdog trips when, at every step for
    divergence_time, the error was more than the tolerance above that lowest angle, the
    commands since it added up to a rotation of more than the tolerance, and the plant's
    measured rotation went against them by more than half of it. In a loop that oscillates,
    however slowly it decays, the sums of a delayed loop swing with the oscillation; in one
    that is wrong, all three hold from the moment the error has grown.
    """

    def __init__(self):
        """Start with nothing seen."""
        self.restart()

    def restart(self):
        """Forget the lowest angle, the sums and the last pose and command."""
        self.lowest = math.inf
        self.grown_since = None
        self.measured = [0.0, 0.0, 0.0]
        self.commanded = [0.0, 0.0, 0.0]
        self._pose = None
        self._command = None

    def step(self, angle, pose, command, now, dt, hold_time, tolerance):
        """
        Return why the loop is taken to diverge at now, or None.

        angle: the error angle to the target; pose: the measured unit quaternion of the body;
        command: the world-frame command sent now, held for the next step; dt: s since the
        previous step; hold_time (divergence_time) in s and tolerance in rad.
        """
        measured, commanded = self.measured, self.commanded
        previous = self._pose
        if previous is not None and pose is not previous:
            # The world-frame rotation from the previous pose, 2 vec(q q_prev^-1) up to sign:
            # 2 sin(phi / 2) along the axis, as good as phi for telling a direction.
            x1, y1, z1, w1 = pose
            x2, y2, z2, w2 = previous
            w = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
            f = 2.0 if w >= 0.0 else -2.0
            measured[0] += f * (x1 * w2 - w1 * x2 - y1 * z2 + z1 * y2)
            measured[1] += f * (y1 * w2 - w1 * y2 - z1 * x2 + x1 * z2)
            measured[2] += f * (z1 * w2 - w1 * z2 - x1 * y2 + y1 * x2)
        self._pose = pose
        held = self._command
        if held is not None:
            commanded[0] += held[0] * dt
            commanded[1] += held[1] * dt
            commanded[2] += held[2] * dt
        self._command = command
        if angle < self.lowest:
            self.lowest, self.grown_since = angle, None
            measured[:] = commanded[:] = (0.0, 0.0, 0.0)
            return None
        cx, cy, cz = commanded
        commanded_squared = cx * cx + cy * cy + cz * cz
        along = measured[0] * cx + measured[1] * cy + measured[2] * cz
        if (angle <= self.lowest + tolerance or commanded_squared <= tolerance * tolerance
                or along >= -0.5 * commanded_squared):
            self.grown_since = None
            return None
        if self.grown_since is None:
            self.grown_since = now
        if (now - self.grown_since) * 1e-9 < hold_time:
            return None
        return ('diverging, in FAULT until a new target or a parameter change: the error grew '
                f'from {self.lowest:.3g} to {angle:.3g} rad, with the body turning against the '
                f'commands for {hold_time:.3g} s'
                f' ({along / math.sqrt(commanded_squared):.3g} rad along '
                f'{math.sqrt(commanded_squared):.3g} rad commanded): probably '
                + PROBABLE_CAUSES)


class GoalMonitor:
    """Whether the error angle has stayed below goal_tolerance for goal_hold_time."""

    def __init__(self):
        """Start not reached."""
        self.reset()

    def reset(self):
        """Not reached, and not within the tolerance."""
        self.reached = False
        self._within_since = None

    def update(self, angle, now, tolerance, hold_time):
        """Take the error angle at now (ns); return whether reached changed."""
        if angle >= tolerance:
            self._within_since = None
            changed, self.reached = self.reached, False
            return changed
        if self._within_since is None:
            self._within_since = now
        reached = (now - self._within_since) * 1e-9 >= hold_time
        changed, self.reached = reached != self.reached, reached
        return changed
