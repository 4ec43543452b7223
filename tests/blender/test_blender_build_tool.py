"""tools/build_extension.py helpers (the full build is exercised by every Blender test)."""

import importlib.util
import os
import tomllib

import pytest

from blender_helpers import ROOT


def _tool():
    path = os.path.join(ROOT, "tools", "build_extension.py")
    spec = importlib.util.spec_from_file_location("build_extension", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_generated_manifest_lists_wheels_before_tables():
    tool = _tool()
    with open(os.path.join(ROOT, "blender_manifest.toml"), encoding="utf-8") as fh:
        text = fh.read()
    wheels = ["scipy-1.16.3-cp311-cp311-win_amd64.whl", "scipy-1.16.3-cp313-cp313-win_amd64.whl",
              "trimesh-5.2.5-py3-none-any.whl"]
    out = tool.generated_manifest(text, ["linux-x64", "windows-x64"], wheels)
    data = tomllib.loads(out)
    assert data["platforms"] == ["linux-x64", "windows-x64"]
    assert data["wheels"] == ["./wheels/" + w for w in wheels]
    assert data["build"] == tomllib.loads(text)["build"]
    with pytest.raises(SystemExit):
        tool.generated_manifest(out, ["linux-x64"], [])


def test_pins_and_builder_found():
    tool = _tool()
    pins = tool.pinned_versions(os.path.join(ROOT, "requirements.txt"))
    assert {"scipy", "trimesh", "numpy"} <= set(pins) and "numpy" not in tool.BUNDLED
    assert os.path.isfile(tool.find_blender_ext())
    assert set(tool.PLATFORMS) == {"linux-x64", "windows-x64", "macos-arm64", "macos-x64"}
    # Blender 4.2-5.0 run CPython 3.11, Blender 5.1-5.3 run 3.13: one zip carries both
    assert [tool.python_tag(v) for v in tool.PYTHON_VERSIONS] == ["cp311", "cp313"]
