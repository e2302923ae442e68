"""What a harness records of its loop: the measured error, the true error, the commands."""

import math
import threading

from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from orientation_controller import control_law

TRUE_ERROR_RATE = 100.0


class LoopRecorder:
    """
    Records, on a probe node, the controller's ~/error and cmd_vel and the true error.

    The true error is sampled at TRUE_ERROR_RATE from the plant's noise-free orientation
    and the target's exact value (plant.orientation_at, target.desired_orientation). The
    records are read from any thread.
    """

    def __init__(self, probe, plant, target, stamped_command=False):
        """Subscribe the probe to cmd_vel and orientation_controller/error."""
        self._probe, self._plant, self._target = probe, plant, target
        self._lock = threading.Lock()
        self._errors, self._true_errors, self._commands = [], [], []
        probe.create_subscription(
            TwistStamped if stamped_command else Twist, 'cmd_vel', self._on_command, 100)
        probe.create_subscription(
            Vector3Stamped, 'orientation_controller/error', self._on_error, 100)
        probe.create_timer(1.0 / TRUE_ERROR_RATE, self._record_true_error)

    def _on_command(self, msg):
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        a = twist.angular
        now = self._probe.get_clock().now().nanoseconds * 1e-9
        with self._lock:
            self._commands.append((now, (a.x, a.y, a.z)))

    def _on_error(self, msg):
        v = msg.vector
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self._lock:
            self._errors.append((t, (v.x, v.y, v.z)))

    def _record_true_error(self):
        now = self._probe.get_clock().now().nanoseconds
        q_d = self._target.desired_orientation(now)
        if q_d is None:
            return
        eps = control_law.error_vector_from_quaternions(q_d, self._plant.orientation_at(now))
        with self._lock:
            self._true_errors.append((now * 1e-9, eps))

    def clear(self):
        """Forget every record."""
        with self._lock:
            self._errors.clear()
            self._true_errors.clear()
            self._commands.clear()

    def errors(self):
        """Return the recorded [(stamp in s, eps)] of ~/error."""
        with self._lock:
            return list(self._errors)

    def true_errors(self):
        """Return the recorded [(time in s, eps)] of the true error."""
        with self._lock:
            return list(self._true_errors)

    def commands(self):
        """Return the recorded [(receive time in s, w)] of cmd_vel."""
        with self._lock:
            return list(self._commands)

    def error_angle(self):
        """Return the latest recorded error angle, or inf before the first."""
        with self._lock:
            return math.hypot(*self._errors[-1][1]) if self._errors else math.inf
