"""The refit's fits beyond one segment: the launch velocity and all segments jointly.

``_fit_launch`` moves the launch velocity so the first landing (``start 0``) reaches its
target (closed-form Jacobian without drag). ``_chain`` runs the segments one after the
other from a start state; ``_fit_joint`` fits all segments' constants at once, its
Jacobian from one lockstep integration per segment (constants and start state perturbed)
carried through the later segments by the chain rule. ``_reached`` is the LM stop test
shared with the sequential fit in ``refit``.
"""

from __future__ import annotations

import numpy as np

from ..dynamics import BounceModel, State
from .lsq import levenberg_marquardt
from .segments import EPS, _state_members, _state_vector

#: A fit stops when a step would move the scaled residual norm by less than this fraction of
#: the tolerance (a plateau of unreachable targets).
NORM_TOLERANCE = 0.02


def _reached(n_marker_residuals: int, tolerance: float):
    """Stop test: every marker (3 scaled residuals each) within a tenth of the tolerance."""

    def done(r):
        m = r[:n_marker_residuals].reshape(-1, 3)
        return len(m) == 0 or float(np.linalg.norm(m, axis=1).max()) < 0.1 * tolerance

    return done


def _launch_state(model: BounceModel, start: State, v0: np.ndarray, duration: float):
    s = State(start.t, start.x.copy(), v0.copy(), start.q.copy(), start.omega.copy())
    if model.lowest_height(s.x, s.q)[0] < 0.0:
        return s
    t_hit = model.next_contact(s, duration + 5.0 * max(1.0, duration))
    if t_hit is None:
        return None
    x, v, q = model.flight(s, t_hit)
    return State(t_hit, x[0], v[0], q[0], s.omega.copy())


def _fit_launch(model, start, target, length, duration, reg):
    """Launch velocity whose flight lands (starts contact 0) at ``target``; least change."""
    v_init = start.v.copy()
    scale = max(float(np.linalg.norm(v_init)), np.sqrt(np.linalg.norm(model.gravity) * model.size), 1e-3)

    landings = {}

    def landing(z):
        key = z.tobytes()
        if key not in landings:
            landings[key] = _launch_state(model, start, v_init + z * scale, duration)
        return landings[key]

    def fun(z):
        s = landing(z)
        pos = s.x if s is not None else start.x + 1e3 * length
        return np.concatenate([(pos - target) / length, 10 * reg * z])

    def jac_fd(z, step=1e-6):
        f0 = fun(z)
        return np.stack([(fun(z + step * e) - f0) / step for e in np.eye(3)], axis=1)

    def jac(z):
        # Closed form without drag: the landing x = x0 + v0 tau + g tau^2 / 2 with tau where
        # the lowest height G(tau, v0) = 0; dG/dv0 = n tau (the spin does not depend on v0).
        s = landing(z)
        if model.drag_rate != 0.0 or s is None or s.t <= start.t:
            return jac_fd(z)
        tau = s.t - start.t
        _, which = model.lowest_height(s.x, s.q)
        rate = model.height_rate(s.x, s.v, s.q, s.omega)
        if rate >= 0.0:
            return jac_fd(z)
        dtau = -tau * model.colliders[which].normal / rate
        J = (tau * np.eye(3) + np.outer(s.v, dtau)) * (scale / length)
        return np.vstack([J, 10 * reg * np.eye(3)])

    big = np.full(3, 10.0)
    z, _, it, _ = levenberg_marquardt(fun, jac, np.zeros(3), -big, big, _reached(3, 1e-4), 30)
    return v_init + z * scale, it


def _chain(seg, layout, first, n, zs, seg_residual, start_at=0, states=None, fast=False):
    """Residuals of all segments from segment ``start_at`` on; fills ``states`` (contact starts)."""
    out = []
    state = first if start_at == 0 else states[start_at]
    h0 = None
    for j in range(start_at, n):
        if states is not None:
            states[j] = state
        if state is None:
            out.append(np.full(len(seg_residual(j, np.zeros(3), np.zeros(3))), 1e3))
            continue
        end, state, nxt = seg.run(state, layout.params(j, zs[j]), j, fast, h0 if start_at == 0 else None)
        h0 = seg.first_step
        out.append(seg_residual(j, end, nxt))
    return out


def _fit_joint(seg, layout, first, n, z_start, seg_residual, reg, opt, known=None):
    """All segments at once. The Jacobian is exact to first order and costs one lockstep
    integration per segment: each contact is run with its constants and its start state
    perturbed, and the chain rule carries a change of segment j through the later ones.

    ``known``: (start states, residual parts, per-segment (dr/dz, dS/dz)) of the sequential
    fit at ``z_start``, reused for the first evaluation and Jacobian there.
    """
    per = layout.per
    z_ref = np.concatenate([layout.z0(j) for j in range(n)])
    bounds = [layout.bounds(j) for j in range(n)]
    lo = np.concatenate([b[0] for b in bounds])
    hi = np.concatenate([b[1] for b in bounds])
    cache = {}
    model = seg.model
    vscale = max(np.sqrt(np.linalg.norm(model.gravity) * model.size), 1e-6)

    def split(z):
        return [z[j * per:(j + 1) * per] for j in range(n)]

    def fun(z):
        if "z" in cache and np.array_equal(cache["z"], z):
            return np.concatenate(cache["parts"] + [reg * (z - z_ref)])
        states = [None] * n
        parts = _chain(seg, layout, first, n, split(z), seg_residual, 0, states)
        cache["z"], cache["states"], cache["parts"] = z.copy(), states, parts
        return np.concatenate(parts + [reg * (z - z_ref)])

    def jac(z):
        if "z" not in cache or not np.array_equal(cache["z"], z):
            fun(z)
        states, parts = cache["states"], cache["parts"]
        reuse = known is not None and np.array_equal(z, z_known)
        zs = split(z)
        sizes = [len(p) for p in parts]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        J = np.zeros((offsets[-1] + len(z), len(z)))
        A, C, D, P = [None] * n, [None] * n, [None] * n, [None] * n
        for j in range(n):
            state = states[j]
            if state is None:
                continue
            steps = np.where(zs[j] + EPS > hi[j * per:(j + 1) * per], -EPS, EPS)
            own = 0 if reuse and known[2][j] is not None else per
            params = [layout.params(j, zs[j])] + [
                layout.params(j, zs[j] + steps[i] * np.eye(per)[i]) for i in range(own)]
            y = np.concatenate([state.x, state.v, state.q])
            starts = [np.tile(y, (own + 1, 1))]
            chain_on = j > 0          # how its start moves the later segments (none move 0's)
            if chain_on:
                rows, s_steps = _state_members(state, model.size, max(vscale, float(np.linalg.norm(state.v))))
                starts.append(rows)
                params += [params[0]] * len(rows)
            if len(params) == 1:
                A[j], D[j] = known[2][j]
                continue
            end_x, nxt, pos = seg.run_batch(state, params, j, np.vstack(starts))
            r0 = seg_residual(j, end_x[0], pos[0])
            res = [seg_residual(j, end_x[b], pos[b]) - r0 for b in range(1, len(params))]
            if own:
                A[j] = np.array(res[:per]).T.reshape(len(r0), per) / steps
            else:
                A[j] = known[2][j][0]
            if nxt[0] is not None and all(x is not None for x in nxt):
                dS = np.array([_state_vector(nxt[b], nxt[0]) for b in range(1, len(params))]).T
                D[j] = dS[:, :own] / steps if own else known[2][j][1]
                if chain_on:
                    P[j] = dS[:, own:] / s_steps
            elif not own:
                D[j] = known[2][j][1]
            if chain_on:
                C[j] = np.array(res[own:]).T.reshape(len(r0), 9) / s_steps
        for j in range(n):
            if A[j] is None:
                continue
            J[offsets[j]:offsets[j + 1], j * per:(j + 1) * per] = A[j]
            T = D[j]
            for k in range(j + 1, n):
                if T is None or C[k] is None:
                    break
                J[offsets[k]:offsets[k + 1], j * per:(j + 1) * per] = C[k] @ T
                T = P[k] @ T if P[k] is not None else None
        J[offsets[-1]:, :] = reg * np.eye(len(z))
        return J

    z0 = np.clip(np.concatenate(z_start), lo, hi)
    z_known = z0.copy()
    if known is not None and np.array_equal(z0, np.concatenate(z_start)):
        cache["z"], cache["states"], cache["parts"] = z0.copy(), list(known[0]), list(known[1])
    else:
        known = None
    r_start = fun(z0)
    nres = len(np.concatenate(cache["parts"]))
    e_start = float(r_start[:nres] @ r_start[:nres])
    z, r, it, _ = levenberg_marquardt(fun, jac, z0, lo, hi, _reached(nres, opt.tolerance),
                                      opt.max_iterations, broyden=True,
                                      norm_tolerance=NORM_TOLERANCE * opt.tolerance,
                                      trust_updates=True)
    return split(z), it, e_start, float(r[:nres] @ r[:nres])
