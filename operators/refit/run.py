# SPDX-License-Identifier: GPL-3.0-or-later
"""The refit of one object, top-down (``refit_object``); the operators are in ``refit.operator``.

1. ``original_motion``: the bake's inputs (``gather``) and trajectory (the bake cache, or the
   engine again);
2. ``collect_moves``: every marker farther than ``markers.objects.MOVE_TOLERANCE`` from where
   the bake put it, plus the pinned ones (pinned on the way);
3. ``fit``: the engine relocates the other markers along the path (``targets_from_moves``)
   and fits the constants of every bounce (``refit``);
4. ``store``: the fitted constants go to ``segments`` (and the launch velocity to
   ``initial_velocity`` when it is fitted);
5. ``rebake_or_restore``: the object is rebaked through ``elastic_anim.bake`` so keys, markers
   and shape keys all follow; if that fails the settings are put back.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...elastic_anim.dynamics import BounceModel, initial_state, run
from ...elastic_anim.refit import RefitOptions, extract_markers, refit, targets_from_moves
from ...ui import idnames
from ..bake import cache, record
from ..gather import inputs as gather_inputs
from ..markers import guard, pins
from ..markers import objects as markers
from ..markers import segments as marker_segments

#: The last refit result per object name (for scripts, tests and tools; not saved).
LAST_RESULT: dict = {}


def last_result(name: str):
    """The engine's ``RefitResult`` of the last refit of object ``name`` (or None)."""
    return LAST_RESULT.get(name)


def engine_setup(inputs):
    """(BounceModel, initial State) exactly as ``pipeline.simulate`` builds them (the bake's
    tolerance, so the refit's motion is the one the rebake writes)."""
    model = BounceModel(inputs.body, list(inputs.colliders),
                        inputs.gravity, inputs.air_drag, inputs.rtol, contact_model=inputs.contact_model)
    start = initial_state(inputs.body.center_of_mass, inputs.velocity, (1.0, 0.0, 0.0, 0.0),
                          inputs.angular_velocity)
    return model, start


def collect_moves(obj, valid: set, warnings: list) -> dict:
    """{(kind, j): (3,)} for moved markers (pinned on the way) and pinned ones."""
    moved = {}
    for (kind, j), empty in sorted(markers.find_markers(obj).items()):
        here = markers.marker_location(empty)
        sim = empty.get(markers.SIM_PROP)
        if sim is None or not markers.differs(here, sim):
            continue
        if kind == "launch":
            warnings.append(f"{empty.name}: the launch is the object's start position; move "
                            "the object itself (and rebake) to change it")
            with guard.writing():
                empty.location = tuple(sim)
            continue
        moved[(kind, j)] = np.array(here, dtype=np.float64)
        pins.pin(obj, kind, j, here)
    for key, pos in pins.pins_of(obj).items():
        moved.setdefault(key, pos)
    for key in sorted(set(moved) - valid):
        warnings.append(f"{markers.marker_name(obj, *key)}: this contact no longer happens in "
                        "the frame range; its pin is ignored")
        del moved[key]
    return moved


def _snapshot(settings) -> dict:
    return dict(
        velocity=tuple(settings.initial_velocity), launch_fitted=settings.launch_fitted,
        base_velocity=tuple(settings.base_velocity),
        segs=[(s.custom, s.kappa, s.damping, s.friction, tuple(s.tilt), tuple(s.start_target),
               tuple(s.end_target), s.has_start_target, s.has_end_target, s.start_relocated,
               s.end_relocated) for s in settings.segments])


def _restore(settings, snap) -> None:
    with guard.writing():
        settings.initial_velocity = snap["velocity"]
        settings.launch_fitted = snap["launch_fitted"]
        settings.base_velocity = snap["base_velocity"]
        for seg, v in zip(settings.segments, snap["segs"]):
            (seg.custom, seg.kappa, seg.damping, seg.friction, seg.tilt, seg.start_target, seg.end_target,
             seg.has_start_target, seg.has_end_target, seg.start_relocated,
             seg.end_relocated) = v


def _plain(obj, message: str) -> str:
    """Engine message "end 2: ..." -> "Ball.end.2: ..." (the marker's own name)."""
    head, _, rest = message.partition(": ")
    kind, _, j = head.partition(" ")
    if kind in ("start", "end") and j.isdigit() and rest:
        return f"{markers.marker_name(obj, kind, int(j))}: {rest}"
    return message


def rebake(obj) -> None:
    """Rebake ``obj`` through the bake operator (keys, markers and shape keys)."""
    idnames.operator(idnames.BAKE)(object_name=obj.name)


def original_motion(context, obj, reports: list):
    """(inputs, model, start state, trajectory) of the current bake of ``obj``, or None (with
    an error in ``reports``) when there is nothing to refit."""
    if not record.is_live(obj) or not markers.find_markers(obj):
        reports.append(('ERROR', f"'{obj.name}' has no bake with markers: bake it first"))
        return None
    context.view_layer.update()           # script path: the moved Empties' matrices
    inputs = gather_inputs.gather(context, obj)
    model, start = engine_setup(inputs)
    original = cache.last_trajectory(obj, inputs)      # the bake's, when inputs match
    if original is None:
        original = run(model, start, inputs.contact, list(inputs.segments), inputs.duration)
    if not original.contacts:
        reports.append(('ERROR', f"'{obj.name}' does not touch the floor in the frame range: "
                                 "nothing to refit"))
        return None
    return inputs, model, start, original


def fit(settings, inputs, model, start, original, moved: dict, progress=None):
    """(RefitOptions, the engine's RefitResult) for the moved markers ``{(kind, j): (3,)}``."""
    options = RefitOptions(
        mode=settings.refit_mode.lower(), fit_launch_velocity=settings.fit_launch_velocity,
        max_deflection_deg=float(settings.max_deflection_deg) if settings.use_deflection else 0.0,
        fit_friction=bool(settings.fit_friction) and settings.contact_model == 'RIGID',
        single_precision=True)     # Blender keeps the constants as float32
    targets = targets_from_moves(original, moved, pinned=(), redistribute=True,
                                 fit_launch_velocity=options.fit_launch_velocity)
    res = refit(model, start, inputs.contact, list(inputs.segments), inputs.duration, original,
                targets, options, progress=progress)
    return options, res


def _store_targets(seg, j: int, res, moved: dict, marks: dict) -> None:
    """Targets of bounce j's two markers; a cone for the ones the refit relocated."""
    for kind in ("start", "end"):
        key = (kind, j)
        target = res.targets.get(key)
        setattr(seg, f"has_{kind}_target", target is not None)
        if target is None:
            setattr(seg, f"{kind}_relocated", False)
            continue
        setattr(seg, f"{kind}_target", tuple(map(float, target)))
        relocated = key not in moved and key in marks and float(
            np.abs(np.asarray(target) - marks[key].position).max()) > markers.MOVE_TOLERANCE
        setattr(seg, f"{kind}_relocated", relocated)


def store(settings, options, res, moved: dict, marks: dict) -> None:
    """The fitted constants (and launch velocity) and marker targets into the settings."""
    with guard.writing():
        if options.fit_launch_velocity:
            if not settings.launch_fitted:
                settings.base_velocity = settings.initial_velocity
                settings.launch_fitted = True
            settings.initial_velocity = tuple(map(float, res.launch_velocity))
        for j, (seg, p) in enumerate(zip(settings.segments, res.segments)):
            seg.custom = True
            seg.kappa, seg.damping, seg.friction = float(p.kappa), float(p.damping), float(p.friction)
            seg.tilt = tuple(map(float, p.tilt))
            _store_targets(seg, j, res, moved, marks)


def prime_rebake(obj, inputs, res) -> bool:
    """Give the bake cache the refit's own trajectory for the inputs the rebake will read
    (the stored constants and launch velocity), so the rebake writes it instead of running
    the simulation again; True if they are exactly what the refit simulated (constants
    rounded to float32 by ``RefitOptions.single_precision``, the bake cache's rule)."""
    settings = obj.elastic_anim
    after = dataclasses.replace(inputs, segments=gather_inputs.engine_segments(settings),
                                velocity=np.array(settings.initial_velocity, dtype=np.float64))
    same = (len(after.segments) == len(res.segments)
            and all(a == b for a, b in zip(after.segments, res.segments))
            and np.array_equal(after.velocity, res.launch_velocity))
    if same:
        cache.remember(obj.name, after, res.trajectory)
    return same


def rebake_or_restore(obj, snap: dict, original, duration: float, reports: list) -> bool:
    """Write the ghost path, put the markers back and rebake; on failure restore ``snap``."""
    ghost_written = False
    if not markers.has_ghost(obj):
        markers.write_ghost(obj, original, duration)
        ghost_written = True
    markers.reset_positions(obj)          # the rebake puts every marker at its new place
    try:
        rebake(obj)
    except RuntimeError as err:
        _restore(obj.elastic_anim, snap)
        if ghost_written:
            markers.remove_ghost(obj)
        reports.append(('ERROR', f"Refit of '{obj.name}' could not rebake: {err}"))
        return False
    return True


def report(obj, res, warnings: list, reports: list) -> None:
    """The summary and warnings, into ``reports`` and ``refit_report`` (the panel's lines)."""
    errors = [r["error"] for r in res.residuals if r["error"] is not None]
    worst = max(errors, default=0.0)
    share = 100.0 * worst / res.bounce_length if res.bounce_length else 0.0
    summary = (f"Refit {len(res.segments)} bounces of '{obj.name}' ({res.mode}, "
               f"{res.seconds:.2f} s): farthest marker {worst * 1000:.2f} mm from its target "
               f"({share:.2f}% of a bounce)")
    lines = [summary]
    reports.append(('INFO', summary))
    for w in warnings + [_plain(obj, m) for m in res.messages]:
        reports.append(('WARNING', w))
        lines.append("!" + w)
    with guard.writing():
        obj.elastic_anim.refit_report = "\n".join(lines)


def refit_object(context, obj, reports: list, progress=None) -> bool:
    """The whole refit of ``obj``; appends (level, message) to ``reports``. True if refit.

    ``progress`` (a :class:`Progress`) sees the fit's fraction; a cancel there raises
    CancelledError before anything is written."""
    motion = original_motion(context, obj, reports)
    if motion is None:
        return False
    inputs, model, start, original = motion
    settings = obj.elastic_anim
    warnings = []
    marks = {m.key: m for m in extract_markers(original)}
    moved = collect_moves(obj, set(marks) - {("launch", -1)}, warnings)
    if not moved:
        for w in warnings:
            reports.append(('WARNING', w))
        reports.append(('INFO', f"'{obj.name}': no marker moved or pinned, nothing to refit"))
        return False
    options, res = fit(settings, inputs, model, start, original, moved, progress)
    LAST_RESULT[obj.name] = res
    snap = _snapshot(settings)
    if len(settings.segments) != len(original.contacts):
        marker_segments.sync_segments(obj, original)
    store(settings, options, res, moved, marks)
    prime_rebake(obj, inputs, res)
    if not rebake_or_restore(obj, snap, original, inputs.duration, reports):
        return False
    report(obj, res, warnings, reports)
    return True
