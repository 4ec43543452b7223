# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.refit``, ``reset_markers``, ``reset_parameters`` and ``toggle_pin``.

The refit reads the marker Empties (world positions), takes every marker that is farther
than ``handlers.MOVE_TOLERANCE`` from where the bake put it, plus the pinned ones, as moved;
the engine relocates the others along the path (``targets_from_moves``) and fits the
constants of every bounce (``refit``). The fitted constants go to ``segments`` (and the
launch velocity to ``initial_velocity`` when it is fitted), then the object is rebaked
through ``elastic_anim.bake`` so keys, markers (and shape keys) all follow.
"""

from __future__ import annotations

import time

import bpy
import numpy as np
from bpy.props import IntProperty, StringProperty

from ..elastic_anim.dynamics import PlaneCollider
from ..elastic_anim.dynamics import BounceModel
from ..elastic_anim.errors import CancelledError, ElasticAnimError
from ..elastic_anim.refit import extract_markers
from ..elastic_anim.refit import RefitOptions, refit, targets_from_moves
from ..elastic_anim.dynamics import initial_state, run
from ..ui.segments import NO_RESIDUAL
from . import handlers, markers, pipeline, state
from .bake import owner_of, target_object
from .collider import BakeInputError
from .progress import Progress

#: Engine integration tolerance of the bake (``simulate``'s default).
RTOL = 1e-6
#: The last refit result per object name (for scripts, tests and tools; not saved).
LAST_RESULT: dict = {}


def last_result(name: str):
    """The engine's ``RefitResult`` of the last refit of object ``name`` (or None)."""
    return LAST_RESULT.get(name)


def engine_setup(inputs):
    """(BounceModel, initial State) exactly as ``pipeline.simulate`` builds them."""
    model = BounceModel(inputs.body, [PlaneCollider(point=inputs.plane_point,
                                                    normal=inputs.plane_normal)],
                        inputs.gravity, inputs.air_drag, RTOL)
    start = initial_state(inputs.body.center_of_mass, inputs.velocity, (1.0, 0.0, 0.0, 0.0),
                          inputs.angular_velocity)
    return model, start


def collect_moves(obj, valid: set, warnings: list) -> dict:
    """{(kind, j): (3,)} for moved markers (pinned on the way) and pinned ones."""
    moved = {}
    for (kind, j), empty in sorted(markers.find_markers(obj).items()):
        here = markers.marker_location(empty)
        sim = empty.get(markers.SIM_PROP)
        if sim is None or not handlers._differs(here, sim):
            continue
        if kind == "launch":
            warnings.append(f"{empty.name}: the launch is the object's start position; move "
                            "the object itself (and rebake) to change it")
            with handlers.writing():
                empty.location = tuple(sim)
            continue
        moved[(kind, j)] = np.array(here, dtype=np.float64)
        markers.pin(obj, kind, j, here)
    for key, pos in markers.pins_of(obj).items():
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
        segs=[(s.custom, s.kappa, s.damping, tuple(s.tilt), tuple(s.start_target),
               tuple(s.end_target), s.has_start_target, s.has_end_target, s.start_relocated,
               s.end_relocated) for s in settings.segments])


def _restore(settings, snap) -> None:
    with handlers.writing():
        settings.initial_velocity = snap["velocity"]
        settings.launch_fitted = snap["launch_fitted"]
        settings.base_velocity = snap["base_velocity"]
        for seg, v in zip(settings.segments, snap["segs"]):
            (seg.custom, seg.kappa, seg.damping, seg.tilt, seg.start_target, seg.end_target,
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
    """Rebake ``obj`` through the bake operator (keys, markers and later shape keys)."""
    bpy.ops.elastic_anim.bake(object_name=obj.name)


def refit_object(context, obj, reports: list, progress=None) -> bool:
    """The whole refit of ``obj``; appends (level, message) to ``reports``. True if refit.

    ``progress`` (a :class:`Progress`) sees the fit's fraction; a cancel there raises
    CancelledError before anything is written."""
    settings = obj.elastic_anim
    if not state.is_live(obj) or not markers.find_markers(obj):
        reports.append(('ERROR', f"'{obj.name}' has no bake with markers: bake it first"))
        return False
    context.view_layer.update()           # script path: the moved Empties' matrices
    warnings = []
    inputs = pipeline.gather(context, obj)
    model, start = engine_setup(inputs)
    segments = list(inputs.segments)
    original = markers.last_trajectory(obj, inputs)      # the bake's, when inputs match
    if original is None:
        original = run(model, start, inputs.contact, segments, inputs.duration)
    if not original.contacts:
        reports.append(('ERROR', f"'{obj.name}' does not touch the floor in the frame range: "
                                 "nothing to refit"))
        return False
    marks = {m.key: m for m in extract_markers(original)}
    moved = collect_moves(obj, set(marks) - {("launch", -1)}, warnings)
    if not moved:
        for w in warnings:
            reports.append(('WARNING', w))
        reports.append(('INFO', f"'{obj.name}': no marker moved or pinned, nothing to refit"))
        return False
    options = RefitOptions(
        mode=settings.refit_mode.lower(), fit_launch_velocity=settings.fit_launch_velocity,
        max_deflection_deg=float(settings.max_deflection_deg) if settings.use_deflection else 0.0)
    targets = targets_from_moves(original, moved, pinned=(), redistribute=True,
                                 fit_launch_velocity=options.fit_launch_velocity)
    res = refit(model, start, inputs.contact, segments, inputs.duration, original, targets,
                options, progress=progress)
    LAST_RESULT[obj.name] = res

    snap = _snapshot(settings)
    if len(settings.segments) != len(original.contacts):
        markers.sync_segments(obj, original)
    with handlers.writing():
        if options.fit_launch_velocity:
            if not settings.launch_fitted:
                settings.base_velocity = settings.initial_velocity
                settings.launch_fitted = True
            settings.initial_velocity = tuple(map(float, res.launch_velocity))
        for j, (seg, p) in enumerate(zip(settings.segments, res.segments)):
            seg.custom = True
            seg.kappa, seg.damping = float(p.kappa), float(p.damping)
            seg.tilt = tuple(map(float, p.tilt))
            for kind in ("start", "end"):
                key = (kind, j)
                target = res.targets.get(key)
                setattr(seg, f"has_{kind}_target", target is not None)
                if target is None:
                    setattr(seg, f"{kind}_relocated", False)
                    continue
                setattr(seg, f"{kind}_target", tuple(map(float, target)))
                relocated = key not in moved and key in marks and \
                    float(np.abs(np.asarray(target) - marks[key].position).max()) > handlers.MOVE_TOLERANCE
                setattr(seg, f"{kind}_relocated", relocated)
    ghost_written = False
    if not markers.has_ghost(obj):
        markers.write_ghost(obj, original, inputs.duration)
        ghost_written = True
    markers.reset_positions(obj)          # the rebake puts every marker at its new place
    try:
        rebake(obj)
    except RuntimeError as err:
        _restore(settings, snap)
        if ghost_written:
            markers.remove_ghost(obj)
        reports.append(('ERROR', f"Refit of '{obj.name}' could not rebake: {err}"))
        return False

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
    with handlers.writing():
        settings.refit_report = "\n".join(lines)
    return True


def _emit(op, reports: list) -> set:
    for level, msg in reports:
        op.report({level}, msg)
    if any(level == 'ERROR' for level, _ in reports):
        return {'CANCELLED'}
    return {'FINISHED'}


class _ObjectOperator:
    object_name: StringProperty(
        name="Object", default="", options={'SKIP_SAVE'},
        description="Baked object (empty: the active object)")

    def _object(self, context):
        obj = owner_of(target_object(context, self.object_name))   # a marker: its object
        if obj is None or obj.type != 'MESH':
            self.report({'ERROR'}, f"No mesh object named '{self.object_name}'"
                        if self.object_name else "Select the baked mesh object")
        return obj if obj is not None and obj.type == 'MESH' else None

    def _claim(self, context):
        """The target object, its scheduled auto refit dropped (this operator does the work)."""
        obj = self._object(context)
        if obj is not None:
            handlers._pending_refit.pop(obj.name, None)
        return obj


class ELASTIC_ANIM_OT_refit(_ObjectOperator, bpy.types.Operator):
    """Fit the constants of every bounce so the motion passes through the dragged markers, then rebake"""

    bl_idname = "elastic_anim.refit"
    bl_label = "Refit Bounces"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        obj = self._claim(context)
        if obj is None:
            return {'CANCELLED'}
        reports = []
        started = time.perf_counter()
        progress = Progress(context, label="refit")
        try:
            done = refit_object(context, obj, reports, progress)
        except CancelledError:
            self.report({'WARNING'}, f"Refit of '{obj.name}' cancelled; nothing was changed")
            return {'CANCELLED'}
        except (ElasticAnimError, BakeInputError) as err:
            self.report({'ERROR'}, f"{obj.name}: {err}")
            return {'CANCELLED'}
        finally:
            progress.end()
        result = _emit(self, reports)
        if done:
            print(f"elastic_anim: refit and rebake of '{obj.name}' in "
                  f"{time.perf_counter() - started:.2f} s", flush=True)
        return result if done or 'CANCELLED' in result else {'CANCELLED'}


class ELASTIC_ANIM_OT_reset_markers(_ObjectOperator, bpy.types.Operator):
    """Put every marker back where the simulation has it and forget the pins"""

    bl_idname = "elastic_anim.reset_markers"
    bl_label = "Reset Markers"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        obj = self._claim(context)
        if obj is None:
            return {'CANCELLED'}
        moved = markers.reset_positions(obj)
        settings = obj.elastic_anim
        with handlers.writing():
            n_pins = len(settings.pins)
            settings.pins.clear()
            clear_targets(settings)
            settings.refit_report = ""
        markers.set_relocated_display(obj)
        self.report({'INFO'}, f"'{obj.name}': {moved} markers put back, {n_pins} pins removed")
        return {'FINISHED'}


def clear_targets(settings) -> None:
    for seg in settings.segments:
        seg.has_start_target = seg.has_end_target = False
        seg.start_relocated = seg.end_relocated = False
        seg.start_residual = seg.end_residual = NO_RESIDUAL


class ELASTIC_ANIM_OT_reset_parameters(_ObjectOperator, bpy.types.Operator):
    """Give every bounce the object's Stiffness and Damping again (and the launch velocity from before the refits), then rebake"""

    bl_idname = "elastic_anim.reset_parameters"
    bl_label = "Reset Parameters"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        obj = self._claim(context)
        if obj is None:
            return {'CANCELLED'}
        settings = obj.elastic_anim
        handlers._pending_bake.pop(obj.name, None)
        with handlers.writing():
            for seg in settings.segments:
                seg.custom = False
                seg.kappa, seg.damping, seg.tilt = settings.kappa, settings.damping, (0.0, 0.0)
            clear_targets(settings)
            if settings.launch_fitted:
                settings.initial_velocity = settings.base_velocity
                settings.launch_fitted = False
            settings.refit_report = ""
        markers.remove_ghost(obj)
        if state.is_live(obj):
            markers.reset_positions(obj)
            try:
                rebake(obj)
            except RuntimeError as err:
                self.report({'ERROR'}, f"{obj.name}: {err}")
                return {'CANCELLED'}
        self.report({'INFO'}, f"'{obj.name}': every bounce uses kappa {settings.kappa:g}, "
                              f"R {settings.damping:g} again")
        return {'FINISHED'}


class ELASTIC_ANIM_OT_toggle_pin(_ObjectOperator, bpy.types.Operator):
    """Pin this marker where it is (the refit keeps it there), or unpin it"""

    bl_idname = "elastic_anim.toggle_pin"
    bl_label = "Toggle Marker Pin"
    bl_options = {'REGISTER', 'UNDO', 'INTERNAL'}

    kind: StringProperty(name="Marker", default="end", options={'SKIP_SAVE'})
    contact: IntProperty(name="Contact", default=0, min=0, options={'SKIP_SAVE'})

    def execute(self, context):
        obj = self._object(context)
        if obj is None:
            return {'CANCELLED'}
        if markers.unpin(obj, self.kind, self.contact):
            empty = markers.find_markers(obj).get((self.kind, self.contact))
            if empty is not None and empty.get(markers.SIM_PROP) is not None:
                with handlers.writing():
                    empty.location = tuple(empty[markers.SIM_PROP])
            return {'FINISHED'}
        empty = markers.find_markers(obj).get((self.kind, self.contact))
        if empty is None:
            self.report({'ERROR'}, f"No marker {self.kind} {self.contact}: bake first")
            return {'CANCELLED'}
        markers.pin(obj, self.kind, self.contact, markers.marker_location(empty))
        return {'FINISHED'}


CLASSES = (ELASTIC_ANIM_OT_refit, ELASTIC_ANIM_OT_reset_markers,
           ELASTIC_ANIM_OT_reset_parameters, ELASTIC_ANIM_OT_toggle_pin)
