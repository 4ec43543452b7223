# SPDX-License-Identifier: GPL-3.0-or-later
"""The squash at every contact frame, computed (written onto shape keys by ``squash.keys``).

``compute`` reads the settings, then (touching no Blender data any more: it may run in the
bake's worker thread once it has called ``progress``) runs the engine's ``Squash`` on the
bake's inputs and trajectory. It changes nothing, so a failure or a cancel leaves the object
as it was. The result is one mesh-local offset per contact frame and, in Compact storage,
the cage those offsets are stored on (``cage.build_cage``, its error measured on every frame).

Offsets: the engine's displacements ``d`` are in the body frame (world orientation at the
first frame); the object's world matrix is ``T(x) R T(-com0) M0``, so the mesh-local offset is
``inverse(M0 linear) d``. Cached: the proxy (memory, disk), the compliance (engine) and the
last ``Squash`` objects (here), so a rebake from the same pose and material only solves the
frames.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict

import numpy as np

import bpy

from ...elastic_anim.bem import Squash, build_proxy, cached_proxy, check_material, proxy_key
from ...elastic_anim.errors import CancelledError
from ...elastic_anim.mesh import ElasticBody, FollowerBody
from ...ui.properties import STORAGE_COMPACT, STORAGE_FRAMES, resolved_storage_code
from .. import bpy_io
from ..gather.errors import BakeInputError
from . import disk_cache
from .cage import Cage, build_cage

#: Share of a bake's progress given to the rigid simulation, with and without the squash.
RIGID_SHARE_WITH_SQUASH = 0.6
RIGID_SHARE_WITHOUT = 0.95
#: The start translation is dropped when it reproduces the body to this fraction of its size.
SHIFT_TOLERANCE = 1e-9
#: (proxy key, E, nu) -> Squash (its interpolation matrix and compliance), newest last.
_SQUASH_MEMORY: "OrderedDict[tuple, Squash]" = OrderedDict()
SQUASH_MEMORY_ENTRIES = 2
#: Seconds of each stage of the last ``compute``/``write`` (for bench/bench_bake.py).
LAST_TIMINGS: dict = {}


@dataclasses.dataclass
class SquashBake:
    """What ``write`` puts on the mesh (plain arrays; nothing refers to Blender data)."""

    frames: np.ndarray           # (k,) int frame numbers in contact
    offsets: np.ndarray          # (k, n, 3) float32 mesh-local offsets from the basis
    peak_pressure: float         # Pa
    proxy_nodes: int
    storage: int = STORAGE_FRAMES    # the ``squash_storage`` code resolved when the bake began
    cage: Cage | None = None     # Compact: the cage and binding to write (None: Frames)
    fallback: str = ""           # why a Compact bake is written as Frames ('' when it is not)


def progress_split(obj) -> float:
    """Fraction of the bake's progress given to the rigid simulation (the rest: squash)."""
    return RIGID_SHARE_WITH_SQUASH if obj.elastic_anim.deform else RIGID_SHARE_WITHOUT


def last_squash():
    """The engine ``Squash`` used most recently (None before the first squash)."""
    return next(reversed(_SQUASH_MEMORY.values()), None)


def clear_memory() -> None:
    """Forget the ``Squash`` objects held in memory (the disk cache stays)."""
    _SQUASH_MEMORY.clear()


def check_mesh(obj) -> None:
    """The mesh can carry our shape keys: single user, relative keys."""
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


def unshifted_body(obj, inputs) -> ElasticBody:
    """The body without the start translation (exact bytes whatever the object's location),
    so moving the object keeps the proxy and compliance caches."""
    body = inputs.body
    m0 = np.asarray(inputs.matrix_world, dtype=np.float64)
    shifted = bpy_io.mesh_vertices(obj.data) @ m0[:3, :3].T
    if np.abs(shifted + m0[:3, 3] - body.vertices).max() <= SHIFT_TOLERANCE * (
            body.bounding_radius + 1):
        body = ElasticBody(shifted, body.faces, mass=body.mass)
    return body


def squash_inputs(obj, inputs) -> tuple:
    """(body, E Pa, nu, node budget, render vertices or None) of the squash of ``obj``
    (reads the mesh and settings), shared by ``compute`` and the precompute ``ahead.start``.

    Raises:
        BakeInputError: the mesh cannot carry our shape keys, or changed during the bake.
        ParameterError: Young's modulus or Poisson's ratio out of range.
    """
    settings = obj.elastic_anim
    check_mesh(obj)
    youngs, nu = float(settings.youngs_modulus), float(settings.poisson_ratio)
    check_material(youngs, nu)
    render = inputs.render_vertices
    if len(inputs.body.vertices if render is None else render) != len(obj.data.vertices):
        raise BakeInputError(f"'{obj.name}': the mesh changed during the bake; bake again")
    body = unshifted_body(obj, inputs) if render is None else inputs.body
    return body, youngs, nu, int(settings.bem_nodes), render


def squash_memo(body, youngs: float, nu: float, budget: int, render) -> tuple:
    """The ``_SQUASH_MEMORY`` key of a body, material and node budget."""
    return (proxy_key(body.vertices, body.faces, budget), youngs, nu,
            None if render is None else proxy_key(render, body.faces, 0))


def in_memory(memo: tuple) -> bool:
    """A ``Squash`` of this ``squash_memo`` key is held in memory."""
    return memo in _SQUASH_MEMORY


def new_squash(body, youngs: float, nu: float, budget: int, folder, render,
                defer_factors: bool = False) -> tuple[Squash, float]:
    """A new engine ``Squash`` (its proxy from the caches when there) and the ``perf_counter``
    time when its proxy was ready. Touches no Blender data."""
    proxy = cached_proxy(body.vertices, body.faces, budget, build_proxy, folder)
    proxy_ready = time.perf_counter()
    squash = Squash(body if render is None else FollowerBody(body, render), [], youngs_modulus=youngs,
                    poisson_ratio=nu, node_budget=budget, cache_dir=folder, proxy=proxy,
                    defer_factors=defer_factors)
    return squash, proxy_ready


def _squash(body, youngs: float, nu: float, budget: int, folder, render=None,
            ahead=None, poll=None) -> tuple[Squash, float, float]:
    """The engine ``Squash`` of this body and material (from memory when there, else the one
    ``ahead`` (an ``ahead.SquashAhead``) built for the same key, else built now), the
    ``perf_counter`` time when its proxy was ready and the seconds spent waiting for
    ``ahead`` (``poll``: its cancel check). ``render``: the (n, 3) vertices of the user's
    mesh when ``body`` is a physics proxy of it (they follow it), else None."""
    memo = squash_memo(body, youngs, nu, budget, render)
    squash = _SQUASH_MEMORY.get(memo)
    if squash is not None:
        _SQUASH_MEMORY.move_to_end(memo)
        if ahead is not None:
            ahead.cancel()
        return squash, time.perf_counter(), 0.0
    built = ahead.result(memo, poll) if ahead is not None else None
    if built is not None:
        squash, proxy_ready, waited = built
    else:
        (squash, proxy_ready), waited = new_squash(body, youngs, nu, budget, folder, render), 0.0
    _SQUASH_MEMORY[memo] = squash
    while len(_SQUASH_MEMORY) > 1 and (len(_SQUASH_MEMORY) > SQUASH_MEMORY_ENTRIES or sum(
            q.deformer.compliance.nbytes for q in _SQUASH_MEMORY.values())
            > disk_cache.CACHE_BYTES):
        _SQUASH_MEMORY.popitem(last=False)    # the newest stays, however large
    return squash, proxy_ready, waited


def compute(obj, inputs, result, progress=None, ahead=None) -> SquashBake | None:
    """Squash of every frame in contact (None with Deform off). Changes nothing in Blender.
    ``ahead``: the ``ahead.SquashAhead`` started for this bake, or None (the caller cancels
    it if this raises).

    Raises:
        BakeInputError: the mesh cannot carry our shape keys (shared, absolute keys).
        ParameterError: Young's modulus or Poisson's ratio out of range.
        CancelledError: ``progress`` returned True.
    """
    settings = obj.elastic_anim
    LAST_TIMINGS.clear()
    if not settings.deform:
        return None
    body, youngs, nu, budget, render = squash_inputs(obj, inputs)
    folder = disk_cache.cache_folder()
    storage = resolved_storage_code(settings)
    compact = storage == STORAGE_COMPACT
    triangles = None
    if compact:
        triangles = inputs.mesh_triangles
        if triangles is None or len(triangles) != len(obj.data.loop_triangles):
            triangles = bpy_io.mesh_triangles(obj.data)
    rest = bpy_io.mesh_vertices(obj.data) if compact else None
    # Blender data read: from here on only the engine (the modal bake's worker thread).
    if progress is not None and progress(0.0):
        raise CancelledError("squash cancelled")
    t0 = time.perf_counter()
    squash, t1, waited = _squash(body, youngs, nu, budget, folder, render, ahead,
                                 None if progress is None else lambda: progress(0.0))
    squash.colliders = list(inputs.colliders)        # the bake's planes and meshes
    squash.peak_pressure = 0.0
    t2 = time.perf_counter()
    # float32 from the start, each frame mapped to mesh-local in float64 as it is computed: a
    # 100k-vertex, 1000-frame bake holds ~1 GB of offsets instead of float64 copies of several GB
    m0 = np.asarray(inputs.matrix_world, dtype=np.float64)
    to_local = np.linalg.inv(m0[:3, :3]).T
    indices, offsets = squash.frames(result.trajectory, inputs.times, progress, dtype=np.float32,
                                     transform=to_local)
    t3 = time.perf_counter()
    cage, fallback = None, ""
    if compact and len(indices):
        cage, fallback = build_cage(squash.proxy_local, squash.proxy_faces, squash.render_local,
                                    rest, triangles, offsets)
    disk_cache.prune_cache(folder)
    # with ``ahead`` the proxy was ready before or while the bake's thread waited
    LAST_TIMINGS.update(proxy=max(0.0, t1 - t0), precompute=t2 - max(t0, t1), waited=waited,
                        ahead=ahead is not None, frames=t3 - t2,
                        contact_frames=len(indices), offsets=time.perf_counter() - t3,
                        compliance_nodes=int(squash.deformer.compliance.known.sum()),
                        compliance_batches=int(squash.deformer.compliance.batches))
    return SquashBake(frames=np.asarray(inputs.frames)[indices].astype(np.int64), offsets=offsets,
                      peak_pressure=float(squash.peak_pressure),
                      proxy_nodes=int(squash.proxy_nodes), storage=storage, cage=cage,
                      fallback=fallback)
