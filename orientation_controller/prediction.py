"""
Pose prediction: the measured orientation carried forward by the commands sent since.

A pose taken at t_m is older than the control step at now that uses it. With the
controller's own commands held since t_m, each from its publication until the next (zero-order
hold, no rate before the first one recorded), the pose at now is the measured one with each
constant segment applied in order, exactly: R <- exp(S(w tau)) R for a world-frame command
held tau seconds, R <- R exp(S(w tau)) for a body-frame one (so3's conventions). On a plant
that applies what it is commanded, that is the pose at now to rounding, and the delayed loop
becomes the no-delay one; a rate loop's lag and an unmodelled rate are what it cannot see.

Plain floats and tuples only: ``predict`` runs once per control step, at up to 1 kHz, and
costs a few microseconds for the usual one or two segments.
"""

import bisect
import math

# A pose of age a needs the commands of the last a seconds: 4096 of them is 4 s at 1 kHz,
# well beyond any pose_timeout that lets a controller run on a pose. Past the cap the oldest
# quarter is dropped at once, so the cost of dropping is spread over 1024 records.
MAX_COMMANDS = 4096
_DROPPED_AT_CAP = MAX_COMMANDS // 4

_FRAMES = ('world', 'body')
_AT_REST = (0.0, 0.0, 0.0, 0.0, False)


class CommandHistory:
    """
    The commands sent, each held from its time until the next, to carry a pose forward.

    Times are int ns on the node clock; they must not decrease, and a record earlier than
    the latest one (the clock stepped back) forgets the history first. Memory is bounded by
    forget_before, which drops what a pose taken at or after a time no longer needs, and by
    MAX_COMMANDS: past it the oldest commands are dropped, and a pose older than the oldest
    one left is carried forward from that command on, as if it were at rest before.
    """

    def __init__(self):
        """Start with no command: a pose is predicted at rest."""
        self.clear()

    def clear(self):
        """Forget every command."""
        self._times = []
        self._commands = []  # (axis x, y, z, half the speed in rad/ns, is_world)
        self._latest_prediction = None  # (q, taken, now, q at now)

    def __len__(self):
        """Return how many commands are held."""
        return len(self._times)

    def record(self, t, w, frame):
        """Hold w = (wx, wy, wz) rad/s in frame 'world' or 'body' from t ns on."""
        if frame not in _FRAMES:
            raise ValueError(f"frame must be 'world' or 'body', got {frame!r}")
        wx, wy, wz = w
        speed = math.hypot(wx, wy, wz)
        # Stored as its axis and half the speed in rad/ns, so a segment of tau ns is the
        # quaternion (sin(h tau) axis, cos(h tau)): sin and cos are exact to rounding at
        # every angle, where sin(h tau) / tau needs a series near 0.
        if speed > 0.0:
            command = (wx / speed, wy / speed, wz / speed, 0.5e-9 * speed, frame == 'world')
        else:
            command = _AT_REST
        latest = self._latest_prediction
        if latest is not None and t < latest[2]:  # a command inside the predicted interval
            self._latest_prediction = None
        times = self._times
        if times and t <= times[-1]:
            if t == times[-1]:
                # A second command at the same instant replaces the first, held for no time.
                self._commands[-1] = command
                return
            self.clear()
            times = self._times
        times.append(t)
        self._commands.append(command)
        if len(times) > MAX_COMMANDS:
            del times[:_DROPPED_AT_CAP]
            del self._commands[:_DROPPED_AT_CAP]

    def forget_before(self, t):
        """Drop the commands replaced before t ns: a pose taken at t or later needs none."""
        # The command in force at t is the last one recorded at or before t.
        start = bisect.bisect_right(self._times, t) - 1
        if start > 0:
            del self._times[:start]
            del self._commands[:start]

    def predict(self, q, taken, now):
        """
        Return the unit quaternion q (x, y, z, w) of a pose taken at ns taken, carried to now.

        Each command held over [taken, now] is applied in order over its share of the
        interval; q comes back as it is when taken >= now or no command was in force. The
        same pose predicted again later goes on from the last prediction, so a step costs
        the segments since the previous step, however old the pose.
        """
        times = self._times
        if taken >= now or not times:
            return q
        latest = self._latest_prediction
        if latest is not None and latest[1] == taken and latest[2] <= now and latest[0] == q:
            start, (x, y, z, qw) = latest[2], latest[3]
        else:
            start, (x, y, z, qw) = taken, q
        i = bisect.bisect_right(times, start) - 1
        if i < 0:  # at rest until the first command
            i, start = 0, times[0]
        commands, last = self._commands, len(times) - 1
        moved = False
        while start < now:
            end = times[i + 1] if i < last else now
            if end > now:
                end = now
            ux, uy, uz, half_speed, is_world = commands[i]
            if half_speed > 0.0:
                half_angle = half_speed * (end - start)
                s = math.sin(half_angle)
                c = math.cos(half_angle)
                sx, sy, sz = s * ux, s * uy, s * uz
                if is_world:  # (s u, c) q
                    x, y, z, qw = (c * x + sx * qw + sy * z - sz * y,
                                   c * y + sy * qw + sz * x - sx * z,
                                   c * z + sz * qw + sx * y - sy * x,
                                   c * qw - sx * x - sy * y - sz * z)
                else:  # q (s u, c)
                    x, y, z, qw = (qw * sx + x * c + y * sz - z * sy,
                                   qw * sy + y * c + z * sx - x * sz,
                                   qw * sz + z * c + x * sy - y * sx,
                                   qw * c - x * sx - y * sy - z * sz)
                moved = True
            start = end
            i += 1
        if moved:
            # Each product of unit quaternions leaves the norm off by an ulp or so;
            # normalising after each prediction keeps a long chain of them from drifting.
            n = math.sqrt(x * x + y * y + z * z + qw * qw)
            x, y, z, qw = x / n, y / n, z / n, qw / n
        predicted = (x, y, z, qw)
        self._latest_prediction = (q, taken, now, predicted)
        return predicted
