"""The joint fit: all segments' constants at once.

``chain`` runs the segments one after the other from the start of contact 0; ``fit_joint``
fits every segment's z together, its Jacobian from one lockstep integration per segment
(constants and start state perturbed, ``SegmentRunner.run_batch``) carried through the later
segments by the chain rule. It starts where the sequential fit (``fits.fit_sequential``)
ended and reuses that fit's last evaluation and derivatives there.
"""

from __future__ import annotations

import numpy as np

from ..dynamics import State
from .fits import NORM_TOLERANCE, REACH_MARGIN, SequentialFit, reached
from .lsq import levenberg_marquardt
from .options import RefitOptions
from .segments import EPS, SegmentLayout, SegmentRunner, SegmentTargets, state_members, state_vector

#: Damped steps the joint fit tries per iteration: each is a run of every segment, and when
#: four in a row fail from a fresh Jacobian the markers are out of reach of the constants.
JOINT_MAX_TRIALS = 4

#: Floor (m/s) of the velocity scale of the start-state perturbations (zero gravity).
MIN_VSCALE = 1e-6


def chain(seg: SegmentRunner, layout: SegmentLayout, first: State | None, zs: list,
          targets: SegmentTargets, states: list | None = None) -> list:
    """Residuals (3k,) of every segment for its z in ``zs``, run one after the other from
    ``first`` (where contact 0 starts, or None); fills ``states`` (n,) with the contact starts."""
    out = []
    state = first
    h0 = None
    for j in range(targets.n):
        if states is not None:
            states[j] = state
        if state is None:
            out.append(targets.missing(j))
            continue
        end, state, nxt = seg.run(state, layout.params(j, zs[j]), j, h0)
        h0 = seg.first_step
        out.append(targets(j, end, nxt))
    return out


def _segment_blocks(seg: SegmentRunner, layout: SegmentLayout, targets: SegmentTargets, j: int,
                    state: State, z: np.ndarray, hi: np.ndarray, known, vscale: float):
    """Derivatives of segment j from one lockstep integration.

    Returns (A, C, D, P), each None where not available: A = d residual / dz (m_j, per),
    C = d residual / d start (m_j, 9), D = d next start / dz (9, per), P = d next start /
    d start (9, 9); starts are (x m, v m/s, rotation rad) (``state_vector``). ``known``:
    (A, D) already computed at this z (the sequential fit's), or None. The start of segment
    0 does not move, so it has no C or P.
    """
    per = layout.per
    steps = np.where(z + EPS > hi, -EPS, EPS)
    own = 0 if known is not None else per
    params = [layout.exact_params(j, z)] + [layout.exact_params(j, z + steps[i] * np.eye(per)[i]) for i in range(own)]
    y = seg.model.row(state)
    starts = [np.tile(y, (own + 1, 1))]
    chain_on = j > 0
    if chain_on:
        rows, s_steps = state_members(seg.model, state, max(vscale, float(np.linalg.norm(state.v))))
        starts.append(rows)
        params += [params[0]] * len(rows)
    if len(params) == 1:
        return known[0], None, known[1], None
    end_x, nxt, pos = seg.run_batch(state, params, j, np.vstack(starts))
    r0 = targets(j, end_x[0], pos[0])
    res = [targets(j, end_x[b], pos[b]) - r0 for b in range(1, len(params))]
    A = np.array(res[:per]).T.reshape(len(r0), per) / steps if own else known[0]
    C = D = P = None
    if nxt[0] is not None and all(x is not None for x in nxt):
        dS = np.array([state_vector(nxt[b], nxt[0]) for b in range(1, len(params))]).T
        D = dS[:, :own] / steps if own else known[1]
        if chain_on:
            P = dS[:, own:] / s_steps
    elif not own:
        D = known[1]
    if chain_on:
        C = np.array(res[own:]).T.reshape(len(r0), 9) / s_steps
    return A, C, D, P


def _assemble(blocks: list, offsets: np.ndarray, per: int, reg: float, nz: int) -> np.ndarray:
    """The joint Jacobian (m + nz, nz) from each segment's (A, C, D, P): segment j's z moves
    its own residuals by A_j and segment k > j's by C_k P_{k-1} ... P_{j+1} D_j."""
    n = len(blocks)
    A, C, D, P = zip(*blocks)
    J = np.zeros((offsets[-1] + nz, nz))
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
    J[offsets[-1]:, :] = reg * np.eye(nz)
    return J


def fit_joint(seg: SegmentRunner, layout: SegmentLayout, first: State | None,
              targets: SegmentTargets, reg: float, opt: RefitOptions, known: SequentialFit):
    """All segments at once, from the sequential fit ``known``. The Jacobian is exact to
    first order and costs one lockstep integration per segment: each contact is run with its
    constants and its start state perturbed, and the chain rule carries a change of segment j
    through the later ones. ``reg`` weighs the pull towards the starting constants.

    Returns (z per segment (per,), LM iterations, squared marker error at the start, and at
    the end). Slightly over 60 lines: the residual and Jacobian closures share the chain
    state and read best next to the solver call.
    """
    n = targets.n
    per = layout.per
    z_ref = np.concatenate([layout.z0(j) for j in range(n)])
    bounds = [layout.bounds(j) for j in range(n)]
    lo = np.concatenate([b[0] for b in bounds])
    hi = np.concatenate([b[1] for b in bounds])
    cache = {}
    model = seg.model
    vscale = max(np.sqrt(np.linalg.norm(model.gravity) * model.size), MIN_VSCALE)

    def split(z):
        return [z[j * per:(j + 1) * per] for j in range(n)]

    def fun(z):
        if "z" in cache and np.array_equal(cache["z"], z):
            return np.concatenate(cache["parts"] + [reg * (z - z_ref)])
        states = [None] * n
        parts = chain(seg, layout, first, split(z), targets, states)
        cache["z"], cache["states"], cache["parts"] = z.copy(), states, parts
        return np.concatenate(parts + [reg * (z - z_ref)])

    def jac(z):
        if "z" not in cache or not np.array_equal(cache["z"], z):
            fun(z)
        states, parts = cache["states"], cache["parts"]
        reuse = known is not None and np.array_equal(z, z_known)
        zs = split(z)
        offsets = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(int)
        blocks = []
        for j in range(n):
            if states[j] is None:
                blocks.append((None, None, None, None))
                continue
            known_j = known.derivatives[j] if reuse else None
            blocks.append(_segment_blocks(seg, layout, targets, j, states[j], zs[j],
                                          hi[j * per:(j + 1) * per], known_j, vscale))
        return _assemble(blocks, offsets, per, reg, len(z))

    z0 = np.clip(np.concatenate(known.z), lo, hi)
    z_known = z0.copy()
    if np.array_equal(z0, np.concatenate(known.z)):
        cache["z"], cache["states"], cache["parts"] = z0.copy(), list(known.states), list(known.parts)
    else:
        known = None
    r_start = fun(z0)
    nres = len(np.concatenate(cache["parts"]))
    e_start = float(r_start[:nres] @ r_start[:nres])
    fit = levenberg_marquardt(fun, jac, z0, lo, hi, reached(nres, opt.tolerance),
                              opt.max_iterations, broyden=True,
                              norm_tolerance=NORM_TOLERANCE * opt.tolerance,
                              trust_updates=True, max_trials=JOINT_MAX_TRIALS,
                              reachable=reached(nres, opt.tolerance, REACH_MARGIN))
    r = fit.residuals
    return split(fit.z), fit.iterations, e_start, float(r[:nres] @ r[:nres])
