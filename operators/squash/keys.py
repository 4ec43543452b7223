# SPDX-License-Identifier: GPL-3.0-or-later
"""The squash on the mesh: shape keys ``EA <frame>`` and the curves that key their values.

* ``write`` puts a ``SquashBake`` on the object. Compact (the bake brings a ``cage``): the
  keys go on a hidden cage of ours deforming the mesh (``proxy_keys``); when that cannot hold
  the squash, or in Frames, the offsets go on the mesh as shape keys ``EA <frame>`` (relative
  to the basis; a ``Basis`` is created when the mesh has none). Either way their values are
  LINEAR hats 0/1/0 around their own frame (``hats``). On the mesh, those F-curves go into
  the Key's own action when it has one (the user's keys, e.g. a "Smile", keep playing beside
  ours), else into an action of ours.
* ``clear`` removes only what ``write`` created (record: ``Object.elastic_anim.bake`` and
  ``squash_cage``).
"""

from __future__ import annotations

import contextlib
import re
import time

import numpy as np

import bpy

from ...ui.properties import STORAGE_COMPACT, STORAGE_FRAMES, stamp_storage
from .. import bpy_io
from . import proxy_keys
from .compute import LAST_TIMINGS, SquashBake
from .hats import GROUP_NAME, KEY_PATTERN, KEY_PREFIX, key_name, write_hats

BASIS_NAME = "Basis"
ACTION_SUFFIX = " Squash"


def is_ours(key_block) -> bool:
    return bool(KEY_PATTERN.match(key_block.name))


def action_name(obj) -> str:
    return f"{KEY_PREFIX}{obj.name}{ACTION_SUFFIX}"


# Our weights are F-curves ``key_blocks["EA 0012"].value`` in the Key's own action if it has
# one (clear takes them out again), else in an action of ours (clear removes it once empty).
# Record: ``shape_action_name`` the action holding our curves; ``shape_prev_action_name``
# equal to it when that action is the user's, else the Key's action before ours.

CURVE_PATTERN = re.compile(r'^key_blocks\["EA -?\d{4,}"\]\.value$')


def _channels(key, action):
    """What holds ``action``'s curves for ``key`` (``.fcurves``, ``.groups``): the action itself
    before 4.4, the channelbag of the Key's slot on 4.4+ (None without slot or strip)."""
    if not bpy_io.is_slotted():
        return action
    ad = key.animation_data
    slot = ad.action_slot if ad is not None and ad.action == action else None
    if slot is None or not len(action.layers) or not len(action.layers[0].strips):
        return None
    return action.layers[0].strips[0].channelbag(slot, ensure=True)


def _remove_our_curves(channels) -> None:
    for fc in [fc for fc in channels.fcurves if CURVE_PATTERN.match(fc.data_path)]:
        channels.fcurves.remove(fc)
    group = channels.groups.get(GROUP_NAME)      # 5.0 drops an emptied group by itself
    if group is not None and len(group.channels) == 0:
        channels.groups.remove(group)


def _write_curves(channels, frames) -> None:
    """One LINEAR hat curve per frame (``hats.write_hats``) in ``channels``."""
    if bpy_io.is_slotted():
        group = channels.groups.get(GROUP_NAME) or channels.groups.new(GROUP_NAME)

        def new_fcurve(path):
            fc = channels.fcurves.new(path, index=0)
            fc.group = group
            return fc
    else:
        def new_fcurve(path):
            return channels.fcurves.new(path, index=0, action_group=GROUP_NAME)
    write_hats(new_fcurve, frames)


def _host_action(key, record):
    """The Key's current action if our curves may go into it (None: assign one of ours)."""
    ad = key.animation_data
    action = ad.action if ad is not None else None
    if action is None:
        return None
    ours = bool(record.shape_action_name) and action.name == record.shape_action_name
    slot = getattr(key.animation_data, "action_slot", None)
    if slot is not None and hasattr(slot, "users"):    # 4.4+: only the Key's slot matters
        shared = len(slot.users()) > 1
    else:
        shared = action.users - int(action.use_fake_user) > 1
    if shared and not ours:
        return None                              # other IDs play these curves: keep ours apart
    return action if _channels(key, action) is not None else None


def _clear_curves(key, record) -> None:
    """Take our curves out of the Key's action; an action of ours left empty goes (the Key's
    previous one comes back)."""
    name = record.shape_action_name
    ours = (bpy.data.actions.get(name) if name and record.shape_prev_action_name != name
            else None)
    ad = key.animation_data if key is not None else None
    if ad is not None and ad.action is not None:
        action = ad.action
        channels = _channels(key, action)
        if channels is not None:
            _remove_our_curves(channels)
        if action == ours and (channels is None or len(channels.fcurves) == 0):
            prev = bpy.data.actions.get(record.shape_prev_action_name or "\0")
            bpy_io.assign_action(key, prev, record.shape_prev_action_slot)
            if prev is not None:
                prev.use_fake_user = record.shape_prev_fake_user
            if (not record.shape_had_animation_data and ad.action is None
                    and len(ad.drivers) == 0 and len(ad.nla_tracks) == 0):
                key.animation_data_clear()
    if ours is not None and ours.users == 0:
        bpy.data.actions.remove(ours)
    record.shape_action_name = record.shape_prev_action_name = ""
    record.shape_prev_action_slot = ""


@contextlib.contextmanager
def _object_mode(obj):
    """Shape keys written in Edit Mode would be overwritten by the edit mesh: leave it."""
    if obj.mode != 'EDIT':
        yield
        return
    override = dict(active_object=obj, object=obj, selected_objects=[obj],
                    selected_editable_objects=[obj])
    with bpy.context.temp_override(**override):
        bpy.ops.object.mode_set(mode='OBJECT')
    try:
        yield
    finally:
        with bpy.context.temp_override(**override):
            bpy.ops.object.mode_set(mode='EDIT')


def _remove_our_keys(obj) -> int:
    key = obj.data.shape_keys
    ours = [kb for kb in key.key_blocks if is_ours(kb) and kb != key.reference_key] if key else []
    for kb in ours:
        obj.shape_key_remove(kb)
    return len(ours)


def _restore_active_key(obj, name: str) -> None:
    key = obj.data.shape_keys
    if key is not None:
        obj.active_shape_key_index = max(key.key_blocks.find(name) if name else -1, 0)


def _curve_action(obj, key, record):
    """The action our curves go into: the Key's own when usable, else one of ours (assigned
    to the Key, its previous action recorded); an unassigned one of ours from the last bake
    goes."""
    old = bpy.data.actions.get(record.shape_action_name) if record.shape_action_name else None
    host = _host_action(key, record)
    if host is None:                         # no usable action on the Key: one of ours
        ad = key.animation_data
        prev = ad.action if ad is not None else None
        record.shape_had_animation_data = ad is not None
        record.shape_prev_action_name = prev.name if prev is not None else ""
        record.shape_prev_action_slot = bpy_io.slot_identifier(key)
        record.shape_prev_fake_user = bool(prev is not None and prev.use_fake_user)
        if prev is not None:
            prev.use_fake_user = True       # kept by save while unassigned
        writer = bpy_io.ActionWriter(key, action_name(obj), id_type='KEY', group=GROUP_NAME)
        writer.assign(key)
        host = writer.action
    elif host != old:                        # the user's own action: ours go in beside
        record.shape_prev_action_name = host.name
    if (old is not None and old != host and old.users == 0
            and record.shape_prev_action_name != old.name):
        bpy.data.actions.remove(old)         # ours, left unassigned since the last bake
    if (record.shape_prev_action_name != host.name and host.name != action_name(obj)
            and bpy.data.actions.get(action_name(obj)) is None):
        host.name = action_name(obj)
    return host


#: How the last bake of an object was stored, for its report (object name -> words): the
#: Compact squash's error, or why a Compact bake was written as Frames.
STORAGE_NOTES: dict = {}


def write(obj, inputs, bake: SquashBake | None) -> None:
    """Replace our squash by ``bake`` (None or no frames: remove it): on a cage of ours when
    the bake brings one (Compact) and it holds the squash, else as shape keys on the mesh."""
    settings, record = obj.elastic_anim, obj.elastic_anim.bake
    if bake is None or len(bake.frames) == 0:
        if bake is not None:
            stamp_storage(settings, bake.storage)
        elif record.squash_frames and proxy_keys.cage_of(obj) is None:
            stamp_storage(settings, STORAGE_FRAMES)    # Deform off on an old Frames squash
        else:
            stamp_storage(settings, STORAGE_COMPACT)   # no squash of ours: the default
        clear(obj)
        return
    stamp_storage(settings, bake.storage)      # resolved before the bake marked it baked
    t0 = time.perf_counter()
    STORAGE_NOTES.pop(obj.name, None)
    reason = bake.fallback
    if bake.cage is not None:
        with _object_mode(obj):
            _clear_frames(obj)
            reason = proxy_keys.write(obj, bake)
        if not reason:
            STORAGE_NOTES[obj.name] = (f"within {bake.cage.error:.1e} of the body size of "
                                       "Frames")
            _record(record, bake)
            LAST_TIMINGS["write"] = time.perf_counter() - t0
            return
    if reason:
        STORAGE_NOTES[obj.name] = f"not Compact: {reason}"
    with _object_mode(obj):
        proxy_keys.clear(obj)
    _write_frames(obj, bake)
    _record(record, bake)
    LAST_TIMINGS["write"] = time.perf_counter() - t0


def _record(record, bake) -> None:
    record.squash_frames, record.proxy_nodes = len(bake.frames), bake.proxy_nodes
    record.peak_pressure = bake.peak_pressure


def _write_frames(obj, bake: SquashBake) -> None:
    """One shape key per contact frame on the mesh, keyed by LINEAR hats."""
    record = obj.elastic_anim.bake
    mesh = obj.data
    n = len(mesh.vertices)
    with _object_mode(obj):
        active = obj.active_shape_key.name if obj.active_shape_key is not None else ""
        key = mesh.shape_keys
        if key is None:
            basis = obj.shape_key_add(name=BASIS_NAME, from_mix=False)
            basis.value = 0.0
            record.basis_created = True
            key = mesh.shape_keys
        reference = key.reference_key
        base = np.empty(3 * n, dtype=np.float32)
        reference.data.foreach_get("co", base)
        base = base.reshape(n, 3)
        _remove_our_keys(obj)
        for frame, offset in zip(bake.frames, bake.offsets):
            kb = obj.shape_key_add(name=key_name(frame), from_mix=False)
            kb.relative_key = reference
            kb.value = 0.0                      # 5.0 starts new keys at 1.0
            kb.slider_min, kb.slider_max = 0.0, 1.0
            kb.points.foreach_set("co", (base + offset).ravel())
        _restore_active_key(obj, active)
        host = _curve_action(obj, key, record)
        channels = _channels(key, host)
        _remove_our_curves(channels)
        _write_curves(channels, bake.frames)
        record.shape_action_name = host.name
        mesh.update()


def _clear_frames(obj) -> bool:
    """Remove our shape keys on the mesh, their curves (an action of ours goes, the Key's
    previous one comes back) and the Basis if we created it and no other key remains."""
    record = obj.elastic_anim.bake
    mesh = obj.data
    key = mesh.shape_keys if mesh is not None else None
    had_action = bool(record.shape_action_name)
    removed = 0
    if key is not None:
        with _object_mode(obj):
            active = obj.active_shape_key.name if obj.active_shape_key is not None else ""
            _clear_curves(key, record)
            removed = _remove_our_keys(obj)
            key = mesh.shape_keys
            if (record.basis_created and key is not None and len(key.key_blocks) == 1
                    and key.key_blocks[0].name == BASIS_NAME):
                obj.shape_key_remove(key.key_blocks[0])
                removed += 1
            else:
                _restore_active_key(obj, active)
            mesh.update()
    else:
        _clear_curves(None, record)
    record.basis_created = False
    return bool(removed) or had_action


def clear(obj) -> bool:
    """Remove everything of our squash: the shape keys on the mesh and their curves
    (``_clear_frames``), or the cage, its mesh, keys and action and the modifier
    (``proxy_keys.clear``). Returns True if anything was removed."""
    record = obj.elastic_anim.bake
    with _object_mode(obj):
        removed = proxy_keys.clear(obj)
    removed = _clear_frames(obj) or removed
    record.squash_frames = 0
    record.peak_pressure, record.proxy_nodes = 0.0, 0
    STORAGE_NOTES.pop(obj.name, None)
    return removed


def summary(obj) -> str:
    """``; squash 12 frames, peak pressure 35.2 kPa (800 BEM nodes; compact: 3194-node
    cage, within 4.1e-04 of the body size of Frames)`` (empty without squash)."""
    record = obj.elastic_anim.bake
    if not obj.elastic_anim.deform or record.squash_frames == 0:
        return ""
    cage = proxy_keys.cage_of(obj)
    storage = f"compact: {len(cage.data.vertices)}-node cage" if cage is not None else "frames"
    if obj.name in STORAGE_NOTES:
        storage += f", {STORAGE_NOTES[obj.name]}"
    return (f"; squash {record.squash_frames} frames, peak pressure "
            f"{record.peak_pressure / 1000.0:.3g} kPa ({record.proxy_nodes} BEM nodes; "
            f"{storage})")
