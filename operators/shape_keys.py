# SPDX-License-Identifier: GPL-3.0-or-later
"""The squash at every contact frame, baked onto shape keys (issue 3).

* ``compute`` reads the settings, then (touching no Blender data any more: it may run in the
  bake's worker thread once it has called ``progress``) runs the engine's ``Squash`` on the
  bake's inputs and trajectory. It changes nothing, so a failure or a cancel leaves the object
  as it was. The result is one mesh-local offset per contact frame.
* ``write`` puts the offsets on the mesh as shape keys ``EA <frame>`` (relative to the basis;
  a ``Basis`` is created when the mesh has none) and keys their values 0/1/0 around their own
  frame (CONSTANT). Those F-curves go into the Key's own action when it has one (the user's
  keys, e.g. a "Smile", keep playing beside ours), else into an action of ours.
* ``clear`` removes only what ``write`` created (record: ``Object.elastic_anim.bake``).

Offsets: the engine's displacements ``d`` are in the body frame (world orientation at the
first frame); the object's world matrix is ``T(x) R T(-com0) M0``, so the mesh-local offset is
``inverse(M0 linear) d``. Cached: the proxy (memory, disk), the compliance (engine) and the
last ``Squash`` objects, so a rebake from the same pose and material only solves the frames.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import tempfile
import time
from collections import OrderedDict

import bpy
import numpy as np

from ..elastic_anim.dynamics import PlaneCollider
from ..elastic_anim.errors import CancelledError
from ..elastic_anim.mesh import ElasticBody
from ..elastic_anim.bem import Squash, check_material
from ..elastic_anim.bem import build_proxy
from ..elastic_anim.bem.cache import cached_proxy, proxy_key
from . import bpy_io
from .collider import BakeInputError

KEY_PREFIX = "EA "
BASIS_NAME = "Basis"
ACTION_SUFFIX = " Squash"
GROUP_NAME = "Elastic Squash"
#: ``EA 0012``: our keys (a user key called e.g. ``EA smile`` is not ours).
KEY_PATTERN = re.compile(r"^EA -?\d{4,}$")
#: The on-disk cache is pruned to this many bytes (oldest files first).
CACHE_BYTES = 1 << 30
#: (proxy key, E, nu) -> Squash (its interpolation matrix and compliance), newest last.
_SQUASH_MEMORY: "OrderedDict[tuple, Squash]" = OrderedDict()
_SQUASH_MEMORY_ENTRIES = 2
#: Seconds of each stage of the last ``compute``/``write`` (for bench/bench_bake.py).
LAST_TIMINGS: dict = {}


def key_name(frame: int) -> str:
    return f"{KEY_PREFIX}{int(frame):04d}"


def is_ours(key_block) -> bool:
    return bool(KEY_PATTERN.match(key_block.name))


def action_name(obj) -> str:
    return f"{KEY_PREFIX}{obj.name}{ACTION_SUFFIX}"


# --------------------------------------------------------------------------- cache folder

def cache_folder() -> str | None:
    """The BEM cache folder (created; None if nothing is writable): the extension's user
    folder ``<user>/extensions/.user/<repo>/elastic_anim/cache`` (under
    ``BLENDER_USER_RESOURCES`` when set), else ``<tmp>/elastic_anim``."""
    package = __package__.rpartition(".")[0]
    candidates = []
    try:
        candidates.append(bpy.utils.extension_path_user(package, path="cache", create=True))
    except (ValueError, AttributeError, OSError, RuntimeError, TypeError):
        pass
    candidates.append(os.path.join(tempfile.gettempdir(), "elastic_anim"))
    for path in candidates:
        try:
            os.makedirs(path, exist_ok=True)
            if os.access(path, os.W_OK):
                return path
        except OSError:
            continue
    return None


def prune_cache(folder: str | None, budget: int = CACHE_BYTES) -> None:
    """Delete the oldest ``.npz`` files of ``folder`` beyond ``budget`` bytes (newest kept)."""
    if not folder:
        return
    try:
        entries = [e for e in os.scandir(folder) if e.is_file() and e.name.endswith(".npz")]
        entries.sort(key=lambda e: e.stat().st_mtime, reverse=True)
        total = 0
        for i, e in enumerate(entries):
            total += e.stat().st_size
            if total > budget and i > 0:
                os.remove(e.path)
    except OSError:
        pass


# --------------------------------------------------------------------------- compute

@dataclasses.dataclass
class SquashBake:
    """What ``write`` puts on the mesh (plain arrays; nothing refers to Blender data)."""

    frames: np.ndarray           # (k,) int frame numbers in contact
    offsets: np.ndarray          # (k, n, 3) float32 mesh-local offsets from the basis
    peak_pressure: float         # Pa
    proxy_nodes: int


def progress_split(obj) -> float:
    """Fraction of the bake's progress given to the rigid simulation (the rest: squash)."""
    return 0.6 if obj.elastic_anim.deform else 0.95


def compute(obj, inputs, result, progress=None) -> SquashBake | None:
    """Squash of every frame in contact (None with Deform off). Changes nothing in Blender.

    Raises:
        BakeInputError: the mesh cannot carry our shape keys (shared, absolute keys).
        ParameterError: Young's modulus or Poisson's ratio out of range.
        CancelledError: ``progress`` returned True.
    """
    settings = obj.elastic_anim
    LAST_TIMINGS.clear()
    if not settings.deform:
        return None
    mesh = obj.data
    users = sum(1 for o in bpy.data.objects if o.data == mesh)
    if users > 1:
        raise BakeInputError(f"The mesh '{mesh.name}' is shared by {users} objects and the "
                             "squash would deform all of them: make it single user (Object > "
                             "Relations > Make Single User) or turn Deform off")
    key = mesh.shape_keys
    if key is not None and not key.use_relative:
        raise BakeInputError(f"'{obj.name}' uses absolute shape keys; the squash needs "
                             "relative shape keys (or turn Deform off)")
    youngs, nu = float(settings.youngs_modulus), float(settings.poisson_ratio)
    check_material(youngs, nu)
    body = inputs.body
    if len(body.vertices) != len(mesh.vertices):
        raise BakeInputError(f"'{obj.name}': the mesh changed during the bake; bake again")
    # The same body without the start translation (exact bytes whatever the object's
    # location), so moving the object keeps the proxy and compliance caches.
    m0 = np.asarray(inputs.matrix_world, dtype=np.float64)
    shifted = bpy_io.mesh_vertices(mesh) @ m0[:3, :3].T
    if np.abs(shifted + m0[:3, 3] - body.vertices).max() <= 1e-9 * (body.bounding_radius + 1):
        body = ElasticBody(shifted, body.faces, mass=body.mass)
    folder = cache_folder()
    budget = int(settings.bem_nodes)
    # Blender data read: from here on only the engine (the modal bake's worker thread).
    if progress is not None and progress(0.0):
        raise CancelledError("squash cancelled")
    t0 = time.perf_counter()
    memo = (proxy_key(body.vertices, body.faces, budget), youngs, nu)
    squash = _SQUASH_MEMORY.get(memo)
    if squash is None:
        proxy = cached_proxy(body.vertices, body.faces, budget, build_proxy, folder)
        t1 = time.perf_counter()
        squash = Squash(body, [], youngs_modulus=youngs, poisson_ratio=nu, node_budget=budget,
                        cache_dir=folder, proxy=proxy)
        _SQUASH_MEMORY[memo] = squash
        while len(_SQUASH_MEMORY) > 1 and (len(_SQUASH_MEMORY) > _SQUASH_MEMORY_ENTRIES or sum(
                q.deformer.compliance_t.nbytes for q in _SQUASH_MEMORY.values()) > CACHE_BYTES):
            _SQUASH_MEMORY.popitem(last=False)    # the newest stays, however large
    else:
        _SQUASH_MEMORY.move_to_end(memo)
        t1 = time.perf_counter()
    squash.colliders = [PlaneCollider(point=inputs.plane_point, normal=inputs.plane_normal)]
    squash.peak_pressure = 0.0
    t2 = time.perf_counter()
    # float32 from the start and mapped to mesh-local in place, frame by frame: a 100k-vertex,
    # 1000-frame bake holds ~1 GB of offsets instead of float64 copies of several GB
    indices, offsets = squash.frames(result.trajectory, inputs.times, progress, dtype=np.float32)
    t3 = time.perf_counter()
    to_local = np.linalg.inv(m0[:3, :3]).T
    for frame_offsets in offsets:
        frame_offsets[...] = frame_offsets.astype(np.float64) @ to_local
    prune_cache(folder)
    LAST_TIMINGS.update(proxy=t1 - t0, precompute=t2 - t1, frames=t3 - t2,
                        contact_frames=len(indices), offsets=time.perf_counter() - t3)
    return SquashBake(frames=np.asarray(inputs.frames)[indices].astype(np.int64), offsets=offsets,
                      peak_pressure=float(squash.peak_pressure),
                      proxy_nodes=int(squash.proxy_nodes))


# --------------------------------------------------------------------------- write / clear
#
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
    """One CONSTANT curve per frame: 0 on the frames before and after, 1 on its own frame."""
    if bpy_io.is_slotted():
        group = channels.groups.get(GROUP_NAME) or channels.groups.new(GROUP_NAME)
    for frame in frames:
        path = f'key_blocks["{key_name(frame)}"].value'
        if bpy_io.is_slotted():
            fc = channels.fcurves.new(path, index=0)
            fc.group = group
        else:
            fc = channels.fcurves.new(path, index=0, action_group=GROUP_NAME)
        bpy_io.write_keys(fc, np.array([frame - 1, frame, frame + 1]), np.array([0.0, 1.0, 0.0]),
                          interpolation='CONSTANT')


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


def write(obj, inputs, bake: SquashBake | None) -> None:
    """Replace our shape keys and their curves by ``bake`` (None or no frames: remove them)."""
    if bake is None or len(bake.frames) == 0:
        clear(obj)
        return
    record = obj.elastic_anim.bake
    t0 = time.perf_counter()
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
        channels = _channels(key, host)
        _remove_our_curves(channels)
        _write_curves(channels, bake.frames)
        record.shape_action_name = host.name
        mesh.update()
    record.squash_frames, record.proxy_nodes = len(bake.frames), bake.proxy_nodes
    record.peak_pressure = bake.peak_pressure
    LAST_TIMINGS["write"] = time.perf_counter() - t0


def clear(obj) -> bool:
    """Remove our shape keys, their curves (an action of ours goes, the Key's previous one
    comes back) and the Basis if we created it and no other key remains. Returns True if
    anything was removed."""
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
    record.basis_created, record.squash_frames = False, 0
    record.peak_pressure, record.proxy_nodes = 0.0, 0
    return bool(removed) or had_action


def summary(obj) -> str:
    """``; squash 12 frames, peak pressure 35.2 kPa`` (empty without squash)."""
    record = obj.elastic_anim.bake
    if not obj.elastic_anim.deform or record.squash_frames == 0:
        return ""
    return (f"; squash {record.squash_frames} frames, peak pressure "
            f"{record.peak_pressure / 1000.0:.3g} kPa ({record.proxy_nodes} BEM nodes)")
