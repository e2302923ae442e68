"""
Maps on SO(3), from Jon Woolfrey, "Orientation Control With Angle-Axis Representation".

Conventions, used by every module of this package:

- quaternions are ``(x, y, z, w)``, the order of ``geometry_msgs/Quaternion`` and scipy;
- rotations are active: ``R`` maps body vectors to the world frame;
- angles are in radians;
- angular velocity is spatial (world frame): ``dR/dt = S(w) R`` (eq. 6);
- the orientation error is ``E = R_d R^T`` (eq. 19) and ``eps = vee(log(E))``.

The public functions take array-likes and return float64 arrays. The ``flat_matrix``
functions are the same maps on plain row-major 9-tuples of floats, without validation, and
``rotate`` and the quaternion functions work on plain tuples too: the control step
calls them at up to 1 kHz, where numpy's per-call overhead on 3x3 arrays would cost more
than the arithmetic.
"""

import math

import numpy as np

# A rotation matrix that went through float32 (a message, a file) is off SO(3) by about
# 1e-7; anything further off than 1e-6 is not a rotation that lost digits, it is a bug.
ORTHONORMAL_TOLERANCE = 1e-6

# A quaternion whose norm is below 1e-6 carries no orientation that survived its
# computation: it is rejected rather than blown up to unit norm.
QUATERNION_MIN_NORM = 1e-6

# |R^T R - I|_F of a rotation matrix that is exact to rounding is a few 1e-16; above this
# the matrix is re-orthonormalised.
_ROUNDING_ORTHONORMALITY = 2e-15

# Below this angle the truncated series of sin(a)/a and (1 - cos(a))/a^2 are exact to
# rounding: the first omitted terms, a^4/120 and a^4/720, are below 1e-18.
_SERIES_ANGLE = 1e-4

_BELOW_PI = math.nextafter(math.pi, 0.0)
_ONE_MINUS_ULP = 1.0 - 2.0 ** -52


def skew(v):
    """
    Return the skew-symmetric matrix S(v) of eq. (5), with the article's typo fixed.

    S(v) = [[0, -vz, vy], [vz, 0, -vx], [-vy, vx, 0]], so that S(v) u = v x u.
    """
    x, y, z = _vector3(v, 'vector')
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(S):
    """Return the vector v with skew(v) = S, (S[2, 1], S[0, 2], S[1, 0]): eq. (5) inverted."""
    m = _flat_matrix(S, 'matrix')
    return np.array([m[7], m[2], m[3]])


def exp(a):
    """
    Return the rotation matrix of the rotation vector a: the exponential of eqs. (8)-(10).

    Rodrigues' formula, eq. (10): R = I + sin(alpha) S(a_hat) + (1 - cos(alpha)) S(a_hat)^2,
    with alpha = |a|; tiny angles use its series in a.
    """
    x, y, z = _vector3(a, 'rotation vector')
    return np.array(flat_matrix_from_rotation_vector(x, y, z)).reshape(3, 3)


def log(R):
    """
    Return the rotation vector eps = alpha a_hat of R, the inverse of eq. (8).

    The angle is alpha = atan2(|v| / 2, (trace(R) - 1) / 2), in [0, pi], with v of eq. (17):
    exact to rounding everywhere, where the acos of eq. (12) loses half its digits near 0 and
    pi. The axis is v / |v| (eq. 18) up to pi / 2. Beyond, it comes from the symmetric part
    (R + R^T) / 2 - cos(alpha) I = (1 - cos(alpha)) a a^T, with the sign of v; at exactly pi,
    where v = 0, either sign names the same rotation. R is validated by check_rotation_matrix.
    """
    return np.array(rotation_vector_from_flat_matrix(_checked_flat_matrix(R)))


def matrix_from_quaternion(q):
    """
    Return the rotation matrix of the quaternion q = (x, y, z, w), normalised first.

    Raises ValueError when q is not 4 finite numbers of norm at least QUATERNION_MIN_NORM.
    """
    x, y, z, w = _unit_quaternion(q)
    return np.array(flat_matrix_from_unit_quaternion(x, y, z, w)).reshape(3, 3)


def quaternion_from_matrix(R):
    """
    Return the unit quaternion (x, y, z, w) of the rotation matrix R, with w >= 0.

    Shepperd's method: the largest of 1 + trace(R) and 1 + 2 r_ii - trace(R) sets the
    component that is divided by, so no division is by less than 1/2. R is validated by
    check_rotation_matrix.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _checked_flat_matrix(R)
    trace = r00 + r11 + r22
    if trace >= r00 and trace >= r11 and trace >= r22:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, 0.25 * s)
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = (0.25 * s, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s)
    elif r11 >= r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r01 + r10) / s, 0.25 * s, (r12 + r21) / s, (r02 - r20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r02 + r20) / s, (r12 + r21) / s, 0.25 * s, (r10 - r01) / s)
    n = math.hypot(*q)
    if q[3] < 0.0:
        n = -n
    return np.array([q[0] / n, q[1] / n, q[2] / n, q[3] / n])


def check_rotation_matrix(R):
    """
    Return R as a float64 (3, 3) rotation matrix, or raise ValueError saying what is wrong.

    Rejected: a shape other than (3, 3), a non-finite entry, |R^T R - I|_F above
    ORTHONORMAL_TOLERANCE (1e-6, about ten times what a trip through float32 leaves), and
    det(R) < 0 (a reflection). An accepted matrix that is off SO(3) by more than rounding is
    replaced by its nearest rotation matrix, the orthogonal polar factor.
    """
    return np.array(_checked_flat_matrix(R)).reshape(3, 3)


def check_quaternion(q):
    """
    Return q as a float64 unit quaternion (x, y, z, w), or raise ValueError saying why not.

    Rejected: a shape other than (4,), a non-finite entry, and a norm below
    QUATERNION_MIN_NORM. Any other norm is normalised away, without overflow for large ones.
    """
    return np.array(_unit_quaternion(q))


def unit_quaternion_from_floats(x, y, z, w):
    """
    Return (x, y, z, w) / |(x, y, z, w)| as a tuple, or raise ValueError saying why not.

    The fast path of check_quaternion, for four floats already unpacked from a message.
    math.hypot scales internally, so norms of 1e-300 or 1e300 neither underflow nor overflow.
    """
    n = math.hypot(x, y, z, w)
    if n == math.inf and all(map(math.isfinite, (x, y, z, w))):
        # Finite components whose norm overflows: divide by the largest first.
        m = max(abs(x), abs(y), abs(z), abs(w))
        x, y, z, w = x / m, y / m, z / m, w / m
        n = math.hypot(x, y, z, w)
    if not math.isfinite(n):
        raise ValueError('quaternion is not finite')
    if n < QUATERNION_MIN_NORM:
        raise ValueError(f'quaternion norm {n:.3g} is below {QUATERNION_MIN_NORM:g}')
    return (x / n, y / n, z / n, w / n)


def quaternion_from_rotation_vector(x, y, z):
    """
    Return the unit quaternion (x, y, z, w) of exp(S(a)), a = (x, y, z), as a tuple.

    (sin(alpha / 2) a_hat, cos(alpha / 2)), with alpha = |a|; below 1e-4 rad, sin(alpha / 2) /
    alpha is its series 1/2 - alpha^2 / 48, whose first omitted term is below 1e-19.
    """
    alpha = math.hypot(x, y, z)
    if alpha < _SERIES_ANGLE:
        f = 0.5 - alpha * alpha / 48.0
    else:
        f = math.sin(0.5 * alpha) / alpha
    return (f * x, f * y, f * z, math.cos(0.5 * alpha))


def quaternion_multiply(p, q):
    """Return the Hamilton product p q of quaternions (x, y, z, w): the rotation R(p) R(q)."""
    x1, y1, z1, w1 = p
    x2, y2, z2, w2 = q
    return (w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 + y1 * w2 + z1 * x2 - x1 * z2,
            w1 * z2 + z1 * w2 + x1 * y2 - y1 * x2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2)


# The partial sums of rotate() reach at most 13 times the largest component of v, so
# below 2^1019 (5.6e307) none overflows; a larger v is rotated scaled by 2^-8, which is exact.
_ROTATE_UNSCALED = 2.0 ** 1019
_ROTATE_SCALE = 2.0 ** 8


def rotate(q, v):
    """Return R(q) v for a unit quaternion q = (x, y, z, w): v + 2 w (u x v) + 2 u x (u x v)."""
    vx, vy, vz = v
    scale = 1.0
    if max(abs(vx), abs(vy), abs(vz)) >= _ROTATE_UNSCALED:
        scale = _ROTATE_SCALE
        vx, vy, vz = vx / scale, vy / scale, vz / scale
    x, y, z, w = q
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return ((vx + w * tx + y * tz - z * ty) * scale,
            (vy + w * ty + z * tx - x * tz) * scale,
            (vz + w * tz + x * ty - y * tx) * scale)


def flat_matrix_from_unit_quaternion(x, y, z, w):
    """Return the row-major rotation matrix of the unit quaternion (x, y, z, w)."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
        2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
        2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy),
    )


def flat_matrix_from_rotation_vector(x, y, z):
    """Return the row-major exp(S(a)) of a = (x, y, z), Rodrigues' formula, eq. (10)."""
    alpha = math.hypot(x, y, z)
    if alpha < _SERIES_ANGLE:
        # R = I + A S(a) + B S(a)^2, with S(a)^2 = a a^T - alpha^2 I.
        a2 = alpha * alpha
        sin_term = 1.0 - a2 / 6.0
        cos_term = 0.5 - a2 / 24.0
        diagonal = 1.0 - cos_term * a2
    else:
        # The axis is normalised first, so no product of components can overflow, and
        # 1 - cos(alpha) is formed as 2 sin^2(alpha / 2), which keeps its digits.
        x, y, z = x / alpha, y / alpha, z / alpha
        half_sin = math.sin(0.5 * alpha)
        sin_term = math.sin(alpha)
        cos_term = 2.0 * half_sin * half_sin
        diagonal = 1.0 - cos_term
    sx, sy, sz = sin_term * x, sin_term * y, sin_term * z
    cxy, cxz, cyz = cos_term * x * y, cos_term * x * z, cos_term * y * z
    return (
        diagonal + cos_term * x * x, cxy - sz, cxz + sy,
        cxy + sz, diagonal + cos_term * y * y, cyz - sx,
        cxz - sy, cyz + sx, diagonal + cos_term * z * z,
    )


def rotation_vector_from_flat_matrix(m):
    """Return vee(log(R)) of a row-major rotation matrix R, as in log, without validation."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m
    vx, vy, vz = r21 - r12, r02 - r20, r10 - r01
    two_sin = math.hypot(vx, vy, vz)
    two_cos = r00 + r11 + r22 - 1.0
    alpha = math.atan2(two_sin, two_cos)
    if two_cos >= 0.0:
        if two_sin == 0.0:
            return (0.0, 0.0, 0.0)
        # alpha / (2 sin(alpha)) is well conditioned up to pi / 2, and tends to 1/2 at 0.
        f = alpha / two_sin
        return (f * vx, f * vy, f * vz)
    # Beyond pi / 2, v = 2 sin(alpha) a has a relative error of eps / sin(alpha), which
    # grows without bound near pi; the symmetric part (1 - cos(alpha)) a a^T has one of
    # at most eps / (1 - cos(alpha)) <= eps. Its largest diagonal column is >= 1/3 of it.
    c = 0.5 * two_cos
    b00, b11, b22 = r00 - c, r11 - c, r22 - c
    if b00 >= b11 and b00 >= b22:
        ax, ay, az = b00, 0.5 * (r01 + r10), 0.5 * (r02 + r20)
    elif b11 >= b22:
        ax, ay, az = 0.5 * (r01 + r10), b11, 0.5 * (r12 + r21)
    else:
        ax, ay, az = 0.5 * (r02 + r20), 0.5 * (r12 + r21), b22
    n = math.hypot(ax, ay, az)
    if ax * vx + ay * vy + az * vz < 0.0:
        n = -n
    f = alpha / n
    # Rounding in alpha / n can leave |eps| an ulp above pi at a half turn. Keeping it at most
    # the float below pi keeps any norm, however rounded, within [0, pi].
    while math.hypot(f * ax, f * ay, f * az) > _BELOW_PI:
        f *= _ONE_MINUS_ULP
    return (f * ax, f * ay, f * az)


def _vector3(v, what):
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f'{what} must have shape (3,), got {a.shape}')
    return a.tolist()


def _flat_matrix(M, what):
    a = np.asarray(M, dtype=np.float64)
    if a.shape != (3, 3):
        raise ValueError(f'{what} must have shape (3, 3), got {a.shape}')
    return a.ravel().tolist()


def _unit_quaternion(q):
    a = np.asarray(q, dtype=np.float64)
    if a.shape != (4,):
        raise ValueError(f'quaternion must have shape (4,), got {a.shape}')
    return unit_quaternion_from_floats(*a.tolist())


def _orthonormality_error(m):
    """Return |R^T R - I|_F of a row-major matrix."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m
    g00 = r00 * r00 + r10 * r10 + r20 * r20 - 1.0
    g11 = r01 * r01 + r11 * r11 + r21 * r21 - 1.0
    g22 = r02 * r02 + r12 * r12 + r22 * r22 - 1.0
    g01 = r00 * r01 + r10 * r11 + r20 * r21
    g02 = r00 * r02 + r10 * r12 + r20 * r22
    g12 = r01 * r02 + r11 * r12 + r21 * r22
    return math.sqrt(g00 * g00 + g11 * g11 + g22 * g22 + 2.0 * (g01 * g01 + g02 * g02 + g12 * g12))


def _checked_flat_matrix(R):
    m = _flat_matrix(R, 'rotation matrix')
    if not all(map(math.isfinite, m)):
        raise ValueError('rotation matrix is not finite')
    error = _orthonormality_error(m)
    if error > ORTHONORMAL_TOLERANCE:
        raise ValueError(
            f'rotation matrix is not orthonormal: |R^T R - I| = {error:.3g} '
            f'exceeds {ORTHONORMAL_TOLERANCE:g}')
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m
    det = (r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20)
           + r02 * (r10 * r21 - r11 * r20))
    if det < 0.0:
        raise ValueError(f'rotation matrix has determinant {det:.3g} < 0 (a reflection)')
    # Newton-Schulz, X <- X (3 I - X^T X) / 2, converges quadratically to the polar factor:
    # an error of 1e-6 is at rounding after two steps; the third is a margin.
    for _ in range(3):
        if error <= _ROUNDING_ORTHONORMALITY:
            break
        m = _newton_schulz_step(m)
        error = _orthonormality_error(m)
    return m


def _newton_schulz_step(m):
    X = np.array(m).reshape(3, 3)
    return (X @ (3.0 * np.eye(3) - X.T @ X) * 0.5).ravel().tolist()
