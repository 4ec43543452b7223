"""The zip installs into a throwaway user folder and registers/unregisters cleanly."""

import os
import re
import sys
import zipfile

import bpy

import addon_utils  # noqa: E402  (importable once bpy is)

from blender_helpers import EXT_MODULE, ROOT, USER_DIR

#: what the running Blender's Python is: "3.11" (Blender 4.2-5.0) or "3.13" (5.1-5.3)
PYTHON = f"{sys.version_info.major}.{sys.version_info.minor}"
CP_TAG = f"cp{sys.version_info.major}{sys.version_info.minor}"
#: the CPython tags the zip carries scipy wheels for (one zip for Blender 4.2 through 5.3)
ZIP_CP_TAGS = {"cp311", "cp313"}


def _site_packages(python: str) -> str:
    """Where Blender unpacks an extension's wheels for Python ``python`` ("3.11")."""
    return os.path.join(USER_DIR, "extensions", ".local", "lib", f"python{python}",
                        "site-packages")


def _pinned(dist: str) -> str:
    with open(os.path.join(ROOT, "requirements.txt"), encoding="utf-8") as fh:
        return re.search(rf"(?m)^{dist}==([^\s;#]+)", fh.read()).group(1)


def test_installed_copy_is_used(ext):
    path = os.path.realpath(ext.__file__)
    assert path.startswith(os.path.realpath(USER_DIR))
    assert not path.startswith(os.path.realpath(ROOT) + os.sep)
    ops = __import__(EXT_MODULE + ".operators.pipeline", fromlist=["x"])
    assert os.path.realpath(ops.__file__).startswith(os.path.realpath(USER_DIR))


def test_bundled_wheels_unpacked(ext):
    site = _site_packages(PYTHON)
    assert os.path.isfile(os.path.join(site, "scipy", "__init__.py"))
    assert os.path.isfile(os.path.join(site, "trimesh", "__init__.py"))
    assert os.path.isfile(os.path.join(site, "threadpoolctl.py"))
    assert not os.path.exists(os.path.join(site, "numpy"))  # Blender ships numpy
    # Blender kept the scipy wheel built for its own Python, none for the other one
    wheel_meta = os.path.join(site, f"scipy-{_pinned('scipy')}.dist-info", "WHEEL")
    with open(wheel_meta, encoding="utf-8") as fh:
        tags = re.findall(r"(?m)^Tag: (\S+)", fh.read())
    assert tags and all(t.startswith(f"{CP_TAG}-{CP_TAG}-") for t in tags), tags
    for other in ZIP_CP_TAGS - {CP_TAG}:
        assert not os.path.exists(_site_packages(f"{other[2]}.{other[3:]}"))
    import scipy
    assert os.path.realpath(scipy.__file__).startswith(os.path.realpath(site) + os.sep)
    assert scipy.__version__ == _pinned("scipy")


def test_the_bundled_numba_compiles_the_clip_loops_inside_blender(ext):
    """numba and llvmlite come from the zip's wheels for this Python; the engine's clip loops
    run compiled, equal to its numpy loops to rounding, and numba wrote its disk cache into
    the installed extension (so a later Blender session does not compile again)."""
    site = _site_packages(PYTHON)
    kernels = __import__(EXT_MODULE + ".elastic_anim.dynamics.clip_kernels", fromlist=["x"])
    faces_mod = __import__(EXT_MODULE + ".elastic_anim.dynamics.clip_faces", fromlist=["x"])
    mesh_mod = __import__(EXT_MODULE + ".elastic_anim.mesh", fromlist=["x"])
    assert kernels.ENABLED
    import llvmlite
    import numba
    for module, dist in ((numba, "numba"), (llvmlite, "llvmlite")):
        assert os.path.realpath(module.__file__).startswith(os.path.realpath(site) + os.sep)
        assert module.__version__ == _pinned(dist)
    import numpy as np
    v, f = mesh_mod.icosphere(1.0, 3)
    band = faces_mod.DirectBand(faces_mod.FaceSet(v, f), np.arange(len(f)))
    nb = np.array([0.0, 0.6, -0.8])
    compiled = band.pose_sums(0.7, nb)
    s = band.vertices @ nb + 0.7
    np.testing.assert_allclose(compiled, band.sums(s, 0.7, nb), rtol=1e-12, atol=1e-15)
    assert compiled[3] > 0.0
    cache = os.path.join(os.path.dirname(kernels.__file__), "__pycache__")
    assert any(name.startswith("clip_kernels.") and name.endswith(".nbi")
               for name in os.listdir(cache)), os.listdir(cache)


def test_zip_contents(extension_zip):
    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    scipy_wheels = [n for n in names if n.startswith(f"wheels/scipy-{_pinned('scipy')}-")]
    assert {re.match(r"wheels/scipy-[^-]+-(cp\d+)-", n).group(1) for n in scipy_wheels} \
        == ZIP_CP_TAGS
    assert all("manylinux" in n for n in scipy_wheels)
    assert [n for n in names if n.startswith("wheels/trimesh-")] \
        == [f"wheels/trimesh-{_pinned('trimesh')}-py3-none-any.whl"]
    assert [n for n in names if n.startswith("wheels/threadpoolctl-")] \
        == [f"wheels/threadpoolctl-{_pinned('threadpoolctl')}-py3-none-any.whl"]
    for dist in ("numba", "llvmlite"):
        jit_wheels = [n for n in names if n.startswith(f"wheels/{dist}-{_pinned(dist)}-")]
        assert {re.match(rf"wheels/{dist}-[^-]+-(cp\d+)-", n).group(1) for n in jit_wheels} \
            == ZIP_CP_TAGS, jit_wheels
        assert all("manylinux_2_28_x86_64" in n for n in jit_wheels)
    assert not any(n.startswith(("tests/", "tools/", ".venv", "build/", "dist/")) for n in names)
    assert not any("numpy" in n for n in names)
    manifest = zipfile.ZipFile(extension_zip).read("blender_manifest.toml").decode()
    assert 'platforms = ["linux-x64"]' in manifest
    assert 'blender_version_min = "4.2.0"' in manifest
    for wheel in scipy_wheels:
        assert f'"./{wheel}"' in manifest
    assert f'"./wheels/threadpoolctl-{_pinned("threadpoolctl")}-py3-none-any.whl"' in manifest


def test_blas_threads_are_capped_inside_blender(ext):
    """The bundled threadpoolctl reaches Blender's numpy BLAS: the engine's cap applies
    inside ``Threads`` and the previous count is back after it."""
    blas = __import__(EXT_MODULE + ".elastic_anim.blas", fromlist=["x"])
    import numpy as np
    import scipy.linalg  # noqa: F401  (its own BLAS is loaded too)
    before = blas.info()
    assert before and all(lib["threads"] >= 1 for lib in before), before
    with blas.Threads(1):
        inside = blas.info()
    assert [lib["threads"] for lib in inside] == [1] * len(before)
    assert blas.info() == before
    np.ones((3, 3)) @ np.ones(3)        # numpy still works after the counts were restored


def test_registration(ext):
    assert hasattr(bpy.types, "ELASTIC_ANIM_OT_bake")
    assert hasattr(bpy.types, "ELASTIC_ANIM_OT_clear_bake")
    assert hasattr(bpy.types, "VIEW3D_PT_elastic_anim")
    assert bpy.types.VIEW3D_PT_elastic_anim.bl_category == "Elastic"
    assert "elastic_anim" in bpy.types.Object.bl_rna.properties
    # the documented idname reaches the registered operator (raises KeyError if it does not)
    assert bpy.ops.elastic_anim.bake.get_rna_type().identifier == "ELASTIC_ANIM_OT_bake"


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
    assert s.mass == 1.0 and s.kappa == 1.0e4 and 0.0 < s.damping <= 10.0 and 0.0 < s.friction <= 0.5
    assert s.air_drag == 0.0 and s.collider is None and s.use_scene_range
    assert tuple(s.initial_velocity) == (0, 0, 0) and not s.bake.baked
    assert s.frame_range(scene) == (scene.frame_start, scene.frame_end)
