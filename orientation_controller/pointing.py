"""
Reduced attitude: aim one body axis b at a direction d, the rotation about it free or weighted.

The error is the least rotation that takes b_w = R b onto d, eps_p = theta n with theta =
atan2(|b_w x d|, b_w . d) and n = (b_w x d) / |b_w x d|. With V = theta^2 / 2 and d' = w_d x d,
dV/dt = -eps_p . (w - w_d), the same form as the full law's, so w = w_d + K eps_p and every
limit proven for the full law keep dV/dt <= 0 (doc/theory.md, Pointing an axis). A component
of w along b_w does not move b_w: with the rotation about the axis free, it is removed
(control_law.command_for_error's free_axis). At the antipode, b_w = -d, the axis is undefined;
the pi band of the full law applies to theta, with a held side. No rclpy.
"""

import math

from orientation_controller import so3
from orientation_controller.control_law import ZERO


def unit_vector(v, name):
    """
    Return v / |v| for 3 numbers v; raise ValueError for a zero or non-finite v, naming it.

    Scaled by the largest component first, so that the norm of a v of 1e-320 does not
    underflow nor that of one of 1e308 overflow.
    """
    x, y, z = (float(c) for c in v)
    m = max(abs(x), abs(y), abs(z))
    if not math.isfinite(m):
        raise ValueError(f'{name} must be finite')
    if m == 0.0:
        raise ValueError(f'{name} must not be zero')
    x, y, z = x / m, y / m, z / m
    norm = math.hypot(x, y, z)
    return (x / norm, y / norm, z / norm)


def direction_to(position, point):
    """Return the unit direction from position to point; ValueError when they coincide."""
    return unit_vector((point[0] - position[0], point[1] - position[1],
                        point[2] - position[2]), 'the direction from the body to desired_point')


def _perpendicular(b, held):
    """Return a unit vector normal to b: the held axis made normal to b, else a fixed one."""
    if held is not None:
        dot = held[0] * b[0] + held[1] * b[1] + held[2] * b[2]
        h = (held[0] - dot * b[0], held[1] - dot * b[1], held[2] - dot * b[2])
        norm = math.hypot(*h)
        if norm > 0.5:
            return (h[0] / norm, h[1] / norm, h[2] / norm)
    # b crossed with the world axis least aligned with it: |b x e| >= sqrt(2/3).
    i = min(range(3), key=lambda k: abs(b[k]))
    e = [0.0, 0.0, 0.0]
    e[i] = 1.0
    c = (b[1] * e[2] - b[2] * e[1], b[2] * e[0] - b[0] * e[2], b[0] * e[1] - b[1] * e[0])
    norm = math.hypot(*c)
    return (c[0] / norm, c[1] / norm, c[2] / norm)


def pointing_error(settings, q_actual, axis, direction, held=None):
    """
    Return (eps_p, angle, side): the least rotation taking b_w = R(q_actual) axis onto direction.

    axis and direction are unit vectors, in the body and the world frame. angle = atan2(|b_w x
    d|, b_w . d) is exact to rounding near 0 and near pi (no acos). Above the pi band's entry
    angle of settings (and down to its exit angle while held, the side of the previous step, is
    given) eps_p keeps that side: an n against it becomes the rotation the long way round,
    (theta - 2 pi) n, as control_law.error_with_side does, and at b_w = -d, where n is
    undefined, the held side made normal to b_w, else a fixed normal, is the axis. side is
    eps_p's unit axis inside the band, None outside.
    """
    bx, by, bz = so3.rotate(q_actual, axis)
    dx, dy, dz = direction
    cx, cy, cz = by * dz - bz * dy, bz * dx - bx * dz, bx * dy - by * dx
    s = math.hypot(cx, cy, cz)
    angle = math.atan2(s, bx * dx + by * dy + bz * dz)
    in_band = angle > (settings.pi_entry_angle if held is None else settings.pi_exit_angle)
    if s == 0.0:
        if not in_band:
            return ZERO, 0.0, None
        nx, ny, nz = _perpendicular((bx, by, bz), held)
    else:
        nx, ny, nz = cx / s, cy / s, cz / s
    if not in_band:
        return (angle * nx, angle * ny, angle * nz), angle, None
    if held is not None and nx * held[0] + ny * held[1] + nz * held[2] < 0.0:
        nx, ny, nz, angle = -nx, -ny, -nz, 2.0 * math.pi - angle
    return (angle * nx, angle * ny, angle * nz), angle, (nx, ny, nz)


def without_component(v, u):
    """Return v minus its component along the unit vector u."""
    dot = v[0] * u[0] + v[1] * u[1] + v[2] * u[2]
    return (v[0] - dot * u[0], v[1] - dot * u[1], v[2] - dot * u[2])


def blended(pointing, full, twist_weight):
    """Return (1 - w_t) eps_p + w_t eps and its norm: the error of a weighted twist."""
    a, b = 1.0 - twist_weight, twist_weight
    e = (a * pointing[0] + b * full[0], a * pointing[1] + b * full[1],
         a * pointing[2] + b * full[2])
    return e, math.hypot(*e)
