"""Blender tests: install the built linux zip into a throwaway Blender user folder.

``BLENDER_USER_RESOURCES`` must point at the temporary folder before ``bpy`` is first
imported, so this is done at import time of this conftest (engine tests never import bpy).
The extension under test is always the installed copy ``bl_ext.user_default.elastic_anim``,
never the checkout, and so are the libraries it bundles: Blender's Python has numpy but no
scipy or trimesh, so those must come from the wheels the zip carries, not from the venv that
holds the bpy module (which has them for the engine tests).
"""

import importlib
import importlib.abc
import importlib.machinery
import os
import shutil
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXT_MODULE = "bl_ext.user_default.elastic_anim"
sys.path.insert(0, os.path.join(ROOT, "tools"))
import extension_zip as extension_zip_tools  # noqa: E402

USER_DIR = extension_zip_tools.throwaway_user_folder("elastic_anim_blender_user_")

#: top-level packages the extension bundles as wheels (numpy is Blender's own)
BUNDLED = ("scipy", "trimesh", "numba", "llvmlite")


class BundledOnlyFinder(importlib.abc.MetaPathFinder):
    """Finds ``BUNDLED`` packages only under ``USER_DIR`` (where Blender unpacks the wheels).

    Blender appends the extensions' site-packages to ``sys.path`` after the venv's, so without
    this the venv's copy would be imported and a broken bundled wheel would go unnoticed.
    """

    def find_spec(self, name, path=None, target=None):
        if path is not None or name not in BUNDLED:
            return None  # submodules follow their parent's __path__
        user = os.path.realpath(USER_DIR) + os.sep
        where = [p for p in sys.path if os.path.realpath(p).startswith(user)]
        spec = importlib.machinery.PathFinder.find_spec(name, where)
        if spec is None:
            raise ModuleNotFoundError(f"No module named {name!r} among the installed "
                                      f"extension's wheels ({where or 'none unpacked yet'})",
                                      name=name)
        return spec


sys.meta_path.insert(0, BundledOnlyFinder())


@pytest.fixture(scope="session")
def extension_zip() -> str:
    """Path of the built zip; (re)built when missing or older than the sources."""
    return extension_zip_tools.ensure_built()


@pytest.fixture(scope="session")
def ext(extension_zip):
    """The installed and enabled extension module."""
    extension_zip_tools.install(extension_zip)
    return importlib.import_module(EXT_MODULE)


@pytest.fixture(scope="session")
def worker_user():
    """One Blender user folder for every Blender subprocess of the session (a farm worker's
    or a pipeline machine's): the first run installs the zip there and compiles the
    extension's loops (about a minute), later runs find both, as on a real worker."""
    with tempfile.TemporaryDirectory(prefix="ea_worker_user_") as user:
        yield user


@pytest.fixture(scope="session")
def engine(ext):
    """The engine package bundled in the installed extension."""
    return importlib.import_module(EXT_MODULE + ".elastic_anim")


@pytest.fixture
def scene(ext):
    """An empty scene: frames 1-48 at 24 fps, default gravity, frame 1 current."""
    import bpy
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    # collections, curves and node groups too: marker collections, paths and a compact squash's
    # node group left by an earlier test would be orphans here (their owner is gone) and the
    # extension may take their names back
    for coll in (bpy.data.meshes, bpy.data.actions, bpy.data.collections, bpy.data.curves,
                 bpy.data.node_groups):
        for item in list(coll):
            coll.remove(item)
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, 48
    sc.render.fps, sc.render.fps_base = 24, 1.0
    sc.use_gravity = True
    sc.gravity = (0.0, 0.0, -9.81)
    sc.frame_set(1)
    return sc


# bpy 4.2 as a Python module segfaults at interpreter exit once a PropertyGroup with a Python
# callback (or any still-registered operator) was registered; Blender itself is not affected.
# (Checked with the installed zip: 4.2.23 exits with SIGSEGV, 4.5.17, 5.0.1, 5.2.4 and 5.3.1
# exit cleanly.) On bpy < 5.0 end the process with pytest's own exit status once pytest is done.
_EXIT_STATUS = [0]


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS[0] = int(exitstatus)


def pytest_unconfigure(config):
    bpy = sys.modules.get("bpy")
    if bpy is not None and bpy.app.version < (5, 0, 0):
        shutil.rmtree(USER_DIR, ignore_errors=True)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[0])
