"""Kelvin fundamental solutions of 3-D isotropic elastostatics, evaluated in bulk.

With r = y - x (field point y minus source point x), r_hat = r/|r|, n the outward normal at y:

    U*_kl = (1 + nu) / (8 pi E (1 - nu) |r|) [ (3 - 4 nu) d_kl + r_hat_k r_hat_l ]
    T*_kl = -1 / (8 pi (1 - nu) |r|^2) { dr/dn [ (1 - 2 nu) d_kl + 3 r_hat_k r_hat_l ]
                                         - (1 - 2 nu) (r_hat_k n_l - r_hat_l n_k) }

U* [m/N] is the displacement k at y due to a unit point force l at x (here for E = 1 Pa, so
scale by 1/E); T* [1/m^2] is the corresponding traction on the surface with normal n.
"""

from __future__ import annotations

import numpy as np

#: component order of the first 6 rows returned by :func:`kelvin_stack` (U is symmetric)
U_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def kelvin_stack(dx: np.ndarray, n: np.ndarray, wj: np.ndarray, nu: float) -> np.ndarray:
    """Weighted kernel values for many (source, quadrature point) pairs.

    Args:
        dx: (3, ...) components of y - x [m].
        n: (3, ...) unit normal at y, broadcastable against dx[0].
        wj: (...) quadrature weight times element area [m^2], broadcastable.
        nu: Poisson's ratio.

    Returns:
        (15, ...) array: rows 0-5 are wj * U*_kl for E = 1 in :data:`U_PAIRS` order [m^3/N],
        rows 6-14 are wj * T*_kl row-major (k, l) [dimensionless].
    """
    shape = dx.shape[1:]
    out = np.empty((15,) + shape)
    wj = np.asarray(wj)
    a = 3.0 - 4.0 * nu
    b = 1.0 - 2.0 * nu
    cu = wj * ((1.0 + nu) / (8.0 * np.pi * (1.0 - nu)))
    ct = wj * (-1.0 / (8.0 * np.pi * (1.0 - nu)))
    ir = dx[0] * dx[0]
    ir += dx[1] * dx[1]
    ir += dx[2] * dx[2]
    np.sqrt(ir, out=ir)
    np.divide(1.0, ir, out=ir)
    e = dx * ir
    gu = ir * cu                     # wj cu / r
    gt = ir * ir
    gt *= ct                         # wj ct / r^2
    gtd = e[0] * n[0]
    gtd += e[1] * n[1]
    gtd += e[2] * n[2]
    gtd *= gt                        # wj ct dr/dn / r^2
    gtd3 = gtd * 3.0
    gtb = gt * b
    gtdb = gtd * b
    ee = np.empty(shape)
    tmp = np.empty(shape)
    for row, (k, l) in enumerate(U_PAIRS):     # noqa: E741 (the index pair k, l of the Kelvin kernel)
        np.multiply(e[k], e[l], out=ee)
        if k == l:
            np.multiply(gtd3, ee, out=out[6 + 4 * k])
            out[6 + 4 * k] += gtdb
            ee += a
            np.multiply(gu, ee, out=out[row])
        else:
            np.multiply(gu, ee, out=out[row])
            ee *= gtd3                                   # symmetric part
            np.multiply(e[k], n[l], out=tmp)
            tmp -= e[l] * n[k]
            tmp *= gtb                                   # skew part
            np.subtract(ee, tmp, out=out[6 + 3 * k + l])
            np.add(ee, tmp, out=out[6 + 3 * l + k])
    return out
