"""
The sampled loop of the control law: its exact model, its roots and the stability hint.

With K = k I, a zero-order hold of period T and a pose tau old when it is used, the error
along a fixed axis follows y[n+1] = y[n] - k tau y[n-1] - k (T - tau) y[n] exactly
(doc/theory.md, The sampled loop). ``sampled_error_model`` runs that recursion, the roots
and gain limits below come from it, and ``stability_hint`` applies them to a node's
settings, returning a ``StabilityHint`` to branch on, never text to parse.
"""

import enum
import math
from typing import NamedTuple, Optional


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
    pose_interval: s, the largest recent interval between accepted actual_poses; None until
    measured. pose_age: s, the largest recent age of an actual_pose when accepted (receive
    time - header.stamp); None when ages come from receive times. rate_loop_lag: s, the
    first-order time constant of the robot's rate loop; 0 for none. prediction: whether the
    controller predicts the pose to the command instant from its own commands.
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


def stability_hint(settings, timing, pose_interval=None):
    """
    Return a StabilityHint when the sampled loop is not monotone, else None.

    settings: control_law.ControlSettings (its lambda_max is used); timing: a LoopTiming
    (a control rate and a pose_interval are still accepted in its place).

    control_rate: Hz; 0 means one step per pose received (event-driven).
    pose_interval: s between poses, as measured; None while not measured.
    The loop is that of sampled_loop_roots for k = lambda_max(K), the worst mode of an SPD K.
    A pose slower than the control rate is reused for several steps, so the period T_eff is
    max(control period, pose interval), and the pose age tau at a step that uses a new pose
    is anywhere in [0, min(control period, pose interval)]: the verdict is the worse of its
    two ends (the worst over that range). Event-driven: T_eff = pose interval, tau = 0.
    Without a pose_interval, tau = T_eff = the control period: one period of delay, the worst
    case for a pose at least as fast as the control rate; without either, None.
    The hint's message names lambda_max(K), T_eff, tau, the verdict, the gain limits, and the
    control_rate that would make the loop monotone when one exists; when none does, it says
    that the pose rate limits the loop (doc/theory.md, The sampled loop).
    Raises ValueError for a pose_interval that is not finite and > 0.
    """
    if not isinstance(timing, LoopTiming):
        timing = LoopTiming(float(timing), pose_interval)
    control_rate, pose_interval = timing.control_rate, timing.pose_interval
    if pose_interval is not None:
        pose_interval = float(pose_interval)
        if not (math.isfinite(pose_interval) and pose_interval > 0.0):
            raise ValueError(f'pose_interval must be finite and > 0, got {pose_interval}')
    k = settings.lambda_max
    if control_rate <= 0.0:
        if pose_interval is None:
            return None
        period, ages = pose_interval, (0.0,)
        source, age_text = 'the pose interval, event-driven', '= 0'
        advice = 'the pose rate limits it: lower the gains or raise the pose rate'
    else:
        control_period = 1.0 / control_rate
        if pose_interval is None:
            period, ages = control_period, (control_period,)
            source, age_text = 'the control period', '= T_eff (pose interval not measured)'
            # tau = T: monotone iff k T <= 1/4.
            advice = f'lower the gains or raise control_rate to {4.0 * k:.3g} Hz or more'
        else:
            period = max(control_period, pose_interval)
            ages = (0.0, min(control_period, pose_interval))
            source = ('the pose interval' if pose_interval > control_period
                      else 'the control period')
            age_text = f'0 to {1e3 * ages[1]:.3g} ms'
            # Monotone iff k <= 1 / (sqrt(control period) + sqrt(pose interval))^2, which
            # some control period achieves iff k pose_interval < 1.
            if k * pose_interval >= 1.0:
                advice = ('the pose rate limits it, a higher control_rate cannot help: lower '
                          'the gains or raise the pose rate')
            else:
                needed = (1.0 / math.sqrt(k) - math.sqrt(pose_interval)) ** -2
                advice = f'lower the gains or raise control_rate to {needed:.3g} Hz or more'
    verdict = max((loop_behaviour(k, period, tau) for tau in ages),
                  key=lambda behaviour: behaviour.severity)
    if verdict is LoopBehaviour.MONOTONE:
        return None
    monotone_gain = largest_monotone_gain(period, ages[-1])
    stable_gain = min(largest_stable_gain(period, tau) for tau in ages)
    return StabilityHint(verdict, (
        f'lambda_max(K) = {k:.4g} 1/s with T_eff = {1e3 * period:.4g} ms ({source}) and '
        f'pose age tau {age_text}: the sampled loop is {verdict.value} (monotone for '
        f'lambda_max(K) <= {monotone_gain:.4g}, stable below {stable_gain:.4g}); {advice}'))
