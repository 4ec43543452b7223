# SPDX-License-Identifier: GPL-3.0-or-later
"""Collision markers in the viewport: Empties, the centre-of-mass path and its ghost.

Every bake writes, in the collection ``EA Markers <object>`` (a child of the scene collection,
never rendered):

* one Empty per marker: ``<object>.launch``, ``<object>.start.<j>``, ``<object>.end.<j>``
  with custom properties ``elastic_anim_marker`` ("launch"/"start"/"end"),
  ``elastic_anim_contact`` (j, -1 for the launch), ``elastic_anim_owner`` (the baked object)
  and ``elastic_anim_simulated`` (where the bake put it, world). Spheres are simulated
  markers, cones markers the last refit relocated (the paper's circles and triangles);
* a poly curve ``<object>.path`` of the centre-of-mass path, and after the first refit
  ``<object>.path.original``, the path before the edits (the paper's Fig. 5).

Everything is found again by its custom properties (``elastic_anim_owner`` is an ID pointer,
so renaming the object or the collection does not lose it) and updated in place; only what
carries them is ever removed. The Empties are unparented: their location is world space.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..elastic_anim.refit import extract_markers
from ..ui.segments import NO_RESIDUAL, find_pin
from . import handlers

MARKER_PROP = "elastic_anim_marker"
CONTACT_PROP = "elastic_anim_contact"
OWNER_PROP = "elastic_anim_owner"
SIM_PROP = "elastic_anim_simulated"
RELOCATED_PROP = "elastic_anim_relocated"
CURVE_PROP = "elastic_anim_curve"           # "path" | "ghost"
COLLECTION_PROP = "elastic_anim_markers"
KINDS = ("launch", "start", "end")
#: Empty size as a fraction of the body's bounding radius.
MARKER_SIZE = 0.12
#: Path samples per second of simulated time (plus every marker).
PATH_RATE = 240.0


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
    spline = data.splines.new('POLY')
    spline.points.add(len(points) - 1)
    co = np.ones((len(points), 4), dtype=np.float32)
    co[:, :3] = points
    spline.points.foreach_set("co", co.ravel())
    _link_only(o, coll)
    _tag(o, obj)
    o.matrix_world = ((1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))
    o.hide_select = which == "ghost"
    o.display_type = 'WIRE'
    data.update_tag()
    return o


def path_points(trajectory, duration: float, marker_times=()) -> np.ndarray:
    """(k, 3) centre of mass along the whole path (dense, through every marker)."""
    n = max(int(duration * PATH_RATE), 2)
    times = np.union1d(np.linspace(0.0, duration, n), np.asarray(marker_times, dtype=float))
    return np.asarray(trajectory.sample(times)[0], dtype=np.float64)


def write_ghost(obj, trajectory, duration: float) -> None:
    """The path before the edits, as ``<object>.path.original`` (kept until reset/clear)."""
    with handlers.writing():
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
        with handlers.writing():
            _remove_object(o)


# --------------------------------------------------------------------------- after a bake

def sync_segments(obj, trajectory) -> None:
    """Make ``segments`` one entry per contact of the bake, with the constants each used."""
    settings = obj.elastic_anim
    segs = settings.segments
    contacts = trajectory.contacts
    with handlers.writing():
        while len(segs) < len(contacts):
            prev = segs[len(segs) - 1] if len(segs) else None
            new = segs.add()
            if prev is not None and prev.custom:       # the engine applies the last entry on
                new.custom = True
                new.kappa, new.damping, new.tilt = prev.kappa, prev.damping, prev.tilt
        while len(segs) > len(contacts):
            segs.remove(len(segs) - 1)
        for seg in segs:
            if not seg.custom:
                if seg.kappa != settings.kappa:
                    seg.kappa = settings.kappa
                if seg.damping != settings.damping:
                    seg.damping = settings.damping
                if tuple(seg.tilt) != (0.0, 0.0):
                    seg.tilt = (0.0, 0.0)
        settings.active_segment = min(max(settings.active_segment, 0), max(len(segs) - 1, 0))


def _residuals(obj, trajectory) -> None:
    segs = obj.elastic_anim.segments
    for c, seg in zip(trajectory.contacts, segs):
        seg.start_residual = (float(np.linalg.norm(c.start_position - np.array(seg.start_target)))
                              if seg.has_start_target else NO_RESIDUAL)
        seg.end_residual = (float(np.linalg.norm(c.end_position - np.array(seg.end_target)))
                            if seg.has_end_target and c.end_time is not None else NO_RESIDUAL)


#: {object name: (inputs fingerprint, trajectory)} of the last bake (not saved; a refit
#: reuses the trajectory only when every input is bit-identical).
_LAST_BAKE: dict = {}


def fingerprint(inputs) -> str:
    """Digest of everything the engine reads from ``BakeInputs`` (exact bytes)."""
    import hashlib
    h = hashlib.sha1()
    for arr in (inputs.body.vertices, inputs.body.faces, inputs.plane_point, inputs.plane_normal,
                inputs.gravity, inputs.velocity, inputs.angular_velocity, inputs.times):
        h.update(np.ascontiguousarray(arr).tobytes())
    params = [inputs.contact] + list(inputs.segments)
    h.update(repr([(p.kappa, p.damping, tuple(p.tilt)) for p in params]).encode())
    h.update(repr((inputs.body.mass, inputs.air_drag, len(inputs.segments))).encode())
    return h.hexdigest()


def last_trajectory(obj, inputs):
    """The trajectory of the last bake of ``obj`` (an object or its name) if it was baked
    from exactly ``inputs`` (the engine is deterministic, so it is what a rerun gives)."""
    hit = _LAST_BAKE.get(getattr(obj, "name", obj))
    return hit[1] if hit is not None and hit[0] == fingerprint(inputs) else None


def write(obj, inputs, result) -> None:
    """Markers, path and per-bounce data of a fresh bake (called by ``pipeline.write``)."""
    traj = result.trajectory
    _LAST_BAKE[obj.name] = (fingerprint(inputs), traj)
    sync_segments(obj, traj)
    settings = obj.elastic_anim
    segs = settings.segments
    fps = float(inputs.fps)
    first = float(inputs.frames[0])
    with handlers.writing():
        free_names(obj)
        _residuals(obj, traj)
        for c, seg in zip(traj.contacts, segs):
            seg.frame = first + c.start_time * fps
        coll = ensure_collection(obj)
        existing = find_markers(obj)
        size = MARKER_SIZE * float(inputs.body.bounding_radius)
        marks = extract_markers(traj)
        for m in marks:
            o = _marker_object(obj, existing, m.kind, m.contact, coll)
            relocated = False
            if m.kind != "launch" and m.contact < len(segs):
                relocated = bool(getattr(segs[m.contact], f"{m.kind}_relocated"))
            o.empty_display_type = 'CONE' if relocated else 'SPHERE'
            o.empty_display_size = size
            o.show_in_front = True
            old = o.get(SIM_PROP)
            if not (old is not None and handlers._differs(o.location, old)):
                o.location = tuple(map(float, m.position))
            # else: dragged and not refit yet (auto refit off): it stays where the artist put it
            o.rotation_euler = (0.0, 0.0, 0.0)
            o.scale = (1.0, 1.0, 1.0)
            o.lock_location = (m.kind == "launch",) * 3
            o[SIM_PROP] = _as_float32(m.position)   # what an Empty at the marker reads back
            o[RELOCATED_PROP] = relocated
        for o in existing.values():                 # contacts that no longer happen
            _remove_object(o)
        _write_curve(obj, "path", path_points(traj, inputs.duration, [m.time for m in marks]),
                     coll)


def reset_positions(obj) -> int:
    """Put every marker back where the bake put it; returns how many moved."""
    moved = 0
    with handlers.writing():
        for o in find_markers(obj).values():
            sim = o.get(SIM_PROP)
            if sim is not None and tuple(o.location) != tuple(sim):
                o.location = tuple(sim)
                moved += 1
    return moved


def set_relocated_display(obj) -> None:
    """Cone/sphere of every marker from the relocated flags on ``segments``."""
    segs = obj.elastic_anim.segments
    with handlers.writing():
        for (kind, j), o in find_markers(obj).items():
            rel = kind != "launch" and j < len(segs) and getattr(segs[j], f"{kind}_relocated")
            o.empty_display_type = 'CONE' if rel else 'SPHERE'
            o[RELOCATED_PROP] = bool(rel)


def remove_all(obj) -> int:
    """Remove the markers, curves and collection of ``obj`` (only ours); returns the count."""
    n = 0
    with handlers.writing():
        for o in list(bpy.data.objects):
            if (o.get(MARKER_PROP) in KINDS or o.get(CURVE_PROP) in ("path", "ghost")) \
                    and _owned_by(o, obj):
                _remove_object(o)
                n += 1
        coll = find_collection(obj)
        if coll is not None and len(coll.all_objects) == 0 and len(coll.children) == 0:
            bpy.data.collections.remove(coll)
    return n


def pins_of(obj) -> dict:
    """{(kind, contact): (3,) pinned position}."""
    return {(p.kind, int(p.contact)): np.array(p.position, dtype=np.float64)
            for p in obj.elastic_anim.pins}


def pin(obj, kind: str, contact: int, position) -> None:
    settings = obj.elastic_anim
    with handlers.writing():
        p = find_pin(settings, kind, contact)
        if p is None:
            p = settings.pins.add()
            p.kind, p.contact = kind, int(contact)
        p.position = tuple(map(float, position))


def unpin(obj, kind: str, contact: int) -> bool:
    settings = obj.elastic_anim
    with handlers.writing():
        for i, p in enumerate(settings.pins):
            if p.kind == kind and p.contact == contact:
                settings.pins.remove(i)
                return True
    return False


def forget(obj) -> None:
    """Drop the pins and marker targets of ``obj`` (after Clear; the bounce constants stay)."""
    settings = obj.elastic_anim
    with handlers.writing():
        settings.pins.clear()
        settings.refit_report = ""
        for seg in settings.segments:
            seg.has_start_target = seg.has_end_target = False
            seg.start_relocated = seg.end_relocated = False
            seg.start_residual = seg.end_residual = NO_RESIDUAL
