"""Torque-free rotation of a rigid body (the RIGID model's flight): q(t) with L constant.

In flight nothing exerts a torque about the centre of mass, so the world angular momentum
L (3,) kg m^2/s is constant and exact; the orientation obeys

    dq/dt = 0.5 [0, omega] q,    omega = R(q) I^-1 R(q)^T L        (Euler's equations)

with I (3,3) kg m^2 the rest mesh's inertia in the body frame. For an isotropic inertia
omega is constant and q(t) = exp(tau omega / 2) q0 in closed form (``flight.flight``); any
other body wobbles and ``FreeRotation`` integrates q with the Dormand-Prince 5(4) steps of
``integrator`` to ``ROTATION_TOL``, stores the accepted steps, and answers any time by one
more step from the step start before it (the dense output: its error is no larger than the
stored step's). q is (4,) w,x,y,z; t s.
"""

from __future__ import annotations

import numpy as np

from .. import jit
from .. import rotation as rot
from ..errors import SimulationError
from .integrator import dopri_step, grow_factor, shrink_factor
from .rigid_kernel import coefficients, rotation_matrix, unit_quaternion
from .tableaus import DOPRI5

#: Absolute error allowed per step on the unit quaternion (the flight's orientation).
ROTATION_TOL = 1e-12
#: Relative spread of the principal moments below which the body counts as isotropic
#: (omega then stays constant and the closed form is exact). A float64 icosphere's spread is
#: ~1e-16, a Blender mesh's (float32 coordinates) ~2e-6: that rounding is no shape, and
#: integrating its wobble cost 4x the simulation. The orientation this neglects is at most
#: about spread x |omega| x T rad (1e-4 rad after 10 s at 10 rad/s).
ISOTROPY_TOL = 1e-5
#: The first step turns the body by this angle (rad).
FIRST_ANGLE = 1e-2
#: A flight needing more accepted + rejected rotation steps than this is refused.
MAX_ROTATION_STEPS = 1_000_000


def is_isotropic(inertia: np.ndarray) -> bool:
    """True when the principal moments of ``inertia`` (3,3) agree to ``ISOTROPY_TOL``."""
    moments = np.linalg.eigvalsh(inertia)
    return float(moments[-1] - moments[0]) <= ISOTROPY_TOL * float(moments[-1])


class FreeRotation:
    """q(t) of the torque-free rotation from ``q0`` (4,) at ``t0`` s with world angular
    velocity ``omega0`` (3,) rad/s, for the body-frame inertia (3,3) kg m^2.

    ``momentum`` (3,) is L; ``at(t)`` gives q (4,) and ``omega(q)`` the world angular
    velocity (3,) at an orientation of this motion.
    """

    def __init__(self, inertia: np.ndarray, t0: float, q0: np.ndarray, omega0: np.ndarray):
        self.inv_inertia = np.linalg.inv(inertia)
        r0 = rot.to_matrix(rot.normalize(q0).tolist())
        self.momentum = r0 @ (inertia @ (r0.T @ np.asarray(omega0, dtype=np.float64)))
        self.ts = [float(t0)]
        self.qs = [rot.normalize(q0)]
        self.fs = [self._rhs(self.qs[0])]
        spin = float(np.linalg.norm(omega0))
        self.h = FIRST_ANGLE / spin if spin > 0.0 else np.inf
        self._table = None

    def omega(self, q: np.ndarray) -> np.ndarray:
        """World angular velocity (3,) rad/s at orientation q (4,)."""
        r = rot.to_matrix((q / np.linalg.norm(q)).tolist())
        return r @ (self.inv_inertia @ (r.T @ self.momentum))

    def _rhs(self, q: np.ndarray) -> np.ndarray:
        """dq/dt (4,) = 0.5 [0, omega] q."""
        w = self.omega(q)
        return 0.5 * rot.multiply(np.array([0.0, w[0], w[1], w[2]]), q)

    def at(self, t: float) -> np.ndarray:
        """Orientation q (4,) at time t >= t0 (s); earlier times give q0."""
        t = float(t)
        if t <= self.ts[0] or not np.isfinite(self.h):
            return self.qs[0].copy()
        self.extend_to(t)
        k = int(np.searchsorted(self.ts, t, side="right")) - 1
        if self.ts[k] == t:
            return self.qs[k].copy()
        q, _, _ = self._step(self.qs[k], self.fs[k], t - self.ts[k])
        return q / np.linalg.norm(q)

    def extend_to(self, t: float) -> None:
        """Store accepted steps until they reach time t (s) (the steps do not depend on how
        far ahead they are stored: each is the one after the last)."""
        while self.ts[-1] < t:
            self._extend()

    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The stored steps as arrays: their start times ts (k,) s, orientations qs (k,4)
        and dq/dt fs (k,4) (what ``at`` steps from; new arrays, rebuilt after each extension)."""
        if self._table is None or len(self._table[0]) != len(self.ts):
            self._table = (np.array(self.ts), np.array(self.qs), np.array(self.fs))
        return self._table

    def _step(self, q: np.ndarray, f: np.ndarray, h: float):
        """``integrator.dopri_step`` of this rotation from q, f (4,) over h (s): (q, f, err),
        compiled where numba is (``_rotation_step``: the same sums, one call for the six
        stages)."""
        if rotation_step is None:
            return dopri_step(self._rhs, q, f, h)
        out = np.empty((3, 4))
        rotation_step(*coefficients(DOPRI5), q, f, float(h), self.inv_inertia, self.momentum, out)
        return out[0], out[1], out[2]

    def _extend(self):
        """One more accepted step past the last stored one."""
        for _ in range(MAX_ROTATION_STEPS):
            q, f, err = self._step(self.qs[-1], self.fs[-1], self.h)
            en = float(np.sqrt(np.mean((err / ROTATION_TOL) ** 2)))
            if en <= 1.0:
                norm = np.linalg.norm(q)
                self.ts.append(self.ts[-1] + self.h)
                self.qs.append(q / norm)
                self.fs.append(f / norm)
                self.h *= grow_factor(en)
                return
            self.h *= shrink_factor(en)
        raise SimulationError("the free rotation of the body did not converge")


def _rotation_rhs(q, inv_inertia, momentum, out):
    """``FreeRotation._rhs`` at q (4,) into out (4,): omega = R I^-1 R^T L with R of q
    normalised (``rotation.to_matrix``'s formula), dq/dt = 0.5 [0, omega] q."""
    w, x, y, z = unit_quaternion(q[0], q[1], q[2], q[3])
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_matrix(w, x, y, z)
    lx, ly, lz = momentum[0], momentum[1], momentum[2]
    b0, b1, b2 = r00 * lx + r10 * ly + r20 * lz, r01 * lx + r11 * ly + r21 * lz, r02 * lx + r12 * ly + r22 * lz
    spin = np.empty(3)
    for i in range(3):                                  # I^-1 (R^T L)
        spin[i] = inv_inertia[i, 0] * b0 + inv_inertia[i, 1] * b1 + inv_inertia[i, 2] * b2
    ox = r00 * spin[0] + r01 * spin[1] + r02 * spin[2]
    oy = r10 * spin[0] + r11 * spin[1] + r12 * spin[2]
    oz = r20 * spin[0] + r21 * spin[1] + r22 * spin[2]
    bw, bx, by, bz = q[0], q[1], q[2], q[3]
    out[0] = 0.5 * (0.0 * bw - ox * bx - oy * by - oz * bz)
    out[1] = 0.5 * (0.0 * bx + ox * bw + oy * bz - oz * by)
    out[2] = 0.5 * (0.0 * by - ox * bz + oy * bw + oz * bx)
    out[3] = 0.5 * (0.0 * bz + ox * by - oy * bx + oz * bw)


def _rotation_step(a, e, q, f, h, inv_inertia, momentum, out):
    """One step of the first-same-as-last pair (a (s,s), e (s,): ``rigid_kernel.coefficients``)
    from q, f (4,) over h (s): out (3,4) = [q_new, f_new, err], ``integrator.rk_step``'s sums."""
    stages = a.shape[0]
    k = np.empty((stages, 4))
    k[0] = f
    stage = np.empty(4)
    for i in range(1, stages):
        for c in range(4):
            acc = 0.0
            for j in range(i):
                acc += a[i, j] * k[j, c]
            stage[c] = q[c] + h * acc
        _rotation_rhs(stage, inv_inertia, momentum, k[i])
    for c in range(4):
        acc = 0.0
        for j in range(stages):
            acc += e[j] * k[j, c]
        out[0, c] = stage[c]
        out[1, c] = k[stages - 1, c]
        out[2, c] = h * acc


if jit.ENABLED:
    _rotation_rhs = jit.compile_kernel(_rotation_rhs)
    rotation_step = jit.compile_kernel(_rotation_step)
else:
    rotation_step = None

