"""Explicit Runge-Kutta tableaus with embedded error estimates, for ``integrator.rk_step``.

* ``DOPRI5``: Dormand & Prince (1980) RK5(4)7M, first-same-as-last (7 stages, 6 new
  evaluations per step).
* ``DOP853``: Dormand & Prince's 8th-order method with the 5th- and 3rd-order embedded
  estimates of Hairer, Norsett & Wanner (Solving ODEs I, II.10; Hairer's dop853): 12
  stages plus f(y_new), 12 new evaluations per step. Its error norm (``dop853_norm``) is
  the 5th-order estimate damped where the 3rd-order one is large (HNW's combination).

A tableau's ``rows[i]`` (i,) are the coefficients a_ij of stage i on stages 0..i-1 (times
the step h, s), ``weights`` (s,) the solution's, and each of ``errors`` gives one embedded
error estimate h * sum_j e_j k_j over the k's: the s stages, then f(y_new) unless the last
stage is it (first-same-as-last). Stage times are not needed: the contact and flight
equations are autonomous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class Tableau:
    """An embedded explicit Runge-Kutta pair (see the module docstring for the arrays).

    ``fsal``: the last stage is evaluated at y_new (its row equals ``weights``), so f(y_new)
    is that stage; ``error_order``: the order of the error estimate in h (the step control
    scales by err^(-1/(error_order + 1))); ``norm``: the error norms of ``errors`` -> one.
    """

    name: str
    rows: tuple
    weights: np.ndarray
    errors: tuple
    fsal: bool
    error_order: int
    norm: Callable[[list], float]

    @property
    def stages(self) -> int:
        return len(self.rows)

    @property
    def exponent(self) -> float:
        """Step-control exponent -1 / (error_order + 1)."""
        return -1.0 / (self.error_order + 1)


def single_norm(norms: list) -> float:
    """One embedded estimate: its norm."""
    return norms[0]


#: Weight of the 3rd-order estimate in ``dop853_norm`` (HNW II.10: 0.01 on its square).
DOP853_THIRD_ORDER_WEIGHT = 0.01


def dop853_norm(norms: list) -> float:
    """HNW's DOP853 error norm from the 5th- and 3rd-order estimates' norms (e5, e3):
    e5^2 / sqrt(e5^2 + 0.01 e3^2) (e5 where e3 is small, less where e3 says the step
    is far from its asymptotic range); 0 when both are 0."""
    e5, e3 = norms
    denom = math.sqrt(e5 * e5 + DOP853_THIRD_ORDER_WEIGHT * e3 * e3)
    return e5 * e5 / denom if denom > 0.0 else 0.0


def _rows(lower: list) -> tuple:
    return tuple(np.array(row, dtype=np.float64) for row in lower)


_DOPRI5_ROWS = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
]
DOPRI5 = Tableau(
    name="DOPRI5",
    rows=_rows(_DOPRI5_ROWS),
    weights=np.array(_DOPRI5_ROWS[-1] + [0.0]),
    errors=(np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40]),),
    fsal=True,
    error_order=4,
    norm=single_norm,
)

# DOP853's coefficients (Hairer's dop853.f, to 30 digits there; doubles here).
_DOP853_ROWS = [
    [],
    [5.26001519587677318785587544488e-2],
    [1.97250569845378994544595329183e-2, 5.91751709536136983633785987549e-2],
    [2.95875854768068491816892993775e-2, 0.0, 8.87627564304205475450678981324e-2],
    [2.41365134159266685502369798665e-1, 0.0, -8.84549479328286085344864962717e-1,
     9.24834003261792003115737966543e-1],
    [3.7037037037037037037037037037e-2, 0.0, 0.0, 1.70828608729473871279604482173e-1,
     1.25467687566822425016691814123e-1],
    [3.7109375e-2, 0.0, 0.0, 1.70252211019544039314978060272e-1, 6.02165389804559606850219397283e-2,
     -1.7578125e-2],
    [3.70920001185047927108779319836e-2, 0.0, 0.0, 1.70383925712239993810214054705e-1,
     1.07262030446373284651809199168e-1, -1.53194377486244017527936158236e-2,
     8.27378916381402288758473766002e-3],
    [6.24110958716075717114429577812e-1, 0.0, 0.0, -3.36089262944694129406857109825,
     -8.68219346841726006818189891453e-1, 2.75920996994467083049415600797e1,
     2.01540675504778934086186788979e1, -4.34898841810699588477366255144e1],
    [4.77662536438264365890433908527e-1, 0.0, 0.0, -2.48811461997166764192642586468,
     -5.90290826836842996371446475743e-1, 2.12300514481811942347288949897e1,
     1.52792336328824235832596922938e1, -3.32882109689848629194453265587e1,
     -2.03312017085086261358222928593e-2],
    [-9.3714243008598732571704021658e-1, 0.0, 0.0, 5.18637242884406370830023853209,
     1.09143734899672957818500254654, -8.14978701074692612513997267357,
     -1.85200656599969598641566180701e1, 2.27394870993505042818970056734e1,
     2.49360555267965238987089396762, -3.0467644718982195003823669022],
    [2.27331014751653820792359768449, 0.0, 0.0, -1.05344954667372501984066689879e1,
     -2.00087205822486249909675718444, -1.79589318631187989172765950534e1,
     2.79488845294199600508499808837e1, -2.85899827713502369474065508674,
     -8.87285693353062954433549289258, 1.23605671757943030647266201528e1,
     6.43392746015763530355970484046e-1],
]
_DOP853_WEIGHTS = [5.42937341165687622380535766363e-2, 0.0, 0.0, 0.0, 0.0, 4.45031289275240888144113950566,
                   1.89151789931450038304281599044, -5.8012039600105847814672114227,
                   3.1116436695781989440891606237e-1, -1.52160949662516078556178806805e-1,
                   2.01365400804030348374776537501e-1, 4.47106157277725905176885569043e-2]
#: The 3rd-order solution's weights differ from the 8th's at stages 0, 8 and 11 by these.
_DOP853_THIRD_ORDER_SHIFT = {0: 0.244094488188976377952755905512, 8: 0.733846688281611857341361741547,
                             11: 0.220588235294117647058823529412e-1}
_DOP853_FIFTH_ORDER_ERROR = [0.1312004499419488073250102996e-1, 0.0, 0.0, 0.0, 0.0,
                             -0.1225156446376204440720569753e+1, -0.4957589496572501915214079952,
                             0.1664377182454986536961530415e+1, -0.3503288487499736816886487290,
                             0.3341791187130174790297318841, 0.8192320648511571246570742613e-1,
                             -0.2235530786388629525884427845e-1, 0.0]


def _third_order_error() -> np.ndarray:
    e3 = np.array(_DOP853_WEIGHTS + [0.0])
    for stage, shift in _DOP853_THIRD_ORDER_SHIFT.items():
        e3[stage] -= shift
    return e3


DOP853 = Tableau(
    name="DOP853",
    rows=_rows(_DOP853_ROWS),
    weights=np.array(_DOP853_WEIGHTS),
    errors=(np.array(_DOP853_FIFTH_ORDER_ERROR), _third_order_error()),
    fsal=False,
    error_order=7,
    norm=dop853_norm,
)
