"""Shared helpers of the Blender tests (imported by the test modules)."""

import importlib
import os

import numpy as np

import bpy

EXT_MODULE = "bl_ext.user_default.elastic_anim"
USER_DIR = os.environ["BLENDER_USER_RESOURCES"]  # set by conftest before bpy is imported
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


#: Contact damping R and friction mu of a lively ball (the extension's defaults before they
#: became deader): many bounces in a short range, which the marker, refit and squash tests
#: are written for. Tests of the defaults themselves pass ``lively=False``.
LIVELY = {"damping": 1.0, "friction": 0.5}


def add_icosphere(location=(0.0, 0.0, 2.0), radius=1.0, subdivisions=2, name=None, lively=True):
    """Blender's own icosphere primitive, active and selected; ``lively``: with ``LIVELY``
    contact constants set on it (else the extension's defaults)."""
    bpy.ops.mesh.primitive_ico_sphere_add(radius=radius, subdivisions=subdivisions,
                                          location=location)
    obj = bpy.context.active_object
    if name:
        obj.name = name
    if lively:
        for key, value in LIVELY.items():
            setattr(obj.elastic_anim, key, value)
    return obj


def local_vertices(obj) -> np.ndarray:
    co = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def world_vertices_evaluated(obj) -> np.ndarray:
    """World-space vertices of the evaluated object at the current frame."""
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    mesh = ev.data
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    m = np.array(ev.matrix_world, dtype=np.float64)
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def triangles(obj) -> np.ndarray:
    mesh = obj.data
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3)


def expected_motion(obj, scene, plane=((0, 0, 0), (0, 0, 1)), rtol=None):
    """Independent engine run from the object's current world geometry and settings
    (``rtol``: the engine's contact tolerance, default its own default).

    Returns ``(frames, com (k,3), world vertices (k,n,3), trajectory, rest world vertices)``.
    """
    eng = importlib.import_module(EXT_MODULE + ".elastic_anim")
    bpy.context.view_layer.update()
    rest = world_vertices_evaluated(obj)
    body = eng.mesh.ElasticBody(rest, triangles(obj), mass=obj.elastic_anim.mass)
    s = obj.elastic_anim
    first, last = s.frame_range(scene)
    frames = np.arange(first, last + 1)
    fps = scene.render.fps / scene.render.fps_base
    times = (frames - first) / fps
    traj = eng.dynamics.simulate(
        body, colliders=[eng.dynamics.PlaneCollider(point=plane[0], normal=plane[1])],
        gravity=tuple(scene.gravity) if scene.use_gravity else (0, 0, 0),
        position=body.center_of_mass, velocity=tuple(s.initial_velocity),
        orientation=(1, 0, 0, 0), angular_velocity=tuple(s.initial_angular_velocity),
        contact=eng.dynamics.ContactParams(kappa=s.kappa, damping=s.damping, friction=s.friction),
        contact_model=s.contact_model.lower(), air_drag=s.air_drag, duration=float(times[-1]),
        **({} if rtol is None else {"rtol": rtol}))
    pos, quat, _ = traj.sample(times)
    rot = importlib.import_module(EXT_MODULE + ".elastic_anim.rotation").to_matrices(quat)
    verts = np.asarray(pos)[:, None, :] + np.einsum("kij,nj->kni", rot, rest - body.center_of_mass)
    return frames, np.asarray(pos), verts, traj, rest


def baked_world_vertices(obj, scene, frames) -> np.ndarray:
    """(k, n, 3) evaluated world vertices at each frame (frame_set per frame: tests only)."""
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append(world_vertices_evaluated(obj))
    scene.frame_set(int(frames[0]))
    return np.array(out)


def volume_com(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Centre of mass of the solid bounded by a closed triangle mesh (any frame)."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    return (det[:, None] * (a + b + c)).sum(0) / (4.0 * det.sum())


class RecordingLayout:
    """Stands in for a panel's ``layout`` and records what it draws (panels do not draw in
    background mode): property names (checked to exist on the data), operator ids, UI lists."""

    def __init__(self, log: list):
        self.log = log
        self.use_property_split = self.use_property_decorate = False
        self.enabled = self.active = True
        self.scale_y = 1.0

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, name
        self.log.append(name)

    def operator(self, idname, **kw):
        self.log.append(idname)
        return type("Op", (), {})()

    def template_list(self, list_id, _id, data, prop, active_data, active_prop, **kw):
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(list_id)

    def label(self, **kw):
        pass

    def row(self, **kw):
        return self

    column = row
