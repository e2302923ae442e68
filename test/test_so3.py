"""
Black-box tests for orientation_controller.so3, written from its specification.

Conventions under test: quaternions are (x, y, z, w), rotations are active, angles are
in radians and log returns the rotation vector with its angle in [0, pi].
scipy.spatial.transform.Rotation serves as the test-only oracle.
"""

from hypothesis import assume, given, settings
from hypothesis import strategies as st
import numpy as np
from orientation_controller import so3
import pytest
from scipy.linalg import polar
from scipy.spatial.transform import Rotation


IDENTITY = np.eye(3)
QUARTER_TURN_Z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
HALF_TURN_X = np.diag([1.0, -1.0, -1.0])


def _unit(vector):
    """Return the vector scaled to unit Euclidean norm."""
    vector = np.asarray(vector, dtype=float)
    return vector / np.linalg.norm(vector)


FIXED_AXES = [
    np.array([1.0, 0.0, 0.0]),
    np.array([0.0, 1.0, 0.0]),
    np.array([0.0, 0.0, 1.0]),
    np.array([-1.0, 0.0, 0.0]),
    _unit([1.0, 1.0, 1.0]),
    _unit([0.3, -0.4, 0.866]),
]
RANDOM_AXES = [_unit(v) for v in np.random.default_rng(0).standard_normal((20, 3))]
HALF_TURN_AXES = FIXED_AXES + RANDOM_AXES
NEAR_PI_AXES = FIXED_AXES + RANDOM_AXES[:5]
TINY_AXES = FIXED_AXES + RANDOM_AXES[:5]


def _half_turn(axis):
    """Return the rotation by exactly pi about a unit axis, 2 a a^T - I."""
    return 2.0 * np.outer(axis, axis) - np.eye(3)


def _scipy_matrix(rotation_vector):
    """Return the oracle's rotation matrix for a rotation vector."""
    return Rotation.from_rotvec(rotation_vector).as_matrix()


def _scipy_angle(matrix):
    """Return the oracle's rotation angle of a rotation matrix."""
    return Rotation.from_matrix(matrix).magnitude()


def _assert_all_at_most(errors, tolerance, label):
    """Assert every error is at most the tolerance, naming the worst case otherwise."""
    errors = np.asarray(errors, dtype=float)
    worst = int(np.argmax(errors))
    assert np.all(errors <= tolerance), (
        f'{label}: worst error {errors[worst]:.3e} at index {worst} exceeds {tolerance:.1e}')


def _distance_up_to_sign(actual, expected):
    """Return the distance of actual to the nearer of expected and -expected."""
    actual = np.asarray(actual)
    return min(np.linalg.norm(actual - expected), np.linalg.norm(actual + expected))


def _rotation_vector_from_quaternion(quaternion):
    """Return the rotation vector of a quaternion, 2 atan2(|xyz|, w) xyz / |xyz|, w >= 0."""
    quaternion = np.asarray(quaternion, dtype=float) / np.linalg.norm(quaternion)
    if quaternion[3] < 0.0:
        quaternion = -quaternion
    xyz_norm = np.linalg.norm(quaternion[:3])
    if xyz_norm == 0.0:
        return np.zeros(3)
    return 2.0 * np.arctan2(xyz_norm, quaternion[3]) * quaternion[:3] / xyz_norm


def _nested_tuple(value):
    """Return a nested list converted to nested tuples."""
    if isinstance(value, list):
        return tuple(_nested_tuple(item) for item in value)
    return value


def _frobenius_orthonormality_error(matrix):
    """Return the Frobenius norm of R^T R - I."""
    return np.linalg.norm(matrix.T @ matrix - np.eye(3))


# Hand-derived reference values.

def test_skew_of_1_2_3_matches_hand_written_matrix():
    """Test that skew((1, 2, 3)) is the corrected eq. 5 matrix written out by hand."""
    expected = np.array([[0.0, -3.0, 2.0], [3.0, 0.0, -1.0], [-2.0, 1.0, 0.0]])
    np.testing.assert_array_equal(so3.skew((1.0, 2.0, 3.0)), expected)


def test_exp_of_quarter_turn_about_z_is_hand_derived_matrix():
    """Test that exp((0, 0, pi/2)) is [[0, -1, 0], [1, 0, 0], [0, 0, 1]]."""
    np.testing.assert_allclose(so3.exp([0.0, 0.0, np.pi / 2]), QUARTER_TURN_Z, rtol=0, atol=1e-15)


def test_log_of_quarter_turn_about_z_is_half_pi_about_z():
    """Test that the log of the quarter turn about z is (0, 0, pi/2)."""
    np.testing.assert_allclose(so3.log(QUARTER_TURN_Z), [0.0, 0.0, np.pi / 2], rtol=0, atol=1e-15)


def test_matrix_from_quaternion_of_quarter_turn_about_z_is_hand_derived_matrix():
    """Test that the quaternion (0, 0, sin(pi/4), cos(pi/4)) gives the quarter turn about z."""
    quaternion = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    np.testing.assert_allclose(
        so3.matrix_from_quaternion(quaternion), QUARTER_TURN_Z, rtol=0, atol=1e-15)


def test_quaternion_from_matrix_of_quarter_turn_about_z_is_hand_derived_quaternion():
    """Test that the quarter turn about z gives (0, 0, sin(pi/4), cos(pi/4))."""
    expected = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    np.testing.assert_allclose(
        so3.quaternion_from_matrix(QUARTER_TURN_Z), expected, rtol=0, atol=1e-15)


def test_log_of_identity_is_zero_vector():
    """Test that the log of the identity is exactly (0, 0, 0)."""
    np.testing.assert_array_equal(so3.log(IDENTITY), [0.0, 0.0, 0.0])


def test_quaternion_from_matrix_of_identity_is_0_0_0_1():
    """Test that the identity maps to the quaternion (0, 0, 0, 1)."""
    np.testing.assert_array_equal(so3.quaternion_from_matrix(IDENTITY), [0.0, 0.0, 0.0, 1.0])


def test_exp_of_zero_vector_is_exactly_identity():
    """Test that exp((0, 0, 0)) is exactly the identity."""
    np.testing.assert_array_equal(so3.exp([0.0, 0.0, 0.0]), IDENTITY)


def test_matrix_from_quaternion_of_0_0_0_1_is_identity():
    """Test that the quaternion (0, 0, 0, 1) maps to the identity."""
    np.testing.assert_allclose(
        so3.matrix_from_quaternion([0.0, 0.0, 0.0, 1.0]), IDENTITY, rtol=0, atol=1e-16)


def test_log_of_half_turn_about_x_is_plus_or_minus_pi_about_x():
    """Test that the log of diag(1, -1, -1) is (+-pi, 0, 0)."""
    assert _distance_up_to_sign(so3.log(HALF_TURN_X), np.array([np.pi, 0.0, 0.0])) <= 1e-15


def test_exp_of_pi_about_x_is_diag_1_minus_1_minus_1():
    """Test that exp((pi, 0, 0)) is diag(1, -1, -1)."""
    np.testing.assert_allclose(so3.exp([np.pi, 0.0, 0.0]), HALF_TURN_X, rtol=0, atol=1e-15)


def test_quaternion_from_matrix_of_half_turn_about_x_is_1_0_0_0():
    """Test that diag(1, -1, -1) maps to the quaternion (1, 0, 0, 0) with w >= 0."""
    quaternion = so3.quaternion_from_matrix(HALF_TURN_X)
    assert quaternion[3] >= 0.0
    np.testing.assert_allclose(quaternion, [1.0, 0.0, 0.0, 0.0], rtol=0, atol=1e-15)


# skew and vee.

def test_vee_inverts_skew():
    """Test that vee(skew(v)) == v exactly for random vectors."""
    for vector in np.random.default_rng(0).standard_normal((100, 3)) * 10.0:
        np.testing.assert_array_equal(so3.vee(so3.skew(vector)), vector)


def test_skew_times_vector_equals_cross_product():
    """Test that skew(v) @ u == np.cross(v, u) for random vectors."""
    rng = np.random.default_rng(0)
    for v, u in zip(rng.standard_normal((100, 3)), rng.standard_normal((100, 3))):
        np.testing.assert_allclose(so3.skew(v) @ u, np.cross(v, u), rtol=0, atol=1e-15)


def test_skew_is_antisymmetric():
    """Test that skew(v)^T == -skew(v) for random vectors."""
    for vector in np.random.default_rng(0).standard_normal((100, 3)):
        matrix = so3.skew(vector)
        np.testing.assert_array_equal(matrix.T, -matrix)


def test_vee_reads_entries_21_02_10_of_any_matrix():
    """Test that vee(S) is [S[2, 1], S[0, 2], S[1, 0]] even for a non-antisymmetric S."""
    matrix = np.arange(9.0).reshape(3, 3)
    np.testing.assert_array_equal(so3.vee(matrix), [matrix[2, 1], matrix[0, 2], matrix[1, 0]])


@pytest.mark.parametrize('shape', [(), (2,), (4,), (1, 3), (3, 1), (3, 3)])
def test_skew_rejects_wrong_shape(shape):
    """Test that skew raises ValueError mentioning 'shape' for a non-(3,) input."""
    with pytest.raises(ValueError, match='shape'):
        so3.skew(np.ones(shape))


@pytest.mark.parametrize('shape', [(), (3,), (9,), (2, 2), (3, 4), (4, 3), (1, 3, 3)])
def test_vee_rejects_wrong_shape(shape):
    """Test that vee raises ValueError mentioning 'shape' for a non-(3, 3) input."""
    with pytest.raises(ValueError, match='shape'):
        so3.vee(np.ones(shape))


# Array-like inputs and output types.

_ROTATION = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
_ARRAY_LIKE_CASES = [
    ('skew', [1.0, 2.0, 3.0], (3, 3)),
    ('vee', [[0.0, -3.0, 2.0], [3.0, 0.0, -1.0], [-2.0, 1.0, 0.0]], (3,)),
    ('exp', [0.3, -0.2, 0.5], (3, 3)),
    ('log', _ROTATION.tolist(), (3,)),
    ('matrix_from_quaternion', [0.1, 0.2, 0.3, 0.9], (3, 3)),
    ('quaternion_from_matrix', _ROTATION.tolist(), (4,)),
    ('check_rotation_matrix', _ROTATION.tolist(), (3, 3)),
    ('check_quaternion', [0.1, 0.2, 0.3, 0.9], (4,)),
]


@pytest.mark.parametrize('container', ['list', 'tuple', 'ndarray'])
@pytest.mark.parametrize(
    'name, value, shape', _ARRAY_LIKE_CASES, ids=[case[0] for case in _ARRAY_LIKE_CASES])
def test_functions_accept_array_likes_and_return_float64_arrays(name, value, shape, container):
    """Test that lists, tuples and arrays give the same float64 ndarray of the documented shape."""
    argument = {'list': value, 'tuple': _nested_tuple(value), 'ndarray': np.array(value)}
    result = getattr(so3, name)(argument[container])
    assert isinstance(result, np.ndarray)
    assert result.dtype == np.float64
    assert result.shape == shape
    np.testing.assert_array_equal(result, getattr(so3, name)(np.array(value)))


@pytest.mark.parametrize('name, value, expected', [
    ('skew', [1, 2, 3], [[0.0, -3.0, 2.0], [3.0, 0.0, -1.0], [-2.0, 1.0, 0.0]]),
    ('vee', [[0, -3, 2], [3, 0, -1], [-2, 1, 0]], [1.0, 2.0, 3.0]),
    ('exp', [0, 0, 0], np.eye(3)),
    ('log', [[1, 0, 0], [0, 1, 0], [0, 0, 1]], [0.0, 0.0, 0.0]),
    ('matrix_from_quaternion', [0, 0, 0, 2], np.eye(3)),
    ('quaternion_from_matrix', [[1, 0, 0], [0, 1, 0], [0, 0, 1]], [0.0, 0.0, 0.0, 1.0]),
    ('check_rotation_matrix', [[1, 0, 0], [0, 1, 0], [0, 0, 1]], np.eye(3)),
    ('check_quaternion', [0, 0, 0, 2], [0.0, 0.0, 0.0, 1.0]),
])
def test_functions_convert_integer_input_to_float64(name, value, expected):
    """Test that integer array-likes are accepted and give float64 results."""
    result = getattr(so3, name)(value)
    assert result.dtype == np.float64
    np.testing.assert_allclose(result, expected, rtol=0, atol=1e-15)


# Accuracy of log and exp on 1e5 random rotations.

@pytest.fixture(scope='module')
def random_rotations():
    """Return 1e5 seeded random rotation matrices, scipy's rotation vectors and so3.log's."""
    rotations = Rotation.random(100000, random_state=0)
    matrices = rotations.as_matrix()
    logs = np.array([so3.log(matrix) for matrix in matrices])
    return matrices, rotations.as_rotvec(), logs


def test_exp_of_log_reproduces_1e5_random_rotations(random_rotations):
    """Test that |exp(log(R)) - R|_F <= 1e-14 on 1e5 random rotations."""
    matrices, _, logs = random_rotations
    round_trips = np.array([so3.exp(vector) for vector in logs])
    _assert_all_at_most(
        np.linalg.norm(round_trips - matrices, axis=(1, 2)), 1e-14, 'exp(log(R))')


def test_log_angle_matches_scipy_on_1e5_random_rotations(random_rotations):
    """Test that |log(R)| is within 1e-14 rad of scipy's angle on 1e5 random rotations."""
    _, rotation_vectors, logs = random_rotations
    errors = np.abs(np.linalg.norm(logs, axis=1) - np.linalg.norm(rotation_vectors, axis=1))
    _assert_all_at_most(errors, 1e-14, 'angle')


def test_log_angle_is_at_most_pi_on_1e5_random_rotations(random_rotations):
    """Test that |log(R)| <= pi on 1e5 random rotations."""
    _, _, logs = random_rotations
    assert np.all(np.linalg.norm(logs, axis=1) <= np.pi)


def test_log_matches_scipy_rotation_vector_below_pi_minus_1e_3(random_rotations):
    """Test that log(R) equals scipy's as_rotvec to 1e-13 where the angle is below pi - 1e-3."""
    _, rotation_vectors, logs = random_rotations
    below = np.linalg.norm(rotation_vectors, axis=1) < np.pi - 1e-3
    assert np.count_nonzero(below) > 99000
    _assert_all_at_most(
        np.linalg.norm(logs[below] - rotation_vectors[below], axis=1), 1e-13, 'log(R)')


# Angle exactly pi.

@pytest.mark.parametrize('axis', HALF_TURN_AXES, ids=[str(i) for i in range(len(HALF_TURN_AXES))])
def test_log_at_exactly_pi_returns_angle_pi(axis):
    """Test that the angle of log(2 a a^T - I) is within 1e-14 of pi."""
    assert abs(np.linalg.norm(so3.log(_half_turn(axis))) - np.pi) <= 1e-14


@pytest.mark.parametrize('axis', HALF_TURN_AXES, ids=[str(i) for i in range(len(HALF_TURN_AXES))])
def test_log_at_exactly_pi_does_not_exceed_pi(axis):
    """Test that |log(2 a a^T - I)| <= pi exactly, as the angle lies in [0, pi]."""
    assert np.linalg.norm(so3.log(_half_turn(axis))) <= np.pi


@pytest.mark.parametrize('axis', HALF_TURN_AXES, ids=[str(i) for i in range(len(HALF_TURN_AXES))])
def test_log_at_exactly_pi_returns_pi_times_axis_up_to_sign(axis):
    """Test that log(2 a a^T - I) is +pi a or -pi a to 1e-14."""
    assert _distance_up_to_sign(so3.log(_half_turn(axis)), np.pi * axis) <= 1e-14


@pytest.mark.parametrize('axis', HALF_TURN_AXES, ids=[str(i) for i in range(len(HALF_TURN_AXES))])
def test_exp_of_log_reproduces_rotation_by_exactly_pi(axis):
    """Test that |exp(log(R)) - R|_F <= 1e-14 for R = 2 a a^T - I."""
    matrix = _half_turn(axis)
    assert np.linalg.norm(so3.exp(so3.log(matrix)) - matrix) <= 1e-14


# Angles pi - 10^-k.

@pytest.mark.parametrize('k', range(1, 13))
def test_log_near_pi_returns_exact_rotation_vector(k):
    """Test that log of a rotation by pi - 10^-k about a is (pi - 10^-k) a to 1e-14."""
    angle = np.pi - 10.0 ** -k
    errors = [np.linalg.norm(so3.log(_scipy_matrix(angle * axis)) - angle * axis)
              for axis in NEAR_PI_AXES]
    _assert_all_at_most(errors, 1e-14, f'log near pi, k={k}')


@pytest.mark.parametrize('k', range(1, 13))
def test_log_near_pi_returns_angle_within_1e_14(k):
    """Test that the angle of log of a rotation by pi - 10^-k is within 1e-14 of pi - 10^-k."""
    angle = np.pi - 10.0 ** -k
    errors = [abs(np.linalg.norm(so3.log(_scipy_matrix(angle * axis))) - angle)
              for axis in NEAR_PI_AXES]
    _assert_all_at_most(errors, 1e-14, f'angle near pi, k={k}')


@pytest.mark.parametrize('k', range(1, 13))
def test_exp_of_log_reproduces_rotations_near_pi(k):
    """Test that |exp(log(R)) - R|_F <= 1e-14 for rotations by pi - 10^-k."""
    matrices = [_scipy_matrix((np.pi - 10.0 ** -k) * axis) for axis in NEAR_PI_AXES]
    errors = [np.linalg.norm(so3.exp(so3.log(matrix)) - matrix) for matrix in matrices]
    _assert_all_at_most(errors, 1e-14, f'exp(log(R)) near pi, k={k}')


# Angles 10^-k.

@pytest.mark.parametrize('k', range(1, 16))
def test_log_of_tiny_rotation_has_relative_error_below_1e_12(k):
    """Test that log of a rotation by 10^-k about a is 10^-k a to a relative error of 1e-12."""
    angle = 10.0 ** -k
    errors = [np.linalg.norm(so3.log(_scipy_matrix(angle * axis)) - angle * axis) / angle
              for axis in TINY_AXES]
    _assert_all_at_most(errors, 1e-12, f'relative error of tiny log, k={k}')


@pytest.mark.parametrize('k', range(1, 16))
def test_log_of_tiny_rotation_returns_angle_within_1e_14(k):
    """Test that the angle of log of a rotation by 10^-k is within 1e-14 of 10^-k."""
    angle = 10.0 ** -k
    errors = [abs(np.linalg.norm(so3.log(_scipy_matrix(angle * axis))) - angle)
              for axis in TINY_AXES]
    _assert_all_at_most(errors, 1e-14, f'angle of tiny log, k={k}')


@pytest.mark.parametrize('k', range(1, 16))
def test_exp_of_log_reproduces_tiny_rotations(k):
    """Test that |exp(log(R)) - R|_F <= 1e-14 for rotations by 10^-k."""
    matrices = [_scipy_matrix(10.0 ** -k * axis) for axis in TINY_AXES]
    errors = [np.linalg.norm(so3.exp(so3.log(matrix)) - matrix) for matrix in matrices]
    _assert_all_at_most(errors, 1e-14, f'exp(log(R)) tiny, k={k}')


def test_exp_of_log_reproduces_identity():
    """Test that |exp(log(I)) - I|_F <= 1e-14."""
    assert np.linalg.norm(so3.exp(so3.log(IDENTITY)) - IDENTITY) <= 1e-14


# Inputs slightly off SO(3).

def _perturbed_rotations(scale, count=200):
    """Return seeded random rotations with scale * standard-normal noise on each entry."""
    rng = np.random.default_rng(0)
    matrices = Rotation.random(count, random_state=rng).as_matrix()
    return matrices + scale * rng.standard_normal(matrices.shape)


def test_log_of_perturbed_rotation_equals_log_of_its_polar_factor():
    """Test that log of a rotation perturbed by 1e-10 equals the log of its polar factor."""
    errors = []
    for matrix in _perturbed_rotations(1e-10):
        factor = polar(matrix)[0]
        if _scipy_angle(factor) < np.pi - 1e-6:
            expected = Rotation.from_matrix(factor).as_rotvec()
            errors.append(np.linalg.norm(so3.log(matrix) - expected))
    assert len(errors) > 190
    _assert_all_at_most(errors, 1e-12, 'log of perturbed rotation')


@pytest.mark.parametrize('scale', [1e-10, 1e-8])
def test_check_rotation_matrix_returns_polar_factor_of_perturbed_input(scale):
    """Test that check_rotation_matrix of a perturbed rotation equals its polar factor to 1e-12."""
    errors = [np.linalg.norm(so3.check_rotation_matrix(matrix) - polar(matrix)[0])
              for matrix in _perturbed_rotations(scale)]
    _assert_all_at_most(errors, 1e-12, f'polar factor, scale={scale}')


@pytest.mark.parametrize('scale', [1e-10, 1e-8])
def test_check_rotation_matrix_output_of_perturbed_input_is_orthonormal(scale):
    """Test that check_rotation_matrix re-orthonormalises a perturbed rotation to ~1e-15."""
    outputs = [so3.check_rotation_matrix(matrix) for matrix in _perturbed_rotations(scale)]
    # The spec asks for ~1e-15; scipy's own polar factor of these inputs reaches 4e-15.
    _assert_all_at_most(
        [_frobenius_orthonormality_error(output) for output in outputs], 5e-15, 'orthonormality')
    _assert_all_at_most(
        [abs(np.linalg.det(output) - 1.0) for output in outputs], 1e-14, 'determinant')


def test_check_rotation_matrix_keeps_a_rotation_matrix():
    """Test that check_rotation_matrix returns a valid rotation matrix unchanged to 1e-14."""
    matrices = Rotation.random(200, random_state=np.random.default_rng(0)).as_matrix()
    errors = [np.linalg.norm(so3.check_rotation_matrix(matrix) - matrix) for matrix in matrices]
    _assert_all_at_most(errors, 1e-14, 'check_rotation_matrix(R) - R')


def _uniformly_scaled_rotation(frobenius_error):
    """Return s R for a rotation R, with s chosen so |(sR)^T (sR) - I|_F is frobenius_error."""
    matrix = _scipy_matrix([0.3, -0.2, 0.5])
    return np.sqrt(1.0 + frobenius_error / np.sqrt(3.0)) * matrix, matrix


@pytest.mark.parametrize('frobenius_error', [1e-9, 5e-7, 9e-7])
def test_check_rotation_matrix_accepts_orthonormality_error_within_1e_6(frobenius_error):
    """Test that an orthonormality error below 1e-6 is accepted and projected out."""
    scaled, matrix = _uniformly_scaled_rotation(frobenius_error)
    assert _frobenius_orthonormality_error(scaled) == pytest.approx(frobenius_error, rel=1e-3)
    assert np.linalg.norm(so3.check_rotation_matrix(scaled) - matrix) <= 1e-12


@pytest.mark.parametrize('frobenius_error', [1.1e-6, 2e-6, 1e-3, 0.5])
def test_check_rotation_matrix_rejects_orthonormality_error_above_1e_6(frobenius_error):
    """Test that an orthonormality error above 1e-6 raises ValueError mentioning 'orthonormal'."""
    scaled, _ = _uniformly_scaled_rotation(frobenius_error)
    assert _frobenius_orthonormality_error(scaled) == pytest.approx(frobenius_error, rel=1e-3)
    with pytest.raises(ValueError, match='orthonormal'):
        so3.check_rotation_matrix(scaled)


_MATRIX_VALIDATORS = ['check_rotation_matrix', 'log', 'quaternion_from_matrix']


def _with_entry(matrix, index, value):
    """Return a copy of matrix with one entry replaced."""
    matrix = np.array(matrix, dtype=float)
    matrix[index] = value
    return matrix


_WRONG_SHAPE_MATRICES = {
    '(3,)': np.ones(3),
    '(9,)': np.eye(3).ravel(),
    '(2,2)': np.eye(2),
    '(3,4)': np.hstack([np.eye(3), np.zeros((3, 1))]),
    '(4,3)': np.vstack([np.eye(3), np.zeros((1, 3))]),
    '(4,4)': np.eye(4),
    '(1,3,3)': np.eye(3)[np.newaxis],
    '()': np.array(1.0),
}
_NON_FINITE_MATRICES = {
    'nan': _with_entry(np.eye(3), (0, 0), np.nan),
    'inf': _with_entry(np.eye(3), (1, 2), np.inf),
    '-inf': _with_entry(np.eye(3), (2, 1), -np.inf),
    'all nan': np.full((3, 3), np.nan),
}
_NON_ORTHONORMAL_MATRICES = {
    'zeros': np.zeros((3, 3)),
    'twice identity': 2.0 * np.eye(3),
    'shear': _with_entry(np.eye(3), (0, 1), 0.1),
    'noise 1e-5': (
        _scipy_matrix([0.3, -0.2, 0.5]) + 1e-5 * np.random.default_rng(0).standard_normal((3, 3))),
    'random': np.random.default_rng(0).standard_normal((3, 3)),
}
_REFLECTIONS = {
    'diag(1,1,-1)': np.diag([1.0, 1.0, -1.0]),
    '-identity': -np.eye(3),
    '-rotation': -_scipy_matrix([0.3, -0.2, 0.5]),
    'rotation times mirror': _scipy_matrix([0.3, -0.2, 0.5]) @ np.diag([-1.0, 1.0, 1.0]),
    'perturbed mirror': (
        np.diag([1.0, 1.0, -1.0]) + 1e-10 * np.random.default_rng(0).standard_normal((3, 3))),
}


@pytest.mark.parametrize('name', _MATRIX_VALIDATORS)
@pytest.mark.parametrize('key', list(_WRONG_SHAPE_MATRICES))
def test_matrix_validators_reject_wrong_shape(name, key):
    """Test that check_rotation_matrix, log and quaternion_from_matrix reject wrong shapes."""
    with pytest.raises(ValueError, match='shape'):
        getattr(so3, name)(_WRONG_SHAPE_MATRICES[key])


@pytest.mark.parametrize('name', _MATRIX_VALIDATORS)
@pytest.mark.parametrize('key', list(_NON_FINITE_MATRICES))
def test_matrix_validators_reject_non_finite_entries(name, key):
    """Test that NaN or inf entries raise ValueError mentioning 'finite'."""
    with pytest.raises(ValueError, match='finite'):
        getattr(so3, name)(_NON_FINITE_MATRICES[key])


@pytest.mark.parametrize('name', _MATRIX_VALIDATORS)
@pytest.mark.parametrize('key', list(_NON_ORTHONORMAL_MATRICES))
def test_matrix_validators_reject_non_orthonormal_matrix(name, key):
    """Test that matrices far from orthonormal raise ValueError mentioning 'orthonormal'."""
    assert _frobenius_orthonormality_error(_NON_ORTHONORMAL_MATRICES[key]) > 1e-6
    with pytest.raises(ValueError, match='orthonormal'):
        getattr(so3, name)(_NON_ORTHONORMAL_MATRICES[key])


@pytest.mark.parametrize('name', _MATRIX_VALIDATORS)
@pytest.mark.parametrize('key', list(_REFLECTIONS))
def test_matrix_validators_reject_reflection(name, key):
    """Test that check_rotation_matrix, log and quaternion_from_matrix reject det < 0."""
    assert _frobenius_orthonormality_error(_REFLECTIONS[key]) <= 1e-6
    with pytest.raises(ValueError, match='determinant'):
        getattr(so3, name)(_REFLECTIONS[key])


def test_matrix_validators_do_not_modify_their_input():
    """Test that check_rotation_matrix, log and quaternion_from_matrix leave the input as is."""
    matrix = _perturbed_rotations(1e-8, count=1)[0]
    original = matrix.copy()
    so3.check_rotation_matrix(matrix)
    so3.log(matrix)
    so3.quaternion_from_matrix(matrix)
    np.testing.assert_array_equal(matrix, original)


# Quaternions.

_QUATERNION_VALIDATORS = ['check_quaternion', 'matrix_from_quaternion']
_WRONG_SHAPE_QUATERNIONS = {
    '()': np.array(1.0),
    '(3,)': np.ones(3),
    '(5,)': np.ones(5),
    '(2,2)': np.ones((2, 2)),
    '(1,4)': np.ones((1, 4)),
    '(4,1)': np.ones((4, 1)),
}
_NON_FINITE_QUATERNIONS = {
    'nan': [np.nan, 0.0, 0.0, 1.0],
    'inf': [0.0, np.inf, 0.0, 1.0],
    '-inf': [0.0, 0.0, 0.0, -np.inf],
    'all nan': [np.nan] * 4,
}
_SMALL_QUATERNIONS = {
    'zero': [0.0, 0.0, 0.0, 0.0],
    'norm 1e-300': [0.0, 0.0, 0.0, 1e-300],
    'norm 1e-300 spread': list(1e-300 * _unit([1.0, -2.0, 3.0, 4.0])),
    'norm 1e-7': list(1e-7 * _unit([1.0, -2.0, 3.0, 4.0])),
    'subnormal': [5e-324, 0.0, 0.0, 0.0],
}


@pytest.mark.parametrize('name', _QUATERNION_VALIDATORS)
@pytest.mark.parametrize('key', list(_WRONG_SHAPE_QUATERNIONS))
def test_quaternion_validators_reject_wrong_shape(name, key):
    """Test that check_quaternion and matrix_from_quaternion reject non-(4,) input."""
    with pytest.raises(ValueError, match='shape'):
        getattr(so3, name)(_WRONG_SHAPE_QUATERNIONS[key])


@pytest.mark.parametrize('name', _QUATERNION_VALIDATORS)
@pytest.mark.parametrize('key', list(_NON_FINITE_QUATERNIONS))
def test_quaternion_validators_reject_non_finite_entries(name, key):
    """Test that NaN or inf components raise ValueError mentioning 'finite'."""
    with pytest.raises(ValueError, match='finite'):
        getattr(so3, name)(_NON_FINITE_QUATERNIONS[key])


@pytest.mark.parametrize('name', _QUATERNION_VALIDATORS)
@pytest.mark.parametrize('key', list(_SMALL_QUATERNIONS))
def test_quaternion_validators_reject_norm_below_1e_6(name, key):
    """Test that a norm below 1e-6, including zero, raises ValueError mentioning 'norm'."""
    with pytest.raises(ValueError, match='norm'):
        getattr(so3, name)(_SMALL_QUATERNIONS[key])


@pytest.mark.parametrize('scale', [1e-5, 0.5, 1.0, 2.0, 1e300])
def test_check_quaternion_divides_by_the_norm(scale):
    """Test that check_quaternion(s q) is q for unit q, finite and unit, also for s = 1e300."""
    for quaternion in Rotation.random(100, random_state=np.random.default_rng(0)).as_quat():
        result = so3.check_quaternion(scale * quaternion)
        assert np.all(np.isfinite(result))
        assert abs(np.linalg.norm(result) - 1.0) <= 1e-14
        assert np.linalg.norm(result - quaternion) <= 1e-14


def test_check_quaternion_normalises_components_whose_norm_overflows():
    """Test that (1e308, 1e308, 1e308, 1e308), finite but of overflowing norm, is normalised."""
    np.testing.assert_allclose(
        so3.check_quaternion([1e308, -1e308, 1e308, 1e308]), [0.5, -0.5, 0.5, 0.5],
        rtol=0, atol=1e-15)


def test_check_quaternion_keeps_the_sign_of_w():
    """Test that check_quaternion only normalises and does not flip a negative w."""
    np.testing.assert_allclose(
        so3.check_quaternion([0.0, 0.0, 0.0, -2.0]), [0.0, 0.0, 0.0, -1.0], rtol=0, atol=1e-16)
    np.testing.assert_allclose(
        so3.check_quaternion([0.2, -0.4, 0.4, -0.8]), [0.2, -0.4, 0.4, -0.8], rtol=0, atol=1e-15)


def test_quaternion_validators_do_not_modify_their_input():
    """Test that check_quaternion and matrix_from_quaternion leave the input array unchanged."""
    quaternion = np.array([0.5, -1.0, 2.0, 3.0])
    so3.check_quaternion(quaternion)
    so3.matrix_from_quaternion(quaternion)
    np.testing.assert_array_equal(quaternion, [0.5, -1.0, 2.0, 3.0])


def test_matrix_from_quaternion_matches_scipy_on_random_quaternions():
    """Test that matrix_from_quaternion(q) equals scipy's from_quat(q).as_matrix() to 1e-14."""
    rng = np.random.default_rng(0)
    quaternions = np.vstack([
        Rotation.random(5000, random_state=rng).as_quat(),
        rng.uniform(-1.0, 1.0, (5000, 4)),
    ])
    quaternions = quaternions[np.linalg.norm(quaternions, axis=1) > 0.1]
    expected = Rotation.from_quat(quaternions).as_matrix()
    actual = np.array([so3.matrix_from_quaternion(q) for q in quaternions])
    _assert_all_at_most(np.linalg.norm(actual - expected, axis=(1, 2)), 1e-14, 'matrix')


@pytest.mark.parametrize('scale', [0.5, 2.0, 1e300])
def test_matrix_from_quaternion_normalises_non_unit_input(scale):
    """Test that matrix_from_quaternion(s q) is the rotation of q for s = 0.5, 2 and 1e300."""
    rotations = Rotation.random(100, random_state=np.random.default_rng(0))
    errors = [np.linalg.norm(so3.matrix_from_quaternion(scale * q) - matrix)
              for q, matrix in zip(rotations.as_quat(), rotations.as_matrix())]
    _assert_all_at_most(errors, 1e-14, f'matrix of scaled quaternion, scale={scale}')


def test_matrix_from_quaternion_returns_rotation_matrix():
    """Test that matrix_from_quaternion returns an orthonormal matrix with det 1 to 1e-14."""
    for quaternion in np.random.default_rng(0).uniform(-1.0, 1.0, (1000, 4)):
        matrix = so3.matrix_from_quaternion(quaternion)
        assert _frobenius_orthonormality_error(matrix) <= 1e-14
        assert abs(np.linalg.det(matrix) - 1.0) <= 1e-14


def _quaternion_test_rotations():
    """Return seeded random rotations plus rotations by exactly pi (w = 0)."""
    random_matrices = Rotation.random(10000, random_state=np.random.default_rng(0)).as_matrix()
    half_turns = np.array([_half_turn(axis) for axis in HALF_TURN_AXES])
    return np.concatenate([random_matrices, half_turns])


def test_quaternion_from_matrix_returns_non_negative_w_and_unit_norm():
    """Test that quaternion_from_matrix returns w >= 0 and unit norm (to 1e-14)."""
    quaternions = np.array([so3.quaternion_from_matrix(m) for m in _quaternion_test_rotations()])
    assert np.all(quaternions[:, 3] >= 0.0)
    _assert_all_at_most(np.abs(np.linalg.norm(quaternions, axis=1) - 1.0), 1e-14, 'norm')


def test_quaternion_from_matrix_matches_scipy_up_to_sign():
    """Test that quaternion_from_matrix(R) is +-scipy's as_quat to 1e-14."""
    matrices = _quaternion_test_rotations()
    expected = Rotation.from_matrix(matrices).as_quat()
    errors = [_distance_up_to_sign(so3.quaternion_from_matrix(matrix), quaternion)
              for matrix, quaternion in zip(matrices, expected)]
    _assert_all_at_most(errors, 1e-14, 'quaternion')


# exp.

_EXP_MAGNITUDES = [
    0.0, 1e-300, 1e-200, 1e-100, 1e-15, 1e-8, 1e-4, 0.1, 1.0, np.pi / 2, np.pi - 1e-9, np.pi,
    np.pi + 1e-9, 3.0 * np.pi / 2, 2.0 * np.pi, 7.0, 10.0, 31.4, 50.0, 99.9, 100.0,
]


def _exp_test_vectors():
    """Return rotation vectors of fixed and random magnitudes up to 100 about many axes."""
    rng = np.random.default_rng(0)
    fixed = [magnitude * axis for magnitude in _EXP_MAGNITUDES for axis in TINY_AXES]
    random = [_unit(rng.standard_normal(3)) * 10.0 ** rng.uniform(-300.0, 2.0)
              for _ in range(1000)]
    uniform = list(rng.uniform(-100.0, 100.0, (1000, 3)) / np.sqrt(3.0))
    return np.array(fixed + random + uniform)


def test_exp_is_orthonormal_with_unit_determinant_for_any_angle():
    """Test that exp(a) is orthonormal with det 1 to 1e-14 for |a| from 0 to 100."""
    matrices = [so3.exp(vector) for vector in _exp_test_vectors()]
    _assert_all_at_most(
        [_frobenius_orthonormality_error(matrix) for matrix in matrices], 1e-14, 'orthonormality')
    _assert_all_at_most(
        [abs(np.linalg.det(matrix) - 1.0) for matrix in matrices], 1e-14, 'determinant')


def test_exp_matches_scipy_for_angles_up_to_10():
    """Test that exp(a) equals scipy's from_rotvec(a).as_matrix() to 1e-14 for |a| <= 10."""
    vectors = _exp_test_vectors()
    vectors = vectors[np.linalg.norm(vectors, axis=1) <= 10.0]
    errors = [np.linalg.norm(so3.exp(vector) - _scipy_matrix(vector)) for vector in vectors]
    _assert_all_at_most(errors, 1e-14, 'exp(a) - scipy')


def test_exp_matches_scipy_for_angles_up_to_100_within_angle_rounding():
    """Test that exp(a) equals scipy's matrix for 10 < |a| <= 100 to a few ulps of |a|."""
    vectors = _exp_test_vectors()
    angles = np.linalg.norm(vectors, axis=1)
    vectors, angles = vectors[angles > 10.0], angles[angles > 10.0]
    assert len(vectors) > 500
    # The angle |a| itself is known only to about an ulp of |a| (1.4e-14 at 100); scipy's
    # matrices are 2.3e-14 from a long-double Rodrigues reference at |a| = 100.
    errors = [np.linalg.norm(so3.exp(vector) - _scipy_matrix(vector)) / (1e-14 + 1e-15 * angle)
              for vector, angle in zip(vectors, angles)]
    _assert_all_at_most(errors, 1.0, 'exp(a) - scipy relative to 1e-14 + 1e-15 |a|')


@pytest.mark.parametrize('angle', [1e-6, 1e-8, 1e-10, 1e-12, 1e-15, 1e-100, 1e-200, 1e-300])
def test_exp_of_tiny_vector_is_finite_with_antisymmetric_part_a(angle):
    """Test that exp(a) for tiny |a| is finite with antisymmetric part skew(a) to rel 1e-12."""
    for axis in TINY_AXES:
        vector = angle * axis
        matrix = so3.exp(vector)
        assert np.all(np.isfinite(matrix))
        antisymmetric = 0.5 * np.array([
            matrix[2, 1] - matrix[1, 2], matrix[0, 2] - matrix[2, 0], matrix[1, 0] - matrix[0, 1]])
        # sin(|a|) / |a| differs from 1 by |a|^2 / 6 <= 1.7e-13 here.
        assert np.linalg.norm(antisymmetric - vector) <= 1e-12 * angle


# Properties (hypothesis).

_coordinates = st.floats(min_value=-1.0, max_value=1.0)
quaternions = st.tuples(_coordinates, _coordinates, _coordinates, _coordinates).map(
    np.array).filter(lambda q: np.linalg.norm(q) > 0.1)
_angles = st.floats(min_value=-np.pi, max_value=np.pi)
rotation_vectors = st.tuples(_angles, _angles, _angles).map(np.array)
rotations = st.one_of(
    quaternions.map(lambda q: Rotation.from_quat(q).as_matrix()),
    rotation_vectors.map(_scipy_matrix),
)


@settings(deadline=None, max_examples=200)
@given(rotations)
def test_exp_of_log_is_identity_on_rotations(matrix):
    """Test that exp(log(R)) == R to 1e-14 (Frobenius)."""
    assert np.linalg.norm(so3.exp(so3.log(matrix)) - matrix) <= 1e-14


@settings(deadline=None, max_examples=200)
@given(rotation_vectors)
def test_log_of_exp_is_identity_below_pi(vector):
    """Test that log(exp(a)) == a to 1e-13 when |a| < pi - 1e-6."""
    assume(np.linalg.norm(vector) < np.pi - 1e-6)
    assert np.linalg.norm(so3.log(so3.exp(vector)) - vector) <= 1e-13


@settings(deadline=None, max_examples=200)
@given(rotations)
def test_log_of_transpose_is_negated_log(matrix):
    """Test that log(R^T) == -log(R) to 1e-13 when the angle is below pi - 1e-6."""
    assume(_scipy_angle(matrix) < np.pi - 1e-6)
    assert np.linalg.norm(so3.log(matrix.T) + so3.log(matrix)) <= 1e-13


@settings(deadline=None, max_examples=200)
@given(rotations)
def test_log_angle_never_exceeds_pi(matrix):
    """Test that |log(R)| <= pi exactly."""
    assert np.linalg.norm(so3.log(matrix)) <= np.pi


@settings(deadline=None, max_examples=200)
@given(rotations, rotations)
def test_log_is_equivariant_under_conjugation(conjugator, matrix):
    """Test that log(Q R Q^T) == Q log(R) to 1e-13 when the angle is below pi - 1e-6."""
    assume(_scipy_angle(matrix) < np.pi - 1e-6)
    conjugated = conjugator @ matrix @ conjugator.T
    assert np.linalg.norm(so3.log(conjugated) - conjugator @ so3.log(matrix)) <= 1e-13


@settings(deadline=None, max_examples=200)
@given(rotations)
def test_matrix_from_quaternion_inverts_quaternion_from_matrix(matrix):
    """Test that matrix_from_quaternion(quaternion_from_matrix(R)) == R to 1e-14."""
    round_trip = so3.matrix_from_quaternion(so3.quaternion_from_matrix(matrix))
    assert np.linalg.norm(round_trip - matrix) <= 1e-14


@settings(deadline=None, max_examples=200)
@given(quaternions)
def test_quaternion_from_matrix_inverts_matrix_from_quaternion_up_to_sign(quaternion):
    """Test that quaternion_from_matrix(matrix_from_quaternion(q)) == +-q / |q| to 1e-14."""
    round_trip = so3.quaternion_from_matrix(so3.matrix_from_quaternion(quaternion))
    assert round_trip[3] >= 0.0
    assert _distance_up_to_sign(round_trip, _unit(quaternion)) <= 1e-14


@settings(deadline=None, max_examples=200)
@given(quaternions)
def test_log_of_quaternion_matrix_equals_quaternion_rotation_vector(quaternion):
    """Test that log(matrix_from_quaternion(q)) is q's rotation vector when below pi - 1e-6."""
    expected = _rotation_vector_from_quaternion(quaternion)
    assume(np.linalg.norm(expected) < np.pi - 1e-6)
    actual = so3.log(so3.matrix_from_quaternion(quaternion))
    assert np.linalg.norm(actual - expected) <= 1e-13
