"""Contact phases of equation (1): adaptive integration from touch-down to lift-off.

One loop for every use: a single simulation integrates a batch of one; the refit's
derivatives integrate a reference member (0) and its perturbations (1..B-1) in lockstep
with member 0's step sizes (internal numerical differentiation: the members' differences
then vary smoothly with the perturbation instead of carrying step-size noise).

* ``integrate_contact``: adaptive Runge-Kutta steps (``integrator``, ``TABLEAU``) on the
  model's force law (``force.contact_force``: ``ContactForce`` or ``RigidContactForce``)
  with its contact terms on at every stage (``ContactEquation``) until member 0's lowest
  vertex is back above every collider, the end located on the quintic dense output and hit
  exactly by one more step (``locate_end``).
* ``place_member_ends``: each perturbed member's own lift-off, to first order from member 0's.

Shapes: Y (B,n) states [x (3) m, v (3) m/s, q (4)] (n = 10, PAPER) or [x, v, q, L (3)
kg m^2/s] (n = 13, RIGID; ``BounceModel.state_size``), F (B,n) their time derivatives; t s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import rotation as rot
from ..errors import SimulationError
from .contact_kernel import (
    PENETRATED,
    REJECTED,
    STOP_CHUNK,
    STOP_END,
    STOP_END_TIME,
    STOP_SUNK,
    TAKEN,
    ContactSteps,
)
from .force import PAPER_STATE, contact_force
from .integrator import (
    NONFINITE_FACTOR,
    bracket_root,
    error_norm,
    grow_factor,
    hermite_cubic,
    hermite_quintic,
    rk_step,
    shrink_factor,
)
from .state import MAX_STEPS_PER_CONTACT, Deadline
from .tableaus import DOPRI5

#: The contact's tableau. Not DOP853: a faceted body's clipped volume is only C^1 in its
#: depth (its slope jumps as each vertex crosses the collider), so the 8th order is not
#: reached; for the same contact times (``tests/engine/test_accuracy.py``) DOP853 took 2 to 3
#: times DOPRI5's force evaluations (at rtol 1e-8: 8756 against 4148, sliding ball).
TABLEAU = DOPRI5

#: Event times are resolved to this width (s).
EVENT_TOL = 1e-9
#: Contact clips start with the faces within this fraction of the body size of the plane
#: (the band also grows with the depth; 0.1 cost a soft 10k-vertex drop 25 %).
CLIP_BAND = 0.02
#: The first step of a contact without a hint moves the body this fraction of its size.
FIRST_STEP_FRACTION = 0.01
#: No step is longer than this (s), nor than ``MAX_STEP_GROWTH`` first steps.
MAX_STEP = 0.05
MAX_STEP_GROWTH = 10.0
#: Retries of the exact step onto the located end before falling back to the bracket's end.
END_RETRIES = 60
#: Newton steps onto the end overshoot by this factor so the retry lands outside.
END_OVERSHOOT = 1.01


@dataclass
class ContactRun:
    """Result of ``integrate_contact``: the final time ``t`` (s), states Y (B,n) and
    derivatives F (B,n) there, whether member 0's contact ``ended``, member 0's accepted
    step ends ``ts`` (k,), ``ys`` / ``fs`` (k,n) when recorded, and the force law's
    ``evaluations`` (batch calls)."""

    t: float
    Y: np.ndarray
    F: np.ndarray
    ended: bool
    collider: int
    peak_volume: float
    first_step: float
    t_needed: float
    ts: list = field(default_factory=list)
    ys: list = field(default_factory=list)
    fs: list = field(default_factory=list)
    rhs: object = None
    lowest: object = None
    evaluations: int = 0


def lowest_through(clippers):
    """lowest_height(x, q) (m) of the rest mesh over the contact's clippers (cheap, exact)."""
    if len(clippers) == 1:
        clipper = clippers[0]
        return lambda x, q: clipper.lowest_height(rot.to_matrix((q / np.linalg.norm(q)).tolist()), x)

    def lowest(x, q):
        r = rot.to_matrix((q / np.linalg.norm(q)).tolist())
        return min(c.lowest_height(r, x) for c in clippers)

    return lowest


def check_not_sunk(model, x: np.ndarray, t: float):
    """Refuse a centre of mass (3,) m below any plane or inside any mesh collider's solid at
    time t (s): kappa too low."""
    for i, (c, plane) in enumerate(zip(model.colliders, model.is_plane)):
        if (float((x - c.point) @ c.normal) <= 0.0) if plane else c.contains(x):
            raise SimulationError(
                f"the body sank through collider {i} at t = {t:.4f} s: kappa is too low "
                f"for this mass and speed; raise kappa or lower the drop height")


def integrate_contact(model, Y0: np.ndarray, t0: float, params, index: int, t_end: float,
                      h0: float | None = None, record: bool = True,
                      rtol: float | None = None) -> ContactRun:
    """Integrate contact ``index`` from Y0 (B,n) at t0 (touching, V = 0) to its end.

    ``params``: B ``ContactParams``. Member 0 controls the steps and the end; the run stops
    at ``t_end`` if the contact lasts longer (``ended`` False). ``h0``: first step (s), e.g.
    the previous contact's. ``record`` keeps member 0's step ends for dense output.
    The loop is bounded by ``MAX_STEPS_PER_CONTACT`` and the model's wall-clock limit.
    It is one function on purpose (about 90 lines): the accept/reject decision, the end
    check, the sunk check and the recording act on the same step and read best together;
    with the compiled law, runs of plain steps are one call of ``contact_kernel`` (the same
    decisions, compiled), and the loop here takes each step that call stops before.
    """
    Y = np.array(Y0, dtype=np.float64)
    x0, q0 = Y[0, 0:3], Y[0, 6:10] / np.linalg.norm(Y[0, 6:10])
    _, dominant = model.lowest_height(x0, q0)
    r0 = rot.to_matrix(q0)
    # Only faces near each collider are clipped (rebuilt if the body goes deeper or turns).
    clippers = [model.clipper(i, r0, x0, CLIP_BAND * model.size) for i in range(len(model.colliders))]
    rhs = contact_force(model, params, dominant, clippers)
    on = ContactEquation(rhs)
    # The compiled law on one plane also takes whole steps in one call (``rigid_kernel``).
    compiled = getattr(rhs, "compiled", None) if TABLEAU.fsal and len(TABLEAU.errors) == 1 else None
    t = t0
    F = on(Y)
    vscale = max(float(np.linalg.norm(Y[0, 3:6])), np.sqrt(np.linalg.norm(model.gravity) * model.size), 1e-6)
    rtol = model.rtol if rtol is None else rtol
    tol = rtol * np.concatenate([np.full(3, model.size), np.full(3, vscale), np.full(4, 1.0)])
    rigid = None
    if Y.shape[1] > PAPER_STATE:            # RIGID: L, scaled by the largest moment's spin scale
        rigid = np.full(3, rtol * model.inertia_scale * vscale / model.size)
        tol = np.concatenate([tol, rigid])
    h = h0 if h0 else FIRST_STEP_FRACTION * model.size / vscale
    h_max = max(MAX_STEP, MAX_STEP_GROWTH * h)
    run = ContactRun(t, Y, F, False, dominant, 0.0, 0.0, t)
    if record:
        run.ts.append(t), run.ys.append(Y[0]), run.fs.append(F[0])
    penetrated = rejected = False
    # Friction's stick-slip switches are kinks of the force a retried step must not grow
    # back into at once; without friction (PAPER, or RIGID with mu = 0) the steps are those
    # of the plain control, so a frictionless RIGID ball takes exactly PAPER's steps.
    hold = rigid is not None and any(p.friction > 0.0 for p in params)
    deadline = Deadline(model.time_limit)
    # Runs of plain steps as one compiled call (``contact_kernel``); Python takes the rest.
    plain = None if rigid is None else ContactSteps.of(compiled, TABLEAU, tol)
    # With the compiled loop every lowest height is its measure, so both loops end alike.
    lowest = lowest_through(clippers) if plain is None else plain.lowest_height(lowest_through(clippers))
    n_step = 0
    while True:
        if n_step >= MAX_STEPS_PER_CONTACT:
            raise SimulationError(
                f"contact {index} needed more than {MAX_STEPS_PER_CONTACT} steps; the contact is "
                f"too stiff for the mass (lower kappa or raise the mass)")
        deadline.check(f"contact {index}", n_step)
        if t >= t_end:
            break
        if plain is not None:
            clock = np.array([t, h, run.t_needed, run.first_step, run.peak_volume, penetrated, rejected, hold,
                              0.0, 0.0])
            done = plain.run(Y, F, clock, t_end, h_max, MAX_STEPS_PER_CONTACT - n_step)
            if done is not None:
                stop, Y, F, ts, ys, fs = done
                t, h, run.t_needed, run.first_step, run.peak_volume = (float(v) for v in clock[:5])
                penetrated, rejected = bool(clock[PENETRATED]), bool(clock[REJECTED])
                taken = int(clock[TAKEN])
                on.evaluations += (TABLEAU.stages - 1) * taken
                if record and len(ts):
                    run.ts.extend(ts.tolist()), run.ys.extend(ys), run.fs.extend(fs)
                deadline.check_clock(f"contact {index}")
                if stop in (STOP_CHUNK, STOP_END_TIME):
                    n_step += taken
                    continue
                # the step that stopped it (ended, sunk, or for the Python law) is taken below
                n_step += taken - (stop in (STOP_END, STOP_SUNK))
        n_step += 1
        run.t_needed = max(run.t_needed, t + min(h, h_max))
        h = min(h, t_end - t, h_max)
        step = None if compiled is None else compiled.step(TABLEAU, Y, F, h)
        if step is None:
            Y_new, F_new, errs = rk_step(TABLEAU, on, Y, F, h)
        else:
            Y_new, F_new, errs = step
            on.evaluations += TABLEAU.stages - 1
        norm = error_norm if rigid is None else rigid_error_norm
        en = TABLEAU.norm([norm(err[0], tol) for err in errs])
        if not np.isfinite(en):
            h *= NONFINITE_FACTOR
            rejected = True
            continue
        if en > 1.0:
            h *= shrink_factor(en, TABLEAU.exponent)
            rejected = True
            continue
        if not run.first_step:
            run.first_step = h
        t_new = t + h
        Y_new[:, 6:10] /= np.linalg.norm(Y_new[:, 6:10], axis=1)[:, None]
        g_new = lowest(Y_new[0, 0:3], Y_new[0, 6:10])
        if penetrated and g_new >= 0.0:
            t, Y, F = locate_end(model, on, lowest, t, Y, F, t_new, Y_new, F_new, plain)
            run.ended = True
            if record:
                run.ts.append(t), run.ys.append(Y[0]), run.fs.append(F[0])
            # Out of contact (the flight's spin, PAPER's rolling radius): the terms off.
            F = on.off(Y)
            break
        if g_new < 0.0:
            penetrated = True
            check_not_sunk(model, Y_new[0, 0:3], t_new)
        run.peak_volume = max(run.peak_volume, float(rhs.volume[0]))
        if record:
            run.ts.append(t_new), run.ys.append(Y_new[0]), run.fs.append(F_new[0])
        t, Y, F = t_new, Y_new, F_new
        h *= grow_factor(en, TABLEAU.exponent, rejected and hold)
        rejected = False
    run.t, run.Y, run.F = t, Y, F
    run.first_step = run.first_step or h
    run.rhs, run.lowest = rhs, lowest
    run.evaluations = on.evaluations
    return run


class ContactEquation:
    """The contact's equation for every stage of its steps: ``rhs`` (the force law) with the
    contact terms on, also at V = 0 (its start, and stages just past its end). Switching them
    by V inside a step (off at the first stage of the first step, where V = 0, on at the later
    ones) makes the damping jump within the step, an O(h R v / m) error the step control does
    not see; the contact's equation runs from the located start to the located end, the terms
    on. ``evaluations`` counts the calls (one per batch, whatever its size)."""

    def __init__(self, rhs):
        self.rhs = rhs
        self.evaluations = 0

    def __call__(self, Y: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        return self.rhs(Y, True)

    def off(self, Y: np.ndarray) -> np.ndarray:
        """dY/dt with the contact terms off (out of contact), counted too."""
        self.evaluations += 1
        return self.rhs(Y, False)


def rigid_error_norm(err: np.ndarray, tol: np.ndarray) -> float:
    """The RIGID error norm of err / tol (13,): the root of the sum of squares over the
    PAPER state's count (10), so a body whose angular momentum errs by nothing (a ball
    without friction) takes exactly the PAPER model's steps; L's error adds to it."""
    return float(np.sqrt(((err / tol) ** 2).sum() / PAPER_STATE))


def locate_end(model, rhs, lowest, t0, Y0, F0, t1, Y1, F1, plain=None):
    """End of contact inside the step [t0, t1] (s) where member 0's lowest height goes
    from < 0 to >= 0: bracket it on member 0's dense output to ``EVENT_TOL``, then take
    one exact step of every member to the bracket's late end; if that lands still inside
    (interpolation error), move later (``retry_end``), never past t1. -> (t, Y, F).
    ``plain`` (a ``ContactSteps``): the dense output's heights and the exact steps compiled
    (its law's ``step``; ``rk_step`` where that needs the Python law)."""
    h = t1 - t0
    y0, f0, y1, f1 = Y0[0], F0[0], Y1[0], F1[0]

    def height(tt):
        sfrac = np.array([(tt - t0) / h])
        x, _ = hermite_quintic(y0[0:3], y0[3:6], f0[3:6], y1[0:3], y1[3:6], f1[3:6], h, sfrac)
        q = hermite_cubic(y0[6:10], f0[6:10], y1[6:10], f1[6:10], h, sfrac)[0]
        return lowest(x[0], q)

    if plain is not None:
        height = plain.step_height(t0, h, y0, f0, y1, f1, height)
    _, b = bracket_root(height, t0, height(t0), t1, height(t1), EVENT_TOL)
    nudge = [EVENT_TOL]
    for _ in range(END_RETRIES):
        exact = None if plain is None else plain.compiled.step(TABLEAU, Y0, F0, b - t0)
        if exact is None:
            Y_e, F_e, _ = rk_step(TABLEAU, rhs, Y0, F0, b - t0)
        else:
            (Y_e, F_e, _), rhs.evaluations = exact, rhs.evaluations + TABLEAU.stages - 1
        Y_e[:, 6:10] /= np.linalg.norm(Y_e[:, 6:10], axis=1)[:, None]
        g_e = lowest(Y_e[0, 0:3], Y_e[0, 6:10])
        if g_e >= 0.0:
            return b, Y_e, F_e
        b = retry_end(model, b, t1, g_e, Y_e[0], F_e[0], nudge)
        if b >= t1:
            break
    return t1, Y1, F1


def retry_end(model, b: float, t1: float, g_e: float, y_e: np.ndarray, f_e: np.ndarray, nudge: list) -> float:
    """Later end time after an exact step to ``b`` landed a hair inside (height g_e < 0 m):
    a Newton step on the lowest height (slightly long, so the next try lands outside), at
    least a growing nudge (``nudge[0]`` s, doubled here); never past t1."""
    rate = model.height_rate(y_e[0:3], y_e[3:6], y_e[6:10], rot.omega_from_qdot(y_e[6:10], f_e[6:10]))
    step = nudge[0]
    nudge[0] *= 2.0
    if rate > 0.0:
        step = max(step, -END_OVERSHOOT * g_e / rate + EVENT_TOL)
    return min(b + step, t1)


def tangent_heights(model, run: ContactRun):
    """Members' lowest heights (B,) m over the tangent plane of the mesh collider where
    member 0 leaves it (its clip normal n, through member 0's lowest vertex along n), and
    the rate (m/s) of member 0's: one signed measure for every member, as a plane gives
    (the mesh's own separation changes measure at V = 0)."""
    Y, F = run.Y, run.F
    R = rot.to_matrices(Y[:, 6:10])
    clip = run.rhs.clippers[run.collider].clip_batch(R[:1], Y[:1, 0:3])
    n = clip[2][0]
    heights = np.einsum("bij,nj->bni", R, model.mesh.local_vertices) @ n      # (B,n)
    low = np.argmin(heights[0])
    gs = Y[:, 0:3] @ n + heights.min(axis=1)
    gs = gs - gs[0]
    arm = R[0] @ model.mesh.local_vertices[low]
    omega = rot.omega_from_qdot(Y[0, 6:10], F[0, 6:10])
    return gs, float(n @ (Y[0, 3:6] + np.cross(omega, arm)))


def place_member_ends(model, run: ContactRun) -> np.ndarray:
    """Move each perturbed member from member 0's end to its own lift-off (first order).

    Member b leaves where its lowest height returns to zero: one Newton step in time from
    member 0's end with its in-contact derivative. Updates ``run.Y`` / ``run.F`` in place
    and returns the end times (B,) s.
    """
    Y, F, t = run.Y, run.F, run.t
    B = len(Y)
    times = np.full(B, t)
    if not run.ended or B == 1:
        return times
    if model.is_plane[run.collider]:
        gs = np.array([run.lowest(Y[b, 0:3], Y[b, 6:10]) for b in range(B)])
        rate = model.height_rate(Y[0, 0:3], Y[0, 3:6], Y[0, 6:10], rot.omega_from_qdot(Y[0, 6:10], F[0, 6:10]))
    else:
        gs, rate = tangent_heights(model, run)
    if rate <= 0.0:
        return times
    dt = -(gs - gs[0]) / rate
    dt[0] = 0.0
    Y = Y + dt[:, None] * run.rhs(Y, True)
    Y[:, 6:10] /= np.linalg.norm(Y[:, 6:10], axis=1)[:, None]
    run.Y, run.F = Y, run.rhs(Y, False)
    return t + dt

