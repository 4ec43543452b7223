"""Lockstep contact integration of B nearby members at once: the refit's derivatives.

The refit needs how the end of a contact (and so its markers and the next landing) moves
when the constants (kappa, R, tilt) or the start state of that contact change. Finite
differences of separate ``BounceModel.contact`` runs would each pick their own adaptive
steps, so their differences would be dominated by step-size noise. Here the reference run
(member 0) and its perturbations (members 1..B-1) are integrated together with member 0's
step sizes (internal numerical differentiation): their differences from member 0 vary
smoothly with the perturbation and give the derivatives, at about 2.5 contacts' cost for
all the columns instead of one contact per column (``refit_segments._Segments.run_batch``).

The right-hand side is that of equation (1) in ``dynamics`` (``BounceModel._rhs_factory``),
evaluated for every member in one numpy pass. Shapes (B members):

* ``Y`` (B,10): per member x (3) m, v (3) m/s, q (4) w,x,y,z; ``F`` (B,10) its dY/dt;
  ``params``: B ``ContactParams`` (kappa, R, tilt per member).
* ``contact_batch`` returns B end ``State``s (their contact ends placed to first order
  from member 0's) and whether member 0's contact ended before ``t_end``.
* ``rot_matrices``: Q (B,4) unit quaternions -> (B,3,3); tables ``_QUAT_TO_MATRIX``
  (16,9) and ``_QDOT`` (12,4) turn products q_i q_j and omega_j q_k into matrix entries
  and dq/dt by one matrix product.
"""

from __future__ import annotations

import numpy as np

from .. import rotation as rot
from .model import CLIP_BAND, EVENT_TOL, MAX_STEPS_PER_CONTACT, State, _omega_from_qdot, tangent_basis
from ..errors import SimulationError
from .integrator import _A_ROWS, _E, bracket_root, hermite_cubic, hermite_quintic


def contact_batch(model, y0: np.ndarray, t0: float, params: list, index: int, t_end: float,
                  h0: float | None = None):
    """Integrate contact ``index`` for B nearby members in lockstep (shared step sizes).

    Member 0 (y0[0], params[0]) is the reference: it controls the steps and its end of
    contact is located as in ``BounceModel.contact``. The others are perturbations of it (of the start
    state or the constants); sharing the steps makes their differences from member 0
    smooth in the perturbation (internal numerical differentiation), and each member's
    own end of contact is placed to first order from member 0's. Returns
    (list of end States, one per member, ended).
    """
    Y = np.array(y0, dtype=np.float64)
    B = len(Y)
    base = State(t0, Y[0, 0:3].copy(), Y[0, 3:6].copy(), Y[0, 6:10].copy(), np.zeros(3))
    _, which = model.lowest_height(base.x, base.q)
    r0 = rot.to_matrix(base.q / np.linalg.norm(base.q))
    clippers = [model.mesh.local(r0, base.x, c, CLIP_BAND * model.size) for c in model.colliders]
    rhs = _rhs_batch_factory(model, params, which, clippers)
    lowest = model._local_lowest(clippers)
    t = t0
    F = rhs(Y)
    vscale = max(float(np.linalg.norm(base.v)), np.sqrt(np.linalg.norm(model.gravity) * model.size), 1e-6)
    tol = model.rtol * np.concatenate([np.full(3, model.size), np.full(3, vscale), np.full(4, 1.0)])
    h = h0 if h0 else 0.01 * model.size / vscale
    h_max = max(0.05, 10 * h)
    penetrated = False
    ended = False
    deadline = model._deadline()
    for n_step in range(MAX_STEPS_PER_CONTACT):
        if n_step % 64 == 63:
            model._check_deadline(deadline, f"contact {index}")
        if t >= t_end:
            break
        h = min(h, t_end - t, h_max)
        Y_new, F_new, err = _dopri_batch(rhs, Y, F, h)
        en = float(np.sqrt(np.mean((err[0] / tol) ** 2)))
        if not np.isfinite(en):
            h *= 0.1
            continue
        if en > 1.0:
            h *= max(0.2, 0.9 * en ** -0.2)
            continue
        t_new = t + h
        Y_new[:, 6:10] /= np.linalg.norm(Y_new[:, 6:10], axis=1)[:, None]
        g_new = lowest(Y_new[0, 0:3], Y_new[0, 6:10])
        if penetrated and g_new >= 0.0:
            t, Y, F = _locate_end_batch(model, rhs, lowest, t, Y, F, t_new, Y_new, F_new)
            ended = True
            break
        if g_new < 0.0:
            penetrated = True
            model._check_not_sunk(Y_new[0, 0:3], t_new)
        t, Y, F = t_new, Y_new, F_new
        h *= min(5.0, 0.9 * max(en, 1e-10) ** -0.2)
    else:
        raise SimulationError(
            f"contact {index} needed more than {MAX_STEPS_PER_CONTACT} steps; the contact is "
            f"too stiff for the mass (lower kappa or raise the mass)")
    times = np.full(B, t)
    if ended and B > 1:
        # Member b leaves where its lowest height returns to zero: one Newton step from
        # member 0's end time (first order in the perturbation, like the states).
        gs = np.array([lowest(Y[b, 0:3], Y[b, 6:10]) for b in range(B)])
        rate = model.height_rate(Y[0, 0:3], Y[0, 3:6], Y[0, 6:10], _omega_from_qdot(Y[0, 6:10], F[0, 6:10]))
        if rate > 0.0:
            dt = -(gs - gs[0]) / rate
            dt[0] = 0.0
            # Back (or on) to each member's own exit with its in-contact derivative.
            Y = Y + dt[:, None] * rhs(Y, True)
            Y[:, 6:10] /= np.linalg.norm(Y[:, 6:10], axis=1)[:, None]
            F = rhs(Y, False)
            times = t + dt
    ends = [State(float(times[b]), Y[b, 0:3].copy(), Y[b, 3:6].copy(), Y[b, 6:10].copy(),
                  _omega_from_qdot(Y[b, 6:10], F[b, 6:10])) for b in range(B)]
    return ends, ended


def _rhs_batch_factory(model, params: list, dominant: int, clippers):
    """Right-hand side of ``BounceModel._rhs_factory`` for B states at once: Y (B,10) -> (B,10)."""
    m = model.mass
    kappa = np.array([p.kappa for p in params])
    damp = np.array([p.damping for p in params])
    cols = model.colliders
    tilts = []
    for c in cols:
        if all(p.tilt == (0.0, 0.0) for p in params):
            tilts.append(None)
            continue
        e1, e2 = tangent_basis(c.normal)
        tilts.append(np.array([rot.to_matrix(rot.from_rotation_vector(p.tilt[0] * e1 + p.tilt[1] * e2))
                               for p in params]))
    g = model.gravity
    c_air = model.air_drag
    floor = 1e-12 * model.size
    normals = np.array([c.normal for c in cols])
    points = np.array([c.point for c in cols])

    single = len(cols) == 1
    n0, p0 = normals[0], points[0]
    cross0 = np.array([[0.0, -n0[2], n0[1]], [n0[2], 0.0, -n0[0]], [-n0[1], n0[0], 0.0]]).T

    def rhs(Y, touching=None):
        # The contact-only terms (damping, the rolling radius) switch for every member
        # together, as member 0 does (or as ``touching`` says): a member switching on its
        # own inside a step would make the members' differences jump, not vary smoothly.
        B = len(Y)
        X, V = Y[:, 0:3], Y[:, 3:6]
        Q = Y[:, 6:10] / np.sqrt(np.einsum("ij,ij->i", Y[:, 6:10], Y[:, 6:10]))[:, None]
        R = rot_matrices(Q)
        if single:
            vol_total, best_c = clippers[0].clip_batch(R, X)
            arm = X - best_c
            # Without volume best_c is the lowest vertex (never the centre): force 0.
            dist = np.maximum(np.sqrt(np.einsum("ij,ij->i", arm, arm)), floor)
            force = (kappa * vol_total / dist)[:, None] * arm
            if tilts[0] is not None:
                force = np.einsum("bij,bj->bi", tilts[0], force)
            best_v = vol_total
            n = n0
            patch = best_c - ((best_c - p0) @ n)[:, None] * n
            rho_h = np.maximum((X - p0) @ n, floor)
        else:
            force = np.zeros((B, 3))
            vol_total = np.zeros(B)
            best_v = np.full(B, -1.0)
            best = np.full(B, dominant)
            best_c = np.zeros((B, 3))
            for i, lc in enumerate(clippers):
                vol, cen = lc.clip_batch(R, X)
                arm = X - cen
                dist = np.sqrt(np.einsum("ij,ij->i", arm, arm))
                ok = (vol > 0.0) & (dist > 0.0)
                push = np.where(ok, kappa * vol / np.where(ok, dist, 1.0), 0.0)[:, None] * arm
                if tilts[i] is not None:
                    push = np.einsum("bij,bj->bi", tilts[i], push)
                force += push
                vol_total += vol
                better = (vol > 0.0) & (vol > best_v)
                best_v = np.where(better, vol, best_v)
                best = np.where(better, i, best)
                best_c = np.where(better[:, None], cen, best_c)
            n, point = normals[best], points[best]                     # (B,3)
            patch = best_c - np.einsum("ij,ij->i", best_c - point, n)[:, None] * n
            rho_h = np.maximum(np.einsum("ij,ij->i", X - point, n), floor)
        if touching is None:
            touching = bool(vol_total[0] > 0.0)
        if touching:
            drag = (damp + c_air) / m
            d = X - patch
            rho = np.sqrt(np.einsum("ij,ij->i", d, d))
            rho = np.where(rho > floor, rho, rho_h)
        else:
            drag = np.full(B, c_air / m)
            rho = rho_h
        # omega = n x v_t / rho = n x v / rho; dq/dt = [0, omega] q / 2 (both linear maps).
        omega = (V @ cross0 if single else np.cross(n, V)) / rho[:, None]
        qdot = (omega[:, :, None] * Q[:, None, :]).reshape(B, 12) @ _QDOT
        return np.concatenate([V, g + force / m - drag[:, None] * V, qdot], axis=1)

    return rhs


def _locate_end_batch(model, rhs, lowest, t0, Y0, F0, t1, Y1, F1):
    """``BounceModel._locate_end`` on member 0's dense output, then one exact lockstep step there."""
    h = t1 - t0
    y0, f0, y1, f1 = Y0[0], F0[0], Y1[0], F1[0]

    def height(tt):
        sfrac = np.array([(tt - t0) / h])
        x, _ = hermite_quintic(y0[0:3], y0[3:6], f0[3:6], y1[0:3], y1[3:6], f1[3:6], h, sfrac)
        q = hermite_cubic(y0[6:10], f0[6:10], y1[6:10], f1[6:10], h, sfrac)[0]
        return lowest(x[0], q)

    a, b = bracket_root(height, t0, height(t0), t1, height(t1), EVENT_TOL)
    nudge = [EVENT_TOL]
    for _ in range(60):
        Y_e, F_e, _ = _dopri_batch(rhs, Y0, F0, b - t0)
        Y_e[:, 6:10] /= np.linalg.norm(Y_e[:, 6:10], axis=1)[:, None]
        g_e = lowest(Y_e[0, 0:3], Y_e[0, 6:10])
        if g_e >= 0.0:
            return b, Y_e, F_e
        b = model._retry_end(b, t1, g_e, Y_e[0], F_e[0], nudge)
        if b >= t1:
            break
    return t1, Y1, F1


def _dopri_batch(rhs, Y, F0, h):
    """``dopri_step`` for B states (B,10) at once; rhs maps (B,10) -> (B,10)."""
    shape = Y.shape
    k = np.empty((7, Y.size))
    k[0] = F0.reshape(-1)
    y = Y.reshape(-1)
    for i in range(1, 7):
        k[i] = rhs((y + h * (_A_ROWS[i] @ k[:i])).reshape(shape)).reshape(-1)
    Y_new = (y + h * (_A_ROWS[6] @ k[:6])).reshape(shape)
    err = (h * (_E @ k)).reshape(shape)
    return Y_new, k[6].reshape(shape).copy(), err


def rot_matrices(Q: np.ndarray) -> np.ndarray:
    """(B,4) unit quaternions -> (B,3,3) rotation matrices (``rot.to_matrix`` of each)."""
    B = len(Q)
    return ((Q[:, :, None] * Q[:, None, :]).reshape(B, 16) @ _QUAT_TO_MATRIX).reshape(B, 3, 3)


def _quat_to_matrix_table() -> np.ndarray:
    """(16, 9): entries of the rotation matrix as linear combinations of q_i q_j (|q| = 1)."""
    table = np.zeros((4, 4, 3, 3))
    w, x, y, z = 0, 1, 2, 3
    terms = {
        (0, 0): [(w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)],
        (1, 1): [(w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)],
        (2, 2): [(w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)],
        (0, 1): [(x, y, 2), (w, z, -2)], (0, 2): [(x, z, 2), (w, y, 2)],
        (1, 0): [(x, y, 2), (w, z, 2)], (1, 2): [(y, z, 2), (w, x, -2)],
        (2, 0): [(x, z, 2), (w, y, -2)], (2, 1): [(y, z, 2), (w, x, 2)],
    }
    for (r, c), items in terms.items():
        for i, j, k in items:
            table[i, j, r, c] += k
    return table.reshape(16, 9)


_QUAT_TO_MATRIX = _quat_to_matrix_table()


def _qdot_table() -> np.ndarray:
    """(12, 4): dq/dt = 0.5 [0, omega] q as a linear map of the products omega_j q_k."""
    table = np.zeros((3, 4, 4))
    w, x, y, z = 0, 1, 2, 3
    for out, items in {0: [(0, x, -1), (1, y, -1), (2, z, -1)], 1: [(0, w, 1), (1, z, 1), (2, y, -1)],
                       2: [(1, w, 1), (2, x, 1), (0, z, -1)], 3: [(2, w, 1), (0, y, 1), (1, x, -1)]}.items():
        for j, k, c in items:
            table[j, k, out] += 0.5 * c
    return table.reshape(12, 4)


_QDOT = _qdot_table()
