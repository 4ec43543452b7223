"""Adaptive Dormand-Prince 5(4) steps, step-size control and quintic Hermite dense output.

Used only for contact phases of equation (1); flight is in closed form (``flight``). The step
works on any state array: a single state (10,) or a batch (B,10) advanced with shared steps.
"""

from __future__ import annotations

import numpy as np

# Dormand & Prince (1980) RK5(4)7M tableau. Row 7 of A equals the 5th-order weights B, so the
# last stage is evaluated at the new state (first-same-as-last).
_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
]
A_ROWS = tuple(np.array(row) for row in _A)
ERROR_WEIGHTS = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])

# Step-size control (Hairer, Norsett & Wanner, II.4): h_new = h * SAFETY * err^ERROR_EXPONENT,
# clipped to [MIN_FACTOR, MAX_FACTOR]; a step whose error norm is not finite is retried at
# NONFINITE_FACTOR of its size.
SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 5.0
ERROR_EXPONENT = -1.0 / 5.0          # the embedded error is of order 5 in h
NONFINITE_FACTOR = 0.1
ERROR_FLOOR = 1e-10                  # an error norm below this counts as this (bounded growth)


def dopri_step(rhs, y: np.ndarray, f0: np.ndarray, h: float):
    """One Dormand-Prince step of size h (s) from y with f0 = rhs(y) (autonomous system).

    ``y`` and ``f0`` have any shape (a state (10,) or a batch (B,10)); ``rhs`` maps that
    shape to itself. Returns (y_new, f_new, err): err has y's shape (the embedded error
    estimate) and f_new = rhs(y_new) (first-same-as-last, so the next step reuses it).
    """
    shape = y.shape
    k = np.empty((7, y.size))
    k[0] = f0.reshape(-1)
    flat = y.reshape(-1)
    for i in range(1, 7):
        k[i] = rhs((flat + h * (A_ROWS[i] @ k[:i])).reshape(shape)).reshape(-1)
    y_new = (flat + h * (A_ROWS[6] @ k[:6])).reshape(shape)
    err = (h * (ERROR_WEIGHTS @ k)).reshape(shape)
    return y_new, k[6].reshape(shape).copy(), err


def error_norm(err: np.ndarray, tol: np.ndarray) -> float:
    """Root-mean-square of err / tol (both (10,)): a step is accepted when this is <= 1."""
    return float(np.sqrt(np.mean((err / tol) ** 2)))


def shrink_factor(en: float) -> float:
    """Factor (< 1) for retrying a rejected step with error norm ``en`` > 1."""
    return max(MIN_FACTOR, SAFETY * en ** ERROR_EXPONENT)


def grow_factor(en: float) -> float:
    """Factor for the step after an accepted step with error norm ``en`` <= 1."""
    return min(MAX_FACTOR, SAFETY * max(en, ERROR_FLOOR) ** ERROR_EXPONENT)


def hermite_quintic(x0, v0, a0, x1, v1, a1, h: float, s: np.ndarray):
    """Quintic Hermite interpolation of position and velocity on a step.

    x*, v*, a* (3,) position, velocity and acceleration at the step ends, h the step (s),
    s (k,) fractions in [0,1]. Returns (k,3) positions and (k,3) velocities.
    """
    s = np.asarray(s, dtype=np.float64)[:, None]
    s2, s3 = s * s, s * s * s
    # Basis of the quintic matching value, slope and curvature at both ends.
    h00 = 1 - 10 * s3 + 15 * s3 * s - 6 * s3 * s2
    h10 = s - 6 * s3 + 8 * s3 * s - 3 * s3 * s2
    h20 = 0.5 * s2 - 1.5 * s3 + 1.5 * s3 * s - 0.5 * s3 * s2
    h01 = 10 * s3 - 15 * s3 * s + 6 * s3 * s2
    h11 = -4 * s3 + 7 * s3 * s - 3 * s3 * s2
    h21 = 0.5 * s3 - s3 * s + 0.5 * s3 * s2
    x = h00 * x0 + h * h10 * v0 + h * h * h20 * a0 + h01 * x1 + h * h11 * v1 + h * h * h21 * a1
    d00 = -30 * s2 + 60 * s3 - 30 * s3 * s
    d10 = 1 - 18 * s2 + 32 * s3 - 15 * s3 * s
    d20 = s - 4.5 * s2 + 6 * s3 - 2.5 * s3 * s
    d01 = -d00
    d11 = -12 * s2 + 28 * s3 - 15 * s3 * s
    d21 = 1.5 * s2 - 4 * s3 + 2.5 * s3 * s
    v = (d00 * x0 + h * d10 * v0 + h * h * d20 * a0 + d01 * x1 + h * d11 * v1 + h * h * d21 * a1) / h
    return x, v


def hermite_cubic(y0, dy0, y1, dy1, h: float, s: np.ndarray):
    """Cubic Hermite of (m,) values with slopes over a step h at fractions s (k,) -> (k,m)."""
    s = np.asarray(s, dtype=np.float64)[:, None]
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * dy0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * dy1)


def bracket_root(fun, a: float, fa: float, b: float, fb: float, tol: float):
    """Shrink [a, b] with fa >= 0 > fb (or fa < 0 <= fb) around the sign change of ``fun``.

    Illinois-modified regula falsi, with a bisection step whenever three trials failed to
    halve the bracket; returns (a, b) with the sign property kept and b - a <= tol.
    Deterministic.
    """
    side = 0
    width_mark, since = b - a, 0
    for _ in range(300):
        if b - a <= tol:
            break
        denom = fb - fa
        m = b - fb * (b - a) / denom if denom != 0.0 else 0.5 * (a + b)
        since += 1
        if since > 3:
            m = 0.5 * (a + b)
        if not (a <= m <= b):
            m = 0.5 * (a + b)
        # A trial at least tol/2 inside each end: landing on the root then closes the bracket.
        m = min(max(m, a + 0.5 * tol), b - 0.5 * tol)
        fm = fun(m)
        if (fm >= 0.0) == (fa >= 0.0):
            a, fa = m, fm
            if side == -1:
                fb *= 0.5
            side = -1
        else:
            b, fb = m, fm
            if side == 1:
                fa *= 0.5
            side = 1
        if b - a <= 0.5 * width_mark:
            width_mark, since = b - a, 0
    return a, b
