# SPDX-License-Identifier: GPL-3.0-or-later
"""``elastic_anim.select_problem_edges``: select the edges that keep a mesh from being a
closed solid, so the artist sees them in Edit Mode.

Problem edges, from the mesh's own faces (bulk numpy, no per-element Python loop):

* boundary: used by one face only (a hole, an open mesh);
* non-manifold: used by more than two faces;
* flipped: used by two faces that run through it in the same direction (their normals point
  opposite ways).

In Object Mode the ``select`` flags of the mesh data are written with ``foreach_set`` (the
vertices of those edges too, so every select mode shows them; everything else is
deselected); in Edit Mode the edit mesh is changed the same way through ``bmesh``.
"""

from __future__ import annotations

import numpy as np

import bpy

import bmesh

from ...ui import idnames
from ..selection import object_name_property, target_object


def problem_edges(mesh: bpy.types.Mesh) -> dict:
    """{"boundary", "non_manifold", "flipped"}: (k,) int arrays of edge indices."""
    n_edges = len(mesh.edges)
    n_loops = len(mesh.loops)
    empty = np.zeros(0, dtype=np.int64)
    if n_edges == 0 or n_loops == 0:
        return {"boundary": empty, "non_manifold": empty, "flipped": empty}
    edge_of_loop = np.empty(n_loops, dtype=np.int32)
    mesh.loops.foreach_get("edge_index", edge_of_loop)
    vert_of_loop = np.empty(n_loops, dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", vert_of_loop)
    count = np.bincount(edge_of_loop, minlength=n_edges)
    boundary = np.flatnonzero(count == 1)
    non_manifold = np.flatnonzero(count > 2)
    # A loop runs along its edge starting at its own vertex; for a consistently wound pair
    # of faces the two loops of an edge start at different vertices.
    two = count[edge_of_loop] == 2
    loops = np.flatnonzero(two)
    order = np.argsort(edge_of_loop[loops], kind="stable")
    loops = loops[order]
    pairs = loops.reshape(-1, 2)
    same = vert_of_loop[pairs[:, 0]] == vert_of_loop[pairs[:, 1]]
    flipped = np.unique(edge_of_loop[pairs[same, 0]]).astype(np.int64)
    return {"boundary": boundary.astype(np.int64), "non_manifold": non_manifold.astype(np.int64),
            "flipped": flipped}


_SELECTION_LAYERS = {".select_vert": 'POINT', ".select_edge": 'EDGE', ".select_poly": 'FACE'}


def _fix_selection_layers(mesh) -> None:
    """Drop a selection layer of the wrong type before writing it: Blender 5.0.1's
    ``Mesh.from_pydata`` leaves ``.select_edge`` as INT32_2D, and writing edge selection into
    it crashes Blender. It is recreated as a boolean layer by ``foreach_set``."""
    for name, domain in _SELECTION_LAYERS.items():
        attr = mesh.attributes.get(name)
        if attr is not None and (attr.data_type != 'BOOLEAN' or attr.domain != domain):
            mesh.attributes.remove(attr)


def select_edges(obj: bpy.types.Object, edges: np.ndarray) -> None:
    """Select exactly ``edges`` (and their vertices) of the object's mesh."""
    mesh = obj.data
    if obj.mode == 'EDIT':
        bm = bmesh.from_edit_mesh(mesh)
        bm.edges.ensure_lookup_table()
        for f in bm.faces:
            f.select = False
        for e in bm.edges:
            e.select = False
        for v in bm.verts:
            v.select = False
        for i in edges:
            edge = bm.edges[int(i)]
            edge.select = True
            edge.verts[0].select = True
            edge.verts[1].select = True
        bm.select_flush_mode()
        bmesh.update_edit_mesh(mesh, loop_triangles=False, destructive=False)
        return
    edge_sel = np.zeros(len(mesh.edges), dtype=bool)
    edge_sel[edges] = True
    ev = np.empty(2 * len(mesh.edges), dtype=np.int32)
    mesh.edges.foreach_get("vertices", ev)
    vert_sel = np.zeros(len(mesh.vertices), dtype=bool)
    vert_sel[ev.reshape(-1, 2)[edges].ravel()] = True
    _fix_selection_layers(mesh)
    mesh.vertices.foreach_set("select", vert_sel)
    mesh.edges.foreach_set("select", edge_sel)
    mesh.polygons.foreach_set("select", np.zeros(len(mesh.polygons), dtype=bool))
    mesh.update()


class ELASTIC_ANIM_OT_select_problem_edges(bpy.types.Operator):
    """Select the edges that keep the mesh from being closed (holes, edges with more than two faces, flipped faces); Tab into Edit Mode to see them"""  # noqa: E501 (Blender shows the docstring as one tooltip)

    bl_idname = idnames.SELECT_PROBLEM_EDGES
    bl_label = "Select Problem Edges"
    bl_options = {'REGISTER', 'UNDO'}

    object_name: object_name_property(
        "Mesh object to check (empty: the active object)")

    def execute(self, context):
        obj = target_object(context, self.object_name)
        if obj is None or obj.type != 'MESH':
            what = f"'{self.object_name}'" if self.object_name else "the active object"
            self.report({'ERROR'}, f"Select Problem Edges needs a mesh object; {what} is "
                                   "not one")
            return {'CANCELLED'}
        if obj.library is not None or obj.data.library is not None:
            self.report({'ERROR'}, f"'{obj.name}' is linked from a library: make it local "
                                   "first (Object > Relations > Make Local)")
            return {'CANCELLED'}
        if obj.mode == 'EDIT':
            obj.update_from_editmode()
        found = problem_edges(obj.data)
        edges = np.unique(np.concatenate([found["boundary"], found["non_manifold"],
                                          found["flipped"]]))
        if len(edges) == 0:
            self.report({'INFO'}, f"'{obj.name}' has no open, non-manifold or flipped edges")
            return {'FINISHED'}
        select_edges(obj, edges)
        parts = [f"{len(found[k])} {label}" for k, label in
                 (("boundary", "boundary"), ("non_manifold", "non-manifold"),
                  ("flipped", "flipped")) if len(found[k])]
        hint = "" if obj.mode == 'EDIT' else "; Tab into Edit Mode to see them"
        self.report({'INFO'}, f"Selected {len(edges)} problem edges of '{obj.name}' "
                              f"({', '.join(parts)}){hint}")
        return {'FINISHED'}


CLASSES = (ELASTIC_ANIM_OT_select_problem_edges,)
