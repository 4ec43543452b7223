"""``BounceModel``: one rigid body against its colliders under equation (1).

The model holds what every phase needs (mass, gravity, air drag, the rest mesh prepared for
clipping, accuracy, wall-clock limit) and runs the phases:

* ``contact`` / ``contact_batch``: contact phases, integrated (``contact.integrate_contact``
  on the force law of ``force``), for one run or for a reference and its perturbations;
* ``flight`` / ``next_contact``: closed-form flight and the search for the next touch-down
  (``flight``).

Equation (1) itself is written once, in ``force.py``.
"""

from __future__ import annotations

import numpy as np

from .. import rotation as rot
from ..errors import ParameterError
from . import flight as closed_form
from .contact import integrate_contact, place_member_ends
from .penetration import ClippingMesh, PlaneCollider
from .state import ContactParams, ContactPhase, State

#: Accepted range of the relative accuracy of contact integration.
RTOL_RANGE = (1e-12, 1e-2)


class BounceModel:
    """Equation (1) for one rigid body against plane colliders.

    Args:
        body: an ``ElasticBody`` (its rest vertices define V).
        colliders: list of ``PlaneCollider``.
        gravity: (3,) m/s^2.
        air_drag: linear drag c_air, N s/m (flight and contact; never refit).
        rtol: relative accuracy of contact integration (lengths scaled by the body size).
        time_limit: wall-clock seconds one ``contact``/``next_contact`` call may take before
            it gives up with a SimulationError (None: no limit).
    """

    def __init__(self, body, colliders, gravity=(0.0, 0.0, -9.81), air_drag: float = 0.0,
                 rtol: float = 1e-6, time_limit: float | None = 300.0):
        self.body = body
        self.mass = float(body.mass)
        self.colliders = list(colliders)
        if not self.colliders:
            raise ParameterError("colliders", "at least one collider is needed")
        for c in self.colliders:
            if not isinstance(c, PlaneCollider):
                raise ParameterError("colliders", f"only plane colliders are supported, got {type(c).__name__}")
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3)
        if not np.isfinite(self.gravity).all():
            raise ParameterError("gravity", f"must be 3 finite numbers, got {gravity!r}")
        if not np.isfinite(air_drag) or air_drag < 0:
            raise ParameterError("air_drag", f"must be zero or a positive N s/m, got {air_drag}")
        if not (RTOL_RANGE[0] <= rtol <= RTOL_RANGE[1]):
            raise ParameterError("rtol", f"must be within {RTOL_RANGE[0]:g}..{RTOL_RANGE[1]:g}, got {rtol}")
        self.air_drag = float(air_drag)
        self.drag_rate = self.air_drag / self.mass          # 1/s
        self.rtol = float(rtol)
        self.mesh = ClippingMesh(body.local_vertices, body.faces)
        self.size = self.mesh.bounding_radius
        self.time_limit = time_limit
        #: None, or a dict in which ``contact`` keeps its phases so that a repeated call with
        #: the same inputs returns the same phase (the refit sets it while it runs).
        self.contact_memo = None

    # ------------------------------------------------------------------ geometry
    def lowest_height(self, x: np.ndarray, q: np.ndarray) -> tuple[float, int]:
        """Smallest signed height (m) of the rest mesh above any collider, and that collider."""
        r = rot.to_matrix(np.asarray(q, dtype=np.float64).tolist())
        best, which = np.inf, 0
        for i, c in enumerate(self.colliders):
            h = self.mesh.lowest_height(r, x, c)
            if h < best:
                best, which = h, i
        return best, which

    def height_rate(self, x, v, q, omega) -> float:
        """d/dt (m/s) of the lowest height (that vertex moving with v + omega x r)."""
        r = rot.to_matrix((np.asarray(q) / np.linalg.norm(q)).tolist())
        best, rate = np.inf, 0.0
        for c in self.colliders:
            heights = self.mesh.local_vertices @ (c.normal @ r)
            i = int(np.argmin(heights))
            h = float((x - c.point) @ c.normal) + float(heights[i])
            if h < best:
                arm = r @ self.mesh.local_vertices[i]
                best, rate = h, float(c.normal @ (v + np.cross(omega, arm)))
        return rate

    # ------------------------------------------------------------------ flight
    def flight(self, s: State, t):
        """Closed-form flight from ``s`` to times t (k,) s -> x (k,3), v (k,3), q (k,4)."""
        return closed_form.flight(self, s, t)

    def next_contact(self, s: State, t_end: float) -> float | None:
        """First contact time (s) in (s.t, t_end] of the flight from ``s``, or None."""
        return closed_form.next_contact(self, s, t_end)

    # ------------------------------------------------------------------ contact
    def contact(self, s: State, params: ContactParams, index: int, t_end: float,
                h0: float | None = None) -> ContactPhase:
        """Integrate contact ``index`` from state ``s`` (touching, V = 0) until V returns to 0.

        Returns the phase with its step end points; ``phase.end`` is the state at the located
        end of contact (or at ``t_end`` when time runs out first, with ``ended`` False).
        """
        memo = self.contact_memo
        if memo is None:
            return self._integrate(s, params, index, t_end, h0)
        key = (s.t, s.x.tobytes(), s.v.tobytes(), s.q.tobytes(), params, index, h0)
        hit = memo.get(key)
        # The same steps are taken for any t_end beyond every step the phase proposed.
        if hit is not None and (t_end == hit[2] or (hit[0].ended and t_end >= hit[1])):
            return hit[0]
        phase = self._integrate(s, params, index, t_end, h0)
        memo[key] = (phase, phase.t_needed, t_end)
        return phase

    def _integrate(self, s: State, params: ContactParams, index: int, t_end: float, h0) -> ContactPhase:
        y0 = np.concatenate([s.x, s.v, s.q])[None]
        run = integrate_contact(self, y0, s.t, [params], index, t_end, h0, record=True)
        ya, fa = np.array(run.ys), np.array(run.fs)
        y, f = run.Y[0], run.F[0]
        end = State(run.t, y[0:3].copy(), y[3:6].copy(), y[6:10].copy(), rot.omega_from_qdot(y[6:10], f[6:10]))
        return ContactPhase(index=index, collider=run.collider, params=params, t=np.array(run.ts),
                            x=ya[:, 0:3], v=ya[:, 3:6], a=fa[:, 3:6], q=ya[:, 6:10], qdot=fa[:, 6:10],
                            peak_volume=run.peak_volume, ended=run.ended, end=end,
                            first_step=run.first_step, t_needed=run.t_needed)

    def contact_batch(self, y0: np.ndarray, t0: float, params: list, index: int, t_end: float,
                      h0: float | None = None):
        """Contact ``index`` for B nearby members in lockstep: y0 (B,10) at t0 (s), params
        (B,) ``ContactParams`` -> (B end States, whether member 0's contact ended).

        Member 0 is the reference: it controls the steps and its end is located exactly;
        members 1.. are perturbations of it (start state or constants), and each one's end
        is placed to first order from member 0's. The refit's derivatives.
        """
        run = integrate_contact(self, y0, t0, params, index, t_end, h0, record=False)
        times = place_member_ends(self, run)
        Y, F = run.Y, run.F
        ends = [State(float(times[b]), Y[b, 0:3].copy(), Y[b, 3:6].copy(), Y[b, 6:10].copy(),
                      rot.omega_from_qdot(Y[b, 6:10], F[b, 6:10])) for b in range(len(Y))]
        return ends, run.ended
