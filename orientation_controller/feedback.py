"""
One control step with what it hands to the next: the pi side, the reference, the integral.

``FeedbackLoop.command`` is the step of ControllerCore once the inputs are fresh: the law of
control_law, on the target or on the shaped reference (shaping), with the integral term,
then the divergence watchdog and the goal monitor (supervision). Every feature that is off
costs an attribute test. No rclpy.
"""

import math

from orientation_controller import control_law, pointing, so3
from orientation_controller.shaping import ReferenceShaper
from orientation_controller.supervision import DivergenceWatchdog, GoalMonitor

ZERO = control_law.ZERO


def limit_warning(config, inputs, now):
    """
    Return why the fresh w_d leaves no room for feedback within the limits, or None.

    config: the ControllerConfig; inputs: the core's InputTracker. A w_d beyond
    max_angular_velocity, or outside the box of max_body_rates at the measured orientation,
    is commanded clipped and with no feedback: nothing then makes the error decrease.
    """
    settings, q_actual = config.control, inputs.actual
    w_desired = inputs.world_twist(config, now) if config.limits_can_exclude else None
    if w_desired is None or q_actual is None:
        return None
    problems = []
    speed = math.hypot(*w_desired)
    if 0.0 < settings.max_angular_velocity < speed:
        problems.append(f'|w_d| = {speed:.3g} rad/s exceeds max_angular_velocity')
    if settings.body_box is not None:
        x, y, z, w = q_actual
        body = so3.rotate((-x, -y, -z, w), w_desired)
        axes = [name for name, b, v in zip('xyz', settings.body_box, body) if abs(v) >= b]
        if axes:
            problems.append(f'w_d in the body frame reaches max_body_rates on {", ".join(axes)}')
    if not problems:
        return None
    return ('; '.join(problems) + ': the command is w_d limited, with no feedback, '
            'and the error is not made to decrease')


class IntegralAction:
    """
    The body-frame integral xi_b of xi_b' = Gamma R^T eps, added to the command as R xi_b.

    It integrates only while the command is the plain law (anti-windup): not while a limit
    changes it, inside the deadband or while the pi band holds a side; its norm is kept
    within max_integral (doc/theory.md, Integral action).
    """

    def __init__(self):
        """Start at zero."""
        self.value = ZERO

    def reset(self):
        """Back to zero."""
        self.value = ZERO

    def update(self, config, command, q_actual, dt):
        """Integrate the step's error over dt s unless the command says to hold."""
        control = config.control
        if (dt <= 0.0 or command.saturated or command.axis is not None
                or command.error_angle < control.error_deadband):
            return
        x, y, z, w = q_actual
        ex, ey, ez = so3.rotate((-x, -y, -z, w), command.error)
        g = config.integral_gains
        ix, iy, iz = self.value
        ix += (g[0] * ex + g[1] * ey + g[2] * ez) * dt
        iy += (g[3] * ex + g[4] * ey + g[5] * ez) * dt
        iz += (g[6] * ex + g[7] * ey + g[8] * ez) * dt
        norm = math.hypot(ix, iy, iz)
        if norm > config.max_integral:
            f = config.max_integral / norm
            ix, iy, iz = f * ix, f * iy, f * iz
        self.value = (ix, iy, iz)


class FeedbackLoop:
    """
    The state one control step leaves to the next, and the step.

    held_pi_axis: the side the pi band holds, or None; held_pointing_side: the same for a
    pointed axis near its antipode. world_command: the last command in the world frame, or
    None. step_time: ns of the last step, or None.
    """

    def __init__(self):
        """Start with nothing held."""
        self.shaper = ReferenceShaper()
        self.integral = IntegralAction()
        self.watchdog = DivergenceWatchdog()
        self.goal = GoalMonitor()
        self.reset()

    def reset(self):
        """Forget the pi side, the reference, the integral, the watchdog's sums, the goal."""
        self.held_pi_axis = self.held_pointing_side = None
        self.world_command = None
        self.step_time = None
        self.shaper.reset()
        self.integral.reset()
        self.watchdog.restart()
        self.goal.reset()

    def configure(self, old, config):
        """
        Take a new config (old: the one before, or None); the watchdog starts again.

        The integral, the reference and the goal start again when integral_gains,
        max_angular_acceleration or the goal's tolerance or hold time changed.
        """
        self.watchdog.restart()
        if old is None:
            return
        if old.integral_gains != config.integral_gains:
            self.integral.reset()
        if old.max_angular_acceleration != config.max_angular_acceleration:
            self.shaper.reset()
        if (old.goal_tolerance, old.goal_hold_time) != (config.goal_tolerance,
                                                        config.goal_hold_time):
            self.goal.reset()

    def command(self, config, actual, measured, desired, twist, now, direction=None):
        """
        Return (Command, why it diverges or None) for a step at now.

        actual: the orientation the law uses (predicted or measured), measured: the one
        measured, desired: the target orientation (None for a direction), twist: w_d in the
        world frame, direction: where to aim pointing_axis (None: R_d b). Raises ValueError
        when the command is not finite.
        """
        control = config.control
        previous, self.step_time = self.step_time, now
        dt = (now - previous) * 1e-9 if previous is not None and now > previous else 0.0
        integral = None if config.integral_gains is None else self.integral.value
        if config.pointing_axis is not None:
            command = self._pointed(config, actual, desired, twist, direction, integral)
        elif config.max_angular_acceleration > 0.0:
            command = self._shaped(config, actual, desired, twist, dt, integral)
        else:
            error, alpha, self.held_pi_axis = control_law.error_with_side(
                control, desired, actual, self.held_pi_axis)
            command = control_law.command_for_error(
                control, actual, error, alpha, self.held_pi_axis, twist, integral)
        if integral is not None:
            self.integral.update(config, command, actual, dt)
        if config.max_angular_acceleration > 0.0:  # the error to the target, not the reference
            ex, ey, ez = control_law.error_vector_from_quaternions(desired, actual)
            command = control_law.Command(
                command.angular_velocity, (ex, ey, ez), math.hypot(ex, ey, ez),
                command.saturated, command.axis, command.world_velocity)
        self.world_command = command.world_velocity
        divergence = None
        if config.divergence_time > 0.0:
            divergence = self.watchdog.step(
                command.error_angle, measured, command.world_velocity, now, dt,
                config.divergence_time, config.divergence_tolerance)
        if config.goal_tolerance > 0.0:
            self.goal.update(command.error_angle, now, config.goal_tolerance,
                             config.goal_hold_time)
        return command, divergence

    def _shaped(self, config, actual, desired, twist, dt, integral):
        """Return the Command that tracks the shaped reference (shaping)."""
        control = config.control
        shaper = self.shaper
        if not shaper.started:
            shaper.start(actual, self.world_command or ZERO, twist)
            dt = 0.0
        reference, rate = shaper.step(
            control, config.max_angular_acceleration, desired, twist, dt)
        error, alpha, self.held_pi_axis = control_law.error_with_side(
            control, reference, actual, self.held_pi_axis)
        return control_law.command_for_error(
            control, actual, error, alpha, self.held_pi_axis, rate, integral)

    def _pointed(self, config, actual, desired, twist, direction, integral):
        """
        Return the Command that aims pointing_axis b at direction, or at R_d b (pointing).

        With a desired orientation and twist_weight w_t > 0 the error is (1 - w_t) eps_p +
        w_t eps; otherwise the rotation about b_w is free: w_d and the command lose their
        component along it.
        """
        control, axis = config.control, config.pointing_axis
        if direction is None:
            direction = so3.rotate(desired, axis)
        error, alpha, side = pointing.pointing_error(
            control, actual, axis, direction, self.held_pointing_side)
        self.held_pointing_side, free = side, None
        if desired is not None and config.twist_weight > 0.0:
            full, _, self.held_pi_axis = control_law.error_with_side(
                control, desired, actual, self.held_pi_axis)
            error, alpha = pointing.blended(error, full, config.twist_weight)
            side = side or self.held_pi_axis
        else:
            free = so3.rotate(actual, axis)
            twist = pointing.without_component(twist, free)
        return control_law.command_for_error(
            control, actual, error, alpha, side, twist, integral, free)
