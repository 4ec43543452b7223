"""The zip installs into a throwaway user folder and registers/unregisters cleanly."""

import os
import zipfile

import bpy
import addon_utils  # noqa: E402  (importable once bpy is)

from blender_helpers import EXT_MODULE, ROOT, USER_DIR


def test_installed_copy_is_used(ext):
    path = os.path.realpath(ext.__file__)
    assert path.startswith(os.path.realpath(USER_DIR))
    assert not path.startswith(os.path.realpath(ROOT) + os.sep)
    ops = __import__(EXT_MODULE + ".operators.pipeline", fromlist=["x"])
    assert os.path.realpath(ops.__file__).startswith(os.path.realpath(USER_DIR))


def test_bundled_wheels_unpacked(ext):
    site = os.path.join(USER_DIR, "extensions", ".local", "lib", "python3.11", "site-packages")
    assert os.path.isfile(os.path.join(site, "scipy", "__init__.py"))
    assert os.path.isfile(os.path.join(site, "trimesh", "__init__.py"))
    assert not os.path.exists(os.path.join(site, "numpy"))  # Blender ships numpy


def test_zip_contents(extension_zip):
    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert any(n.startswith("wheels/scipy-") and "manylinux" in n for n in names)
    assert any(n.startswith("wheels/trimesh-") for n in names)
    assert not any(n.startswith(("tests/", "tools/", ".venv", "build/", "dist/")) for n in names)
    assert not any("numpy" in n for n in names)
    manifest = zipfile.ZipFile(extension_zip).read("blender_manifest.toml").decode()
    assert 'platforms = ["linux-x64"]' in manifest


def test_registration(ext):
    assert hasattr(bpy.types, "ELASTIC_ANIM_OT_bake")
    assert hasattr(bpy.types, "ELASTIC_ANIM_OT_clear_bake")
    assert hasattr(bpy.types, "VIEW3D_PT_elastic_anim")
    assert bpy.types.VIEW3D_PT_elastic_anim.bl_category == "Elastic"
    assert "elastic_anim" in bpy.types.Object.bl_rna.properties
    assert bpy.ops.elastic_anim.bake.idname() == "ELASTIC_ANIM_OT_bake"


def test_unregister_and_register_again(ext, scene):
    addon_utils.disable(EXT_MODULE)
    try:
        assert not hasattr(bpy.types, "ELASTIC_ANIM_OT_bake")
        assert "elastic_anim" not in bpy.types.Object.bl_rna.properties
    finally:
        addon_utils.enable(EXT_MODULE, default_set=True)
    assert hasattr(bpy.types, "ELASTIC_ANIM_OT_bake")
    bpy.ops.mesh.primitive_cube_add()
    assert bpy.context.active_object.elastic_anim.mass == 1.0


def test_defaults(ext, scene):
    bpy.ops.mesh.primitive_ico_sphere_add()
    s = bpy.context.active_object.elastic_anim
    assert s.mass == 1.0 and s.kappa == 1.0e4 and 0.0 < s.damping <= 2.0
    assert s.air_drag == 0.0 and s.collider is None and s.use_scene_range
    assert tuple(s.initial_velocity) == (0, 0, 0) and not s.bake.baked
    assert s.frame_range(scene) == (scene.frame_start, scene.frame_end)
