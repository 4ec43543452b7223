# SPDX-License-Identifier: GPL-3.0-or-later
"""Collision markers in the viewport: Empties, the centre-of-mass path and its ghost.

Every bake writes, in the collection ``EA Markers <object>`` (a child of the scene collection,
never rendered):

* one Empty per marker: ``<object>.launch``, ``<object>.start.<j>``, ``<object>.end.<j>``
  with custom properties ``elastic_anim_marker`` ("launch"/"start"/"end"),
  ``elastic_anim_contact`` (j, -1 for the launch), ``elastic_anim_owner`` (the baked object)
  and ``elastic_anim_simulated`` (where the bake put it, world). Looks (``look``,
  ``set_look``; sizes ``MARKER_SIZES`` relative to the body, launch < start < end): a start is
  a sphere, an end a plain cross, the launch axes; a pinned one (the artist's) also shows its name
  and axes; one the last refit relocated is a cone (the paper's triangles) pointing up at a
  start and down at an end; a pinned marker whose contact left the frame range is kept where
  the artist put it as a cube with its name (unreachable,
  ``elastic_anim_unreachable``) rather than deleted. The launch marker is not selectable
  (``hide_select``; it is locked anyway), so a click on the body selects the body;
* a poly curve ``<object>.path`` of the centre-of-mass path, and after the first refit
  ``<object>.path.original``, the path before the edits (the paper's Fig. 5).

Everything is found again by its custom properties (``elastic_anim_owner`` is an ID pointer,
so renaming the object or the collection does not lose it) and updated in place; only what
carries them is ever removed. The Empties are unparented: their location is world space.
"""

from __future__ import annotations

import numpy as np

import bpy

from ...elastic_anim.refit import extract_markers
from ...ui.panels import OWNER_PROP
from ...ui.segments import find_pin
from . import guard, segments

MARKER_PROP = "elastic_anim_marker"
CONTACT_PROP = "elastic_anim_contact"
SIM_PROP = "elastic_anim_simulated"
RELOCATED_PROP = "elastic_anim_relocated"
UNREACHABLE_PROP = "elastic_anim_unreachable"
CURVE_PROP = "elastic_anim_curve"           # "path" | "ghost"
#: On the path curve: its points as baked (flat (3k,) m) and their times (k,) s, so the live
#: preview (``preview``) can bend the baked path while a marker moves and put it back; on
#: a marker: the time (s) of its contact event. Saved with the file.
BASE_PROP = "elastic_anim_base"
TIMES_PROP = "elastic_anim_times"
TIME_PROP = "elastic_anim_time"
COLLECTION_PROP = "elastic_anim_markers"
KINDS = ("launch", "start", "end")
#: Empty display size (its radius) of each kind, as a fraction of the body's bounding radius.
MARKER_SIZES = {"launch": 0.2, "start": 0.25, "end": 0.4}
#: Empty display type of each kind (``look``), and of relocated and unreachable markers.
#: Each has lines through the marker's centre in the axis views (a click on the centre picks
#: it; a cube's edges would not be hit there): sphere, plain cross, cone (its base edge-on).
SHAPES = {"launch": 'ARROWS', "start": 'SPHERE', "end": 'PLAIN_AXES'}
RELOCATED_SHAPE = 'CONE'
UNREACHABLE_SHAPE = 'CUBE'
#: Rotation about x (rad) of a relocated marker's cone: Blender draws an Empty's cone from its
#: origin along local +y, so +90 deg points it up (a start), -90 deg down (an end).
RELOCATED_TILT = {"start": 0.5 * np.pi, "end": -0.5 * np.pi}
#: Path samples per second of simulated time (plus every marker).
PATH_RATE = 240.0
#: A marker counts as moved when it is farther than this from where the bake put it (m).
MOVE_TOLERANCE = 1e-6


def differs(a, b, tol: float = MOVE_TOLERANCE) -> bool:
    """True when two positions (sequences of floats, m) differ by more than ``tol`` on an axis."""
    return any(abs(float(x) - float(y)) > tol for x, y in zip(a, b))


def collection_name(obj) -> str:
    return f"EA Markers {obj.name}"


def marker_name(obj, kind: str, contact: int) -> str:
    return f"{obj.name}.launch" if kind == "launch" else f"{obj.name}.{kind}.{contact}"


def curve_name(obj, which: str) -> str:
    return f"{obj.name}.path" if which == "path" else f"{obj.name}.path.original"


def _as_float32(v) -> tuple:
    return tuple(float(x) for x in np.asarray(v, dtype=np.float32))


def _owned_by(idb, obj) -> bool:
    owner = idb.get(OWNER_PROP)
    return isinstance(owner, bpy.types.Object) and owner == obj


def marker_info(marker):
    """(owner object, kind, contact) of a marker Empty of ours, else None."""
    kind = marker.get(MARKER_PROP)
    owner = marker.get(OWNER_PROP)
    if kind not in KINDS or not isinstance(owner, bpy.types.Object):
        return None
    return owner, str(kind), int(marker.get(CONTACT_PROP, -1))


def _is_orphan(idb) -> bool:
    """Ours, but its owner was removed (pointer now None) or is in no scene any more."""
    if idb.get(MARKER_PROP) not in KINDS and idb.get(CURVE_PROP) not in ("path", "ghost") \
            and not idb.get(COLLECTION_PROP):
        return False
    owner = idb.get(OWNER_PROP)
    return not isinstance(owner, bpy.types.Object) or not owner.users_scene


def free_names(obj) -> int:
    """Remove our orphaned markers, curves and collection that hold the names ``obj`` is about
    to use (``Ball.end.5``, ``EA Markers Ball``), left by a removed object of the same name, so
    the new ones get the documented names rather than ``.001``. Returns how many went."""
    prefix, n = obj.name + ".", 0
    for o in list(bpy.data.objects):
        if o.name.startswith(prefix) and not _owned_by(o, obj) and _is_orphan(o):
            _remove_object(o)
            n += 1
    coll = bpy.data.collections.get(collection_name(obj))
    if coll is not None and not _owned_by(coll, obj) and _is_orphan(coll) \
            and len(coll.all_objects) == 0 and len(coll.children) == 0:
        bpy.data.collections.remove(coll)
    return n


def marker_location(marker) -> tuple:
    """World position of a marker Empty (its location when unparented)."""
    if marker.parent is None:
        return tuple(marker.location)
    return tuple(marker.matrix_world.translation)


def find_markers(obj) -> dict:
    """{(kind, contact): Empty} of the markers of ``obj``."""
    out = {}
    for o in bpy.data.objects:
        if o.type == 'EMPTY' and o.get(MARKER_PROP) in KINDS and _owned_by(o, obj):
            out[(str(o[MARKER_PROP]), int(o.get(CONTACT_PROP, -1)))] = o
    return out


def find_curve(obj, which: str):
    for o in bpy.data.objects:
        if o.type == 'CURVE' and o.get(CURVE_PROP) == which and _owned_by(o, obj):
            return o
    return None


def find_collection(obj):
    for c in bpy.data.collections:
        if c.get(COLLECTION_PROP) and _owned_by(c, obj):
            return c
    return None


def _scene_of(obj):
    scene = bpy.context.scene
    if scene is not None and obj.name in scene.objects:
        return scene
    return obj.users_scene[0] if obj.users_scene else scene


def ensure_collection(obj):
    """Our marker collection of ``obj``, (re)created and linked under the scene collection."""
    coll = find_collection(obj)
    if coll is None:
        coll = bpy.data.collections.new(collection_name(obj))
        coll[COLLECTION_PROP] = True
        coll[OWNER_PROP] = obj
    coll.hide_render = True
    scene = _scene_of(obj)
    if scene is not None and coll not in scene.collection.children_recursive:
        scene.collection.children.link(coll)
    return coll


def _link_only(o, coll) -> None:
    """Link ``o`` to ``coll`` and to no other collection (after a deleted collection, Blender
    moves the children to the parent collection)."""
    if o.name not in coll.objects:
        coll.objects.link(o)
    for other in list(o.users_collection):
        if other != coll:
            other.objects.unlink(o)


def _tag(o, obj) -> None:
    o[OWNER_PROP] = obj
    o.hide_render = True


def _marker_object(obj, existing: dict, kind: str, j: int, coll):
    name = marker_name(obj, kind, j)
    o = existing.pop((kind, j), None)
    if o is None:
        o = bpy.data.objects.new(name, None)
    elif o.name != name and bpy.data.objects.get(name) is None:
        o.name = name
    _link_only(o, coll)
    _tag(o, obj)
    o[MARKER_PROP] = kind
    o[CONTACT_PROP] = int(j)
    return o


def _write_curve(obj, which: str, points: np.ndarray, coll):
    o = find_curve(obj, which)
    name = curve_name(obj, which)
    if o is None:
        data = bpy.data.curves.new(name, 'CURVE')
        o = bpy.data.objects.new(name, data)
        o[CURVE_PROP] = which
    data = o.data
    data.dimensions = '3D'
    data.bevel_depth = 0.0
    data.splines.clear()
    set_curve_points(o, points)
    _link_only(o, coll)
    _tag(o, obj)
    o.matrix_world = ((1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))
    o.hide_select = which == "ghost"
    o.display_type = 'WIRE'
    data.update_tag()
    return o


def path_times(duration: float, marker_times=()) -> np.ndarray:
    """(k,) s: the path's sample times, ``PATH_RATE`` per second plus every marker's."""
    n = max(int(duration * PATH_RATE), 2)
    return np.union1d(np.linspace(0.0, duration, n), np.asarray(marker_times, dtype=float))


def path_points(trajectory, duration: float, marker_times=()) -> np.ndarray:
    """(k, 3) centre of mass along the whole path (dense, through every marker)."""
    times = path_times(duration, marker_times)
    return np.asarray(trajectory.sample(times)[0], dtype=np.float64)


def set_curve_points(o, points: np.ndarray) -> None:
    """Move the points of curve object ``o``'s one poly spline to ``points`` (k, 3) m in
    place (same count: the preview's path while a marker moves), else rebuild the spline."""
    data = o.data
    if len(data.splines) != 1 or len(data.splines[0].points) != len(points):
        data.splines.clear()
        data.splines.new('POLY').points.add(len(points) - 1)
    co = np.ones((len(points), 4), dtype=np.float32)
    co[:, :3] = points
    data.splines[0].points.foreach_set("co", co.ravel())
    data.update_tag()


def write_ghost(obj, trajectory, duration: float) -> None:
    """The path before the edits, as ``<object>.path.original`` (kept until reset/clear)."""
    with guard.writing():
        coll = ensure_collection(obj)
        times = [m.time for m in extract_markers(trajectory)]
        _write_curve(obj, "ghost", path_points(trajectory, duration, times), coll)


def has_ghost(obj) -> bool:
    return find_curve(obj, "ghost") is not None


def _remove_object(o) -> None:
    data = o.data
    bpy.data.objects.remove(o)
    if data is not None and data.users == 0 and isinstance(data, bpy.types.Curve):
        bpy.data.curves.remove(data)


def remove_ghost(obj) -> None:
    o = find_curve(obj, "ghost")
    if o is not None:
        with guard.writing():
            _remove_object(o)


def write(obj, inputs, result) -> None:
    """Markers, path and per-bounce data of a fresh bake (called by ``pipeline.write``)."""
    traj = result.trajectory
    segments.sync_segments(obj, traj)
    settings = obj.elastic_anim
    segs = settings.segments
    fps = float(inputs.fps)
    first = float(inputs.frames[0])
    with guard.writing():
        free_names(obj)
        segments.write_residuals(obj, traj)
        for c, seg in zip(traj.contacts, segs):
            seg.frame = first + c.start_time * fps
        coll = ensure_collection(obj)
        existing = find_markers(obj)
        radius = float(inputs.body.bounding_radius)
        marks = extract_markers(traj)
        for m in marks:
            o = _marker_object(obj, existing, m.kind, m.contact, coll)
            relocated = False
            if m.kind != "launch" and m.contact < len(segs):
                relocated = bool(getattr(segs[m.contact], f"{m.kind}_relocated"))
            o.empty_display_size = MARKER_SIZES[m.kind] * radius
            o[UNREACHABLE_PROP] = False
            set_look(o, relocated)
            old = o.get(SIM_PROP)
            if not (old is not None and differs(o.location, old)):
                o.location = tuple(map(float, m.position))
            # else: dragged and not refit yet (auto refit off): it stays where the artist put it
            o.scale = (1.0, 1.0, 1.0)
            o.lock_location = (m.kind == "launch",) * 3
            o[SIM_PROP] = _as_float32(m.position)   # what an Empty at the marker reads back
            o[RELOCATED_PROP] = relocated
            o[TIME_PROP] = float(m.time)
        _keep_pinned_unreachable(settings, existing)   # contacts that no longer happen
        times = path_times(inputs.duration, [m.time for m in marks])
        points = np.asarray(traj.sample(times)[0], dtype=np.float64)
        path = _write_curve(obj, "path", points, coll)
        path[BASE_PROP] = points.ravel().tolist()
        path[TIMES_PROP] = times.tolist()


def look(kind: str, pinned: bool = False, relocated: bool = False,
         unreachable: bool = False) -> tuple:
    """(Empty display type, rotation about x in rad, show_name, show_axis) of a marker.

    The kind by its shape (``SHAPES``), a pinned one named and with axes, a relocated one a
    cone (``RELOCATED_TILT``: up at a start, down at an end), an unreachable one
    ``UNREACHABLE_SHAPE`` with its name. Pinned wins over relocated (a pin is never
    relocated), unreachable over both."""
    if unreachable:
        return UNREACHABLE_SHAPE, 0.0, True, False
    if kind != "launch" and pinned:
        return SHAPES[kind], 0.0, True, True
    if kind != "launch" and relocated:
        return RELOCATED_SHAPE, RELOCATED_TILT[kind], False, False
    return SHAPES[kind], 0.0, False, False


def set_look(o, relocated: bool) -> None:
    """Display type, rotation and decorations of marker Empty ``o`` (``look``) from its kind,
    its pin (of its owner), ``relocated`` and its unreachable flag; the size is left as it
    is."""
    info = marker_info(o)
    if info is None:
        return
    owner, kind, j = info
    pinned = kind != "launch" and find_pin(owner.elastic_anim, kind, j) is not None
    shape, tilt, named, axes = look(kind, pinned, relocated, bool(o.get(UNREACHABLE_PROP, False)))
    o.empty_display_type = shape
    o.rotation_euler = (tilt, 0.0, 0.0)
    o.show_name, o.show_axis = named, axes
    o.show_in_front = True
    o.hide_select = kind == "launch"


def _keep_pinned_unreachable(settings, leftover: dict) -> None:
    """Markers ``{(kind, j): Empty}`` whose contact no longer happens: a pinned one (the artist
    dragged it there) stays at its pin as an unreachable cube, the others are removed."""
    for (kind, j), o in leftover.items():
        pin = find_pin(settings, kind, j) if kind != "launch" else None
        if pin is None:
            _remove_object(o)
            continue
        o.location = tuple(pin.position)
        o[UNREACHABLE_PROP] = True
        o[RELOCATED_PROP] = False
        set_look(o, False)


def reset_positions(obj) -> int:
    """Put every marker back where the bake put it; returns how many moved."""
    moved = 0
    with guard.writing():
        for o in find_markers(obj).values():
            sim = o.get(SIM_PROP)
            if sim is not None and tuple(o.location) != tuple(sim):
                o.location = tuple(sim)
                moved += 1
    return moved


def set_relocated_display(obj) -> None:
    """Cone/sphere of every marker from the relocated flags on ``segments``."""
    segs = obj.elastic_anim.segments
    with guard.writing():
        for (kind, j), o in find_markers(obj).items():
            rel = kind != "launch" and j < len(segs) and getattr(segs[j], f"{kind}_relocated")
            set_look(o, bool(rel))
            o[RELOCATED_PROP] = bool(rel)


def remove_all(obj) -> int:
    """Remove the markers, curves and collection of ``obj`` (only ours); returns the count."""
    n = 0
    with guard.writing():
        for o in list(bpy.data.objects):
            if (o.get(MARKER_PROP) in KINDS or o.get(CURVE_PROP) in ("path", "ghost")) \
                    and _owned_by(o, obj):
                _remove_object(o)
                n += 1
        coll = find_collection(obj)
        if coll is not None and len(coll.all_objects) == 0 and len(coll.children) == 0:
            bpy.data.collections.remove(coll)
    return n


