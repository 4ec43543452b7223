# SPDX-License-Identifier: GPL-3.0-or-later
"""The squash at every contact frame, baked onto shape keys (issue 3).

Two steps, like the rest of the bake:

* ``compute`` reads the settings and runs the engine's ``Squash`` on the bake's inputs and
  trajectory. It changes nothing in Blender, so a failure or a cancel leaves the object as it
  was. The result is one mesh-local offset per contact frame.
* ``write`` puts the offsets on the mesh as shape keys ``EA <frame>`` (relative to the basis;
  a ``Basis`` is created when the mesh has none) and keys their values 0/1/0 around their own
  frame (CONSTANT) in an action of our own on the Key ID. The user's own shape keys and any
  previous action of the Key are left alone (the action is put back by ``clear``).

``clear`` removes only what ``write`` created. The record of what was created lives in
``Object.elastic_anim.bake`` (``basis_created``, ``shape_action_name``, ``shape_prev_*``).

Offsets: the engine returns displacements ``d`` in the body frame (world orientation at the
first frame); the deformed world vertex is ``R(q) (v0 - com0 + d) + x`` and the object's world
matrix is ``T(x) R T(-com0) M0``, so the mesh-local offset is ``inverse(M0 linear) d``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import re
import tempfile
import time
import zipfile
from collections import OrderedDict

import bpy
import numpy as np

from ..elastic_anim.contact import PlaneCollider
from ..elastic_anim.squash import Squash, check_material
from ..elastic_anim.bem import build_proxy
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
PROXY_FORMAT = 1
_PROXY_MEMORY: "OrderedDict[str, tuple[np.ndarray, np.ndarray]]" = OrderedDict()
_PROXY_MEMORY_ENTRIES = 8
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
    """Folder of the BEM cache (created), or None when no writable folder exists.

    The extension's own user folder (``bpy.utils.extension_path_user``, Blender 4.2+:
    ``<user>/extensions/.user/<repo>/elastic_anim/cache``); outside an extension install a
    folder ``elastic_anim`` under the system temporary folder.
    """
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


# --------------------------------------------------------------------------- proxy cache

def _proxy_key(vertices: np.ndarray, faces: np.ndarray, budget: int) -> str:
    h = hashlib.sha256()
    h.update(b"elastic_anim.proxy")
    h.update(np.int64(PROXY_FORMAT).tobytes())
    h.update(np.int64(budget).tobytes())
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    h.update(np.int64(v.shape[0]).tobytes())
    h.update(v.tobytes())
    h.update(np.int64(f.shape[0]).tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def cached_proxy(vertices: np.ndarray, faces: np.ndarray, budget: int,
                 folder: str | None) -> tuple[np.ndarray, np.ndarray]:
    """The engine's ``build_proxy`` of the mesh, remembered in memory and in ``folder``.

    Keyed by the exact bytes of the (world-space, first-frame) vertices, faces and budget, so
    a rebake from the same start pose never decimates again.
    """
    key = _proxy_key(vertices, faces, budget)
    if key in _PROXY_MEMORY:
        _PROXY_MEMORY.move_to_end(key)
        return _PROXY_MEMORY[key]
    path = os.path.join(folder, f"proxy-{key}.npz") if folder else None
    proxy = None
    if path is not None and os.path.isfile(path):
        try:
            with np.load(path, allow_pickle=False) as data:
                if int(data["version"]) == PROXY_FORMAT and str(data["key"]) == key:
                    pv = np.asarray(data["vertices"], dtype=np.float64)
                    pf = np.asarray(data["faces"], dtype=np.int64)
                    if (pv.ndim == 2 and pv.shape[1] == 3 and pf.ndim == 2 and pf.shape[1] == 3
                            and np.all(np.isfinite(pv)) and pf.size and pf.min() >= 0
                            and pf.max() < len(pv)):
                        proxy = (pv, pf)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            proxy = None
    if proxy is None:
        pv, pf = build_proxy(vertices, faces, budget)
        proxy = (np.asarray(pv, dtype=np.float64), np.asarray(pf, dtype=np.int64))
        if path is not None:
            try:
                fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
                with os.fdopen(fd, "wb") as fh:
                    np.savez(fh, version=np.int64(PROXY_FORMAT), key=np.str_(key),
                             vertices=proxy[0], faces=proxy[1])
                os.replace(tmp, path)
            except OSError:
                with contextlib.suppress(OSError, UnboundLocalError):
                    os.remove(tmp)
    _PROXY_MEMORY[key] = proxy
    while len(_PROXY_MEMORY) > _PROXY_MEMORY_ENTRIES:
        _PROXY_MEMORY.popitem(last=False)
    return proxy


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


def stage(progress, start: float, end: float, label: str = "squash", step: int = 10):
    """A progress callback for one stage: drives ``progress`` over [start, end] and, without
    a window, prints ``elastic_anim: squash 40%`` lines every ``step`` percent."""
    console = bpy.app.background or getattr(bpy.context, "window", None) is None
    last = [-step]

    def callback(fraction: float) -> bool:
        fraction = min(max(float(fraction), 0.0), 1.0)
        percent = int(round(100 * fraction))
        if console and (percent >= last[0] + step or (percent == 100 and last[0] < 100)):
            last[0] = percent - percent % step if percent < 100 else 100
            print(f"elastic_anim: {label} {last[0]}%", flush=True)
        return bool(progress(start + (end - start) * fraction)) if progress else False

    return callback


def _mesh_users(mesh) -> int:
    return sum(1 for o in bpy.data.objects if o.data == mesh)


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
    users = _mesh_users(mesh)
    if users > 1:
        raise BakeInputError(
            f"The mesh '{mesh.name}' is shared by {users} objects and the squash would deform "
            "all of them: make it single user (Object > Relations > Make Single User) or turn "
            "Deform off")
    key = mesh.shape_keys
    if key is not None and not key.use_relative:
        raise BakeInputError(f"'{obj.name}' uses absolute shape keys; the squash needs "
                             "relative shape keys (or turn Deform off)")
    youngs, nu = float(settings.youngs_modulus), float(settings.poisson_ratio)
    check_material(youngs, nu)
    body = inputs.body
    n = len(mesh.vertices)
    if len(body.vertices) != n:
        raise BakeInputError(f"'{obj.name}': the mesh changed during the bake; bake again")
    folder = cache_folder()
    timings = {}
    t0 = time.perf_counter()
    proxy = cached_proxy(body.vertices, body.faces, int(settings.bem_nodes), folder)
    t1 = time.perf_counter()
    timings["proxy"] = t1 - t0
    squash = Squash(body, [PlaneCollider(point=inputs.plane_point, normal=inputs.plane_normal)],
                    youngs_modulus=youngs, poisson_ratio=nu, node_budget=int(settings.bem_nodes),
                    cache_dir=folder, proxy=proxy)
    t2 = time.perf_counter()
    timings["precompute"] = t2 - t1
    indices, disp = squash.frames(result.trajectory, inputs.times, progress)
    t3 = time.perf_counter()
    timings["frames"] = t3 - t2
    timings["contact_frames"] = int(len(indices))
    lin_inv = np.linalg.inv(np.asarray(inputs.matrix_world, dtype=np.float64)[:3, :3])
    offsets = (np.asarray(disp, dtype=np.float64) @ lin_inv.T).astype(np.float32)
    timings["offsets"] = time.perf_counter() - t3
    prune_cache(folder)
    LAST_TIMINGS.update(timings)
    return SquashBake(frames=np.asarray(inputs.frames)[indices].astype(np.int64), offsets=offsets,
                      peak_pressure=float(squash.peak_pressure),
                      proxy_nodes=int(squash.proxy_nodes))


# --------------------------------------------------------------------------- write / clear

def _key_action_live(key, record) -> bool:
    ad = key.animation_data if key is not None else None
    return (ad is not None and ad.action is not None and bool(record.shape_action_name)
            and ad.action.name == record.shape_action_name)


def _save_key_action(key, record) -> None:
    """Remember the Key's own action before ours replaces it (first squash bake only)."""
    ad = key.animation_data
    prev = ad.action if ad is not None else None
    record.shape_had_animation_data = ad is not None
    record.shape_prev_action_name = prev.name if prev is not None else ""
    record.shape_prev_action_slot = bpy_io.slot_identifier(key)
    record.shape_prev_fake_user = bool(prev.use_fake_user) if prev is not None else False


def _restore_key_action(key, record) -> None:
    """Give the Key back its previous action (and slot); remove ours if nothing uses it."""
    ours = bpy.data.actions.get(record.shape_action_name) if record.shape_action_name else None
    if key is not None and _key_action_live(key, record):
        prev = (bpy.data.actions.get(record.shape_prev_action_name)
                if record.shape_prev_action_name else None)
        bpy_io.assign_action(key, prev, record.shape_prev_action_slot)
        if prev is not None:
            prev.use_fake_user = record.shape_prev_fake_user
        ad = key.animation_data
        if (ad is not None and not record.shape_had_animation_data and ad.action is None
                and len(ad.drivers) == 0 and len(ad.nla_tracks) == 0):
            key.animation_data_clear()
    if ours is not None and ours.users == 0:
        bpy.data.actions.remove(ours)
    record.shape_action_name = ""
    record.shape_prev_action_name = ""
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
    if key is None:
        return 0
    ours = [kb for kb in key.key_blocks if is_ours(kb) and kb != key.reference_key]
    for kb in ours:
        obj.shape_key_remove(kb)
    return len(ours)


def _restore_active_key(obj, name: str) -> None:
    key = obj.data.shape_keys
    if key is None:
        return
    index = key.key_blocks.find(name) if name else -1
    obj.active_shape_key_index = max(index, 0)


def write(obj, inputs, bake: SquashBake | None) -> None:
    """Replace our shape keys and their action by ``bake`` (None or no frames: remove them)."""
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

        # The new action first (nothing is assigned until it is complete).
        writer = bpy_io.ActionWriter(key, action_name(obj), id_type='KEY', group=GROUP_NAME)
        try:
            for frame in bake.frames:
                path = f'key_blocks["{key_name(frame)}"].value'
                bpy_io.write_keys(writer.fcurve(path, 0), np.array([frame - 1, frame, frame + 1]),
                                  np.array([0.0, 1.0, 0.0]), interpolation='CONSTANT')
        except BaseException:
            writer.discard()
            raise

        _remove_our_keys(obj)
        for frame, offset in zip(bake.frames, bake.offsets):
            kb = obj.shape_key_add(name=key_name(frame), from_mix=False)
            kb.relative_key = reference
            kb.value = 0.0                      # 5.0 starts new keys at 1.0
            kb.slider_min, kb.slider_max = 0.0, 1.0
            kb.points.foreach_set("co", (base + offset).ravel())
        _restore_active_key(obj, active)

        if not _key_action_live(key, record):
            _save_key_action(key, record)
        old = bpy.data.actions.get(record.shape_action_name) if record.shape_action_name else None
        if record.shape_prev_action_name:
            prev = bpy.data.actions.get(record.shape_prev_action_name)
            if prev is not None:
                prev.use_fake_user = True       # kept by save while unassigned
        writer.assign(key)
        if old is not None and old != writer.action and old.users == 0:
            bpy.data.actions.remove(old)
        if writer.action.name != action_name(obj) and bpy.data.actions.get(action_name(obj)) is None:
            writer.action.name = action_name(obj)
        record.shape_action_name = writer.action.name
        mesh.update()
    record.squash_frames = len(bake.frames)
    record.peak_pressure = bake.peak_pressure
    record.proxy_nodes = bake.proxy_nodes
    LAST_TIMINGS["write"] = time.perf_counter() - t0


def clear(obj) -> bool:
    """Remove our shape keys, their action (the Key's previous one comes back) and the Basis
    if we created it and no other key remains. Returns True if anything was removed."""
    record = obj.elastic_anim.bake
    mesh = obj.data
    key = mesh.shape_keys if mesh is not None else None
    had_action = bool(record.shape_action_name)
    removed = 0
    if key is not None:
        with _object_mode(obj):
            active = obj.active_shape_key.name if obj.active_shape_key is not None else ""
            _restore_key_action(key, record)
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
        _restore_key_action(None, record)
    record.basis_created = False
    record.squash_frames = 0
    record.peak_pressure = 0.0
    record.proxy_nodes = 0
    return bool(removed) or had_action


def summary(obj) -> str:
    """``; squash 12 frames, peak pressure 35.2 kPa`` (empty without squash)."""
    record = obj.elastic_anim.bake
    if not obj.elastic_anim.deform or record.squash_frames == 0:
        return ""
    return (f"; squash {record.squash_frames} frames, peak pressure "
            f"{record.peak_pressure / 1000.0:.3g} kPa ({record.proxy_nodes} BEM nodes)")
