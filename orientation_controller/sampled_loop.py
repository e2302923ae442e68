"""
The sampled loop of the control law: its exact model, its roots and the stability hint.

With K = k I, a zero-order hold of period T and a pose tau old when it is used, the error
along a fixed axis follows y[n+1] = y[n] - k tau y[n-1] - k (T - tau) y[n] exactly
(doc/theory.md, The sampled loop). ``sampled_error_model`` runs that recursion, and the
roots and gain limits below come from it. On a robot the pose can be older than a period
and the rate loop lags: ``delayed_loop_matrix`` is the exact state-space model of that loop
(the delayed samples stacked, the lag's first order, the delay left by pose prediction),
judged by its eigenvalues. ``stability_hint`` applies it to a node's settings and
``LoopTiming``, returning a ``StabilityHint`` to branch on, never text to parse. Numpy is
used here, not per command: the hint runs once a second.
"""

import enum
import math
from typing import NamedTuple, Optional

import numpy as np


class LoopBehaviour(enum.Enum):
    """What the sampled loop does, from best to worst (doc/theory.md, The sampled loop)."""

    MONOTONE = 'monotone'
    OSCILLATORY = 'oscillatory'
    MARGINAL = 'marginal'
    UNSTABLE = 'unstable'

    @property
    def severity(self):
        """Return 0 for MONOTONE up to 3 for UNSTABLE."""
        return list(LoopBehaviour).index(self)


class StabilityHint(NamedTuple):
    """The verdict on a node's sampled loop, and the one-line warning that explains it."""

    verdict: LoopBehaviour
    message: str


class LoopTiming(NamedTuple):
    """
    The timing of a node's sampled loop, as the stability hint models it.

    control_rate: Hz; 0 means one step per pose received (event-driven).
    pose_interval: s, the largest recent interval between accepted actual_poses (the core
    gives the largest that happened twice); None until measured. pose_age: s, the largest
    recent age of an actual_pose when accepted (receive time - header.stamp); None when ages
    come from receive times. rate_loop_lag: s, the first-order time constant of the robot's
    rate loop; 0 for none. prediction: whether the controller predicts the pose to the
    command instant from its own commands.
    """

    control_rate: float
    pose_interval: Optional[float] = None
    pose_age: Optional[float] = None
    rate_loop_lag: float = 0.0
    prediction: bool = False


# A root within 1e-6 of the unit circle is marginal, and one within 1e-6 of the non-negative
# reals counts as real and non-negative. The roots carry rounding of about 1e-16, except near
# a double root, where the square root of the discriminant turns it into about 1e-8: 1e-6
# stays above that. And 1e-6 is below what a run can see: a root of modulus 1 -+ 1e-6 changes
# the error by a factor e in 1e6 steps (17 minutes at 1 kHz), and a root 1e-6 from the
# non-negative reals adds an overshoot of 1e-6 of the error, or one that appears only after
# about 1e6 steps, when a double root (at most 1/2) has decayed the error to nothing.
ROOT_TOLERANCE = 1e-6
# The model holds at most 32 periods of delay: a state matrix of at most 35 rows, whose
# eigenvalues take about 0.5 ms, so a verdict over AGE_POINTS ages takes about 5 ms and the
# gain limits of a warning about 30 ms, once a second (the two-root loop: about 1 ms). An
# older pose is judged at a coarser period (model_behaviour).
MAX_DELAYED_STEPS = 32


def sampled_error_model(y0, k, period, pose_age, steps, drift=0.0):
    """
    Return y[0..steps-1] of the sampled loop: y[n+1] = y[n] - k tau y[n-1] - k (T - tau) y[n].

    The model of a lockstep run with K = k I, a target about a fixed axis a and a body that
    starts on it: every command lies along a, and y[n] = eps . a of each control step
    follows this scalar recursion to rounding (doc/theory.md, "The sampled loop").

    A step at t_n sees the error at t_n - tau (tau = pose_age) and commands k y[n] from t_n
    (zero-order hold), so for tau of each period the previous command u[n-1] = k y[n-1]
    still acts; there is none before the first step. drift is the target's angle per
    period that no feed-forward cancels.
    """
    y, previous = [y0], 0.0
    for _ in range(steps - 1):
        y.append(y[-1] + drift - k * pose_age * previous - k * (period - pose_age) * y[-1])
        previous = y[-2]
    return y


def _check_loop(k, period, pose_age):
    k, period, pose_age = float(k), float(period), float(pose_age)
    if not (math.isfinite(k) and k >= 0.0):
        raise ValueError(f'gain must be finite and >= 0, got {k}')
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError(f'period must be finite and > 0, got {period}')
    if not (math.isfinite(pose_age) and 0.0 <= pose_age <= period):
        raise ValueError(f'pose_age must be in [0, period = {period}], got {pose_age}')
    return k, period, pose_age


def sampled_loop_roots(k, period, pose_age):
    """
    Return the roots (z1, z2), |z1| >= |z2|, of z^2 - (1 - k (T - tau)) z + k tau, as complex.

    The sampled loop of w = k eps (eq. 21) with a zero-order hold of period T, driven by a
    pose tau old (0 <= tau <= T): y[n+1] = y[n] - k tau y[n-1] - k (T - tau) y[n], with
    y[n] the measured error (doc/theory.md, The sampled loop). Raises ValueError for a
    negative or non-finite k, a period that is not positive and finite, a tau outside
    [0, T], or a k T that overflows.
    """
    k, period, pose_age = _check_loop(k, period, pose_age)
    if not math.isfinite(k * period):
        raise ValueError(f'k * period overflows: k = {k}, period = {period}')
    h = 0.5 * (1.0 - k * (period - pose_age))
    c = k * pose_age
    # The roots are h -+ sqrt(h^2 - c). h^2 - c is formed as a product of sums, which cannot
    # overflow where h^2 would; the root of larger modulus is formed first, without
    # cancellation, and the other as c / z1.
    root_c = math.sqrt(c)
    if abs(h) < root_c:
        imaginary = math.sqrt((root_c - abs(h)) * (root_c + abs(h)))
        return (complex(h, imaginary), complex(h, -imaginary))
    z1 = h + math.copysign(math.sqrt(abs(h) - root_c) * math.sqrt(abs(h) + root_c), h)
    z2 = c / z1 if z1 != 0.0 else 0.0
    return (complex(z1), complex(z2))


def loop_behaviour(k, period, pose_age):
    """
    Return what the sampled loop of sampled_loop_roots does, a LoopBehaviour.

    MONOTONE: both roots real, in [0, 1): from rest the error decays without overshoot;
    OSCILLATORY: it converges with overshoot (complex roots) or alternation (negative
    ones); MARGINAL: the largest |z| is 1; UNSTABLE: it is above 1. Both tolerances
    are ROOT_TOLERANCE. A k T that overflows is UNSTABLE.
    """
    k, period, pose_age = _check_loop(k, period, pose_age)
    if not math.isfinite(k * period):
        # k T > 1e308: either k tau >= k T / 4 > 1 or k (T - 2 tau) >= k T / 2 > 2.
        return LoopBehaviour.UNSTABLE
    roots = sampled_loop_roots(k, period, pose_age)
    largest = abs(roots[0])
    if largest > 1.0 + ROOT_TOLERANCE:
        return LoopBehaviour.UNSTABLE
    if largest >= 1.0 - ROOT_TOLERANCE:
        return LoopBehaviour.MARGINAL
    if all(abs(z.imag) <= ROOT_TOLERANCE and z.real >= -ROOT_TOLERANCE for z in roots):
        return LoopBehaviour.MONOTONE
    return LoopBehaviour.OSCILLATORY


def largest_monotone_gain(period, pose_age):
    """
    Return the largest k for which the sampled loop is monotone: 1 / (sqrt(T) + sqrt(tau))^2.

    1 / (4 T) with one period of delay (tau = T), 1 / T without (tau = 0). The loop is
    monotone for every k up to it, and oscillatory, marginal or unstable above it
    (doc/theory.md, The sampled loop).
    """
    _, period, pose_age = _check_loop(0.0, period, pose_age)
    return 1.0 / (math.sqrt(period) + math.sqrt(pose_age)) ** 2


def largest_stable_gain(period, pose_age):
    """
    Return the k at which the sampled loop becomes marginal; it is stable below, unstable above.

    Jury's conditions: stable iff k tau < 1 and k T < 2 + 2 k tau, so the bound is 1 / tau
    for tau >= T / 4, and 2 / (T - 2 tau) below: 1 / T with one period of delay, 2 / T
    without (doc/theory.md, The sampled loop).
    """
    _, period, pose_age = _check_loop(0.0, period, pose_age)
    if 4.0 * pose_age >= period:
        return 1.0 / pose_age
    return 2.0 / (period - 2.0 * pose_age)


def _ramp_area(x):
    """Return x - 1 + exp(-x), the lag's share of a held command's integral, for x >= 0."""
    # Below x = 1e-2 the difference loses up to 1e-12 of the result to cancellation; the
    # series (first omitted term x^6 / 720 < 2e-15 of it) does not.
    if x < 1e-2:
        return x * x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0)))
    return x + math.expm1(-x)


def held_transition(duration, rate_loop_lag):
    """
    Return (Phi, Gamma): x(t + duration) = Phi x(t) + Gamma u of e' = -w, w' = (u - w) / T_l.

    The exact zero-order hold of the error e about a fixed axis and the rate loop's w under
    a held command u; x = (e, w), or x = (e,) with w = u for T_l = 0.
    """
    if rate_loop_lag == 0.0:
        return np.array([[1.0]]), np.array([-duration])
    x = duration / rate_loop_lag
    settled = -math.expm1(-x)  # 1 - exp(-t / T_l), the share of u that w has reached
    return (np.array([[1.0, -rate_loop_lag * settled], [0.0, 1.0 - settled]]),
            np.array([-rate_loop_lag * _ramp_area(x), settled]))


def delayed_loop_matrix(k, period, delay, rate_loop_lag=0.0, prediction=False):
    """
    Return the state matrix of the sampled loop whose step sees the pose delay seconds old.

    u[n] = k e(t_n - delay), held from t_n = n T to t_n+1, through the rate loop of
    held_transition. With delay = m T + f (0 < f <= T, m >= 0) the state is x(t_n) and the
    m + 1 measurements still to be used, e(t_j + T - f) for j = n - m - 1 .. n - 1. With
    prediction the step carries the pose forward by its own commands: without a lag that
    cancels the delay (the loop is the one with delay 0), with one it leaves
    e(t_n) - T_l (w(t_n) - w(t_n - delay)), since u - w = T_l w'; the stored measurements
    are then T_l w(t_j + T - f). The largest-modulus eigenvalue decides the verdict
    (doc/theory.md, The sampled loop).
    """
    k, period = float(k), float(period)
    delay, rate_loop_lag = float(delay), float(rate_loop_lag)
    for name, value in (('gain', k), ('delay', delay), ('rate_loop_lag', rate_loop_lag)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f'{name} must be finite and >= 0, got {value}')
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError(f'period must be finite and > 0, got {period}')
    lagged_prediction = prediction and rate_loop_lag > 0.0
    if prediction and not lagged_prediction:
        delay = 0.0
    delayed_steps = max(math.ceil(delay / period) - 1, 0)
    fraction = min(max(delay - delayed_steps * period, 0.0), period)
    if delayed_steps > MAX_DELAYED_STEPS:
        raise ValueError(f'delay must be at most {MAX_DELAYED_STEPS + 1} periods, '
                         f'got {delay / period:.4g}')
    phi, gamma = held_transition(period, rate_loop_lag)
    phi_part, gamma_part = held_transition(period - fraction, rate_loop_lag)
    size = len(gamma)
    if lagged_prediction:
        measured = np.array([0.0, rate_loop_lag])
        current = np.array([1.0, -rate_loop_lag])
    else:
        measured, current = np.eye(size)[0], np.zeros(size)
    n = size + delayed_steps + 1
    matrix = np.zeros((n, n))
    matrix[:size, :size] = phi + k * np.outer(gamma, current)
    matrix[:size, -1] = k * gamma
    matrix[size, :size] = measured @ phi_part + k * (measured @ gamma_part) * current
    matrix[size, -1] += k * (measured @ gamma_part)
    matrix[size + 1:, size:-1] = np.eye(delayed_steps)
    return matrix


def delayed_error_model(y0, k, period, delay, steps, rate_loop_lag=0.0, prediction=False):
    """
    Return e at each of steps control steps of delayed_loop_matrix's loop, from rest at y0.

    At rest: the error y0 and w = 0 before the first step, no command before it.
    """
    matrix = delayed_loop_matrix(k, period, delay, rate_loop_lag, prediction)
    size = 2 if rate_loop_lag > 0.0 else 1
    state = np.zeros(len(matrix))
    state[0] = y0
    if not (prediction and rate_loop_lag > 0.0):
        state[size:] = y0  # the measurements still to be used, of the error at rest
    errors = []
    for _ in range(steps):
        errors.append(float(state[0]))
        state = matrix @ state
    return errors


def delayed_loop_behaviour(k, period, delay, rate_loop_lag=0.0, prediction=False):
    """
    Return the LoopBehaviour of delayed_loop_matrix from its eigenvalues z.

    UNSTABLE: max |z| > 1 + ROOT_TOLERANCE; MARGINAL: max |z| >= 1 - ROOT_TOLERANCE;
    MONOTONE: every z of modulus within ROOT_TOLERANCE of the largest is real and
    non-negative, so the error decays without changing sign once that mode dominates,
    and from rest it does not change sign before (checked against the simulated model in
    test/test_sampled_loop.py); OSCILLATORY otherwise. With delay <= T, no lag and no
    prediction these are loop_behaviour's verdicts. A k T that overflows is UNSTABLE.
    """
    if not math.isfinite(float(k) * float(period)):
        return LoopBehaviour.UNSTABLE
    roots = np.linalg.eigvals(delayed_loop_matrix(k, period, delay, rate_loop_lag, prediction))
    largest = float(np.abs(roots).max())
    if not math.isfinite(largest) or largest > 1.0 + ROOT_TOLERANCE:
        return LoopBehaviour.UNSTABLE
    if largest >= 1.0 - ROOT_TOLERANCE:
        return LoopBehaviour.MARGINAL
    dominant = roots[np.abs(roots) >= largest - ROOT_TOLERANCE]
    if np.all((np.abs(dominant.imag) <= ROOT_TOLERANCE) & (dominant.real >= -ROOT_TOLERANCE)):
        return LoopBehaviour.MONOTONE
    return LoopBehaviour.OSCILLATORY


class LoopModel(NamedTuple):
    """The uniform loop the hint judges a LoopTiming by: a period and the ages a step sees."""

    period: float
    ages: tuple
    rate_loop_lag: float
    prediction: bool
    source: str
    age_text: str


# The ages a step can see are judged at 9 evenly spaced points. For the two-root loop the
# worst verdict over a range of ages is at one of its ends (doc/theory.md), and on 1500
# random loops (up to 6 periods of delay, with lags and prediction) the worst over 65 ages
# was always that of an end too; the 7 inner points are a margin for a window between.
AGE_POINTS = 9


def loop_model(timing):
    """
    Return the LoopModel of a LoopTiming, or None when it has no rate and no interval yet.

    Without prediction a pose is reused until the next one, so the period T_eff is the
    larger of the control period and the largest pose interval, and a step that uses a new
    pose sees it pose_age + [0, min(control period, pose interval)] old. Event-driven:
    T_eff = the pose interval, tau = pose_age. Without a pose_interval: tau = pose_age +
    T_eff, one period of delay, the worst case for a pose at least as fast as the control.
    With prediction each step carries the pose to its own instant, so the period is the
    control period, and the ages are pose_age + [0, pose interval]; without a rate-loop
    lag the prediction is exact and the delay drops out. pose_age None counts as 0.
    """
    rate, interval = float(timing.control_rate), timing.pose_interval
    if interval is not None:
        interval = float(interval)
        if not (math.isfinite(interval) and interval > 0.0):
            raise ValueError(f'pose_interval must be finite and > 0, got {interval}')
    age = 0.0 if timing.pose_age is None else float(timing.pose_age)
    if not (math.isfinite(age) and age >= 0.0):
        raise ValueError(f'pose_age must be finite and >= 0, got {age}')
    lag, prediction = float(timing.rate_loop_lag), bool(timing.prediction)
    if rate <= 0.0 and interval is None:
        return None
    control_period = 1.0 / rate if rate > 0.0 else None
    if rate <= 0.0:
        period, low, high = interval, age, age
        source = 'the pose interval, event-driven'
    elif interval is None:
        period, low, high = control_period, age + control_period, age + control_period
        source = 'the control period'
    elif prediction:
        period, low, high = control_period, age, age + interval
        source = 'the control period, pose prediction'
    else:
        period, low, high = (max(control_period, interval), age,
                             age + min(control_period, interval))
        source = 'the pose interval' if interval > control_period else 'the control period'
    if prediction and lag == 0.0:
        low = high = 0.0
        age_text = '= 0 (pose prediction)'
    elif interval is None and rate > 0.0:
        age_text = ('= T_eff (pose interval not measured)' if age == 0.0
                    else f'= {1e3 * high:.3g} ms (pose interval not measured)')
    elif high == low:
        age_text = '= 0' if low == 0.0 else f'= {1e3 * low:.3g} ms'
    else:
        age_text = f'{1e3 * low:.3g} to {1e3 * high:.3g} ms'
    ages = tuple(np.linspace(low, high, AGE_POINTS)) if high > low else (low,)
    return LoopModel(period, ages, lag, prediction, source, age_text)


def model_behaviour(k, model):
    """Return the worst LoopBehaviour of delayed_loop_behaviour over the model's ages."""
    # A pose more than MAX_DELAYED_STEPS periods old is judged at the period
    # age / MAX_DELAYED_STEPS: the longer hold adds at most 1/64 of the age to the delay,
    # and its verdict was never milder than the fine one's on 800 random loops of 33 to 120
    # periods of delay (with and without lag and prediction).
    return max((delayed_loop_behaviour(k, max(model.period, age / MAX_DELAYED_STEPS), age,
                                       model.rate_loop_lag, model.prediction)
                for age in model.ages),
               key=lambda behaviour: behaviour.severity)


def _boundary_gain(k, period, age, model, is_past):
    """
    Return the lowest gain above a lower one at which is_past(its behaviour at age) holds.

    From k halved until is_past fails, the gain grows by factors of 1.25 until it holds
    (with prediction and a lag the loop can be unstable, stable again, then unstable: the
    first boundary is the one to name), then 12 bisections of that ratio leave 5e-5,
    within the 4 digits the message quotes.
    """
    def past(gain):
        return is_past(delayed_loop_behaviour(gain, period, age, model.rate_loop_lag,
                                              model.prediction))

    low = k
    while past(low) and low > 1e-300:
        low *= 0.5
    high = low * 1.25
    while not past(high) and high < 1e300:
        low, high = high, high * 1.25
    for _ in range(12):
        middle = math.sqrt(low * high)
        if past(middle):
            high = middle
        else:
            low = middle
    return high


def _monotone_with(k, timing, **changes):
    """Return whether the loop of timing with changes (LoopTiming fields) is monotone."""
    model = loop_model(timing._replace(**changes))
    return model_behaviour(k, model) is LoopBehaviour.MONOTONE


def _advice(k, timing):
    """Return what would make the loop monotone besides lower gains, as a phrase."""
    delayed = bool(timing.pose_age or timing.rate_loop_lag)
    remedies = []
    if timing.control_rate > 0.0 and not delayed and not timing.prediction:
        # The two-root loop: the control rate that makes it monotone is known in closed
        # form. With an age or a lag the delay, not the period, limits the loop.
        needed = (4.0 * k if timing.pose_interval is None
                  else _needed_control_rate(k, timing.pose_interval))
        if needed is not None:
            remedies.append(f'raise control_rate to {needed:.3g} Hz or more')
    elif timing.control_rate > 0.0 and _monotone_with(
            k, timing, control_rate=HIGHEST_CONTROL_RATE):
        remedies.append('raise control_rate')
    if timing.pose_age and not timing.prediction and _monotone_with(k, timing, prediction=True):
        remedies.append('turn pose_prediction on')
    if remedies:
        return 'lower the gains or ' + ' or '.join(remedies)
    # Name what limits the loop: each part whose removal alone makes it monotone, else all.
    parts = [('the pose rate', timing.pose_interval is not None,
              {'pose_interval': (timing.pose_interval or 0.0) * 1e-3}),
             ('the pose age', bool(timing.pose_age), {'pose_age': 0.0}),
             ("the robot's rate loop", bool(timing.rate_loop_lag), {'rate_loop_lag': 0.0})]
    present = [(name, change) for name, is_present, change in parts if is_present]
    limits = [name for name, change in present if _monotone_with(k, timing, **change)]
    limits = limits or [name for name, _ in present]
    cannot = ', a higher control_rate cannot help' if timing.control_rate > 0.0 else ''
    verb = 'limit' if len(limits) > 1 else 'limits'
    remedy = ' or raise the pose rate' if 'the pose rate' in limits else ''
    return f'{" and ".join(limits)} {verb} it{cannot}: lower the gains{remedy}'


# The highest control rate the hint tries: parameters.MAX_CONTROL_RATE, repeated because
# parameters sits in a layer above this module.
HIGHEST_CONTROL_RATE = 5000.0


def _needed_control_rate(k, pose_interval):
    """Return the lowest control rate at which the two-root loop is monotone, or None."""
    # Monotone iff k <= 1 / (sqrt(control period) + sqrt(pose interval))^2, which some
    # control period achieves iff k pose_interval < 1.
    if k * pose_interval >= 1.0:
        return None
    return (1.0 / math.sqrt(k) - math.sqrt(pose_interval)) ** -2


def stability_hint(settings, timing):
    """
    Return a StabilityHint when the sampled loop is not monotone, else None.

    settings: control_law.ControlSettings (its lambda_max is used); timing: a LoopTiming.
    The loop is the LoopModel of the timing (loop_model) for k = lambda_max(K), the worst
    mode of an SPD K, judged by delayed_loop_behaviour at its worst age; without a control
    rate or a pose interval there is none. The hint's message names lambda_max(K), T_eff,
    tau, the lag, the verdict, the gain limits and what else would make the loop monotone
    (a control_rate, pose prediction), or what limits it when nothing does
    (doc/theory.md, The sampled loop). Raises ValueError for a pose_interval that is not
    finite and > 0 or a pose_age that is not finite and >= 0.
    """
    model = loop_model(timing)
    if model is None:
        return None
    k = settings.lambda_max
    verdict = model_behaviour(k, model)
    if verdict is LoopBehaviour.MONOTONE:
        return None
    if model.rate_loop_lag == 0.0 and model.ages[-1] <= model.period:
        # The two-root loop of sampled_loop_roots: its limits in closed form.
        monotone_gain = largest_monotone_gain(model.period, model.ages[-1])
        stable_gain = min(largest_stable_gain(model.period, model.ages[0]),
                          largest_stable_gain(model.period, model.ages[-1]))
    else:
        # The oldest age bounds the monotone gain (a longer delay only slows the decay
        # into overshoot); either end can bound the stable one.
        periods = [max(model.period, age / MAX_DELAYED_STEPS) for age in model.ages]
        monotone_gain = _boundary_gain(
            k, periods[-1], model.ages[-1], model,
            lambda behaviour: behaviour is not LoopBehaviour.MONOTONE)
        stable_gain = min(_boundary_gain(k, periods[i], model.ages[i], model,
                                         lambda behaviour: behaviour.severity >= 2)
                          for i in {0, len(model.ages) - 1})
    lag_text = (f', rate-loop lag T_l = {1e3 * model.rate_loop_lag:.3g} ms'
                if model.rate_loop_lag else '')
    return StabilityHint(verdict, (
        f'lambda_max(K) = {k:.4g} 1/s with T_eff = {1e3 * model.period:.4g} ms '
        f'({model.source}) and pose age tau {model.age_text}{lag_text}: the sampled loop is '
        f'{verdict.value} (monotone for lambda_max(K) <= {monotone_gain:.4g}, stable below '
        f'{stable_gain:.4g}); {_advice(k, timing)}'))
