"""Embedded Runge-Kutta steps (any ``tableaus.Tableau``), step-size control, quintic Hermite
dense output and root bracketing.

Used for contact phases of equation (1) (``contact``, DOP853) and a wobbling body's flight
rotation (``free_rotation``, DOPRI5); flight itself is in closed form (``flight``). The step
works on any state array: a single state (10,) or a batch (B,10) advanced with shared steps.
"""

from __future__ import annotations

import math

import numpy as np

from .tableaus import DOPRI5, Tableau

# Step-size control (Hairer, Norsett & Wanner, II.4): h_new = h * SAFETY * err^exponent
# (the tableau's, -1/(error order + 1)), clipped to [MIN_FACTOR, MAX_FACTOR] (to 1 right
# after a rejected try); a step whose error norm is not finite is retried at
# NONFINITE_FACTOR of its size.
SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 5.0
ERROR_EXPONENT = DOPRI5.exponent     # the default tableau's (its estimate is of order 4 in h)
NONFINITE_FACTOR = 0.1
ERROR_FLOOR = 1e-10                  # an error norm below this counts as this (bounded growth)


def rk_step(tableau: Tableau, rhs, y: np.ndarray, f0: np.ndarray, h: float):
    """One embedded Runge-Kutta step of ``tableau`` of size h (s) from y, f0 = rhs(y)
    (autonomous system).

    ``y`` and ``f0`` have any shape (a state (10,) or a batch (B,10)); ``rhs`` maps that
    shape to itself. Returns (y_new, f_new, errs): f_new = rhs(y_new) (the next step's f0)
    and errs one array of y's shape per embedded estimate (``tableau.errors``; their norms
    combine by ``tableau.norm``).
    """
    shape = y.shape
    s = tableau.stages
    k = np.empty((s + (0 if tableau.fsal else 1), y.size))
    k[0] = f0.reshape(-1)
    flat = y.reshape(-1)
    stage = y
    for i in range(1, s):
        stage = (flat + h * (tableau.rows[i] @ k[:i])).reshape(shape)
        k[i] = rhs(stage).reshape(-1)
    if tableau.fsal:
        y_new = stage                    # the last stage's point: f_new = rhs(y_new) exactly
    else:
        y_new = (flat + h * (tableau.weights @ k[:s])).reshape(shape)
        k[s] = rhs(y_new).reshape(-1)
    errs = [(h * (e @ k)).reshape(shape) for e in tableau.errors]
    return y_new, k[-1].reshape(shape).copy(), errs


def dopri_step(rhs, y: np.ndarray, f0: np.ndarray, h: float):
    """``rk_step`` with ``DOPRI5``: (y_new, f_new, err), err its one estimate (y's shape)."""
    y_new, f_new, errs = rk_step(DOPRI5, rhs, y, f0, h)
    return y_new, f_new, errs[0]


def error_norm(err: np.ndarray, tol: np.ndarray) -> float:
    """Root-mean-square of err / tol (both (10,)): a step is accepted when this is <= 1."""
    return float(np.sqrt(np.mean((err / tol) ** 2)))


def shrink_factor(en: float, exponent: float = ERROR_EXPONENT) -> float:
    """Factor (< 1) for retrying a rejected step with error norm ``en`` > 1 (``exponent``:
    the tableau's)."""
    return max(MIN_FACTOR, SAFETY * en ** exponent)


def grow_factor(en: float, exponent: float = ERROR_EXPONENT, after_reject: bool = False) -> float:
    """Factor for the step after an accepted step with error norm ``en`` <= 1; at most 1
    when the try before it was rejected (``after_reject``): a step retried down to a size
    that passes does not grow at once, so across a kink of the force (a stick-slip switch)
    the steps do not swing between too large and retried (as scipy's RK45 does)."""
    return min(1.0 if after_reject else MAX_FACTOR, SAFETY * max(en, ERROR_FLOOR) ** exponent)


def quintic_basis(s):
    """The quintic Hermite basis matching value, slope and curvature at both ends of a step,
    at fractions s (a float, or an array: the same expressions either way):
    (h00, h10, h20, h01, h11, h21), the weights of x0, h v0, h^2 a0, x1, h v1, h^2 a1."""
    s2, s3 = s * s, s * s * s
    return (1 - 10 * s3 + 15 * s3 * s - 6 * s3 * s2, s - 6 * s3 + 8 * s3 * s - 3 * s3 * s2,
            0.5 * s2 - 1.5 * s3 + 1.5 * s3 * s - 0.5 * s3 * s2, 10 * s3 - 15 * s3 * s + 6 * s3 * s2,
            -4 * s3 + 7 * s3 * s - 3 * s3 * s2, 0.5 * s3 - s3 * s + 0.5 * s3 * s2)


def hermite_quintic(x0, v0, a0, x1, v1, a1, h: float, s: np.ndarray):
    """Quintic Hermite interpolation of position and velocity on a step.

    x*, v*, a* (3,) position, velocity and acceleration at the step ends, h the step (s),
    s (k,) fractions in [0,1]. Returns (k,3) positions and (k,3) velocities. (Samples on k
    different steps: x*, v*, a* (k,3) and h (k,1).)
    """
    s = np.asarray(s, dtype=np.float64)[:, None]
    s2, s3 = s * s, s * s * s
    h00, h10, h20, h01, h11, h21 = quintic_basis(s)
    x = h00 * x0 + h * h10 * v0 + h * h * h20 * a0 + h01 * x1 + h * h11 * v1 + h * h * h21 * a1
    d00 = -30 * s2 + 60 * s3 - 30 * s3 * s
    d10 = 1 - 18 * s2 + 32 * s3 - 15 * s3 * s
    d20 = s - 4.5 * s2 + 6 * s3 - 2.5 * s3 * s
    d01 = -d00
    d11 = -12 * s2 + 28 * s3 - 15 * s3 * s
    d21 = 1.5 * s2 - 4 * s3 + 2.5 * s3 * s
    v = (d00 * x0 + h * d10 * v0 + h * h * d20 * a0 + d01 * x1 + h * d11 * v1 + h * h * d21 * a1) / h
    return x, v


def cubic_basis(s):
    """The cubic Hermite basis at fractions s (a float or an array): the weights of
    y0, h dy0, y1, h dy1."""
    s2, s3 = s * s, s * s * s
    return 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2


def hermite_cubic(y0, dy0, y1, dy1, h: float, s: np.ndarray):
    """Cubic Hermite of (m,) values with slopes over a step h at fractions s (k,) -> (k,m)
    (or of (k,m) values on k steps h (k,1))."""
    b0, b1, b2, b3 = cubic_basis(np.asarray(s, dtype=np.float64)[:, None])
    return b0 * y0 + b1 * h * dy0 + b2 * y1 + b3 * h * dy1


def first_positive_root(a: float, b: float, c: float) -> float:
    """The smallest real root > 0 of a tau^2 + b tau + c (closed form, cancellation-free),
    or inf where there is none."""
    if a == 0.0:
        return -c / b if b != 0.0 and -c / b > 0 else np.inf
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return np.inf
    qq = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    root = qq / a if qq / a > 0.0 else np.inf
    if qq != 0.0 and c / qq > 0.0:
        root = min(root, c / qq)
    return root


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
