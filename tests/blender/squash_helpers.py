"""Helpers of the squash tests (test_blender_squash, test_blender_squash_export)."""

import re

import numpy as np

from blender_helpers import add_icosphere

NU = 0.49
SIZE = 2.0                  # diameter of the unit icosphere, m
FLOOR_TOL = 1e-4 * SIZE     # no vertex deeper than this
REST_TOL = 1e-6 * SIZE      # out of contact: the rigidly moved rest shape
EA = re.compile(r"^EA \d{4}$")


def drop_ball(subdivisions=4, location=(0.0, 0.0, 2.0), name="Ball", velocity=(0.6, 0.0, 0.0)):
    obj = add_icosphere(location=location, subdivisions=subdivisions, name=name)
    obj.elastic_anim.poisson_ratio = NU
    obj.elastic_anim.initial_velocity = velocity
    return obj


#: 40962 vertices and a 600-node proxy: large enough for a Compact cage (refined twice, under
#: a quarter of the mesh); smaller test balls are written as Frames whatever the setting
BIG_SUBDIVISIONS = 7
BIG_NODES = 600


def big_ball(rolling: bool, name="Big"):
    """A 40962-vertex ball dropped (rolling: thrown with spin) onto the floor, soft contact."""
    obj = add_icosphere(location=(0.0, 0.0, 1.6), subdivisions=BIG_SUBDIVISIONS, name=name)
    s = obj.elastic_anim
    s.poisson_ratio, s.bem_nodes, s.kappa = NU, BIG_NODES, 2.0e4
    s.initial_velocity = (1.5, 0.0, 0.0) if rolling else (0.0, 0.0, 0.0)
    s.initial_angular_velocity = (0.0, 8.0, 0.0) if rolling else (0.0, 0.0, 0.0)
    return obj


def ea_names(obj):
    key = obj.data.shape_keys
    return [kb.name for kb in key.key_blocks if EA.match(kb.name)] if key is not None else []


def key_fcurves(obj, ext):
    """{data_path: F-curve} of the action on the object's Key."""
    from importlib import import_module
    bpy_io = import_module(ext.__name__ + ".operators.bpy_io")
    key = obj.data.shape_keys
    action = key.animation_data.action
    if not bpy_io.is_slotted():
        return {fc.data_path: fc for fc in action.fcurves}
    bag = action.layers[0].strips[0].channelbag(key.animation_data.action_slot)
    return {fc.data_path: fc for fc in bag.fcurves}


def key_offsets(obj, names):
    """(k, n, 3) offsets of the named keys from the reference key (mesh space)."""
    key = obj.data.shape_keys
    n = len(obj.data.vertices)
    base = np.empty(3 * n, dtype=np.float32)
    key.reference_key.data.foreach_get("co", base)
    out = []
    for name in names:
        co = np.empty(3 * n, dtype=np.float32)
        key.key_blocks[name].data.foreach_get("co", co)
        out.append((co - base).reshape(n, 3))
    return np.array(out, dtype=np.float64)


def rigid_residual(rest, moved):
    """Largest distance of ``moved`` from the best rigid motion of ``rest`` (Kabsch)."""
    a, b = rest - rest.mean(0), moved - moved.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return float(np.linalg.norm(a @ rot.T - b, axis=1).max())
