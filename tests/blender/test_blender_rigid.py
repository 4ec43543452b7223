"""The contact models in Blender: RIGID by default for new objects (every primitive thrown
forward moves forward), PAPER kept for objects the old extension set up, the settings in the
Physics panel and in the engine inputs."""

import importlib

import numpy as np
import pytest

import bpy

from blender_helpers import EXT_MODULE, RecordingLayout, add_icosphere


def com_path(obj, scene):
    """(k, 3) world centre of the evaluated mesh's bounding box at every frame (tests only)."""
    out = []
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        bpy.context.view_layer.update()
        m = np.array(obj.matrix_world)
        corners = np.array([list(c) for c in obj.bound_box])
        out.append((corners @ m[:3, :3].T + m[:3, 3]).mean(axis=0))
    scene.frame_set(scene.frame_start)
    return np.array(out)


@pytest.mark.parametrize("primitive", ["cube", "cylinder", "cone", "torus"])
@pytest.mark.parametrize("height, speed", [(1.5, 2.0), (2.5, 2.0), (3.0, 1.0), (4.0, 1.0)])
def test_primitives_thrown_forward_move_forward(scene, primitive, height, speed):
    """Blender's default cube, a cylinder, a cone and a torus thrown forward (+x) from a few
    heights (their centre) at 1-2 m/s, defaults otherwise, 72 frames: x ends ahead of the
    start and never falls behind it. (With the earlier defaults R = 1, mu = 0.5 the cube
    bounced as a superball: from 2.5 m it ended 0.18 m behind, from 3 m at 1 m/s 1.6 m.)"""
    scene.frame_end = 72
    getattr(bpy.ops.mesh, f"primitive_{primitive}_add")(location=(0.0, 0.0, height))
    obj = bpy.context.active_object
    obj.elastic_anim.initial_velocity = (speed, 0.0, 0.0)
    assert obj.elastic_anim.contact_model == 'RIGID'
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert obj.elastic_anim.contact_model == 'RIGID'         # the bake recorded it
    assert obj.elastic_anim.bake.model_code == 1 and obj.elastic_anim.contact_model_code == 0
    x = com_path(obj, scene)[:, 0]
    print(f"{primitive} from {height} m at {speed} m/s: x from {x[0]:.3f} to {x[-1]:.3f} m "
          f"(min {x.min():.3f})")
    assert x[-1] > x[0] + 0.25 * speed
    assert x.min() >= x[0] - 1e-3


def test_settings_reach_the_engine_and_the_panel(scene):
    obj = add_icosphere()
    s = obj.elastic_anim
    s.friction = 0.3
    s.contact_model = 'PAPER'
    inputs_mod = importlib.import_module(EXT_MODULE + ".operators.gather.inputs")
    inputs = inputs_mod.gather(bpy.context, obj)
    assert inputs.contact_model == "paper" and inputs.contact.friction == pytest.approx(0.3)
    s.contact_model = 'RIGID'
    assert inputs_mod.gather(bpy.context, obj).contact_model == "rigid"
    seg = s.segments.add()
    seg.custom, seg.kappa, seg.damping, seg.friction = True, 2e4, 0.5, 0.9
    assert inputs_mod.engine_segments(s)[0].friction == pytest.approx(0.9)
    panels = importlib.import_module(EXT_MODULE + ".ui.panels")
    log = []
    panel = type("P", (), {"layout": RecordingLayout(log)})()
    panels.VIEW3D_PT_elastic_anim_physics.draw(panel, bpy.context)
    assert {"contact_model", "friction", "collider", "collider_collection"} <= set(log)


def test_old_files_keep_the_paper_model(scene, tmp_path):
    """An object the old extension baked (no stored contact model) reads as PAPER after
    reloading and rebakes exactly as the PAPER engine run; a new object stays RIGID."""
    old = add_icosphere(location=(0.0, 0.0, 2.0), name="Old")
    old.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    del old.elastic_anim.bake["model_code"]               # what a file from before looks like
    new = add_icosphere(location=(3.0, 0.0, 2.0), name="New")
    new.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    path = str(tmp_path / "old.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    old, new = bpy.data.objects["Old"], bpy.data.objects["New"]
    assert old.elastic_anim.contact_model == 'PAPER'
    assert new.elastic_anim.contact_model == 'RIGID'
    inputs_mod = importlib.import_module(EXT_MODULE + ".operators.gather.inputs")
    assert inputs_mod.gather(bpy.context, old).contact_model == "paper"
    for obj in (old, new):
        bpy.ops.object.select_all(action='DESELECT')
        bpy.context.view_layer.objects.active = obj
        obj.select_set(True)
        assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert old.elastic_anim.bake.model_code == 2 and new.elastic_anim.bake.model_code == 1
    run = importlib.import_module(EXT_MODULE + ".operators.refit.run")
    traj = importlib.import_module(EXT_MODULE + ".operators.bake.cache").last_trajectory(
        old, inputs_mod.gather(bpy.context, old))
    assert traj is not None and traj.model.contact_model == "paper"
    # Switching enabled off and on again keeps the stored model.
    old.elastic_anim.enabled = False
    old.elastic_anim.enabled = True
    assert old.elastic_anim.contact_model == 'PAPER'
    assert run is not None
    # Clear puts a new object back as it was (no stored model) and it still reads RIGID.
    bpy.context.view_layer.objects.active = new
    assert bpy.ops.elastic_anim.clear_bake() == {'FINISHED'}
    assert new.elastic_anim.contact_model_code == 0 and new.elastic_anim.contact_model == 'RIGID'


def test_enabling_a_new_object_keeps_it_rigid(scene):
    obj = add_icosphere()
    obj.elastic_anim.enabled = True                        # the panel header's checkbox
    assert obj.elastic_anim.contact_model == 'RIGID'
    legacy = add_icosphere(location=(3.0, 0.0, 2.0))
    legacy.elastic_anim.enabled = True
    del legacy.elastic_anim["contact_model_code"]          # enabled by the old extension
    assert legacy.elastic_anim.contact_model == 'PAPER'
    legacy.elastic_anim.enabled = False                    # switching it off keeps PAPER
    assert legacy.elastic_anim.contact_model == 'PAPER'


def test_old_files_keep_their_defaults(scene, tmp_path):
    """An object an extension with older defaults set up keeps baking with the values it was
    made with (R = 1, mu = 0.5, on its bounces too) after reloading; a new object reads
    today's defaults before and after its bake; nothing is written on objects never set up."""
    fields = importlib.import_module(EXT_MODULE + ".ui.fields")
    old = add_icosphere(location=(0.0, 0.0, 2.0), name="Old")
    old.elastic_anim.initial_velocity = (1.0, 0.0, 0.0)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    s = old.elastic_anim
    seg = s.segments[0]
    seg.custom = True
    seg["kappa"] = 2e4                                      # edited kappa, R left as it was
    for holder in (s, *s.segments):                         # what a file from before looks like
        for name in ("damping", "friction"):
            if holder.get(name) is not None:
                del holder[name]
    del s["defaults_version"]
    new = add_icosphere(location=(3.0, 0.0, 2.0), name="New", lively=False)
    add_icosphere(location=(6.0, 0.0, 2.0), name="Untouched", lively=False)
    path = str(tmp_path / "old_defaults.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    old, new = bpy.data.objects["Old"], bpy.data.objects["New"]
    s = old.elastic_anim
    assert (s.damping, s.friction) == (1.0, 0.5)
    assert (s.segments[0].damping, s.segments[0].friction, s.segments[0].kappa) == (1.0, 0.5, 2e4)
    assert s.defaults_version == fields.DEFAULTS_VERSION
    assert new.elastic_anim.damping == pytest.approx(fields.DAMPING_DEFAULT, rel=1e-7)
    assert new.elastic_anim.friction == pytest.approx(fields.FRICTION_DEFAULT, rel=1e-7)
    stored = set(bpy.data.objects["Untouched"].elastic_anim.keys())
    assert not stored & {"defaults_version", "damping", "friction"}, stored
    inputs_mod = importlib.import_module(EXT_MODULE + ".operators.gather.inputs")
    assert inputs_mod.gather(bpy.context, old).contact.damping == 1.0
    bpy.context.view_layer.objects.active = new
    for o in bpy.data.objects:
        o.select_set(o == new)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert new.elastic_anim.defaults_version == fields.DEFAULTS_VERSION
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    new = bpy.data.objects["New"]
    assert new.elastic_anim.damping == pytest.approx(fields.DAMPING_DEFAULT, rel=1e-7)
    assert inputs_mod.gather(bpy.context, new).contact.damping == pytest.approx(fields.DAMPING_DEFAULT, rel=1e-7)


def test_enabling_an_old_object_keeps_its_defaults(scene):
    """Switching ``enabled`` on an object an older extension enabled stores its values; on a
    new object it stamps today's defaults."""
    fields = importlib.import_module(EXT_MODULE + ".ui.fields")
    legacy = add_icosphere(lively=False)
    legacy.elastic_anim.enabled = True
    del legacy.elastic_anim["defaults_version"]             # enabled by the old extension
    legacy.elastic_anim.enabled = False
    assert (legacy.elastic_anim.damping, legacy.elastic_anim.friction) == (1.0, 0.5)
    fresh = add_icosphere(location=(3.0, 0.0, 2.0), lively=False)
    fresh.elastic_anim.enabled = True
    assert fresh.elastic_anim.defaults_version == fields.DEFAULTS_VERSION
    assert fresh.elastic_anim.damping == pytest.approx(fields.DAMPING_DEFAULT, rel=1e-7)
