"""
Black-box tests for orientation_controller.control_law, written from its specification.

The law is w = w_d + K eps with eps = vee(log(R_d R^T)) (eq. 21 of Jon Woolfrey,
"Orientation Control With Angle-Axis Representation", as corrected in doc/theory.md).
Quaternions are (x, y, z, w) and angular velocities are spatial (world frame).
scipy.spatial.transform.Rotation serves as the test-only oracle.
"""

import dataclasses
import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
from orientation_controller import control_law, so3
import pytest
from scipy.spatial.transform import Rotation


IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)
QUARTER_TURN_Z = (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))
QUARTER_TURN_X = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
ZERO = (0.0, 0.0, 0.0)

# lambda_max = 3 (eigenvector (1, 1, 0) / sqrt(2)) while the largest diagonal entry is 2.
COUPLED_GAINS = (2.0, 1.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0)
COUPLED_LAMBDA_MAX = 3.0

# log(R_d R^T) from scipy is compared with the module away from pi only: at pi the sign of
# the axis is a free choice, and within 1e-6 of it the two may legitimately differ.
NEAR_PI_EXCLUSION = 1e-6

FRAME_COMBINATIONS = [(c, d) for c in control_law.FRAMES for d in control_law.FRAMES]


def _unit(vector):
    """Return the vector scaled to unit Euclidean norm."""
    vector = np.asarray(vector, dtype=float)
    return vector / np.linalg.norm(vector)


def _matrix(quaternion):
    """Return the oracle's rotation matrix of a quaternion (x, y, z, w)."""
    return Rotation.from_quat(quaternion).as_matrix()


def _quaternion(rotation):
    """Return a scipy Rotation as a tuple (x, y, z, w) of floats."""
    return tuple(rotation.as_quat().tolist())


def _random_spd(rng, lambda_max=None):
    """Return a random symmetric positive definite 3x3 matrix A A^T + 0.1 I."""
    a = rng.standard_normal((3, 3))
    k = a @ a.T + 0.1 * np.eye(3)
    k = 0.5 * (k + k.T)
    if lambda_max is not None:
        k *= lambda_max / np.linalg.eigvalsh(k)[-1]
    return k


def _gain_matrix(config):
    """Return the gains of a ControlSettings as a 3x3 array."""
    return np.array(config.gains).reshape(3, 3)


def _oracle_error(q_desired, q_actual):
    """Return vee(log(R_d R^T)) computed by scipy from the two matrices."""
    return Rotation.from_matrix(_matrix(q_desired) @ _matrix(q_actual).T).as_rotvec()


def _random_pose_pairs(seed, count):
    """Return count pairs (q_actual, q_desired) whose error angle is not near pi."""
    actual = Rotation.random(count, random_state=seed)
    desired = Rotation.random(count, random_state=seed + 1)
    pairs = []
    for r, r_d in zip(actual, desired):
        angle = (r_d * r.inv()).magnitude()
        if abs(angle - math.pi) > NEAR_PI_EXCLUSION:
            pairs.append((_quaternion(r), _quaternion(r_d)))
    return pairs


def _pose_with_error(q_desired, error_rotation_vector):
    """Return q_actual such that R_d R^T = exp(error_rotation_vector): R = E^T R_d."""
    error = Rotation.from_rotvec(error_rotation_vector)
    return _quaternion(error.inv() * Rotation.from_quat(q_desired))


def _as_quaternion(matrix):
    """Return the unit quaternion of a rotation matrix, for the closed-loop simulations."""
    # scipy's conversion costs about 40 us a call; the simulations make tens of thousands.
    return tuple(so3.quaternion_from_matrix(matrix).tolist())


def _simulate_zoh(config, r, r_d, w_d, dt, steps):
    """
    Run the sampled closed loop and return the error angle at every sample.

    Each period holds the command computed from the current R and R_d, and integrates it
    exactly: R <- exp(w dt) R, R_d <- exp(w_d dt) R_d (world-frame angular velocities).
    """
    desired_step = so3.exp(np.asarray(w_d) * dt)
    axis = None
    angles = []
    for _ in range(steps):
        command = control_law.control_step(
            config, _as_quaternion(r), _as_quaternion(r_d), w_d, axis=axis)
        axis = command.axis
        angles.append(command.error_angle)
        r = so3.exp(np.array(command.angular_velocity) * dt) @ r
        r_d = desired_step @ r_d
    angles.append(control_law.control_step(
        config, _as_quaternion(r), _as_quaternion(r_d), w_d, axis=axis).error_angle)
    return np.array(angles)


def _simulate_continuous(config, r, r_d, w_d, dt, steps):
    """
    Integrate the continuous closed loop and return the error angle at every sample.

    The explicit midpoint rule on SO(3): the command at t + dt / 2 is computed at
    R_mid = exp(w(t) dt / 2) R and R_d(t + dt / 2), then R <- exp(w_mid dt) R. Its global
    error is O(dt^2), where the zero-order hold's is O(dt).
    """
    half_step = so3.exp(np.asarray(w_d) * 0.5 * dt)
    desired_step = so3.exp(np.asarray(w_d) * dt)
    axis = None
    angles = []
    for _ in range(steps):
        start = control_law.control_step(
            config, _as_quaternion(r), _as_quaternion(r_d), w_d, axis=axis)
        axis = start.axis
        angles.append(start.error_angle)
        r_mid = so3.exp(np.array(start.angular_velocity) * 0.5 * dt) @ r
        middle = control_law.control_step(
            config, _as_quaternion(r_mid), _as_quaternion(half_step @ r_d), w_d, axis=axis)
        r = so3.exp(np.array(middle.angular_velocity) * dt) @ r
        r_d = desired_step @ r_d
    angles.append(control_law.control_step(
        config, _as_quaternion(r), _as_quaternion(r_d), w_d, axis=axis).error_angle)
    return np.array(angles)


def _assert_close(actual, expected, tolerance):
    """Assert |actual - expected| <= tolerance (max norm), showing both otherwise."""
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    error = np.max(np.abs(actual - expected))
    assert error <= tolerance, f'{actual} != {expected}: error {error:.3e} > {tolerance:.1e}'


# --- Validation of the gains and the settings -----------------------------------------------

INVALID_GAINS = [
    ([1.0, 2.0], r'3 \(diagonal\) or 9 \(row-major\) entries, got 2'),
    ([1.0] * 4, r'3 \(diagonal\) or 9 \(row-major\) entries, got 4'),
    ([], r'3 \(diagonal\) or 9 \(row-major\) entries, got 0'),
    (None, 'must be a list of 3 or 9 numbers'),
    (2.0, 'must be a list of 3 or 9 numbers'),
    (['a', 'b', 'c'], 'must be a list of 3 or 9 numbers'),
    ([1.0, math.nan, 1.0], 'gains must be finite'),
    ([1.0, 1.0, math.inf], 'gains must be finite'),
    ([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -math.inf], 'gains must be finite'),
    ([1.0, 0.0, 1.0], 'diagonal gains must be positive'),
    ([1.0, -2.0, 1.0], 'diagonal gains must be positive'),
    ([1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], 'gain matrix is not symmetric'),
    ([1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0], 'gain matrix is not positive definite'),
    ([0.0] * 9, 'gain matrix is not positive definite'),
]


def test_gain_matrix_from_diagonal_values():
    """Three gains become the row-major diagonal matrix."""
    assert control_law.gain_matrix_from_values([1.0, 2, 3.5]) == (
        1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 3.5)


def test_gain_matrix_from_symmetric_matrix_values():
    """Nine gains of a symmetric positive definite matrix are kept in row-major order."""
    assert control_law.gain_matrix_from_values(COUPLED_GAINS) == COUPLED_GAINS


def test_gain_matrix_symmetrises_rounding_asymmetry():
    """An asymmetry at the 1e-12 relative level is accepted and symmetrised."""
    values = list(COUPLED_GAINS)
    values[1] += 1e-12
    k = np.array(control_law.gain_matrix_from_values(values)).reshape(3, 3)
    np.testing.assert_array_equal(k, k.T)
    _assert_close(k, np.array(COUPLED_GAINS).reshape(3, 3), 1e-12)


@pytest.mark.parametrize('values, message', INVALID_GAINS)
def test_gain_matrix_rejects_invalid_values(values, message):
    """Gains of the wrong length, non-finite, asymmetric or indefinite raise ValueError."""
    with pytest.raises(ValueError, match=message):
        control_law.gain_matrix_from_values(values)


@pytest.mark.parametrize('values, message', INVALID_GAINS)
def test_control_settings_rejects_invalid_gains(values, message):
    """The settings validate their gains with the same reasons."""
    with pytest.raises(ValueError, match=message):
        control_law.ControlSettings(gains=values)


@pytest.mark.parametrize('name, value, message', [
    ('max_angular_velocity', -1.0, 'max_angular_velocity must be finite and >= 0'),
    ('max_angular_velocity', math.nan, 'max_angular_velocity must be finite and >= 0'),
    ('max_angular_velocity', math.inf, 'max_angular_velocity must be finite and >= 0'),
    ('error_deadband', -1e-9, 'error_deadband must be finite and >= 0'),
    ('error_deadband', math.nan, 'error_deadband must be finite and >= 0'),
    ('error_deadband', math.inf, 'error_deadband must be finite and >= 0'),
    ('pi_hysteresis', -0.01, 'pi_hysteresis must be finite and >= 0'),
    ('pi_hysteresis', math.nan, 'pi_hysteresis must be finite and >= 0'),
    ('pi_hysteresis', math.inf, 'pi_hysteresis must be finite and >= 0'),
    ('pi_hysteresis', control_law.MAX_PI_HYSTERESIS + 1e-9, 'pi_hysteresis must be <= 0.5'),
    ('command_frame', 'map', 'command_frame must be one of'),
    ('command_frame', 'Body', 'command_frame must be one of'),
    ('desired_twist_frame', 'desired', 'desired_twist_frame must be one of'),
    ('desired_twist_frame', '', 'desired_twist_frame must be one of'),
])
def test_control_settings_rejects_invalid_scalars(name, value, message):
    """Negative or non-finite limits, a too wide hysteresis and unknown frames raise."""
    with pytest.raises(ValueError, match=message):
        control_law.ControlSettings(**{name: value})


def test_control_settings_accepts_boundary_values():
    """Zero limits, the widest hysteresis and both frame names are valid."""
    config = control_law.ControlSettings(
        gains=(1, 2, 3), max_angular_velocity=0, error_deadband=0,
        pi_hysteresis=control_law.MAX_PI_HYSTERESIS, command_frame='body',
        desired_twist_frame='body')
    assert config.gains == (1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 3.0)
    assert config.max_angular_velocity == 0.0
    assert config.error_deadband == 0.0
    assert config.pi_hysteresis == control_law.MAX_PI_HYSTERESIS
    assert config.lambda_max == 3.0


@pytest.mark.parametrize('deadband, hysteresis', [
    (3.0, 0.5), (math.pi - 0.05, 0.05), (math.pi, 0.0), (3.1, 0.05)])
def test_control_settings_rejects_deadband_reaching_the_pi_band(deadband, hysteresis):
    """error_deadband >= pi - pi_hysteresis raises, naming both parameters and their values."""
    message = (rf'error_deadband must be below pi - pi_hysteresis = .*, got error_deadband = '
               rf'{deadband} with pi_hysteresis = {hysteresis}')
    with pytest.raises(ValueError, match=message):
        control_law.ControlSettings(error_deadband=deadband, pi_hysteresis=hysteresis)


@pytest.mark.parametrize('hysteresis', [0.0, 0.05, control_law.MAX_PI_HYSTERESIS])
def test_control_settings_accepts_deadband_just_below_the_pi_band(hysteresis):
    """The largest float below pi - pi_hysteresis is a valid deadband."""
    deadband = math.nextafter(math.pi - hysteresis, 0.0)
    config = control_law.ControlSettings(error_deadband=deadband, pi_hysteresis=hysteresis)
    assert config.error_deadband == deadband


def test_deadband_below_the_band_gives_feedback_both_ways_round():
    """The review's case, deadband 2.6 and hysteresis 0.5: a held error gets feedback too."""
    config = control_law.ControlSettings(error_deadband=2.6, pi_hysteresis=0.5)
    q_d = IDENTITY_QUATERNION
    axis = (0.0, 0.0, 1.0)
    short = control_law.control_step(config, _pose_with_error(q_d, (0.0, 0.0, 2.9)), q_d)
    held = control_law.control_step(
        config, _pose_with_error(q_d, (0.0, 0.0, -2.9)), q_d, axis=axis)
    _assert_close(short.angular_velocity, (0.0, 0.0, 2.9), 1e-12)
    _assert_close(held.angular_velocity, (0.0, 0.0, 2.0 * math.pi - 2.9), 1e-12)


def test_control_settings_lambda_max_is_largest_eigenvalue():
    """lambda_max is the largest eigenvalue of K, not its largest diagonal entry."""
    config = control_law.ControlSettings(gains=COUPLED_GAINS)
    assert config.lambda_max == pytest.approx(COUPLED_LAMBDA_MAX, rel=1e-14)


@pytest.mark.parametrize('name, value', [
    ('gains', (1.0, 1.0, 1.0)),
    ('max_angular_velocity', 1.0),
    ('error_deadband', 0.1),
    ('pi_hysteresis', 0.1),
    ('command_frame', 'body'),
    ('desired_twist_frame', 'body'),
    ('lambda_max', 1.0),
])
def test_control_settings_is_immutable(name, value):
    """Assigning to any field of ControlSettings raises."""
    config = control_law.ControlSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(config, name, value)


# --- Hand-derived reference cases -----------------------------------------------------------

def test_desired_quarter_turn_about_z_gives_eps_half_pi_about_z_and_w_k_eps():
    """R = I, R_d = Rz(90 deg) give eps = (0, 0, pi/2), w = K eps, and no side to keep."""
    config = control_law.ControlSettings(gains=(1.0, 2.0, 3.0))
    command = control_law.control_step(config, IDENTITY_QUATERNION, QUARTER_TURN_Z)
    _assert_close(command.error, (0.0, 0.0, math.pi / 2), 1e-15)
    assert command.error_angle == pytest.approx(math.pi / 2, abs=1e-15)
    _assert_close(command.angular_velocity, (0.0, 0.0, 3.0 * math.pi / 2), 1e-15)
    assert command.axis is None
    assert not command.saturated


def test_actual_quarter_turn_about_x_gives_eps_minus_half_pi_about_x():
    """R = Rx(90 deg), R_d = I give eps = (-pi/2, 0, 0)."""
    config = control_law.ControlSettings(gains=(2.0, 1.0, 1.0))
    command = control_law.control_step(config, QUARTER_TURN_X, IDENTITY_QUATERNION)
    _assert_close(command.error, (-math.pi / 2, 0.0, 0.0), 1e-15)
    _assert_close(command.angular_velocity, (-math.pi, 0.0, 0.0), 1e-15)
    assert command.axis is None


def test_coupled_gain_turns_an_error_about_z_into_a_command_with_an_x_part():
    """A coupled K turns an error about z into a command with an x component: w = K eps."""
    config = control_law.ControlSettings(gains=(2.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.5, 0.0, 3.0))
    command = control_law.control_step(config, IDENTITY_QUATERNION, QUARTER_TURN_Z)
    _assert_close(command.angular_velocity, (0.25 * math.pi, 0.0, 1.5 * math.pi), 1e-15)


def test_feed_forward_adds_to_the_feedback():
    """The feed-forward adds to the feedback: w = w_d + K eps."""
    config = control_law.ControlSettings(gains=(1.0, 2.0, 3.0))
    command = control_law.control_step(
        config, IDENTITY_QUATERNION, QUARTER_TURN_Z, (0.1, -0.2, 0.3))
    _assert_close(command.angular_velocity, (0.1, -0.2, 0.3 + 1.5 * math.pi), 1e-15)


def test_reference_zero_error_gives_feed_forward():
    """With R = R_d the error is zero, there is no axis, and the command is w_d."""
    config = control_law.ControlSettings(gains=COUPLED_GAINS)
    q = _quaternion(Rotation.random(random_state=3))
    command = control_law.control_step(config, q, q, (0.4, -0.5, 0.6))
    assert command.error_angle == 0.0
    assert command.axis is None
    _assert_close(command.error, ZERO, 0.0)
    _assert_close(command.angular_velocity, (0.4, -0.5, 0.6), 1e-15)


# --- Random cases against the oracle --------------------------------------------------------

def test_error_matches_scipy_rotation_vector():
    """The error eps is scipy's rotation vector of R_d R^T to 1e-12 on random poses."""
    config = control_law.ControlSettings()
    for q, q_d in _random_pose_pairs(seed=0, count=300):
        command = control_law.control_step(config, q, q_d)
        expected = _oracle_error(q_d, q)
        _assert_close(command.error, expected, 1e-12)
        assert command.error_angle == pytest.approx(np.linalg.norm(expected), abs=1e-12)
        assert 0.0 <= command.error_angle <= math.pi


def test_error_vector_from_quaternions_matches_scipy():
    """error_vector_from_quaternions(q_d, q) is vee(log(R_d R^T)) on random poses."""
    for q, q_d in _random_pose_pairs(seed=10, count=100):
        _assert_close(
            control_law.error_vector_from_quaternions(q_d, q), _oracle_error(q_d, q), 1e-12)


def test_command_matches_feedback_law_on_random_inputs():
    """The command is w_d + K eps for random SPD K, random w_d and random poses."""
    rng = np.random.default_rng(0)
    for q, q_d in _random_pose_pairs(seed=20, count=100):
        k = _random_spd(rng)
        w_d = rng.uniform(-5.0, 5.0, 3)
        config = control_law.ControlSettings(gains=tuple(k.ravel()))
        command = control_law.control_step(config, q, q_d, tuple(w_d))
        expected = w_d + _gain_matrix(config) @ _oracle_error(q_d, q)
        _assert_close(command.angular_velocity, expected, 1e-11 * (1.0 + np.abs(k).max()))


def test_quaternion_sign_does_not_change_command():
    """Negating q or q_d (the same rotations) gives exactly the same command."""
    config = control_law.ControlSettings(gains=COUPLED_GAINS)
    for q, q_d in _random_pose_pairs(seed=30, count=50):
        reference = control_law.control_step(config, q, q_d, (0.1, 0.2, 0.3))
        for q_1, q_2 in [(tuple(-c for c in q), q_d), (q, tuple(-c for c in q_d))]:
            assert control_law.control_step(config, q_1, q_2, (0.1, 0.2, 0.3)) == reference


def test_rotate_matches_scipy():
    """rotate(q, v) equals R(q) v on random unit quaternions and vectors."""
    rng = np.random.default_rng(0)
    rotations = Rotation.random(200, random_state=0)
    for rotation, v in zip(rotations, rng.uniform(-10.0, 10.0, (200, 3))):
        _assert_close(
            so3.rotate(_quaternion(rotation), tuple(v)), rotation.as_matrix() @ v,
            1e-13 * np.linalg.norm(v))


# --- Saturation -----------------------------------------------------------------------------

def test_saturation_without_feed_forward_scales_the_whole_command():
    """With w_d = 0 a command above the limit is K eps scaled as a whole to the limit."""
    rng = np.random.default_rng(1)
    for q, q_d in _random_pose_pairs(seed=40, count=50):
        gains = tuple(_random_spd(rng, lambda_max=4.0).ravel())
        free = control_law.control_step(control_law.ControlSettings(gains=gains), q, q_d)
        free_w = np.array(free.angular_velocity)
        limit = 0.5 * np.linalg.norm(free_w)
        config = control_law.ControlSettings(gains=gains, max_angular_velocity=limit)
        command = control_law.control_step(config, q, q_d)
        w = np.array(command.angular_velocity)
        assert command.saturated
        assert np.linalg.norm(w) == pytest.approx(limit, rel=1e-14)
        _assert_close(w, free_w * (limit / np.linalg.norm(free_w)), 1e-14 * limit)
        assert command.error == free.error


def test_saturation_scales_the_feedback_and_keeps_the_feed_forward():
    """With |w_d| < limit the command is w_d + s K eps, s in (0, 1), of norm the limit."""
    rng = np.random.default_rng(11)
    for q, q_d in _random_pose_pairs(seed=41, count=100):
        k = _random_spd(rng, lambda_max=4.0)
        limit = rng.uniform(0.1, 2.0)
        w_d = rng.uniform(0.0, 0.99) * limit * _unit(rng.standard_normal(3))
        config = control_law.ControlSettings(gains=tuple(k.ravel()), max_angular_velocity=limit)
        eps = _oracle_error(q_d, q)
        feedback = _gain_matrix(config) @ eps
        if np.linalg.norm(w_d + feedback) <= limit * (1.0 + 1e-9):
            continue
        command = control_law.control_step(config, q, q_d, tuple(w_d))
        w = np.array(command.angular_velocity)
        assert command.saturated
        assert np.linalg.norm(w) == pytest.approx(limit, rel=1e-14)
        s = np.dot(w - w_d, feedback) / np.dot(feedback, feedback)
        assert 0.0 < s < 1.0
        _assert_close(w, w_d + s * feedback, 1e-12 * limit)
        # dV/dt = eps^T (w_d - w) = -s eps^T K eps (doc/theory.md, Saturation).
        assert np.dot(eps, w_d - w) == pytest.approx(-s * eps @ feedback, rel=1e-9)
        assert np.dot(eps, w_d - w) < 0.0


# The review's case: K coupled, w_d along x, the error along x. Whole-vector scaling of
# w_d + K eps gave dV/dt = +0.031 here, and the error grew from 2.0 to 2.092 rad at 1 kHz.
REVIEW_GAINS = (2.0, 3.0, 0.0, 3.0, 6.0, 0.0, 0.0, 0.0, 2.0)
REVIEW_FEED_FORWARD = (0.7, 0.0, 0.0)
REVIEW_LIMIT = 1.0


def _whole_vector_scaled(w, limit):
    """Return w scaled as a whole to the limit when above it: the old saturation."""
    norm = math.hypot(*w)
    return tuple(c / norm * limit for c in w) if norm > limit else tuple(w)


def test_saturation_keeps_lyapunov_derivative_negative_in_review_case():
    """K = [[2, 3, 0], [3, 6, 0], [0, 0, 2]], w_d = (0.7, 0, 0), eps = (1, 0, 0): dV/dt < 0."""
    config = control_law.ControlSettings(
        gains=REVIEW_GAINS, max_angular_velocity=REVIEW_LIMIT)
    q_d = so3.quaternion_from_rotation_vector(1.0, 0.0, 0.0)
    command = control_law.control_step(config, IDENTITY_QUATERNION, q_d, REVIEW_FEED_FORWARD)
    eps = np.array(command.error)
    _assert_close(eps, (1.0, 0.0, 0.0), 1e-15)
    w_d = np.array(REVIEW_FEED_FORWARD)
    feedback = _gain_matrix(config) @ eps
    # The old law: the whole of w_d + K eps = (2.7, 3, 0) scaled to norm 1.
    old = np.array(_whole_vector_scaled(w_d + feedback, REVIEW_LIMIT))
    assert np.dot(eps, w_d - old) == pytest.approx(0.031, abs=5e-4)
    # The new law: |(0.7 + 2 s, 3 s, 0)| = 1, 13 s^2 + 2.8 s - 0.51 = 0.
    s = (math.sqrt(2.8 ** 2 + 4.0 * 13.0 * 0.51) - 2.8) / 26.0
    _assert_close(command.angular_velocity, w_d + s * feedback, 1e-15)
    assert command.saturated
    assert math.hypot(*command.angular_velocity) == pytest.approx(REVIEW_LIMIT, rel=1e-15)
    assert np.dot(eps, w_d - command.angular_velocity) == pytest.approx(-2.0 * s, rel=1e-14)
    assert np.dot(eps, w_d - command.angular_velocity) < -0.2


def _review_closed_loop(limit_command, steps=20000, dt=1e-3):
    """
    Return the error angles of the review case from 2.0 rad, at 1 kHz, and the commands.

    limit_command(Command) gives the world-frame command to apply. The plant integrates it
    exactly, q <- exp(S(w dt)) q, and the target turns at w_d likewise.
    """
    q = IDENTITY_QUATERNION
    q_d = so3.quaternion_from_rotation_vector(2.0, 0.0, 0.0)
    desired_step = so3.quaternion_from_rotation_vector(
        *(dt * c for c in REVIEW_FEED_FORWARD))
    angles, norms = [], []
    for _ in range(steps):
        w = limit_command(q, q_d)
        angles.append(control_law.error_vector_from_quaternions(q_d, q))
        norms.append(math.hypot(*w))
        q = so3.quaternion_multiply(
            so3.quaternion_from_rotation_vector(*(dt * c for c in w)), q)
        q_d = so3.quaternion_multiply(desired_step, q_d)
    return np.linalg.norm(angles, axis=1), np.array(norms)


def test_saturated_closed_loop_error_never_increases_in_review_case():
    """At 1 kHz from 2.0 rad the error angle never grows; with whole-vector scaling it does."""
    config = control_law.ControlSettings(
        gains=REVIEW_GAINS, max_angular_velocity=REVIEW_LIMIT)
    unlimited = control_law.ControlSettings(gains=REVIEW_GAINS)

    def new_law(q, q_d):
        return control_law.control_step(config, q, q_d, REVIEW_FEED_FORWARD).angular_velocity

    def whole_vector(q, q_d):
        free = control_law.control_step(unlimited, q, q_d, REVIEW_FEED_FORWARD)
        return _whole_vector_scaled(free.angular_velocity, REVIEW_LIMIT)

    angles, norms = _review_closed_loop(new_law)
    assert angles[0] == pytest.approx(2.0, abs=1e-15)
    # 1e-12 of slack absorbs the rounding of one integration step and one log map.
    increase = np.diff(angles).max()
    assert increase <= 1e-12, f'the error angle grew by {increase:.3e}'
    assert norms.max() <= REVIEW_LIMIT * (1.0 + 1e-15)
    assert angles[-1] < 1e-3
    old_angles, old_norms = _review_closed_loop(whole_vector)
    assert old_norms.max() <= REVIEW_LIMIT * (1.0 + 1e-15)
    assert np.diff(old_angles).max() > 1e-5
    assert old_angles.max() == pytest.approx(2.092, abs=1e-3)


@pytest.mark.parametrize('scale', [1.0, 1.0 + 1e-9, 1.5, 1e6])
def test_saturation_with_feed_forward_at_or_above_limit_follows_feed_forward(scale):
    """With |w_d| >= limit the feedback is dropped: w = w_d limit / |w_d|."""
    config = control_law.ControlSettings(gains=REVIEW_GAINS, max_angular_velocity=0.8)
    direction = _unit([0.3, -0.4, 0.866])
    w_d = tuple(0.8 * scale * direction)
    q_d = so3.quaternion_from_rotation_vector(0.5, 0.2, 0.0)
    command = control_law.control_step(config, IDENTITY_QUATERNION, q_d, w_d)
    assert command.error_angle > 0.5
    assert command.saturated
    _assert_close(command.angular_velocity, 0.8 * direction, 1e-15)


@pytest.mark.parametrize('limit, gains', [(1e-10, 1e300), (1e-300, 1e300), (1e300, 1e307)])
def test_saturation_with_feed_forward_of_commands_far_above_the_limit(limit, gains):
    """A feedback 1e308 times the limit, with |w_d| < limit, still gives w_d + s K eps."""
    config = control_law.ControlSettings(gains=(gains, gains, gains), max_angular_velocity=limit)
    w_d = (0.5 * limit, 0.0, 0.0)
    q_d = so3.quaternion_from_rotation_vector(0.0, 1.0, 0.0)
    command = control_law.control_step(config, IDENTITY_QUATERNION, q_d, w_d)
    w = command.angular_velocity
    assert command.saturated
    assert math.hypot(*w) == pytest.approx(limit, rel=1e-15)
    # K eps is along y: the feed-forward along x stays as it is.
    _assert_close(w, (0.5 * limit, math.sqrt(0.75) * limit, 0.0), 1e-15 * limit)


def test_saturation_is_not_per_axis_clipping():
    """(3, 0.5, 0) limited to 1 becomes (3, 0.5, 0) / |.|, not (1, 0.5, 0)."""
    config = control_law.ControlSettings(max_angular_velocity=1.0)
    command = control_law.control_step(
        config, IDENTITY_QUATERNION, IDENTITY_QUATERNION, (3.0, 0.5, 0.0))
    _assert_close(command.angular_velocity, np.array([3.0, 0.5, 0.0]) / math.hypot(3.0, 0.5),
                  1e-15)
    assert command.saturated


def test_saturation_flag_only_when_scaled():
    """The flag is false below or exactly at the limit, and the command is then unchanged."""
    w_d = (3.0, 4.0, 0.0)
    for limit in (5.0, 5.0 + 1e-9, 100.0):
        config = control_law.ControlSettings(max_angular_velocity=limit)
        command = control_law.control_step(config, QUARTER_TURN_X, QUARTER_TURN_X, w_d)
        assert not command.saturated
        _assert_close(command.angular_velocity, w_d, 0.0)
    config = control_law.ControlSettings(max_angular_velocity=5.0 - 1e-9)
    assert control_law.control_step(config, QUARTER_TURN_X, QUARTER_TURN_X, w_d).saturated


def test_zero_max_angular_velocity_means_no_limit():
    """max_angular_velocity = 0 never scales, however large the command."""
    config = control_law.ControlSettings(gains=(1e6, 1e6, 1e6), max_angular_velocity=0.0)
    command = control_law.control_step(
        config, IDENTITY_QUATERNION, QUARTER_TURN_Z, (1e3, 0.0, 0.0))
    assert not command.saturated
    _assert_close(command.angular_velocity, (1e3, 0.0, 1e6 * math.pi / 2), 1e-9)


def test_saturation_in_body_frame_limits_the_norm():
    """The limit applies to the norm, which the body-frame rotation preserves."""
    config = control_law.ControlSettings(
        gains=(5.0, 5.0, 5.0), max_angular_velocity=0.7, command_frame='body')
    for q, q_d in _random_pose_pairs(seed=50, count=20):
        command = control_law.control_step(config, q, q_d, (1.0, 2.0, 3.0))
        assert command.saturated
        assert np.linalg.norm(command.angular_velocity) == pytest.approx(0.7, rel=1e-14)


# --- Deadband -------------------------------------------------------------------------------

def test_deadband_suppresses_feedback_below_threshold():
    """Below error_deadband the command is the feed-forward alone; the error is reported."""
    q_d = _quaternion(Rotation.random(random_state=5))
    q = _pose_with_error(q_d, 0.01 * _unit([1.0, -2.0, 0.5]))
    config = control_law.ControlSettings(gains=COUPLED_GAINS, error_deadband=0.02)
    command = control_law.control_step(config, q, q_d, (0.1, 0.2, -0.3))
    assert command.angular_velocity == (0.1, 0.2, -0.3)
    assert command.error_angle == pytest.approx(0.01, rel=1e-9)
    _assert_close(command.error, 0.01 * _unit([1.0, -2.0, 0.5]), 1e-12)


def test_deadband_keeps_feedback_at_and_above_threshold():
    """At or above error_deadband the command is the normal w_d + K eps."""
    q_d = _quaternion(Rotation.random(random_state=6))
    q = _pose_with_error(q_d, 0.03 * _unit([0.3, 0.4, -1.0]))
    no_deadband = control_law.ControlSettings(gains=COUPLED_GAINS)
    reference = control_law.control_step(no_deadband, q, q_d, (0.1, 0.2, -0.3))
    expected = np.array([0.1, 0.2, -0.3]) + _gain_matrix(no_deadband) @ (
        np.array(reference.error))
    _assert_close(reference.angular_velocity, expected, 1e-15)
    for deadband in (0.02, reference.error_angle):
        config = control_law.ControlSettings(gains=COUPLED_GAINS, error_deadband=deadband)
        assert control_law.control_step(config, q, q_d, (0.1, 0.2, -0.3)) == reference


# --- Frames ---------------------------------------------------------------------------------

def test_body_frame_command_under_a_quarter_turn_about_z_turns_x_into_minus_y():
    """With R = Rz(90 deg) a world command (w_x, 0, 0) is (0, -w_x, 0) in the body frame."""
    config = control_law.ControlSettings(command_frame='body')
    command = control_law.control_step(
        config, QUARTER_TURN_Z, QUARTER_TURN_Z, (1.0, 0.0, 0.0))
    _assert_close(command.angular_velocity, (0.0, -1.0, 0.0), 1e-15)


def test_desired_frame_w_d_under_a_quarter_turn_about_z_turns_x_into_y():
    """With R_d = Rz(90 deg) a desired-frame w_d = (1, 0, 0) is (0, 1, 0) in the world."""
    config = control_law.ControlSettings(desired_twist_frame='body')
    command = control_law.control_step(
        config, QUARTER_TURN_Z, QUARTER_TURN_Z, (1.0, 0.0, 0.0))
    _assert_close(command.angular_velocity, (0.0, 1.0, 0.0), 1e-15)


def test_command_frame_world_gives_w_and_body_gives_r_transpose_w():
    """command_frame 'world' publishes w and 'body' publishes R^T w."""
    rng = np.random.default_rng(2)
    for q, q_d in _random_pose_pairs(seed=60, count=50):
        w_d = tuple(rng.uniform(-5.0, 5.0, 3))
        world = control_law.ControlSettings(gains=COUPLED_GAINS, command_frame='world')
        body = control_law.ControlSettings(gains=COUPLED_GAINS, command_frame='body')
        w = np.array(control_law.control_step(world, q, q_d, w_d).angular_velocity)
        expected = np.array(w_d) + _gain_matrix(world) @ _oracle_error(q_d, q)
        _assert_close(w, expected, 1e-12)
        _assert_close(control_law.control_step(body, q, q_d, w_d).angular_velocity,
                      _matrix(q).T @ expected, 1e-12)


def test_desired_twist_frame_world_takes_w_d_and_body_takes_r_d_w_d():
    """desired_twist_frame 'world' uses w_d as given and 'body' uses R_d w_d."""
    rng = np.random.default_rng(3)
    for q, q_d in _random_pose_pairs(seed=70, count=50):
        w_d = rng.uniform(-5.0, 5.0, 3)
        feedback = _gain_matrix(control_law.ControlSettings(gains=COUPLED_GAINS)) @ (
            _oracle_error(q_d, q))
        for frame, feed_forward in [('world', w_d), ('body', _matrix(q_d) @ w_d)]:
            config = control_law.ControlSettings(gains=COUPLED_GAINS, desired_twist_frame=frame)
            command = control_law.control_step(config, q, q_d, tuple(w_d))
            _assert_close(command.angular_velocity, feed_forward + feedback, 1e-12)


@pytest.mark.parametrize('command_frame, desired_twist_frame', FRAME_COMBINATIONS)
def test_frame_combinations_match_matrix_formulas(command_frame, desired_twist_frame):
    """Each frame combination gives (R^T or I) ((R_d or I) w_d + K eps)."""
    rng = np.random.default_rng(4)
    for q, q_d in _random_pose_pairs(seed=80, count=50):
        k = _random_spd(rng)
        w_d = rng.uniform(-5.0, 5.0, 3)
        config = control_law.ControlSettings(
            gains=tuple(k.ravel()), command_frame=command_frame,
            desired_twist_frame=desired_twist_frame)
        r, r_d = _matrix(q), _matrix(q_d)
        feed_forward = r_d @ w_d if desired_twist_frame == 'body' else w_d
        w = feed_forward + _gain_matrix(config) @ _oracle_error(q_d, q)
        expected = r.T @ w if command_frame == 'body' else w
        command = control_law.control_step(config, q, q_d, tuple(w_d))
        _assert_close(command.angular_velocity, expected, 1e-11 * (1.0 + np.abs(k).max()))
        _assert_close(command.error, _oracle_error(q_d, q), 1e-12)


# --- Closed loop: Lyapunov property and exponential decay -----------------------------------

@pytest.mark.parametrize('seed', [0, 1, 2, 3])
@pytest.mark.parametrize('initial_angle', [0.5, 2.0, 3.0])
def test_error_norm_is_non_increasing_in_closed_loop(seed, initial_angle):
    """With random SPD K and constant w_d, |eps| never grows from one sample to the next."""
    rng = np.random.default_rng(seed)
    k = _random_spd(rng, lambda_max=2.0)
    w_d = tuple(rng.uniform(-2.0, 2.0, 3).tolist())
    config = control_law.ControlSettings(gains=tuple(k.ravel()))
    r_d = Rotation.random(random_state=seed).as_matrix()
    r = so3.exp(-initial_angle * _unit(rng.standard_normal(3))) @ r_d
    angles = _simulate_zoh(config, r, r_d, w_d, dt=0.01, steps=300)
    assert angles[0] == pytest.approx(initial_angle, abs=1e-12)
    # 1e-12 of slack absorbs the rounding of one integration step and one log map.
    increase = np.diff(angles).max()
    assert increase <= 1e-12, f'|eps| grew by {increase:.3e}'
    assert angles[-1] < 0.9 * angles[0]


@pytest.mark.parametrize('w_d', [ZERO, (0.0, 0.0, 1.0), (0.0, 0.0, -3.0)])
def test_scalar_gain_decay_matches_discrete_law(w_d):
    """For K = k I under a zero-order hold, alpha[n] = (1 - k dt)^n alpha[0] to 1e-9."""
    # The discrete law is exact when w_d commutes with eps: here w_d is zero or along the
    # error axis z. Otherwise it holds to first order only (doc/theory.md, The sampled loop).
    k, dt, steps = 2.0, 1e-4, 10000
    config = control_law.ControlSettings(gains=(k, k, k))
    r_d = Rotation.random(random_state=7).as_matrix()
    r = so3.exp((0.0, 0.0, -2.0)) @ r_d
    angles = _simulate_zoh(config, r, r_d, w_d, dt=dt, steps=steps)
    expected = 2.0 * (1.0 - k * dt) ** np.arange(steps + 1)
    relative = np.abs(angles / expected - 1.0).max()
    assert relative <= 1e-9, f'relative error {relative:.3e}'


@pytest.mark.parametrize('w_d', [ZERO, (0.0, 0.0, 1.0), (1.0, -2.0, 0.5)])
def test_scalar_gain_decay_matches_continuous_law(w_d):
    """For K = k I, alpha(t) = alpha(0) exp(-k t) to 1e-6 relative, with or without w_d."""
    # The midpoint rule's error is O((k dt)^2): below 3e-7 here at dt = 2.5e-4, where a
    # zero-order hold would be off by k^2 t dt / 2 = 5e-4 at t = 1 s.
    k, dt, steps = 2.0, 2.5e-4, 4000
    config = control_law.ControlSettings(gains=(k, k, k))
    r_d = Rotation.random(random_state=8).as_matrix()
    r = so3.exp(-2.0 * _unit([0.3, -0.4, 0.866])) @ r_d
    angles = _simulate_continuous(config, r, r_d, w_d, dt=dt, steps=steps)
    expected = 2.0 * np.exp(-k * dt * np.arange(steps + 1))
    relative = np.abs(angles / expected - 1.0).max()
    assert relative <= 1e-6, f'relative error {relative:.3e}'
    assert angles[-1] == pytest.approx(0.2707, abs=1e-4)


# --- Hysteresis near pi ---------------------------------------------------------------------

def _flipping_sequence(seed, count, delta=1e-6):
    """
    Return (a, q_desired, [q_actual]) with error angle pi - delta about a, -a, a, ...

    The odd samples are equally the rotations by pi + delta about a: the error sits at
    pi -+ delta about a fixed axis while the log map's axis flips every sample.
    """
    rng = np.random.default_rng(seed)
    axis = _unit(rng.standard_normal(3))
    q_d = _quaternion(Rotation.random(random_state=seed))
    sign = [1.0 if n % 2 == 0 else -1.0 for n in range(count)]
    actual = [_pose_with_error(q_d, s * (math.pi - delta) * axis) for s in sign]
    return axis, q_d, actual


def _run_sequence(config, q_d, actual, thread=True):
    """Return the commands of a pose sequence, threading the axis state when asked."""
    commands = []
    axis = None
    for q in actual:
        command = control_law.control_step(config, q, q_d, axis=axis)
        commands.append(command)
        if thread:
            axis = command.axis
    return commands


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_hysteresis_keeps_command_direction_near_pi(seed):
    """A log-map axis flipping every sample at pi -+ 1e-6 gives commands that agree."""
    axis, q_d, actual = _flipping_sequence(seed, count=20)
    config = control_law.ControlSettings(gains=COUPLED_GAINS, pi_hysteresis=0.05)
    commands = _run_sequence(config, q_d, actual)
    first = np.array(commands[0].angular_velocity)
    dots = [float(np.dot(first, c.angular_velocity)) for c in commands]
    assert min(dots) > 0.0, dots
    for command in commands:
        _assert_close(command.axis, axis, 1e-9)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_hysteresis_holds_the_same_rotation_the_long_way(seed):
    """A held error is the same rotation the long way round: |eps| = 2 pi - alpha."""
    axis, q_d, actual = _flipping_sequence(seed, count=6)
    config = control_law.ControlSettings(pi_hysteresis=0.05)
    commands = _run_sequence(config, q_d, actual)
    for q, command in zip(actual[1::2], commands[1::2]):
        log_error = _oracle_error(q_d, q)
        alpha = np.linalg.norm(log_error)
        assert command.error_angle == pytest.approx(2.0 * math.pi - alpha, abs=1e-12)
        assert command.error_angle == pytest.approx(math.pi + 1e-6, abs=1e-12)
        _assert_close(command.error, (math.pi + 1e-6) * axis, 1e-9)
        error_rotation = Rotation.from_matrix(_matrix(q_d) @ _matrix(q).T)
        difference = Rotation.from_rotvec(command.error) * error_rotation.inv()
        assert difference.magnitude() < 1e-9
    for q, command in zip(actual[0::2], commands[0::2]):
        _assert_close(command.error, _oracle_error(q_d, q), 1e-9)


def test_hysteresis_disabled_follows_log_map():
    """With pi_hysteresis = 0 the command direction flips with the log map's axis."""
    _, q_d, actual = _flipping_sequence(seed=0, count=10)
    config = control_law.ControlSettings(gains=COUPLED_GAINS, pi_hysteresis=0.0)
    commands = _run_sequence(config, q_d, actual)
    first = np.array(commands[0].angular_velocity)
    for n, (q, command) in enumerate(zip(actual, commands)):
        assert (np.dot(first, command.angular_velocity) > 0.0) == (n % 2 == 0)
        _assert_close(command.error, _oracle_error(q_d, q), 1e-9)
        assert command.error_angle <= math.pi


def test_hysteresis_without_previous_axis_follows_log_map():
    """With axis=None on every step the hysteresis has no side to keep."""
    _, q_d, actual = _flipping_sequence(seed=1, count=10)
    config = control_law.ControlSettings(gains=COUPLED_GAINS, pi_hysteresis=0.05)
    commands = _run_sequence(config, q_d, actual, thread=False)
    first = np.array(commands[0].angular_velocity)
    for n, (q, command) in enumerate(zip(actual, commands)):
        assert (np.dot(first, command.angular_velocity) > 0.0) == (n % 2 == 0)
        _assert_close(command.error, _oracle_error(q_d, q), 1e-9)


def test_hysteresis_applies_only_within_band():
    """An opposite previous axis is kept above pi - pi_hysteresis, and ignored below it."""
    q_d = _quaternion(Rotation.random(random_state=9))
    axis = _unit([1.0, 2.0, -0.5])
    config = control_law.ControlSettings(pi_hysteresis=0.05)
    inside = _pose_with_error(q_d, -(math.pi - 0.04) * axis)
    held = control_law.control_step(config, inside, q_d, axis=tuple(axis))
    _assert_close(held.error, (math.pi + 0.04) * axis, 1e-9)
    outside = _pose_with_error(q_d, -(math.pi - 0.06) * axis)
    free = control_law.control_step(config, outside, q_d, axis=tuple(axis))
    _assert_close(free.error, -(math.pi - 0.06) * axis, 1e-9)
    assert free.axis is None


def test_hysteresis_keeps_the_side_across_pi_and_drops_it_past_the_band():
    """
    An error pushed through pi about a stays on a's side until it leaves the band beyond.

    The rotation about a grows from pi - 0.04 to pi + 0.06 with pi_hysteresis 0.05: up to
    pi + 0.04 the command is K theta a, the long way round past pi; at pi + 0.06 the log
    map's pi - 0.06 about -a is outside the band, so the command reverses to the short way.
    """
    config = control_law.ControlSettings(gains=(1.0, 2.0, 3.0), pi_hysteresis=0.05)
    k = _gain_matrix(config)
    q_d = _quaternion(Rotation.random(random_state=15))
    a = _unit([0.4, 0.7, -0.6])
    axis = None
    for theta in (math.pi - 0.04, math.pi - 0.01, math.pi + 0.01, math.pi + 0.03,
                  math.pi + 0.04):
        command = control_law.control_step(
            config, _pose_with_error(q_d, theta * a), q_d, axis=axis)
        _assert_close(command.error, theta * a, 1e-9)
        _assert_close(command.angular_velocity, k @ (theta * a), 1e-8)
        _assert_close(command.axis, a, 1e-9)
        axis = command.axis
    past = control_law.control_step(
        config, _pose_with_error(q_d, (math.pi + 0.06) * a), q_d, axis=axis)
    _assert_close(past.error, -(math.pi - 0.06) * a, 1e-9)
    _assert_close(past.angular_velocity, k @ (-(math.pi - 0.06) * a), 1e-8)
    assert past.axis is None


def test_new_target_after_a_held_side_and_convergence_is_taken_the_short_way():
    """
    A side held near pi is forgotten once the loop has converged: a new target is short.

    The error is held on a's side across pi, then converges through 1 rad to 1e-3 rad; a new
    target then puts it at pi - 0.02 about -a, against the side last held, and the step
    takes it about -a, the short way.
    """
    config = control_law.ControlSettings(gains=(1.0, 2.0, 3.0), pi_hysteresis=0.05)
    k = _gain_matrix(config)
    q_d = _quaternion(Rotation.random(random_state=10))
    a = _unit([0.3, -1.0, 0.2])
    axis = None
    for theta, held in [(math.pi - 0.03, True), (math.pi + 0.02, True), (1.0, False),
                        (1e-3, False)]:
        q = _pose_with_error(q_d, theta * a)
        command = control_law.control_step(config, q, q_d, axis=axis)
        _assert_close(command.error, theta * a, 1e-9)
        assert (command.axis is not None) == held, (theta, command.axis)
        axis = command.axis
    new_target = _quaternion(Rotation.from_rotvec(-(math.pi - 0.02) * a) * Rotation.from_quat(q))
    step = control_law.control_step(config, q, new_target, axis=axis)
    _assert_close(step.error, -(math.pi - 0.02) * a, 1e-9)
    _assert_close(step.angular_velocity, k @ (-(math.pi - 0.02) * a), 1e-8)
    _assert_close(step.axis, -a, 1e-9)


def _noisy_flipping_errors(seed, count, hysteresis):
    """
    Return error vectors near pi whose axis flips sign every sample, as noise makes it.

    The angle is pi - delta with delta uniform in [1e-4, hysteresis / 2], inside the band,
    and the axis is off a fixed one by up to 1e-3 rad; the sign alternates.
    """
    rng = np.random.default_rng(seed)
    axis = _unit(rng.standard_normal(3))
    errors = []
    for n in range(count):
        noisy = _unit(axis + 1e-3 * rng.uniform(-1.0, 1.0, 3))
        delta = rng.uniform(1e-4, 0.5 * hysteresis)
        errors.append((-1.0) ** n * (math.pi - delta) * noisy)
    return axis, errors


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_hysteresis_commands_never_reverse_under_axis_noise(seed):
    """Noise flipping the log-map axis every step near pi never reverses the command."""
    config = control_law.ControlSettings(gains=COUPLED_GAINS, pi_hysteresis=0.05)
    axis, errors = _noisy_flipping_errors(seed, count=50, hysteresis=0.05)
    q_d = _quaternion(Rotation.random(random_state=seed))
    actual = [_pose_with_error(q_d, e) for e in errors]
    commands = _run_sequence(config, q_d, actual)
    w = np.array([c.angular_velocity for c in commands])
    dots = np.einsum('ij,ij->i', w[1:], w[:-1])
    assert dots.min() > 0.0, dots
    # Every command turns the same way about the fixed axis, the side of the first step.
    assert (w @ axis).min() > 0.0
    for command in commands:
        assert command.axis is not None and np.dot(command.axis, axis) > 0.99


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_without_hysteresis_axis_noise_reverses_the_command_every_step(seed):
    """The same noisy sequence with pi_hysteresis = 0 reverses the command at every step."""
    config = control_law.ControlSettings(gains=COUPLED_GAINS, pi_hysteresis=0.0)
    _, errors = _noisy_flipping_errors(seed, count=50, hysteresis=0.05)
    q_d = _quaternion(Rotation.random(random_state=seed))
    commands = _run_sequence(config, q_d, [_pose_with_error(q_d, e) for e in errors])
    w = np.array([c.angular_velocity for c in commands])
    assert np.einsum('ij,ij->i', w[1:], w[:-1]).max() < 0.0
    assert all(c.axis is None for c in commands)


def test_hysteresis_holds_the_side_in_the_band_and_forgets_it_outside():
    """A side set in the band holds a flip there; after the error leaves the band it is gone."""
    config = control_law.ControlSettings(pi_hysteresis=0.05)
    q_d = _quaternion(Rotation.random(random_state=13))
    a = _unit([0.5, -0.2, 0.8])

    def step(error, axis):
        return control_law.control_step(config, _pose_with_error(q_d, error), q_d, axis=axis)

    first = step((math.pi - 0.01) * a, None)
    _assert_close(first.axis, a, 1e-9)
    held = step(-(math.pi - 0.02) * a, first.axis)
    _assert_close(held.error, (math.pi + 0.02) * a, 1e-9)
    _assert_close(held.axis, a, 1e-9)
    # The error leaves the band on the side held: no side is kept from here on.
    left = step((math.pi - 0.3) * a, held.axis)
    _assert_close(left.error, (math.pi - 0.3) * a, 1e-9)
    assert left.axis is None
    # Back in the band on the other side: it follows the log map, the old side is forgotten.
    back = step(-(math.pi - 0.01) * a, left.axis)
    _assert_close(back.error, -(math.pi - 0.01) * a, 1e-9)
    _assert_close(back.axis, -a, 1e-9)


def test_hysteresis_does_not_hold_a_flip_outside_the_band():
    """After a held step, a flip that lands outside the band follows the log map."""
    config = control_law.ControlSettings(pi_hysteresis=0.05)
    q_d = _quaternion(Rotation.random(random_state=14))
    a = _unit([-0.1, 0.9, 0.4])
    first = control_law.control_step(
        config, _pose_with_error(q_d, (math.pi - 0.01) * a), q_d)
    held = control_law.control_step(
        config, _pose_with_error(q_d, -(math.pi - 0.01) * a), q_d, axis=first.axis)
    _assert_close(held.error, (math.pi + 0.01) * a, 1e-9)
    outside = control_law.control_step(
        config, _pose_with_error(q_d, -(math.pi - 0.06) * a), q_d, axis=held.axis)
    _assert_close(outside.error, -(math.pi - 0.06) * a, 1e-9)
    assert outside.axis is None


# --- The sampled loop and the stability hint -----------------------------------------------

# (k T, tau / T) across the map: one period of delay, none, the corner tau = T / 4 of Jury's
# conditions, and between; complex, double, real positive and negative roots.
LOOP_CASES = [(kt, r) for r in (0.0, 0.1, 0.25, 0.5, 1.0)
              for kt in (0.1, 0.25, 0.5, 0.9, 1.0, 1.5, 1.9, 2.5)]


def _recursion(k, period, pose_age, previous, current, steps):
    """Return y[0..steps] of y[n+1] = y[n] - k tau y[n-1] - k (T - tau) y[n]."""
    y = [previous, current]
    for _ in range(steps):
        y.append(y[-1] - k * pose_age * y[-2] - k * (period - pose_age) * y[-1])
    return np.array(y[1:])


@pytest.mark.parametrize('kt, ratio', LOOP_CASES)
def test_sampled_loop_roots_solve_the_recursion(kt, ratio):
    """y[n] = A z1^n + B z2^n with the roots reproduces the simulated recursion to 1e-9."""
    period = 0.01
    k, pose_age = kt / period, ratio * period
    z1, z2 = sampled_loop.sampled_loop_roots(k, period, pose_age)
    assert abs(z1) >= abs(z2)
    b, c = 1.0 - k * (period - pose_age), k * pose_age
    for z in (z1, z2):
        assert abs(z * z - b * z + c) <= 1e-12
    # y[-1] = 1, y[0] = 1: a pose that did not change before the first step.
    y = _recursion(k, period, pose_age, 1.0, 1.0, 40)
    n = np.arange(41)
    if abs(z1 - z2) > 1e-6:
        # A + B = y[0], A / z1 + B / z2 = y[-1], written without dividing by a zero root.
        a = (1.0 - z2) * z1 / (z1 - z2)
        closed = a * z1 ** n + (1.0 - a) * z2 ** n
    else:
        # A double root z: y[n] = (A + B n) z^n.
        z = 0.5 * (z1 + z2)
        closed = (1.0 + n * (1.0 - z)) * z ** n
    scale = max(1.0, float(np.abs(y).max()))
    _assert_close(np.real(closed) / scale, y / scale, 1e-9)
    assert np.abs(np.imag(closed)).max() <= 1e-9 * scale


@pytest.mark.parametrize('kt, expected', [
    (0.1, 'monotone'), (0.2, 'monotone'),
    # A double root at z = 1/2: critically damped, no overshoot.
    (0.25, 'monotone'),
    (0.25 * (1.0 + 1e-4), 'oscillatory'), (0.5, 'oscillatory'), (0.9, 'oscillatory'),
    (1.0, 'marginal'), (1.0 + 1e-4, 'unstable'), (1.2, 'unstable')])
def test_loop_behaviour_with_one_period_of_delay(kt, expected):
    """With tau = T: monotone to k T = 1/4, oscillatory to 1, marginal at 1, unstable beyond."""
    assert sampled_loop.loop_behaviour(kt / 0.01, 0.01, 0.01) == expected


@pytest.mark.parametrize('kt, expected', [
    (0.5, 'monotone'), (1.0 - 1e-4, 'monotone'),
    # The root 1 - k T is 0: dead-beat.
    (1.0, 'monotone'),
    (1.0 + 1e-4, 'oscillatory'), (1.5, 'oscillatory'), (2.0 - 1e-4, 'oscillatory'),
    (2.0, 'marginal'), (2.0 + 1e-4, 'unstable'), (3.0, 'unstable')])
def test_loop_behaviour_without_delay(kt, expected):
    """With tau = 0: monotone to k T = 1, alternating to 2, marginal at 2, unstable beyond."""
    assert sampled_loop.loop_behaviour(kt / 0.01, 0.01, 0.0) == expected


@pytest.mark.parametrize('ratio', [0.0, 0.01, 0.1, 0.2, 0.25, 0.3, 0.5, 0.9, 1.0])
@pytest.mark.parametrize('period', [1e-3, 0.02, 5.0])
def test_gain_limits_are_the_boundaries_of_the_roots(period, ratio):
    """The closed-form gain limits are where the roots leave [0, 1) and the unit disc."""
    pose_age = ratio * period
    monotone = sampled_loop.largest_monotone_gain(period, pose_age)
    stable = sampled_loop.largest_stable_gain(period, pose_age)
    assert monotone < stable

    def behaviour(k):
        return sampled_loop.loop_behaviour(k, period, pose_age)

    assert behaviour(monotone * (1.0 - 1e-4)) == 'monotone'
    assert behaviour(monotone) == 'monotone'
    assert behaviour(monotone * (1.0 + 1e-4)) == 'oscillatory'
    assert behaviour(stable * (1.0 - 1e-4)) == 'oscillatory'
    assert behaviour(stable) == 'marginal'
    assert behaviour(stable * (1.0 + 1e-4)) == 'unstable'
    # At the stable limit the largest root is on the unit circle; at the monotone one the
    # roots are a double root (or, with tau = 0, the dead-beat root 0).
    z1, z2 = sampled_loop.sampled_loop_roots(stable, period, pose_age)
    assert abs(z1) == pytest.approx(1.0, abs=1e-7)
    z1, z2 = sampled_loop.sampled_loop_roots(monotone, period, pose_age)
    assert abs(z1 - z2) <= 1e-7 or (ratio == 0.0 and abs(z1) <= 1e-12)


def test_gain_limits_closed_forms_at_the_ends():
    """1 / (4 T) and 1 / T with tau = T; 1 / T and 2 / T with tau = 0; 4 / T at tau = T / 4."""
    period = 0.02
    assert sampled_loop.largest_monotone_gain(period, period) == pytest.approx(12.5, rel=1e-15)
    assert sampled_loop.largest_stable_gain(period, period) == pytest.approx(50.0, rel=1e-15)
    assert sampled_loop.largest_monotone_gain(period, 0.0) == pytest.approx(50.0, rel=1e-15)
    assert sampled_loop.largest_stable_gain(period, 0.0) == pytest.approx(100.0, rel=1e-15)
    assert sampled_loop.largest_stable_gain(period, period / 4) == pytest.approx(200.0, rel=1e-15)


def test_jury_conditions_match_the_roots():
    """On random (k, T, tau): all |z| < 1 iff k tau < 1 and k T < 2 + 2 k tau."""
    rng = np.random.default_rng(12)
    for _ in range(2000):
        period = 10.0 ** rng.uniform(-4.0, 0.0)
        pose_age = rng.uniform(0.0, 1.0) * period
        k = rng.uniform(0.0, 6.0) / period
        jury = (k * pose_age < 1.0, k * period < 2.0 + 2.0 * k * pose_age)
        margin = min(abs(k * pose_age - 1.0), abs(k * period - 2.0 - 2.0 * k * pose_age))
        if margin < 1e-3:
            continue
        largest = abs(sampled_loop.sampled_loop_roots(k, period, pose_age)[0])
        assert (largest < 1.0) == all(jury), (k, period, pose_age, largest)
        assert (largest < 1.0) == (k < sampled_loop.largest_stable_gain(period, pose_age))


@pytest.mark.parametrize('ratio', [0.0, 0.05, 0.25, 0.3, 1.0])
def test_loop_behaviour_worsens_monotonically_with_the_gain(ratio):
    """Along k the verdict only worsens: the oscillatory region is an interval from k_osc."""
    period = 0.01
    ks = np.linspace(1e-3, 600.0, 20001)
    order = [sampled_loop.BEHAVIOURS.index(
        sampled_loop.loop_behaviour(k, period, ratio * period)) for k in ks]
    assert min(np.diff(order)) >= 0
    assert order[0] == 0 and order[-1] == 3


@pytest.mark.parametrize('ratio', [0.0, 0.1, 0.5, 1.0])
def test_monotone_loop_decays_from_rest_without_overshoot(ratio):
    """At the monotone limit the error from rest never changes sign; just above it does."""
    period = 0.01
    pose_age = ratio * period
    k = sampled_loop.largest_monotone_gain(period, pose_age)
    for previous in (0.0, 1.0):
        y = _recursion(k, period, pose_age, previous, 1.0, 200)
        assert y.min() >= 0.0 and np.diff(y).max() <= 0.0
    y = _recursion(1.05 * k, period, pose_age, 1.0, 1.0, 200)
    assert y.min() < 0.0


@pytest.mark.parametrize('args', [
    (-1.0, 0.01, 0.0), (math.nan, 0.01, 0.0), (math.inf, 0.01, 0.0), (1.0, 0.0, 0.0),
    (1.0, -0.01, 0.0), (1.0, math.inf, 0.0), (1.0, 0.01, -1e-9), (1.0, 0.01, 0.02),
    (1.0, 0.01, math.nan)])
def test_loop_functions_reject_invalid_arguments(args):
    """A negative or non-finite gain, a period <= 0 and a pose age outside [0, T] raise."""
    for function in (sampled_loop.sampled_loop_roots, sampled_loop.loop_behaviour):
        with pytest.raises(ValueError, match='must be'):
            function(*args)
    if args[0] == 1.0:
        for function in (sampled_loop.largest_monotone_gain, sampled_loop.largest_stable_gain):
            with pytest.raises(ValueError, match='must be'):
                function(*args[1:])


def test_loop_behaviour_of_an_overflowing_gain_is_unstable():
    """A k T beyond the float range is unstable; the roots refuse it."""
    assert sampled_loop.loop_behaviour(1e308, 10.0, 5.0) == 'unstable'
    assert sampled_loop.loop_behaviour(1e300, 1.0, 0.5) == 'unstable'
    with pytest.raises(ValueError, match='overflows'):
        sampled_loop.sampled_loop_roots(1e308, 10.0, 5.0)


def _simulated_errors(k, control_rate, pose_interval, phase, duration, start=1e-3):
    """
    Return the error angle about z at every control step, until it exceeds 1 rad.

    The node's timing: poses of the plant every pose_interval, control steps every
    1 / control_rate from phase on (at every pose when control_rate is 0), each using the
    latest pose and holding its command to the next step. The rotation is about z only,
    so the plant angle integrates the held command exactly.
    """
    config = control_law.ControlSettings(gains=(k, k, k))
    poses = [(m * pose_interval, 0) for m in range(int(duration / pose_interval) + 1)]
    if control_rate > 0.0:
        steps = [(phase + j / control_rate, 1) for j in range(int(duration * control_rate))]
    else:
        steps = [(t, 1) for t, _ in poses]
    angle, w, t, measured, errors = start, 0.0, 0.0, None, []
    for time, kind in sorted(poses + steps):
        angle -= w * (time - t)
        t = time
        if kind == 0:
            measured = angle
        elif measured is not None:
            # R_d = I and R = Rz(-measured): eps = (0, 0, measured).
            q = (0.0, 0.0, -math.sin(0.5 * measured), math.cos(0.5 * measured))
            w = control_law.control_step(config, q, IDENTITY_QUATERNION).angular_velocity[2]
            errors.append(angle)
            if abs(angle) > 1.0:
                break
    return np.array(errors)


def test_stability_hint_review_case_slow_pose_is_unstable_and_blames_the_pose_rate():
    """Control 1 kHz, pose 50 Hz, k = 120: k T_eff = 2.4 > 2 + 2 k tau; the loop diverges."""
    config = control_law.ControlSettings(gains=(120.0, 120.0, 120.0))
    hint = sampled_loop.stability_hint(config, 1000.0, 1.0 / 50.0)
    assert 'unstable' in hint
    assert 'T_eff = 20 ms (the pose interval)' in hint and 'tau 0 to 1 ms' in hint
    assert 'stable below 100' in hint
    assert 'the pose rate limits it' in hint and 'raise control_rate' not in hint
    for phase in (1e-4, 5e-4, 9e-4):
        errors = _simulated_errors(120.0, 1000.0, 1.0 / 50.0, phase, duration=5.0)
        assert abs(errors[-1]) > 1.0, phase
    # The pose rate limits it: no control rate makes the hint go away.
    for rate in (50.0, 200.0, 1e3, 1e4, 1e6):
        assert 'raise control_rate' not in sampled_loop.stability_hint(config, rate, 0.02)


def test_stability_hint_review_case_fast_pose_is_oscillatory():
    """Control 100 Hz, pose 200 Hz, k = 190: k tau < 1, k T < 2: it converges with overshoot."""
    config = control_law.ControlSettings(gains=(190.0, 190.0, 190.0))
    hint = sampled_loop.stability_hint(config, 100.0, 1.0 / 200.0)
    assert 'oscillatory' in hint and 'unstable' not in hint
    assert 'T_eff = 10 ms (the control period)' in hint and 'tau 0 to 5 ms' in hint
    assert 'stable below 200' in hint
    for phase in (5e-4, 2.5e-3, 4.5e-3):
        errors = _simulated_errors(190.0, 100.0, 1.0 / 200.0, phase, duration=5.0)
        assert errors.min() < 0.0, phase
        assert np.abs(errors[-50:]).max() < 1e-3 * errors[0], phase


def test_stability_hint_review_case_event_driven_is_unstable():
    """Event-driven at 200 Hz, k = 450: tau = 0 and k T = 2.25 > 2; the loop diverges."""
    config = control_law.ControlSettings(gains=(450.0, 450.0, 450.0))
    hint = sampled_loop.stability_hint(config, 0.0, 1.0 / 200.0)
    assert 'unstable' in hint and 'event-driven' in hint and 'tau = 0' in hint
    assert 'raise control_rate' not in hint
    errors = _simulated_errors(450.0, 0.0, 1.0 / 200.0, 0.0, duration=5.0)
    assert abs(errors[-1]) > 1.0
    monotone = control_law.ControlSettings(gains=(200.0, 200.0, 200.0))
    assert sampled_loop.stability_hint(monotone, 0.0, 1.0 / 200.0) is None


def test_stability_hint_takes_the_worse_end_of_the_pose_age():
    """Control 250 Hz, pose 50 Hz, k = 150: stable for tau = 4 ms, unstable near tau = 0."""
    period, control_period = 0.02, 0.004
    assert sampled_loop.loop_behaviour(150.0, period, control_period) == 'oscillatory'
    assert sampled_loop.loop_behaviour(150.0, period, 0.0) == 'unstable'
    config = control_law.ControlSettings(gains=(150.0, 150.0, 150.0))
    assert 'unstable' in sampled_loop.stability_hint(config, 250.0, period)
    assert abs(_simulated_errors(150.0, 250.0, period, 2e-4, duration=5.0)[-1]) > 1.0
    errors = _simulated_errors(150.0, 250.0, period, 3.8e-3, duration=5.0)
    assert np.abs(errors[-10:]).max() < 1e-3 * errors[0]


def test_stability_hint_without_pose_interval_assumes_one_period_of_delay():
    """With two arguments: None to lambda_max T = 1/4, oscillatory to 1, marginal, unstable."""
    config = control_law.ControlSettings(gains=COUPLED_GAINS)
    lambda_max = config.lambda_max
    assert sampled_loop.stability_hint(config, 20.0) is None
    assert sampled_loop.stability_hint(config, 4.0 * lambda_max) is None
    for rate in (4.0 * lambda_max * (1.0 - 1e-4), 10.0, 2.0 * lambda_max,
                 lambda_max * (1.0 + 1e-4)):
        hint = sampled_loop.stability_hint(config, rate)
        assert 'oscillatory' in hint and 'unstable' not in hint, rate
        assert f'raise control_rate to {4.0 * lambda_max:.3g} Hz' in hint
        assert 'tau = T_eff (pose interval not measured)' in hint
    assert 'marginal' in sampled_loop.stability_hint(config, lambda_max)
    for rate in (lambda_max * (1.0 - 1e-4), 2.5, 0.1):
        assert 'unstable' in sampled_loop.stability_hint(config, rate), rate


def test_stability_hint_uses_largest_eigenvalue():
    """At rate 10 the coupled K (lambda_max 3, largest diagonal 2) is flagged."""
    config = control_law.ControlSettings(gains=COUPLED_GAINS)
    assert 'oscillatory' in sampled_loop.stability_hint(config, 10.0)
    assert 'lambda_max(K) = 3 1/s' in sampled_loop.stability_hint(config, 10.0)
    diagonal = control_law.ControlSettings(gains=(2.0, 2.0, 1.0))
    assert sampled_loop.stability_hint(diagonal, 10.0) is None


@pytest.mark.parametrize('k, pose_interval', [(30.0, 0.02), (190.0, 0.005), (40.0, 0.001)])
def test_stability_hint_control_rate_it_names_makes_the_loop_monotone(k, pose_interval):
    """The control_rate the hint names removes the hint; 1 % below it does not."""
    config = control_law.ControlSettings(gains=(k, k, k))
    hint = sampled_loop.stability_hint(config, 10.0, pose_interval)
    needed = (1.0 / math.sqrt(k) - math.sqrt(pose_interval)) ** -2
    assert f'raise control_rate to {needed:.3g} Hz' in hint
    assert sampled_loop.stability_hint(config, needed * (1.0 + 1e-9), pose_interval) is None
    assert sampled_loop.stability_hint(config, needed * 0.99, pose_interval) is not None


def test_stability_hint_none_without_rate_or_pose_interval():
    """control_rate 0 (one step per pose message) and no pose_interval gives no hint."""
    config = control_law.ControlSettings(gains=(1e6, 1e6, 1e6))
    assert sampled_loop.stability_hint(config, 0.0) is None


@pytest.mark.parametrize('pose_interval', [0.0, -0.01, math.nan, math.inf])
def test_stability_hint_rejects_invalid_pose_interval(pose_interval):
    """A pose_interval that is not finite and > 0 raises ValueError."""
    config = control_law.ControlSettings()
    with pytest.raises(ValueError, match='pose_interval must be finite and > 0'):
        sampled_loop.stability_hint(config, 100.0, pose_interval)


# --- Non-finite commands --------------------------------------------------------------------

@pytest.mark.parametrize('w_d, kwargs', [
    ((math.inf, 0.0, 0.0), {}),
    ((0.0, math.nan, 0.0), {}),
    ((1.7e308, 1.7e308, 0.0), {}),
    ((1.7e308, 0.0, 0.0), {'gains': (1e308, 1.0, 1.0)}),
    ((0.0, 0.0, -math.inf), {'max_angular_velocity': 1.0}),
    ((math.nan, 0.0, 0.0), {'desired_twist_frame': 'body'}),
])
def test_control_step_rejects_non_finite_command(w_d, kwargs):
    """A command that is not finite, or whose norm overflows, raises ValueError."""
    config = control_law.ControlSettings(**kwargs)
    q_d = _quaternion(Rotation.from_rotvec([0.6, 0.0, 0.0]))
    with pytest.raises(ValueError, match='command is not finite'):
        control_law.control_step(config, IDENTITY_QUATERNION, q_d, w_d)


def _exact_command(config, q, q_d, w_d):
    """
    Return (R^T or I) (R_d or I) w_d for a huge w_d, by numpy on w_d / 1e307.

    The feedback, at most pi lambda_max(K), is below the rounding of such a command.
    """
    w = np.asarray(w_d, dtype=float) / 1e307
    if config.desired_twist_frame == 'body':
        w = _matrix(q_d) @ w
    if config.command_frame == 'body':
        w = _matrix(q).T @ w
    return w * 1e307


# The rotations to and from the body frame form v + w t + u x t with t = 2 u x v for a unit
# (u, w): |w t_i| <= |v| and |u_j t_k| <= 2 |v|, so no partial sum exceeds 4 |v|, and a
# command up to a quarter of the largest float, 4.5e307, cannot overflow on the way.
SAFE_HUGE_NORM = 2.5e307


@pytest.mark.parametrize('command_frame, desired_twist_frame', FRAME_COMBINATIONS)
def test_command_of_norm_2_5e307_is_given_exactly_in_every_frame(
        command_frame, desired_twist_frame):
    """A finite w_d of norm 2.5e307 gives its rotated command to 1e-14, in every frame."""
    config = control_law.ControlSettings(
        command_frame=command_frame, desired_twist_frame=desired_twist_frame)
    rng = np.random.default_rng(5)
    for q, q_d in _random_pose_pairs(seed=90, count=20):
        w_d = tuple(SAFE_HUGE_NORM * _unit(rng.standard_normal(3)))
        command = control_law.control_step(config, q, q_d, w_d)
        _assert_close(command.angular_velocity, _exact_command(config, q, q_d, w_d),
                      1e-14 * SAFE_HUGE_NORM)
        assert not command.saturated


# Norms of 1.41e308 and 1.70e308: finite, but above a quarter of the largest float.
NEAR_LIMIT_FEED_FORWARDS = [(1e308, 0.0, 1e308), (1e308, 1e308, 0.0), (0.0, 1.2e308, -1.2e308)]
QUARTER_TURN_Y = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))
ROTATED_FRAME_COMBINATIONS = [f for f in FRAME_COMBINATIONS if f != ('world', 'world')]


@pytest.mark.parametrize('w_d', NEAR_LIMIT_FEED_FORWARDS)
def test_world_frame_command_of_norm_up_to_1_7e308_is_w_d_itself(w_d):
    """In the world frame with no error, a w_d of finite norm up to 1.7e308 is the command."""
    config = control_law.ControlSettings()
    command = control_law.control_step(config, QUARTER_TURN_Y, QUARTER_TURN_Y, w_d)
    assert command.angular_velocity == w_d


@pytest.mark.parametrize('command_frame, desired_twist_frame', ROTATED_FRAME_COMBINATIONS)
def test_rotated_command_of_finite_norm_up_to_1_7e308_is_given(
        command_frame, desired_twist_frame):
    """A w_d of finite norm up to 1.7e308 gives its rotated command, though near overflow."""
    config = control_law.ControlSettings(
        command_frame=command_frame, desired_twist_frame=desired_twist_frame)
    q_d = _quaternion(Rotation.from_rotvec([0.0, 0.0, 0.6]) * Rotation.from_quat(QUARTER_TURN_Y))
    for w_d in NEAR_LIMIT_FEED_FORWARDS:
        command = control_law.control_step(config, QUARTER_TURN_Y, q_d, w_d)
        _assert_close(command.angular_velocity, _exact_command(config, QUARTER_TURN_Y, q_d, w_d),
                      1e-14 * math.hypot(*w_d))


@pytest.mark.parametrize('command_frame, desired_twist_frame', FRAME_COMBINATIONS)
@pytest.mark.parametrize('w_d', [
    (1.3e308, 1.3e308, 0.0), (1.1e308, -1.1e308, 1.1e308), (0.0, 1.5e308, 1e308)])
def test_command_whose_norm_overflows_is_refused_in_every_frame(
        command_frame, desired_twist_frame, w_d):
    """Finite components of norm above the largest float (1.8e308) raise 'not finite'."""
    assert math.hypot(*w_d) == math.inf
    config = control_law.ControlSettings(
        command_frame=command_frame, desired_twist_frame=desired_twist_frame)
    with pytest.raises(ValueError, match='command is not finite'):
        control_law.control_step(config, QUARTER_TURN_Y, QUARTER_TURN_Y, w_d)


# --- Properties -----------------------------------------------------------------------------

def _normalised(values):
    """Return a 4-tuple scaled to unit norm."""
    norm = math.hypot(*values)
    return tuple(v / norm for v in values)


def _spd_from_entries(entries):
    """Return the row-major 9-tuple of A A^T + 0.1 I for the 9 entries of A."""
    a = np.array(entries).reshape(3, 3)
    k = a @ a.T + 0.1 * np.eye(3)
    return tuple((0.5 * (k + k.T)).ravel().tolist())


unit_quaternions = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
    lambda q: math.hypot(*q) > 0.1).map(_normalised)
feed_forwards = st.tuples(*[st.floats(-10.0, 10.0)] * 3)
previous_axes = st.one_of(st.none(), st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(
    lambda a: math.hypot(*a) > 0.1).map(lambda a: tuple(_unit(a).tolist())))
gain_values = st.one_of(
    st.tuples(*[st.floats(0.01, 100.0)] * 3),
    st.lists(st.floats(-5.0, 5.0), min_size=9, max_size=9).map(_spd_from_entries))
frames = st.sampled_from(control_law.FRAMES)


def _control_settings(max_angular_velocity):
    """Return a strategy of valid ControlSettings with the given limit strategy."""
    return st.builds(
        control_law.ControlSettings, gains=gain_values,
        max_angular_velocity=max_angular_velocity, error_deadband=st.floats(0.0, 1.0),
        pi_hysteresis=st.floats(0.0, control_law.MAX_PI_HYSTERESIS),
        command_frame=frames, desired_twist_frame=frames)


@settings(deadline=None, max_examples=200)
@given(config=_control_settings(st.floats(0.0, 50.0)), q=unit_quaternions,
       q_d=unit_quaternions, w_d=feed_forwards, axis=previous_axes)
def test_command_is_finite_for_valid_inputs(config, q, q_d, w_d, axis):
    """Every output of control_step is finite for valid settings and bounded inputs."""
    command = control_law.control_step(config, q, q_d, w_d, axis=axis)
    assert all(map(math.isfinite, command.angular_velocity))
    assert all(map(math.isfinite, command.error))
    assert math.isfinite(command.error_angle)
    assert command.error_angle == pytest.approx(math.hypot(*command.error), abs=1e-12)
    assert command.error_angle <= 2.0 * math.pi
    if axis is None:
        assert command.error_angle <= math.pi
    if command.axis is not None:
        assert all(map(math.isfinite, command.axis))
        assert math.hypot(*command.axis) == pytest.approx(1.0, abs=1e-12)


@settings(deadline=None, max_examples=200)
@given(config=_control_settings(st.floats(1e-3, 50.0)), q=unit_quaternions,
       q_d=unit_quaternions, w_d=feed_forwards, axis=previous_axes)
def test_saturated_command_norm_is_bounded(config, q, q_d, w_d, axis):
    """With saturation on, |w| <= max_angular_velocity (1 + 1e-12) in either frame."""
    command = control_law.control_step(config, q, q_d, w_d, axis=axis)
    norm = math.hypot(*command.angular_velocity)
    assert norm <= config.max_angular_velocity * (1.0 + 1e-12)
    if not command.saturated:
        unlimited = dataclasses.replace(config, max_angular_velocity=0.0)
        assert command == control_law.control_step(unlimited, q, q_d, w_d, axis=axis)
