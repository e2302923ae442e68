"""The control law w = w_d + K eps (control_law.control_step) on single steps, vs scipy."""

import dataclasses
import math
import sys

from helpers import assert_close as _assert_close, IDENTITY, unit_quaternions
from hypothesis import example, given, settings
from hypothesis import strategies as st
import numpy as np
from orientation_controller import control_law, so3
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

COUPLED_GAINS = (2.0, 0.5, 0.0, 0.5, 1.5, 0.3, 0.0, 0.3, 1.0)
FRAME_COMBINATIONS = [(c, d) for c in control_law.FRAMES for d in control_law.FRAMES]
SMALLEST_NORMAL = sys.float_info.min


def _unit(vector):
    return np.divide(vector, np.linalg.norm(vector))


def _quaternion(rotation):
    return tuple(rotation.as_quat().tolist())


def _oracle_error(q_desired, q_actual):
    return (Rotation.from_quat(q_desired) * Rotation.from_quat(q_actual).inv()).as_rotvec()


def _random_spd(rng, lambda_max=4.0):
    """Return a random symmetric positive definite matrix with the given largest eigenvalue."""
    Q = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
    eigenvalues = np.sort(rng.uniform(0.1, 1.0, 3)) * lambda_max
    eigenvalues[-1] = lambda_max
    return Q @ np.diag(eigenvalues) @ Q.T


def _random_pose_pairs(seed, count):
    rotations = Rotation.random(2 * count, random_state=seed)
    return [(_quaternion(a), _quaternion(b)) for a, b in zip(rotations[::2], rotations[1::2])]


def _pose_with_error(q_desired, error_rotation_vector):
    """Return q with R_d R^T = exp(error): R = exp(-error) R_d."""
    return _quaternion(Rotation.from_rotvec(-np.asarray(error_rotation_vector))
                       * Rotation.from_quat(q_desired))


LENGTH = r'3 \(diagonal\) or 9 \(row-major\) entries, got '
NOT_NUMBERS = 'must be a list of 3 or 9 numbers'
INVALID_SETTINGS = [('gains', values, message) for values, message in [
    ([1.0, 2.0], LENGTH + '2'), ([], LENGTH + '0'), (None, NOT_NUMBERS), ('1 2 3', 'not a string'),
    (['a', 'b', 'c'], NOT_NUMBERS), ([1.0, math.nan, 1.0], 'gains must be finite'),
    ([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -math.inf], 'gains must be finite'),
    ([1.0, 0.0, 1.0], 'diagonal gains must be positive'),
    ([1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], 'gain matrix is not symmetric'),
    ([1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0], 'gain matrix is not positive definite')]] + [
    *[(name, value, f'{name} must be finite and >= 0') for name, value in (
        ('max_angular_velocity', -1.0), ('max_angular_velocity', math.inf),
        ('error_deadband', math.nan), ('pi_hysteresis', -0.01))],
    ('pi_hysteresis', 0.16, 'pi_hysteresis must be <= 0.15'),
    ('error_deadband', math.pi - 0.15, 'error_deadband must be below pi - 3 pi_hysteresis'),
    ('command_frame', 'map', 'command_frame must be one of'),
    ('desired_twist_frame', 'World', 'desired_twist_frame must be one of')]


@pytest.mark.parametrize('name, value, message', INVALID_SETTINGS)
def test_invalid_gains_scalars_and_frames_are_refused_with_the_reason(name, value, message):
    """K of a wrong length or type, not finite, positive, SPD; bad numbers, band, frames."""
    with pytest.raises(ValueError, match=message):
        control_law.ControlSettings(**{name: value})


def test_gains_become_a_symmetrised_row_major_matrix_and_the_widest_deadband_is_accepted():
    """3 numbers: a diagonal; 9: K, 1e-12 asymmetry averaged; deadband up to pi - 3 h; frozen."""
    assert control_law.gain_matrix_from_values([1, 2, 3]) == (1, 0, 0, 0, 2, 0, 0, 0, 3)
    almost = list(COUPLED_GAINS)
    almost[1] += 1e-12
    gains = control_law.ControlSettings(gains=almost).gains
    assert gains[1] == gains[3] == pytest.approx(0.5 + 5e-13, abs=1e-16)
    for hysteresis in (0.0, control_law.MAX_PI_HYSTERESIS):
        widest = math.nextafter(math.pi - 3.0 * hysteresis, 0.0)
        settings_ = control_law.ControlSettings(error_deadband=widest, pi_hysteresis=hysteresis)
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings_.error_deadband = 0.0


def test_error_and_command_match_scipy_on_random_inputs():
    """The error is vee(log(R_d R^T)) and w = w_d + K eps, for any K, w_d and quaternion sign."""
    rng = np.random.default_rng(0)
    for q, q_d in _random_pose_pairs(seed=1, count=300):
        settings_ = control_law.ControlSettings(gains=tuple(_random_spd(rng).ravel()))
        w_d, K = rng.standard_normal(3), np.reshape(settings_.gains, (3, 3))
        expected_error = _oracle_error(q_d, q)
        if np.linalg.norm(expected_error) > math.pi - settings_.pi_hysteresis:
            continue
        _assert_close(control_law.error_vector_from_quaternions(q_d, q), expected_error, 1e-14)
        command = control_law.control_step(settings_, q, q_d, tuple(w_d))
        _assert_close(command.error, expected_error, 1e-14)
        assert command.error_angle == pytest.approx(np.linalg.norm(expected_error), abs=1e-14)
        _assert_close(command.angular_velocity, w_d + K @ expected_error, 1e-13)
        assert not command.saturated and command.axis is None
        flipped = control_law.control_step(settings_, tuple(-np.array(q)), tuple(-np.array(q_d)),
                                           tuple(w_d))
        _assert_close(flipped.angular_velocity, command.angular_velocity, 1e-14)


@pytest.mark.parametrize('command_frame, desired_twist_frame', FRAME_COMBINATIONS)
def test_frames_rotate_the_feed_forward_by_r_d_and_the_command_by_r_transpose(
        command_frame, desired_twist_frame):
    """A body-frame w_d is R_d w_d, a body-frame command R^T (w_d + K eps), w_d up to 1e308."""
    settings_ = control_law.ControlSettings(
        gains=COUPLED_GAINS, command_frame=command_frame,
        desired_twist_frame=desired_twist_frame)

    def expected(q, q_d, w_d, feedback):
        if desired_twist_frame == 'body':
            w_d = Rotation.from_quat(q_d).apply(w_d)
        w = w_d + feedback
        return Rotation.from_quat(q).inv().apply(w) if command_frame == 'body' else w
    rng = np.random.default_rng(2)
    for q, q_d in _random_pose_pairs(seed=3, count=50):
        w_d = rng.standard_normal(3)
        command = control_law.control_step(settings_, q, q_d, tuple(w_d))
        feedback = np.reshape(COUPLED_GAINS, (3, 3)) @ command.error
        _assert_close(command.angular_velocity, expected(q, q_d, w_d, feedback), 1e-13)
    q = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))
    q_d = _quaternion(Rotation.from_rotvec([0.0, 0.0, 0.6]) * Rotation.from_quat(q))
    w_d = np.array([1e308, 0.0, 1e308])
    command = control_law.control_step(settings_, q, q_d, tuple(w_d))
    # K eps, of order 1, is below the rounding of the 1e308 command.
    _assert_close(np.divide(command.angular_velocity, 1e307),
                  expected(q, q_d, w_d / 1e307, 0.0), 1e-14 * 14.2)


def _oracle_saturated(K, c, limit):
    """Return (w, mu): (I + mu K) w = c with |w| = limit, mu from scipy's brentq in log mu."""
    eigenvalues, Q = np.linalg.eigh(K)
    c_eigen = Q.T @ c
    log_mu = brentq(lambda x: np.linalg.norm(c_eigen / (1.0 + np.exp(x) * eigenvalues)) - limit,
                    -60.0, 60.0, xtol=1e-14)
    return Q @ (c_eigen / (1.0 + np.exp(log_mu) * eigenvalues)), np.exp(log_mu)


def test_saturation_is_c_projected_onto_the_limit_in_the_k_inverse_metric():
    """
    Above the limit, w solves (I + mu K) w = c = w_d + K eps, mu > 0, |w| = L (the oracle).

    dV/dt < 0 if |w_d| < L, within |L eps / |eps| - w_d|^2_K^-1 / 2 of the best.
    """
    rng = np.random.default_rng(6)
    checked = 0
    for q, q_d in _random_pose_pairs(seed=7, count=200):
        limit = rng.uniform(0.1, 2.0)
        w_d = rng.uniform(0.0, 2.0) * limit * _unit(rng.standard_normal(3))
        settings_ = control_law.ControlSettings(gains=tuple(_random_spd(rng).ravel()),
                                                max_angular_velocity=limit)
        K, eps = np.reshape(settings_.gains, (3, 3)), _oracle_error(q_d, q)
        c = w_d + K @ eps
        if np.linalg.norm(c) <= limit * (1.0 + 1e-9):
            continue
        command = control_law.control_step(settings_, q, q_d, tuple(w_d))
        w = np.array(command.angular_velocity)
        expected, mu = _oracle_saturated(K, c, limit)
        assert command.saturated and mu > 0.0
        _assert_close(w, expected, 1e-12 * limit)
        decrease, gap = np.dot(eps, w - w_d), limit * _unit(eps) - w_d
        largest = limit * np.linalg.norm(eps) - np.dot(eps, w_d)
        assert decrease >= largest - 0.5 * gap @ np.linalg.solve(K, gap) - 1e-12
        assert decrease > 0.0 or np.linalg.norm(w_d) >= limit
        checked += 1
    assert checked > 150


def test_saturation_with_a_scalar_gain_scales_c_to_the_limit_whatever_w_d():
    """K = k I: w = c L / |c| (world frame), flagged; below the limit or with none, w = c."""
    rng = np.random.default_rng(4)
    for q, q_d in _random_pose_pairs(seed=5, count=50):
        gains = (10.0 ** rng.uniform(-1.0, 3.0),) * 3
        w_d = tuple(rng.uniform(0.0, 2.0) * _unit(rng.standard_normal(3)))
        free = control_law.control_step(control_law.ControlSettings(gains=gains), q, q_d, w_d)
        assert not free.saturated
        _assert_close(free.angular_velocity, np.add(w_d, np.multiply(gains[0], free.error)),
                      1e-14 * gains[0])
        limit = 0.5 * math.hypot(*free.angular_velocity)
        below = control_law.control_step(control_law.ControlSettings(
            gains=gains, max_angular_velocity=4.0 * limit), q, q_d, w_d)
        assert not below.saturated and below.angular_velocity == free.angular_velocity
        for command_frame in control_law.FRAMES:
            command = control_law.control_step(control_law.ControlSettings(
                gains=gains, max_angular_velocity=limit, command_frame=command_frame), q, q_d, w_d)
            assert command.saturated
            assert math.hypot(*command.angular_velocity) == pytest.approx(limit, rel=1e-14)
            expected = np.multiply(free.angular_velocity, 0.5)
            if command_frame == 'body':
                expected = Rotation.from_quat(q).inv().apply(expected)
            _assert_close(command.angular_velocity, expected, 1e-14 * limit)
            assert command.error == free.error


@pytest.mark.parametrize('w_d, eps, decrease', [
    ((0.999999, 0.0, 0.0), (-1.0, 0.0, 0.0), 1.999999), ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 2.0),
    ((1.05, 0.0, 0.0), (0.1, 1.0, 0.0), 0.847958)])
def test_saturation_neither_jumps_nor_drops_the_feedback_as_w_d_reaches_the_limit(
        w_d, eps, decrease):
    """K = 3 I, L = 1: w = c / |c| on both sides of |w_d| = L; at 1.05, dV/dt = -0.848, not +."""
    settings_ = control_law.ControlSettings(gains=(3.0, 3.0, 3.0), max_angular_velocity=1.0)
    q_d = so3.quaternion_from_rotation_vector(*eps)
    w = control_law.control_step(settings_, IDENTITY, q_d, w_d).angular_velocity
    c = np.add(w_d, np.multiply(3.0, eps))
    _assert_close(w, c / np.linalg.norm(c), 1e-15)
    assert np.dot(eps, np.subtract(w, w_d)) == pytest.approx(decrease, abs=1e-6)


@pytest.mark.parametrize('seed', [10, 11])
def test_saturation_is_lipschitz_in_c_across_the_limit_and_as_w_d_reaches_it(seed):
    """Inputs straddling |c| = L or |w_d| = L: |dw| <= sqrt(cond K) |dc| (1-Lipschitz in K^-1)."""
    rng = np.random.default_rng(seed)
    K = _random_spd(rng, lambda_max=2.0)
    lipschitz = math.sqrt(np.linalg.cond(K))
    # Every eps = K^-1 (c - w_d) is then within 0.4 rad, well away from the pi band.
    limit = 0.2 * np.linalg.eigvalsh(K)[0]
    settings_ = control_law.ControlSettings(gains=tuple(K.ravel()), max_angular_velocity=limit)
    straddles = np.zeros(2)
    for _ in range(300):
        w_d0 = limit * _unit(rng.standard_normal(3))
        eps0 = np.linalg.solve(K, limit * _unit(rng.standard_normal(3)) - w_d0)
        c, w, sides = [], [], []
        for _ in range(2):
            w_d = w_d0 + 1e-3 * limit * rng.standard_normal(3)
            q_d = so3.quaternion_from_rotation_vector(*(eps0 + 1e-3 * rng.standard_normal(3)))
            command = control_law.control_step(settings_, IDENTITY, q_d, tuple(w_d))
            c.append(w_d + K @ command.error)
            w.append(command.angular_velocity)
            sides.append([np.linalg.norm(c[-1]) > limit, np.linalg.norm(w_d) > limit])
        straddles += np.not_equal(*sides)
        assert (np.linalg.norm(np.subtract(*w))
                <= lipschitz * np.linalg.norm(np.subtract(*c)) * (1.0 + 1e-9) + 1e-15 * limit)
    assert straddles.min() > 50


@settings(deadline=None, max_examples=100, derandomize=True)
@example(gains=1e67, limit=4e-246, angle=3.0, shape=(1.0, 1.0, 1.0))
@given(st.floats(1e100, 1e300), st.floats(SMALLEST_NORMAL, 1e-10), st.floats(0.1, math.pi),
       st.sampled_from([(1.0, 1.0, 1.0), COUPLED_GAINS, (1.0, 1e-140, 1e-70)]))
def test_saturation_of_a_command_far_above_the_limit_keeps_the_limit(gains, limit, angle, shape):
    """A command 1e308 times the limit or more, for any K, is brought to the limit, to 1e-12."""
    settings_ = control_law.ControlSettings(gains=np.multiply(gains, shape),
                                            max_angular_velocity=limit)
    q_desired = so3.quaternion_from_rotation_vector(0.0, 0.6 * angle, 0.8 * angle)
    command = control_law.control_step(settings_, IDENTITY, q_desired)
    assert command.saturated
    assert math.hypot(*command.angular_velocity) == pytest.approx(limit, rel=1e-12)


def test_deadband_drops_the_feedback_below_it_and_keeps_it_at_and_above():
    """Below error_deadband only w_d goes out; at it and above, w_d + K eps."""
    w_d = (0.1, 0.2, 0.3)
    q_d = so3.quaternion_from_rotation_vector(0.1, 0.0, 0.0)
    angle = math.hypot(*control_law.error_vector_from_quaternions(q_d, IDENTITY))
    for deadband, feedback in ((math.nextafter(angle, 1.0), False), (angle, True), (0.05, True)):
        settings_ = control_law.ControlSettings(gains=(2.0, 2.0, 2.0), error_deadband=deadband)
        command = control_law.control_step(settings_, IDENTITY, q_d, w_d)
        expected = np.add(w_d, (2.0 * angle, 0.0, 0.0)) if feedback else w_d
        _assert_close(command.angular_velocity, expected, 1e-15)
        assert command.error_angle == angle


def _noisy_flipping_errors(seed, count, hysteresis=0.05):
    """Return (a, errors): errors within the band about a noisy a, of alternating sign."""
    rng = np.random.default_rng(seed)
    axis = _unit(rng.standard_normal(3))
    errors = [(-1.0) ** n * (math.pi - rng.uniform(1e-4, 0.5 * hysteresis))
              * _unit(axis + 1e-3 * rng.uniform(-1.0, 1.0, 3)) for n in range(count)]
    return axis, errors


def _run(settings_, q_d, errors):
    """Return the commands of poses with the given errors, passing each step's axis on."""
    commands, axis = [], None
    for error in errors:
        commands.append(control_law.control_step(
            settings_, _pose_with_error(q_d, error), q_d, axis=axis))
        axis = commands[-1].axis
    return commands


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_hysteresis_holds_the_side_under_axis_noise_the_long_way_round(seed):
    """Axis noise near pi never reverses the command; a held error is R_d R^T the long way."""
    settings_ = control_law.ControlSettings(gains=COUPLED_GAINS, pi_hysteresis=0.05)
    q_d = _quaternion(Rotation.random(random_state=seed))
    axis, errors = _noisy_flipping_errors(seed, count=30)
    commands = _run(settings_, q_d, errors)
    assert (np.array([c.angular_velocity for c in commands]) @ axis).min() > 0.0
    for error, command in zip(errors, commands):
        assert np.dot(command.axis, axis) > 0.99
        alpha = np.linalg.norm(error)
        held = np.dot(error, axis) < 0.0
        assert command.error_angle == pytest.approx(
            2.0 * math.pi - alpha if held else alpha, abs=1e-12)
        same = Rotation.from_rotvec(command.error) * Rotation.from_rotvec(error).inv()
        assert same.magnitude() < 1e-9


def test_without_hysteresis_or_without_a_previous_axis_the_command_follows_the_log_map():
    """pi_hysteresis = 0, or axis=None on every step, reverse the command with the axis."""
    q_d = _quaternion(Rotation.random(random_state=8))
    _, errors = _noisy_flipping_errors(8, count=20)
    off = _run(control_law.ControlSettings(gains=COUPLED_GAINS, pi_hysteresis=0.0), q_d, errors)
    on = control_law.ControlSettings(gains=COUPLED_GAINS)
    forgetful = [control_law.control_step(on, _pose_with_error(q_d, e), q_d) for e in errors]
    for commands in (off, forgetful):
        w = np.array([c.angular_velocity for c in commands])
        assert np.einsum('ij,ij->i', w[1:], w[:-1]).max() < 0.0
        for error, command in zip(errors, commands):
            _assert_close(command.error, error, 1e-9)
    assert all(c.axis is None for c in off)


@pytest.mark.parametrize('theta, passed, along, side', [
    (math.pi - 0.06, None, math.pi - 0.06, None), (math.pi - 0.04, None, math.pi - 0.04, 1.0),
    (math.pi + 0.04, None, -(math.pi - 0.04), -1.0), (math.pi - 0.14, 1.0, math.pi - 0.14, 1.0),
    (math.pi + 0.14, 1.0, math.pi + 0.14, 1.0), (math.pi - 0.16, 1.0, math.pi - 0.16, None),
    (math.pi + 0.16, 1.0, -(math.pi - 0.16), None)])
def test_the_pi_band_takes_a_side_above_pi_minus_h_and_keeps_it_down_to_pi_minus_3h(
        theta, passed, along, side):
    """A side is taken above pi - h (h = 0.05) and kept down to pi - 3 h, the long way round."""
    settings_ = control_law.ControlSettings(gains=(1.0, 2.0, 3.0), pi_hysteresis=0.05)
    q_d = _quaternion(Rotation.random(random_state=9))
    a = _unit([0.4, 0.7, -0.6])
    axis = None if passed is None else tuple(passed * a)
    command = control_law.control_step(settings_, _pose_with_error(q_d, theta * a), q_d, axis=axis)
    _assert_close(command.error, along * a, 1e-9)
    _assert_close(command.angular_velocity, np.diag([1.0, 2.0, 3.0]) @ (along * a), 1e-8)
    assert (command.axis is None) == (side is None)
    if side is not None:
        _assert_close(command.axis, side * a, 1e-9)


@pytest.mark.parametrize('w_d, kwargs', [
    ((math.inf, 0.0, 0.0), {}), ((0.0, math.nan, 0.0), {'max_angular_velocity': 1.0}),
    ((1.3e308, 1.3e308, 0.0), {}), ((1.3e308, 1.3e308, 0.0), {'command_frame': 'body'}),
    ((1.7e308, 0.0, 0.0), {'gains': (1e308, 1.0, 1.0)}),
    ((math.nan, 0.0, 0.0), {'desired_twist_frame': 'body'})])
def test_a_command_that_is_not_finite_is_refused(w_d, kwargs):
    """A non-finite w_d, or a command whose norm overflows, raises 'command is not finite'."""
    q_d = so3.quaternion_from_rotation_vector(0.6, 0.0, 0.0)
    with pytest.raises(ValueError, match='command is not finite'):
        control_law.control_step(control_law.ControlSettings(**kwargs), IDENTITY, q_d, w_d)


feed_forwards = st.tuples(*[st.floats(-10.0, 10.0)] * 3)


@st.composite
def control_settings(draw):
    """Return valid settings: coupled K, saturation on or off, any band, deadband, frames."""
    eigenvalues = draw(st.lists(st.floats(1e-3, 1e3), min_size=3, max_size=3))
    R = so3.matrix_from_quaternion(draw(unit_quaternions))
    K = R @ np.diag(eigenvalues) @ R.T
    hysteresis = draw(st.floats(0.0, control_law.MAX_PI_HYSTERESIS))
    return control_law.ControlSettings(
        gains=(0.5 * (K + K.T)).ravel().tolist(),
        max_angular_velocity=draw(st.one_of(st.just(0.0), st.floats(1e-3, 1e3))),
        error_deadband=draw(st.floats(0.0, math.pi - 3.0 * hysteresis - 1e-9)),
        pi_hysteresis=hysteresis,
        command_frame=draw(st.sampled_from(control_law.FRAMES)),
        desired_twist_frame=draw(st.sampled_from(control_law.FRAMES)))


@settings(deadline=None, max_examples=300, derandomize=True)
@given(control_settings(), unit_quaternions, unit_quaternions, feed_forwards,
       unit_quaternions, feed_forwards)
def test_two_steps_in_a_row_give_finite_bounded_commands(settings_, q, q_d, w_d, q_next, w_next):
    """Commands are finite, within the limit and |w_d| + lambda_max (pi + 3 pi_hysteresis)."""
    axis, held = None, math.pi + 3.0 * settings_.pi_hysteresis
    for actual, w in ((q, w_d), (q_next, w_next)):
        command = control_law.control_step(settings_, actual, q_d, w, axis)
        norm = math.hypot(*command.angular_velocity)
        assert all(map(math.isfinite, command.angular_velocity + command.error))
        assert command.error_angle <= held
        bound = math.hypot(*w) + settings_.lambda_max * held
        assert norm <= bound * (1.0 + 1e-9)
        if settings_.max_angular_velocity > 0.0:
            assert norm <= settings_.max_angular_velocity * (1.0 + 1e-12)
        if command.axis is not None:
            assert command.error_angle > 2.0 * math.pi - held - 1e-12
            _assert_close(command.axis, np.divide(command.error, command.error_angle), 1e-12)
        axis = command.axis
