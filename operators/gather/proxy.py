# SPDX-License-Identifier: GPL-3.0-or-later
"""A watertight physics proxy of a mesh that is not a closed solid, built with Blender's own
voxel remesher (changes nothing the user owns, leaves no datablock behind).

``proxy_body`` turns the object's rest mesh (placed by the start matrix M0) into the closed
``ElasticBody`` the dynamics clip and the BEM solves on:

1. the triangles in world orientation (so voxels are metres whatever the object's scale),
   every hole capped by a fan (``physics_proxy.cap_holes``): a hole would let the
   remesher's inside/outside flood through and leave a thin shell;
2. a temporary mesh and object with a Remesh modifier in VOXEL mode, evaluated through the depsgraph;
   the voxel size is chosen from ``PROXY_NODES`` (a marching-cubes surface has about
   area / voxel^2 vertices) and corrected once from the count it gave;
3. loose parts that the voxels did not fuse are joined by thin struts
   (``physics_proxy.struts``) and remeshed again, so the body is one connected solid;
4. the proxy is grown until it encloses every vertex of the user's mesh
   (``physics_proxy.enclose``), so a vertex can only reach the floor when the proxy touches it.

Then the squash's usual decimation brings it to the BEM budget. The last proxy is kept in
memory (keyed by the mesh, the start orientation and scale), so a refit's rebakes reuse it.
"""

from __future__ import annotations

import hashlib

import numpy as np

import bpy

from ...elastic_anim.errors import MeshError
from ...elastic_anim.mesh import ElasticBody
from ...elastic_anim.physics_proxy import cap_holes, enclose, part_count, struts
from .. import bpy_io
from .errors import MeshInputError

#: vertices wanted on the voxel proxy: finer than any BEM budget (the squash decimates it to
#: that), coarse enough that the dynamics' clip of it stays cheap
PROXY_NODES = 4000
#: the voxel size is corrected when the count is off by more than this factor ...
COUNT_SLACK = 1.5
#: ... at most this many times
VOXEL_RETRIES = 2
#: radius of a strut joining loose parts: this fraction of the body's size, and at least ...
STRUT_FRACTION = 0.03
#: ... this many voxels, so the remesher resolves it
STRUT_VOXELS = 1.5
#: name of the temporary mesh and object (removed before ``proxy_body`` returns)
TEMP_NAME = "EA physics proxy (temporary)"
#: the last proxy: {key: (vertices (p, 3) world orientation, faces (q, 3))}
_MEMORY: dict = {}


def _temp_mesh(vertices: np.ndarray, faces: np.ndarray) -> bpy.types.Mesh:
    """A new mesh datablock of (n, 3) vertices and (F, 3) triangles, by ``foreach_set``."""
    mesh = bpy.data.meshes.new(TEMP_NAME)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.ascontiguousarray(vertices, dtype=np.float32).ravel())
    mesh.loops.add(3 * len(faces))
    mesh.loops.foreach_set("vertex_index", np.ascontiguousarray(faces, dtype=np.int32).ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(faces), 3, dtype=np.int32))
    mesh.update()
    return mesh


def remeshed(context, vertices: np.ndarray, faces: np.ndarray, voxel: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Blender's voxel remesh (Remesh modifier, VOXEL mode, ``voxel`` metres) of (n, 3)
    vertices and (F, 3) triangles: (p, 3) vertices and (q, 3) triangles. The temporary mesh,
    object and modifier are removed whatever happens."""
    mesh = _temp_mesh(vertices, faces)
    obj = None
    try:
        obj = bpy.data.objects.new(TEMP_NAME, mesh)
        context.scene.collection.objects.link(obj)
        mod = obj.modifiers.new(TEMP_NAME, 'REMESH')
        mod.mode = 'VOXEL'
        mod.voxel_size = float(voxel)
        mod.adaptivity = 0.0
        evaluated = obj.evaluated_get(context.evaluated_depsgraph_get())
        result = evaluated.to_mesh()
        try:
            return bpy_io.mesh_vertices(result), bpy_io.mesh_triangles(result)
        finally:
            evaluated.to_mesh_clear()
    finally:
        if obj is not None:
            bpy.data.objects.remove(obj, do_unlink=True)
        bpy.data.meshes.remove(mesh)


def voxel_size(vertices: np.ndarray, faces: np.ndarray, nodes: int) -> float:
    """Voxel edge [m] giving about ``nodes`` vertices on a surface of this area (the surface
    of a marching-cubes remesh has about area / voxel^2 vertices)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
    return float(np.sqrt(area / nodes))


def voxel_proxy(context, vertices: np.ndarray, faces: np.ndarray, nodes: int = PROXY_NODES
                ) -> tuple[np.ndarray, np.ndarray]:
    """Closed, connected voxel proxy (p, 3), (q, 3) of (n, 3) vertices and (F, 3) triangles
    (any mesh: open, holed, flipped, loose parts), in their frame; about ``nodes`` vertices.

    Raises:
        MeshError: ``"zero_volume"`` when the remesher gives nothing (a flat sheet),
            ``"too_many_parts"`` when the parts cannot be joined.
    """
    v, f = cap_holes(vertices, faces)
    voxel = voxel_size(v, f, nodes)
    pv, pf = remeshed(context, v, f, voxel)
    for _ in range(VOXEL_RETRIES):
        if len(pv) and 1.0 / COUNT_SLACK <= len(pv) / nodes <= COUNT_SLACK:
            break
        voxel *= np.sqrt(len(pv) / nodes) if len(pv) else 0.5
        pv, pf = remeshed(context, v, f, voxel)
    if len(pf) == 0:
        raise MeshError("zero_volume", "the voxel remesh of the mesh is empty: it encloses "
                        "no volume")
    if part_count(pf, len(pv)) > 1:
        size = float(np.ptp(pv, axis=0).max())
        sv, sf = struts(pv, pf, max(STRUT_FRACTION * size, STRUT_VOXELS * voxel))
        pv, pf = remeshed(context, np.concatenate([v, sv]), np.concatenate([f, sf + len(v)]), voxel)
        if part_count(pf, len(pv)) > 1:
            raise MeshError("too_many_parts", "the loose parts of the mesh could not be joined "
                            "into one body")
    return pv, pf


def _key(local: np.ndarray, faces: np.ndarray, linear: np.ndarray) -> str:
    h = hashlib.sha256(b"elastic_anim.voxel_proxy")
    for part in (np.int64(PROXY_NODES), local, faces, linear):
        h.update(np.ascontiguousarray(part).tobytes())
    return h.hexdigest()


def proxy_body(context, obj, m0: np.ndarray, mass: float, world: np.ndarray,
               faces: np.ndarray) -> ElasticBody:
    """The closed physics body of ``obj``: its voxel proxy placed by the (4, 4) start matrix
    ``m0``, grown to enclose the (n, 3) ``world`` vertices of its mesh ((F, 3) ``faces``).

    Raises:
        MeshInputError: the mesh gives no solid (flat, or parts that cannot be joined); the
            message says why and what to do.
    """
    linear = np.ascontiguousarray(m0[:3, :3], dtype=np.float64)
    local = bpy_io.mesh_vertices(obj.data)
    key = _key(local, faces, linear)
    try:
        if key not in _MEMORY:
            oriented = world - m0[:3, 3]
            pv, pf = voxel_proxy(context, oriented, faces)
            pv, _ = enclose(pv, pf, oriented)
            _MEMORY.clear()
            _MEMORY[key] = (pv, pf)
        pv, pf = _MEMORY[key]
        return ElasticBody(pv + m0[:3, 3], pf, mass=mass)
    except MeshError as err:
        raise MeshInputError(
            f"'{obj.name}': no watertight physics proxy could be built ({err}); the mesh needs "
            "some volume: give a flat or thin sheet thickness (e.g. a Solidify modifier, "
            "applied), or join or delete its loose parts", err.problem, int(err.count)) from None


def clear_memory() -> None:
    """Forget the last proxy."""
    _MEMORY.clear()
