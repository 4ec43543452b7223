"""``BounceModel``: one rigid body against its colliders, under one of the two contact models.

``contact_model`` 'rigid' (default: force along the collider normal at the centroid of the
penetrating volume, friction, Euler's equations; state (13,)) or 'paper' (equation (1) as
published, kinematic rolling; state (10,)). The force laws are in ``force.py``.

The model holds what every phase needs (mass, gravity, air drag, the rest mesh prepared for
clipping, accuracy, wall-clock limit) and runs the phases:

* ``contact`` / ``contact_batch``: contact phases, integrated (``contact.integrate_contact``
  on the force law of ``force``), for one run or for a reference and its perturbations;
* ``flight`` / ``next_contact``: closed-form flight and the search for the next touch-down
  (``flight``).

Both force laws are written once, in ``force.py``; flight in ``flight.py`` (its RIGID
rotation of a non-isotropic body in ``free_rotation.py``).
"""

from __future__ import annotations

import numpy as np

from .. import rotation as rot
from ..errors import ParameterError
from . import flight as closed_form
from .contact import integrate_contact, place_member_ends
from .force import PAPER_STATE, RIGID_STATE
from .free_rotation import FreeRotation, is_isotropic
from .mesh_collider import MeshCollider
from .penetration import ClippingMesh, PlaneCollider
from .state import CONTACT_MODELS, DEFAULT_CONTACT_MODEL, DEFAULT_RTOL, ContactParams, ContactPhase, State

#: Accepted range of the relative accuracy of contact integration.
RTOL_RANGE = (1e-12, 1e-2)
#: A mesh collider's separation rate differences over this fraction of the body size.
RATE_STEP = 1e-6
#: Flight rotations kept per model (one per flight start; the refit revisits a few).
FREE_ROTATION_MEMO = 64


class BounceModel:
    """One rigid body against plane and mesh colliders under ``contact_model``.

    Args:
        body: an ``ElasticBody`` (its rest vertices define V).
        colliders: list of ``PlaneCollider`` and ``MeshCollider`` (any mix).
        gravity: (3,) m/s^2.
        air_drag: linear drag c_air, N s/m (flight and contact; never refit).
        rtol: relative accuracy of contact integration (lengths scaled by the body size;
            default ``state.DEFAULT_RTOL``).
        time_limit: wall-clock seconds one ``contact``/``next_contact`` call may take before
            it gives up with a SimulationError (None: no limit).
        contact_model: 'rigid' (default) or 'paper'.

    Colliders are used through ``clipper`` (one per collider per contact) and
    ``lowest_height`` / ``height_rate``; ``is_plane`` tells the two kinds apart.
    """

    def __init__(self, body, colliders, gravity=(0.0, 0.0, -9.81), air_drag: float = 0.0,
                 rtol: float = DEFAULT_RTOL, time_limit: float | None = 300.0,
                 contact_model: str = DEFAULT_CONTACT_MODEL):
        if contact_model not in CONTACT_MODELS:
            raise ParameterError("contact_model", f"must be one of {', '.join(CONTACT_MODELS)}, got {contact_model!r}")
        self.contact_model = contact_model
        #: Length of a contact state row: 10 (PAPER: x, v, q) or 13 (RIGID: x, v, q, L).
        self.state_size = RIGID_STATE if contact_model == "rigid" else PAPER_STATE
        self.body = body
        self.mass = float(body.mass)
        self.colliders = list(colliders)
        if not self.colliders:
            raise ParameterError("colliders", "at least one collider is needed")
        for c in self.colliders:
            if not isinstance(c, (PlaneCollider, MeshCollider)):
                raise ParameterError("colliders", f"must be PlaneCollider or MeshCollider, got {type(c).__name__}")
        #: Per collider: a plane (True) or a mesh (False).
        self.is_plane = [isinstance(c, PlaneCollider) for c in self.colliders]
        self.has_mesh = not all(self.is_plane)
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
        #: Largest principal moment (kg m^2): the angular momentum's tolerance scale.
        self.inertia_scale = float(np.linalg.eigvalsh(body.inertia)[-1])
        #: RIGID flight keeps omega constant (closed form) only for an isotropic body.
        self.wobbles = contact_model == "rigid" and not is_isotropic(body.inertia)
        self._rotations = {}
        #: Per mesh collider, the clipper the flight search measures with near it.
        self._search_clips = {}

    # ------------------------------------------------------------------ states
    def row(self, s: State) -> np.ndarray:
        """The contact state row (state_size,) of ``s``: [x, v, q] and for RIGID the world
        angular momentum L = R I R^T omega (kg m^2/s)."""
        if self.state_size == PAPER_STATE:
            return np.concatenate([s.x, s.v, s.q])
        r = rot.to_matrix((s.q / np.linalg.norm(s.q)).tolist())
        return np.concatenate([s.x, s.v, s.q, r @ (self.body.inertia @ (r.T @ s.omega))])

    def state_at(self, t: float, y: np.ndarray, f: np.ndarray) -> State:
        """State at time t (s) of a contact row y and its derivative f (state_size,)."""
        return State(float(t), y[0:3].copy(), y[3:6].copy(), y[6:10].copy(), rot.omega_from_qdot(y[6:10], f[6:10]))

    def free_rotation(self, s: State):
        """The ``FreeRotation`` of the flight from ``s`` (RIGID, non-isotropic body), or None
        when omega stays constant in flight (PAPER, or an isotropic body)."""
        if not self.wobbles:
            return None
        key = (s.t, s.q.tobytes(), s.omega.tobytes())
        hit = self._rotations.get(key)
        if hit is None:
            if len(self._rotations) >= FREE_ROTATION_MEMO:
                self._rotations.clear()
            hit = self._rotations[key] = FreeRotation(self.body.inertia, s.t, s.q, s.omega)
        return hit

    def flight_omega(self, s: State, q: np.ndarray) -> np.ndarray:
        """World angular velocity (3,) rad/s at orientation q (4,) of the flight from ``s``."""
        free = self.free_rotation(s)
        return s.omega.copy() if free is None else free.omega(q)

    def flight_state(self, s: State, t: float) -> State:
        """The State at time t (s) of the flight from ``s``."""
        x, v, q = closed_form.flight(self, s, t)
        return State(float(t), x[0], v[0], q[0], self.flight_omega(s, q[0]))

    def spin_bound(self, s: State) -> float:
        """Bound (rad/s) on |omega| over the flight from ``s`` (|L| / smallest moment)."""
        free = self.free_rotation(s)
        if free is None:
            return float(np.linalg.norm(s.omega))
        return float(np.linalg.norm(free.momentum)) / float(np.linalg.eigvalsh(self.body.inertia)[0])

    # ------------------------------------------------------------------ geometry
    def clipper(self, i: int, r: np.ndarray, x: np.ndarray, margin: float):
        """The clipper of collider i near the pose (r (3,3), x (3,) m), faces within margin m:
        a ``LocalClip`` (plane: clip_batch -> volume, centroid) or a ``MeshClip`` (mesh:
        clip_batch -> volume, centroid, normal); both have lowest_height(R, X)."""
        c = self.colliders[i]
        if self.is_plane[i]:
            return self.mesh.local(r, x, c, margin)
        return c.local(self.mesh, r, x, margin)

    def _mesh_height(self, i: int, r: np.ndarray, x: np.ndarray) -> float:
        """Signed separation (m) of the body from mesh collider i: the bounding sphere's exact
        clearance while it is clear, else the clipper's (``MeshClip.lowest_height``)."""
        c = self.colliders[i]
        gap = c.clearance(x, self.size)
        if gap > 0.0:
            return gap
        clip = self._search_clips.get(i)
        if clip is None:
            clip = self._search_clips[i] = c.local(self.mesh, r, x, 0.0)
        return clip.lowest_height(r, x)

    def lowest_height(self, x: np.ndarray, q: np.ndarray) -> tuple[float, int]:
        """Smallest signed height (m) of the rest mesh above any collider, and that collider
        (for a mesh collider a lower bound on the gap when clear, minus the mean depth V / A
        when penetrating: ``MeshClip.lowest_height``)."""
        r = rot.to_matrix(np.asarray(q, dtype=np.float64).tolist())
        best, which = np.inf, 0
        for i, c in enumerate(self.colliders):
            h = self.mesh.lowest_height(r, x, c) if self.is_plane[i] else self._mesh_height(i, r, x)
            if h < best:
                best, which = h, i
        return best, which

    def height_rate(self, x, v, q, omega) -> float:
        """d/dt (m/s) of the lowest height (that vertex moving with v + omega x r; for a mesh
        collider the rate of its separation, ``MeshClip.height_rate``)."""
        r = rot.to_matrix((np.asarray(q) / np.linalg.norm(q)).tolist())
        best, rate = np.inf, 0.0
        for k, c in enumerate(self.colliders):
            if not self.is_plane[k]:
                h = self._mesh_height(k, r, x)
                if h < best:
                    best, rate = h, self._mesh_rate(k, r, x, v, omega)
                continue
            heights = self.mesh.local_vertices @ (c.normal @ r)
            i = int(np.argmin(heights))
            h = float((x - c.point) @ c.normal) + float(heights[i])
            if h < best:
                arm = r @ self.mesh.local_vertices[i]
                best, rate = h, float(c.normal @ (v + np.cross(omega, arm)))
        return rate

    def _mesh_rate(self, k: int, r, x, v, omega) -> float:
        """d/dt (m/s) of mesh collider k's separation (``_mesh_height``) for the body moving
        rigidly with v (3,) m/s and omega (3,) rad/s: a central difference over
        ``RATE_STEP`` of the body size of motion (the same signed measure on both sides of
        zero, which the members' end placement and the end's Newton retries need)."""
        v, omega = np.asarray(v, dtype=np.float64), np.asarray(omega, dtype=np.float64)
        speed = float(np.linalg.norm(v)) + float(np.linalg.norm(omega)) * self.size
        if speed == 0.0:
            return 0.0
        dt = RATE_STEP * self.size / speed
        h = [self._mesh_height(k, rot.to_matrix(rot.from_rotation_vector(sign * dt * omega)) @ r,
                               np.asarray(x, dtype=np.float64) + sign * dt * v) for sign in (-1.0, 1.0)]
        return (h[1] - h[0]) / (2.0 * dt)

    def contact_normal(self, x: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Unit normal (3,) of the collider nearest the body at pose (x (3,) m, q (4,)): a
        plane's normal, or a mesh's area-weighted normal of its surface inside the body
        (its nearest face's normal when none is inside)."""
        _, which = self.lowest_height(x, q)
        if self.is_plane[which]:
            return self.colliders[which].normal.copy()
        r = rot.to_matrix((np.asarray(q) / np.linalg.norm(q)).tolist())
        return self.clipper(which, r, np.asarray(x, dtype=np.float64), 0.0).clip(r, x)[2]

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
        y0 = self.row(s)[None]
        run = integrate_contact(self, y0, s.t, [params], index, t_end, h0, record=True)
        ya, fa = np.array(run.ys), np.array(run.fs)
        end = self.state_at(run.t, run.Y[0], run.F[0])
        return ContactPhase(index=index, collider=run.collider, params=params, t=np.array(run.ts),
                            x=ya[:, 0:3], v=ya[:, 3:6], a=fa[:, 3:6], q=ya[:, 6:10], qdot=fa[:, 6:10],
                            peak_volume=run.peak_volume, ended=run.ended, end=end,
                            first_step=run.first_step, t_needed=run.t_needed, evaluations=run.evaluations)

    def contact_batch(self, y0: np.ndarray, t0: float, params: list, index: int, t_end: float,
                      h0: float | None = None, rtol: float | None = None):
        """Contact ``index`` for B nearby members in lockstep: y0 (B, state_size) rows
        (``row``) at t0 (s), params
        (B,) ``ContactParams`` -> (B end States, whether member 0's contact ended).

        Member 0 is the reference: it controls the steps and its end is located exactly;
        members 1.. are perturbations of it (start state or constants), and each one's end
        is placed to first order from member 0's. The refit's derivatives. ``rtol``: the
        step control's tolerance (default the model's).
        """
        run = integrate_contact(self, y0, t0, params, index, t_end, h0, record=False, rtol=rtol)
        times = place_member_ends(self, run)
        Y, F = run.Y, run.F
        ends = [self.state_at(times[b], Y[b], F[b]) for b in range(len(Y))]
        return ends, run.ended
