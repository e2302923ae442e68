"""orientation_controller.so3 against hand-derived values and scipy (quaternions x, y, z, w)."""

import math

from helpers import unit_quaternions
from hypothesis import given, settings
import numpy as np
from orientation_controller import so3
import pytest
from scipy.linalg import polar
from scipy.spatial.transform import Rotation

QUARTER_TURN_Z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
RNG_AXES = np.random.default_rng(0).standard_normal((12, 3))
AXES = [a / np.linalg.norm(a) for a in np.vstack([np.eye(3), -np.eye(3), RNG_AXES])]
AXIS_IDS = [str(i) for i in range(len(AXES))]
PROPERTIES = settings(deadline=None, max_examples=100, derandomize=True)


def _half_turn(axis):
    """Return the rotation by exactly pi about a unit axis, 2 a a^T - I."""
    return 2.0 * np.outer(axis, axis) - np.eye(3)


def _distance_up_to_sign(actual, expected):
    actual = np.asarray(actual)
    return min(np.linalg.norm(actual - expected), np.linalg.norm(actual + expected))


@pytest.fixture(scope='module')
def random_rotations():
    """Return 10^4 random rotations of scipy, fixed by a seed."""
    return Rotation.random(10_000, random_state=1)


def test_skew_of_1_2_3_is_the_corrected_eq_5_matrix_and_vee_inverts_it():
    """skew((1, 2, 3)) is written out by hand, S(v) u = v x u, and vee reads it back."""
    expected = np.array([[0.0, -3.0, 2.0], [3.0, 0.0, -1.0], [-2.0, 1.0, 0.0]])
    np.testing.assert_array_equal(so3.skew((1.0, 2.0, 3.0)), expected)
    np.testing.assert_array_equal(so3.skew((1, 2, 3)) @ (4, 5, 6), np.cross((1, 2, 3), (4, 5, 6)))
    np.testing.assert_array_equal(so3.vee(expected), (1.0, 2.0, 3.0))


@pytest.mark.parametrize('vector, matrix, quaternion, atol', [
    ((0.0, 0.0, 0.0), np.eye(3), (0.0, 0.0, 0.0, 1.0), 0.0),
    ((0.0, 0.0, math.pi / 2), QUARTER_TURN_Z, (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), 4e-16),
], ids=['identity', 'quarter_turn_z'])
def test_identity_exactly_and_a_quarter_turn_about_z_in_every_representation(
        vector, matrix, quaternion, atol):
    """exp, log and the quaternion maps give the hand values: exactly I, 0, (0, 0, 0, 1)."""
    for actual, expected in ((so3.exp(vector), matrix), (so3.log(matrix), vector),
                             (so3.matrix_from_quaternion(quaternion), matrix),
                             (so3.quaternion_from_matrix(matrix), quaternion)):
        np.testing.assert_allclose(actual, expected, rtol=0, atol=atol)


@pytest.mark.parametrize('names, value', [
    (['skew'], np.zeros(4)), (['skew'], np.zeros((3, 3))), (['vee'], np.zeros(3)),
    (['vee'], np.zeros(9)), (['exp'], np.zeros(2)), (['log'], np.zeros((3, 4))),
    *[(['check_quaternion', 'matrix_from_quaternion'], q) for q in [
        (0, 0, 0), (1, 0, 0, 0, 0), (0, 0, math.nan, 1), (math.inf, 0, 0, 1), (1e-7, 0, 0, 0),
        (0, 0, 0, 0)]]])
def test_wrong_shapes_and_invalid_quaternions_are_rejected(names, value):
    """Wrong shapes and quaternions of a wrong length, non-finite or of norm < 1e-6 raise."""
    for name in names:
        with pytest.raises(ValueError):
            getattr(so3, name)(value)


def test_log_and_exp_match_scipy_on_random_rotations(random_rotations):
    """The log is scipy's rotation vector (up to sign at pi) and exp(log R) = R, to 1e-14."""
    for rotation in random_rotations[:2000]:
        matrix = rotation.as_matrix()
        eps = so3.log(matrix)
        assert np.linalg.norm(eps) <= math.pi
        assert _distance_up_to_sign(eps, rotation.as_rotvec()) <= 1e-13
        np.testing.assert_allclose(so3.exp(eps), matrix, rtol=0, atol=1e-14)
    angles = [np.linalg.norm(so3.log(m)) for m in random_rotations.as_matrix()]
    np.testing.assert_allclose(angles, random_rotations.magnitude(), rtol=0, atol=1e-13)


@pytest.mark.parametrize('axis', AXES, ids=AXIS_IDS)
def test_log_of_a_half_turn_is_pi_about_the_axis_never_above_pi(axis):
    """At exactly pi, log gives pi times the axis (either sign), of norm at most pi."""
    eps = so3.log(_half_turn(axis))
    assert np.linalg.norm(eps) <= math.pi
    assert np.linalg.norm(eps) == pytest.approx(math.pi, abs=1e-14)
    assert _distance_up_to_sign(eps, math.pi * axis) <= 1e-14
    np.testing.assert_allclose(so3.exp(eps), _half_turn(axis), atol=3e-15)


@pytest.mark.parametrize('angle, rtol, atol', [
    *[(math.pi - 10.0 ** -k, 0, 2e-14) for k in (1, 3, 6, 9, 12)],
    *[(10.0 ** -k, 1e-12, 0) for k in (1, 4, 8, 12, 15, 100, 300)]])
@pytest.mark.parametrize('axis', AXES[:8], ids=AXIS_IDS[:8])
def test_log_near_pi_and_near_zero_is_exact_to_rounding(axis, angle, rtol, atol):
    """Angles pi - 10^-k come back to 1e-14 (no acos loss), 10^-k to 1e-300 to 1e-12 relative."""
    vector = angle * axis
    matrix = so3.exp(vector)
    np.testing.assert_allclose(so3.log(matrix), vector, rtol=rtol, atol=atol)
    if angle <= 1e-8:
        # The antisymmetric part of exp(a) is S(a) to rounding, however small a is.
        np.testing.assert_allclose(so3.vee(0.5 * (matrix - matrix.T)), vector, rtol=1e-12, atol=0)


def test_check_rotation_matrix_returns_the_polar_factor_within_the_tolerance():
    """A matrix off SO(3) by 1e-8 is replaced by its nearest rotation, the polar factor."""
    rng = np.random.default_rng(4)
    for rotation in Rotation.random(50, random_state=5).as_matrix():
        perturbed = rotation + 1e-8 * rng.standard_normal((3, 3))
        expected, _ = polar(perturbed)
        checked = so3.check_rotation_matrix(perturbed)
        np.testing.assert_allclose(checked, expected, rtol=0, atol=1e-14)
        np.testing.assert_allclose(so3.log(perturbed), so3.log(expected), rtol=0, atol=1e-13)


@pytest.mark.parametrize('matrix, message', [
    (np.eye(3) * (1.0 + 5e-7 / math.sqrt(12.0)), None),
    (np.eye(3) * (1.0 + 1.1e-6 / math.sqrt(12.0)), 'orthonormal'),
    (np.diag([1.0, 1.0, -1.0]), 'reflection|determinant'),
    (np.where(np.eye(3) > 0, np.nan, 0.0), 'finite'),
    (np.eye(3)[:2], 'shape')])
def test_check_rotation_matrix_accepts_within_1e_6_and_rejects_the_rest(matrix, message):
    """Orthonormality error up to 1e-6 is accepted; beyond, reflections, NaN, shapes are not."""
    for validator in (so3.check_rotation_matrix, so3.log, so3.quaternion_from_matrix):
        if message is None:
            validator(matrix)
        else:
            with pytest.raises(ValueError, match=message):
                validator(matrix)


@pytest.mark.parametrize('scale', [1e-5, 0.5, 2.0, 1e300, 1.5e308])
def test_quaternions_are_normalised_without_overflow_keeping_the_sign_of_w(scale):
    """Any norm from 1e-5 to near overflow is divided away; w keeps its sign."""
    q = np.array([0.5, -0.5, 0.5, -0.5]) * scale
    np.testing.assert_allclose(so3.check_quaternion(q), (0.5, -0.5, 0.5, -0.5), atol=1e-15)
    np.testing.assert_allclose(so3.unit_quaternion_from_floats(*q), (0.5, -0.5, 0.5, -0.5),
                               atol=1e-15)


def test_quaternion_maps_match_scipy(random_rotations):
    """matrix_from_quaternion, quaternion_from_matrix (w >= 0), rotate, multiply match scipy."""
    rng = np.random.default_rng(6)
    rotations = random_rotations[:1000]
    for rotation, other, vector in zip(rotations, rotations[::-1], rng.standard_normal((1000, 3))):
        q, matrix = rotation.as_quat(), rotation.as_matrix()
        np.testing.assert_allclose(so3.matrix_from_quaternion(q), matrix, atol=1e-15)
        from_matrix = so3.quaternion_from_matrix(matrix)
        assert from_matrix[3] >= 0.0
        assert _distance_up_to_sign(from_matrix, q) <= 1e-15
        np.testing.assert_allclose(so3.rotate(tuple(q), tuple(vector)), matrix @ vector,
                                   atol=1e-14)
        product = so3.quaternion_multiply(tuple(q), tuple(other.as_quat()))
        assert _distance_up_to_sign(product, (rotation * other).as_quat()) <= 1e-15


def test_rotation_vector_quaternion_matches_scipy_near_zero_and_beyond():
    """quaternion_from_rotation_vector is scipy's from_rotvec, below and above 1e-4 rad."""
    vectors = np.random.default_rng(7).standard_normal((200, 3))
    for vector in np.vstack([vectors[:100] * 1e-6, vectors[100:]]):
        q = so3.quaternion_from_rotation_vector(*vector)
        np.testing.assert_allclose(q, Rotation.from_rotvec(vector).as_quat(), rtol=1e-14,
                                   atol=1e-16)


@PROPERTIES
@given(unit_quaternions, unit_quaternions)
def test_log_is_equivariant_and_odd(conjugator, quaternion):
    """log(Q R Q^T) = Q log(R) and log(R^T) = -log(R), away from pi."""
    R = so3.matrix_from_quaternion(quaternion)
    Q = so3.matrix_from_quaternion(conjugator)
    eps = so3.log(R)
    if np.linalg.norm(eps) < math.pi - 1e-6:
        np.testing.assert_allclose(so3.log(Q @ R @ Q.T), Q @ eps, atol=1e-12)
        np.testing.assert_allclose(so3.log(R.T), -eps, atol=1e-12)


@PROPERTIES
@given(unit_quaternions)
def test_flat_maps_agree_with_the_array_maps(quaternion):
    """The 9-tuple maps give the same rotation vector and matrix as log and exp."""
    flat = so3.flat_matrix_from_unit_quaternion(*quaternion)
    np.testing.assert_allclose(np.reshape(flat, (3, 3)), so3.matrix_from_quaternion(quaternion),
                               atol=1e-15)
    eps = so3.rotation_vector_from_flat_matrix(flat)
    np.testing.assert_allclose(eps, so3.log(np.reshape(flat, (3, 3))), atol=1e-15)
    np.testing.assert_allclose(so3.flat_matrix_from_rotation_vector(*eps), flat, atol=1e-14)
