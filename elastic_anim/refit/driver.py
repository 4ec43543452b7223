"""Refit the constants of every bounce so the simulated markers pass through targets.

Segment j runs from the start of contact j to the start of contact j+1 and owns
(kappa_j, R_j) (and, opt-in, a tilt of F_hat within +-``max_deflection_deg``). Its markers
are ``end j`` and ``start j+1``. Only contact phases are integrated; flights are closed form
(``BounceModel``), so one segment costs one contact integration from the previous segment's
end state, never a simulation from t = 0.

Derivatives: one lockstep integration of the contact with its constants (and, for the joint
fit, its start state) perturbed (``BounceModel.contact_batch``) gives every column at once,
about 2.5 contacts' worth instead of one contact per column; the ends of contact and the
landings of the perturbed runs are placed to first order. The LM takes Broyden updates from
there, a bounce starts from the previous bounce's Jacobian, and a fit stops once every marker
is within tolerance or no step can move them by a meaningful amount (``NORM_TOLERANCE``).
While the refit runs the model keeps its contact phases (``contact_memo``), so the final
re-simulation reuses the contacts the fit already integrated.

* ``sequential`` (the paper): segment by segment, starting from the state the previous
  fitted segment ends in, minimise the squared distance of its markers to their targets.
* ``joint``: all segments at once (bounded least squares with a small pull towards the
  starting values); the chain rule carries a change of segment j through the later ones.
* ``auto`` (default): sequential, then joint from there when a marker just misses and a
  bounce's own fit did not settle (``AUTO_*``); keeps joint if it lowers the error.
* ``fit_launch_velocity``: the launch velocity also moves, so ``start 0`` can be reached.

This module is the entry point; the pieces are ``segments`` (one segment: evaluation,
lockstep derivatives, its LM problem), ``fits`` (launch velocity, sequential fit), ``joint``
(joint fit) and ``reports`` (residuals and messages).
"""

from __future__ import annotations

import time

import numpy as np

from .. import blas
from ..dynamics import BounceModel, ContactParams, State, params_for_contact, run
from ..errors import CancelledError, ParameterError
from .fits import fit_launch, fit_sequential, launch_state, reached
from .joint import fit_joint
from .options import RefitOptions, RefitResult
from .reports import report
from .segments import STICK_FACTOR, SegmentLayout, SegmentRunner, SegmentTargets, refit_horizon

#: Progress reported once the fits are done (the final re-simulation follows).
FINAL_RUN_AT = 0.9

#: ``auto`` keeps the joint fit only if it lowers the squared error by more than this
#: fraction (not for a change in the last digits).
JOINT_MIN_GAIN = 1e-9

#: ``auto`` runs the joint fit only when the sequential fit leaves a marker outside this
#: fraction of the tolerance (i.e. a marker the report would call unreached): inside it the
#: result is what the artist asked for, and the joint fit's Jacobian costs more than the
#: whole sequential fit.
AUTO_ENOUGH = 1.0
#: ... and only when every marker is within this many tolerances: a marker the sequential fit
#: leaves farther off needs another freedom (a floor tilt, the launch velocity, a smaller
#: move), which coupling the bounces does not give; the report says so at once.
AUTO_JOINT_REACH = 10.0
#: ... and only when a bounce with a marker left outside the tolerance has a fit that did not
#: settle (``lsq.Fit.settled``: it ended on its iteration limit or on a Broyden-updated
#: Jacobian, or its contact never happened). A fit that settled was told by a Jacobian
#: computed at its constants that no step of them reaches its markers or gains: the joint
#: fit could then only trade errors between bounces, and did not reach a single marker more
#: in the drags measured (18 drags of 5-bounce scenes, the joint run in 5: +45 to 100 %
#: time, the error at most 0.6 % lower). ``joint`` mode makes that trade on request.


def refit(model: BounceModel, start: State, contact: ContactParams, segments: list,
          duration: float, original, targets: dict, options: RefitOptions | None = None,
          progress=None) -> RefitResult:
    """Fit per-bounce constants so the markers of ``original`` move to ``targets``.

    Args:
        model, start, contact, segments, duration: what produced ``original`` (a Trajectory);
            ``duration`` in s.
        targets: {(kind, j): (3,) m} for kinds "start"/"end" (``targets_from_moves`` gives
            one for every marker).
        progress: called with the done fraction in [0, 1] after each fitted segment and at
            the end; returning True cancels with CancelledError (nothing is returned).
    """
    opt = options or RefitOptions()
    opt.validate()

    def tick(fraction: float) -> None:
        if progress is not None and progress(fraction):
            raise CancelledError("refit cancelled")

    saved = model.contact_memo
    model.contact_memo = {}          # the final run finds the contacts the fit integrated
    try:
        # Every product of a refit is small (a clip, a step, a few-parameter solve): BLAS
        # held to one thread for all of it, not only inside each clip, so its threads do not
        # wake between clips and spin on the other core (measured: CPU time twice the wall).
        with blas.Threads(blas.SMALL_WORK_THREADS):
            return _refit(model, start, contact, segments, duration, original, targets, opt, tick)
    finally:
        model.contact_memo = saved


def _bounce_length(model: BounceModel, original, n: int) -> float:
    """Mean distance (m) between consecutive landings of ``original``, at least the body's
    size: the scale of the residuals and of the tolerance."""
    markers = original.marker_positions()
    length = float(np.mean(np.linalg.norm(np.diff(markers[::2], axis=0), axis=1))) if n > 1 else model.size
    return max(length, model.size)


def _refit(model, start, contact, segments, duration, original, targets, opt, tick) -> RefitResult:
    """``refit`` with the options checked and the contact memo on."""
    t0 = time.perf_counter()
    n = len(original.contacts)
    if n == 0:
        raise ParameterError("targets", "the trajectory has no contact: nothing to refit")
    base = [params_for_contact(j, contact, segments) for j in range(n)]
    durations = [(c.end_time or duration) - c.start_time for c in original.contacts]
    layout = SegmentLayout(base, durations, model.mass, opt)
    ended = [d for d, c in zip(durations, original.contacts) if c.end_time is not None]
    seg = SegmentRunner(model, refit_horizon(duration), STICK_FACTOR * max(ended) if ended else None)
    length = _bounce_length(model, original, n)
    tgt = {k: np.asarray(v, float) for k, v in targets.items() if k[0] in ("start", "end")}
    seg_targets = SegmentTargets(tgt, length, n)

    v0 = start.v.copy()
    iterations = 0
    reg = np.sqrt(opt.regularization)
    if opt.fit_launch_velocity and ("start", 0) in tgt:
        v0, it = fit_launch(model, start, tgt[("start", 0)], length, duration, reg)
        iterations += it
    if opt.single_precision:     # what Blender stores, so the fits chain from the stored launch
        v0 = v0.astype(np.float32).astype(np.float64)
    first = launch_state(model, start, v0, duration)

    seq = fit_sequential(seg, layout, first, seg_targets, reg, opt, tick)
    iterations += seq.iterations
    chosen, mode = seq.z, "sequential"
    seq_parts = np.concatenate(seq.parts)
    enough = reached(None, opt.tolerance, AUTO_ENOUGH)
    joint_helps = (not enough(seq_parts) and reached(None, opt.tolerance, AUTO_JOINT_REACH)(seq_parts)
                   and not all(settled or enough(part) for part, settled in zip(seq.parts, seq.settled)))
    if opt.mode == "joint" or (opt.mode == "auto" and joint_helps):
        z_joint, it, e_seq, e_joint = fit_joint(seg, layout, first, seg_targets, reg, opt, seq)
        iterations += it
        if opt.mode == "joint" or e_joint < e_seq * (1 - JOINT_MIN_GAIN):
            chosen, mode = z_joint, "joint"

    tick(FINAL_RUN_AT)
    fitted = [layout.params(j, z) for j, z in enumerate(chosen)]     # float32 if single
    launch = State(start.t, start.x.copy(), v0.copy(), start.q.copy(), start.omega.copy())
    traj = run(model, launch, contact, fitted, duration)
    residuals, messages, total = report(traj, tgt, length, opt)
    tick(1.0)
    return RefitResult(segments=fitted, launch_velocity=v0, trajectory=traj, targets=tgt,
                       residuals=residuals, messages=messages, mode=mode, iterations=iterations,
                       seconds=time.perf_counter() - t0, total_error=total, bounce_length=length)
