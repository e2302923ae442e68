"""
Kernel figures, in one process: so3.log and a control step, ours against scipy's.

The four calls are timed round-robin, one timeit repetition of each in turn, so that a load
that comes and goes on the machine affects them alike; each figure is the median over the
repetitions, and the ratios are of medians taken in the same run.
"""

import timeit

import numpy as np
from orientation_controller import control_law, so3
from scipy.spatial.transform import Rotation

# Two orientations 1 rad apart, about an axis off the coordinate axes: the general case of
# the log map (below pi / 2) and no deadband, saturation or hysteresis shortcut.
Q_ACTUAL = tuple(Rotation.from_rotvec([0.3, -0.2, 0.1]).as_quat().tolist())
EPS = (2.0 / 3.0, 1.0 / 3.0, -2.0 / 3.0)
Q_DESIRED = tuple((Rotation.from_rotvec(EPS) * Rotation.from_quat(Q_ACTUAL)).as_quat().tolist())
W_DESIRED = (0.1, 0.0, -0.2)
SETTINGS = control_law.ControlSettings(
    gains=(2.0, 3.0, 4.0), max_angular_velocity=5.0, error_deadband=0.001,
    pi_hysteresis=0.05)

# Calls per repetition: each repetition lasts some milliseconds, far above the timer's
# resolution, and short enough that many fit in a few seconds.
NUMBER = {'full': 2000, 'smoke': 50}
REPEAT = {'full': 41, 'smoke': 3}


def scipy_step(q_actual, q_desired, w_desired, K):
    """Return w = w_d + K eps with scipy: E = R_d R^T from Rotation objects, eps its rotvec."""
    E = Rotation.from_quat(q_desired) * Rotation.from_quat(q_actual).inv()
    return K @ E.as_rotvec() + w_desired


def run(log_dir=None, smoke=False):
    """Return {name: seconds per call} of the four kernels, after checking that they agree."""
    mode = 'smoke' if smoke else 'full'
    R = Rotation.from_quat(Q_ACTUAL).as_matrix()
    K = np.diag([2.0, 3.0, 4.0])
    w_d = np.array(W_DESIRED)
    ours = control_law.control_step(SETTINGS, Q_ACTUAL, Q_DESIRED, W_DESIRED)
    theirs = scipy_step(Q_ACTUAL, Q_DESIRED, w_d, K)
    if not np.allclose(ours.angular_velocity, theirs, rtol=0.0, atol=1e-12):
        raise AssertionError(f'control_step {ours.angular_velocity} != scipy {theirs}')
    if not np.allclose(so3.log(R), Rotation.from_matrix(R).as_rotvec(), rtol=0.0, atol=1e-12):
        raise AssertionError('so3.log disagrees with scipy')
    kernels = {
        'so3.log': lambda: so3.log(R),
        'control_step': lambda: control_law.control_step(
            SETTINGS, Q_ACTUAL, Q_DESIRED, W_DESIRED, None),
        'scipy from_matrix().as_rotvec()': lambda: Rotation.from_matrix(R).as_rotvec(),
        'scipy step': lambda: scipy_step(Q_ACTUAL, Q_DESIRED, w_d, K),
    }
    timers = {name: timeit.Timer(f) for name, f in kernels.items()}
    number, samples = NUMBER[mode], {name: [] for name in kernels}
    for timer in timers.values():
        timer.timeit(number)
    for _ in range(REPEAT[mode]):
        for name, timer in timers.items():
            samples[name].append(timer.timeit(number) / number)
    return {name: float(np.median(values)) for name, values in samples.items()}
