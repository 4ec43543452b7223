"""Helpers of the marker and refit tests (imported by test_blender_markers / _refit)."""

import importlib

import numpy as np
import pytest

import bpy

from blender_helpers import EXT_MODULE, add_icosphere

TOL = 1e-3           # of the bounce length
#: The Empty display type of a marker that is neither pinned, relocated nor unreachable.
SHAPE = {"launch": 'ARROWS', "start": 'SPHERE', "end": 'PLAIN_AXES'}


def mod(name):
    return importlib.import_module(f"{EXT_MODULE}.{name}")


@pytest.fixture(autouse=True)
def clean(ext, scene):
    """Also drop collections and curves (the shared ``scene`` fixture keeps them)."""
    for coll in list(bpy.data.collections):
        bpy.data.collections.remove(coll)
    for cu in list(bpy.data.curves):
        bpy.data.curves.remove(cu)
    mod("operators.markers.scheduler").clear_pending()
    yield
    mod("operators.markers.scheduler").clear_pending()


def ball(subdivisions=2, velocity=(1.5, 0.0, 0.0), name="Ball"):
    obj = add_icosphere(location=(0.0, 0.0, 2.0), subdivisions=subdivisions, name=name)
    obj.elastic_anim.initial_velocity = velocity
    return obj


def ours(obj=None):
    """Objects the extension created (by custom property), optionally only those of ``obj``."""
    out = []
    for o in bpy.data.objects:
        if o.get("elastic_anim_marker") is None and o.get("elastic_anim_curve") is None:
            continue
        if obj is None or o.get("elastic_anim_owner") == obj:
            out.append(o)
    return out


def empties(obj):
    return {(o["elastic_anim_marker"], o["elastic_anim_contact"]): o for o in ours(obj)
            if o.type == 'EMPTY'}


def baked_trajectory(obj):
    inputs = mod("operators.gather.inputs").gather(bpy.context, obj)
    return inputs, mod("operators.pipeline").simulate(inputs).trajectory


def markers_of(traj):
    return {m.key: m.position for m in mod("elastic_anim.refit").extract_markers(traj)}


def last_key(keys):
    return max((k for k in keys if k[0] != "launch"), key=lambda k: (k[1], k[0] == "end"))


def location_keys(obj):
    bpy_io = mod("operators.bpy_io")
    return {(fc.data_path, fc.array_index): bpy_io.fcurve_keys(fc).copy()
            for fc in bpy_io.action_fcurves(obj.animation_data.action, obj)}


def drag(marker, dx=0.0, dy=0.0):
    marker.location = (marker.location.x + dx, marker.location.y + dy, marker.location.z)
    bpy.context.view_layer.update()       # the depsgraph handler sees the move


def drag_last_farther(obj, factor=1.3):
    """Move the last marker ``factor`` times as far from the launch along x."""
    m = empties(obj)
    key = last_key(m)
    launch_x = m[("launch", -1)].location.x
    x = m[key].location.x
    drag(m[key], dx=(factor - 1.0) * (x - launch_x))
    return key, np.array(m[key].location, dtype=np.float64)


class TreeLayout:
    """A panel layout stand-in that keeps the tree: ``log`` gets ``("prop", data, name,
    enabled)`` and ``("label", text, ui_units_x)`` tuples, where ``enabled`` is the effective
    one (this layout's and its parents') and ``ui_units_x`` the width set on the layout."""

    def __init__(self, log: list, parent=None):
        self.log, self.parent = log, parent
        self.use_property_split = self.use_property_decorate = False
        self.enabled = self.active = True
        self.scale_y, self.ui_units_x = 1.0, 0.0

    def effective_enabled(self) -> bool:
        return self.enabled and (self.parent is None or self.parent.effective_enabled())

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", data, name, self.effective_enabled()))

    def operator(self, idname, **kw):
        self.log.append(("operator", idname))
        return type("Op", (), {})()

    def template_list(self, list_id, *args, **kw):
        self.log.append(("list", list_id))

    def label(self, text="", **kw):
        self.log.append(("label", text, self.ui_units_x))

    def row(self, **kw):
        return TreeLayout(self.log, self)

    column = row


def draw_panel(name: str, log: list) -> None:
    """Draw the registered panel ``name`` into a ``TreeLayout`` writing to ``log``."""
    fake = type("P", (), {"layout": TreeLayout(log)})()
    getattr(bpy.types, name).draw(fake, bpy.context)


def activate(o) -> None:
    """Make ``o`` the only selected and the active object."""
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    o.select_set(True)
    bpy.context.view_layer.objects.active = o
