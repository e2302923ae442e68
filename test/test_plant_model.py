"""The mock plant's body without ROS: each rate-loop imperfection against its exact model."""

import math

import numpy as np
from orientation_controller.plant_model import Body, integrate, RateLoop
import pytest
from scipy.spatial.transform import Rotation

MS = 1_000_000
EXACT = 1e-12
AXIS = np.array([0.48, -0.6, 0.64])  # a unit vector
START = Rotation.from_rotvec([0.3, -1.1, 0.5])
EVENTS_MS = (0, 1, 4, 5, 13, 30, 31, 60, 100, 170, 250)  # uneven, as ticks and commands are


def body(frame='body', **loop):
    return Body(tuple(START.as_quat()), 0, RateLoop(command_frame=frame, **loop))


def assert_turned(plant, angle, rate, frame):
    """Assert that the body has turned by angle from START about AXIS in frame, w is rate AXIS."""
    turn = Rotation.from_rotvec(AXIS * angle)
    expected = turn * START if frame == 'world' else START * turn
    assert (Rotation.from_quat(plant.q) * expected.inv()).magnitude() <= EXACT
    assert np.max(np.abs(np.subtract(plant.w, rate * AXIS))) <= EXACT


@pytest.mark.parametrize('frame', ['world', 'body'])
def test_integrate_is_the_exponential_composed_on_the_frame_side(frame):
    """World integration is exp(S(w dt)) R and body R exp(S(w dt)), as in scipy, to 1e-14."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        q = rng.standard_normal(4) * rng.uniform(0.5, 2.0)
        w = rng.standard_normal(3) * rng.choice([1e-6, 1e-2, 1.0, 3.0])
        dt = rng.uniform(0.0, 1.0)
        step, r = Rotation.from_rotvec(w * dt), Rotation.from_quat(q)
        expected = (step * r if frame == 'world' else r * step).as_quat()
        actual = np.asarray(integrate(tuple(q), tuple(w), dt, frame))
        assert min(np.linalg.norm(actual - expected),
                   np.linalg.norm(actual + expected)) <= 1e-14, (q, w, dt)
        assert abs(np.linalg.norm(actual) - 1.0) <= 1e-15


@pytest.mark.parametrize('frame', ['world', 'body'])
def test_rate_loop_lag_is_the_first_order_step_response(frame):
    """Lag tau: w = W (1 - exp(-t / tau)), angle W (t - tau (1 - exp(-t / tau))); then 0.5 W."""
    tau, speed = 0.04, 2.0
    plant = body(frame, rate_loop_lag=tau)
    plant.hold(tuple(speed * AXIS), 0)
    for t_ms in EVENTS_MS:
        t = t_ms * 1e-3
        if t_ms == 100:
            plant.hold(tuple(0.5 * speed * AXIS), t_ms * MS)
        plant.advance(t_ms * MS)
        t1 = min(t, 0.1)
        decay = math.exp(-t1 / tau)
        angle, rate = speed * (t1 - tau * (1.0 - decay)), speed * (1.0 - decay)
        if t > 0.1:  # from rate toward 0.5 speed
            late = math.exp(-(t - 0.1) / tau)
            gap = rate - 0.5 * speed
            angle += 0.5 * speed * (t - 0.1) + gap * tau * (1.0 - late)
            rate = 0.5 * speed + gap * late
        assert_turned(plant, angle, rate, frame)


@pytest.mark.parametrize('lag', [0.0, 0.05])
def test_max_angular_acceleration_ramps_w_and_then_the_lag_takes_over(lag):
    """From rest to 3 rad/s at 20 rad/s^2: w = 20 t; with lag, the gap of 1 rad/s then decays."""
    accel, speed = 20.0, 3.0
    plant = body(max_angular_acceleration=accel, rate_loop_lag=lag)
    plant.hold(tuple(speed * AXIS), 0)
    ramp = (speed - accel * lag) / accel
    for t_ms in EVENTS_MS:
        t = t_ms * 1e-3
        plant.advance(t_ms * MS)
        if t <= ramp:
            rate, angle = accel * t, 0.5 * accel * t * t
        elif lag == 0.0:
            rate, angle = speed, speed * t - 0.5 * speed * speed / accel
        else:
            gap, decay = accel * lag, math.exp(-(t - ramp) / lag)
            rate = speed - gap * decay
            angle = 0.5 * accel * ramp * ramp + speed * (t - ramp) - gap * lag * (1.0 - decay)
        assert_turned(plant, angle, rate, 'body')


@pytest.mark.parametrize('frame', ['world', 'body'])
def test_body_rate_bias_drifts_at_rest_and_adds_to_a_command_in_the_body_frame(frame):
    """At rest R0 exp(S(b t)); R' = S(w) R + R S(b) gives exp(S(w t)) R0 exp(S(b t)) (world)."""
    bias = np.array([0.02, -0.05, 0.03])
    plant = body(frame, body_rate_bias=tuple(bias))
    plant.advance(250 * MS)
    drift = START * Rotation.from_rotvec(bias * 0.25)
    assert (Rotation.from_quat(plant.q) * drift.inv()).magnitude() <= EXACT
    assert np.max(np.abs(np.subtract(plant.body_angular_velocity(), bias))) <= EXACT
    w = np.array([0.4, 0.1, -0.3])
    plant.hold(tuple(w), 250 * MS)
    for t_ms in EVENTS_MS[1:]:
        plant.advance((250 + t_ms) * MS)
    if frame == 'world':
        expected = Rotation.from_rotvec(w * 0.25) * drift * Rotation.from_rotvec(bias * 0.25)
    else:
        expected = drift * Rotation.from_rotvec((w + bias) * 0.25)
    assert (Rotation.from_quat(plant.q) * expected.inv()).magnitude() <= EXACT


def test_command_timeout_hands_the_rate_loop_a_zero_command():
    """After command_timeout the lagged w decays from its value at the expiry toward rest."""
    tau, speed = 0.05, 1.0
    plant = body(rate_loop_lag=tau, command_timeout=0.1)
    plant.hold(tuple(speed * AXIS), 0)
    plant.advance(300 * MS)
    at_expiry = speed * (1.0 - math.exp(-0.1 / tau))
    decay = math.exp(-0.2 / tau)
    angle = speed * (0.1 - tau * (1.0 - math.exp(-0.1 / tau))) + at_expiry * tau * (1 - decay)
    assert_turned(plant, angle, at_expiry * decay, 'body')
    assert plant.command == (0.0, 0.0, 0.0)


def test_a_live_change_keeps_w_and_turns_it_into_the_new_command_frame():
    """Lag switched on keeps the applied w; world to body re-expresses it as R^T w."""
    plant = body('world')
    plant.hold(tuple(AXIS), 0)
    plant.advance(10 * MS)
    plant.configure(RateLoop(command_frame='body', rate_loop_lag=0.1))
    expected = Rotation.from_quat(plant.q).inv().apply(AXIS)
    assert np.max(np.abs(np.subtract(plant.w, expected))) <= EXACT
    assert np.max(np.abs(np.subtract(plant.body_angular_velocity(), expected))) <= EXACT
