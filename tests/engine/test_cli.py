import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cli(*args):
    return subprocess.run([sys.executable, "-m", "elastic_anim", *args], capture_output=True,
                          text=True, cwd=ROOT)


def scene(**over):
    s = {"version": 1,
         "body": {"mesh": {"primitive": "icosphere", "radius": 0.5, "subdivisions": 2}, "mass": 1.0},
         "colliders": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}],
         "gravity": [0, 0, -9.81],
         "initial": {"position": [0, 0, 1.5], "velocity": [0.5, 0, 0], "orientation": [1, 0, 0, 0],
                     "angular_velocity": [0, 0, 0]},
         "contact": {"kappa": 2.5e5, "damping": 0.0},
         "segments": [{"kappa": 2.0e5, "damping": 1.0}],
         "air_drag": 0.0, "time": {"duration": 1.5, "fps": 24}}
    s.update(over)
    return s


def test_simulate_writes_the_schema(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(scene()))
    p = cli("simulate", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.json"))
    assert p.returncode == 0, p.stderr
    out = json.loads((tmp_path / "o.json").read_text())
    assert out["version"] == 1
    assert set(out["body"]) >= {"mass", "volume", "center_of_mass"}
    assert len(out["frames"]) == int(1.5 * 24) + 1
    f = out["frames"][10]
    assert set(f) == {"frame", "time", "position", "orientation", "velocity", "angular_velocity",
                      "in_contact"}
    assert f["time"] == pytest.approx(10 / 24)
    c = out["contacts"][0]
    assert set(c) == {"index", "start_time", "end_time", "start_position", "end_position",
                      "peak_volume", "collider"}
    assert out["segments"][0] == {"kappa": 2.0e5, "damping": 1.0, "friction": 0.5}
    assert out["contact_model"] == "rigid"
    assert out["frames"][0]["position"] == [0, 0, 1.5]


def test_mesh_file_relative_to_the_scene(tmp_path):
    (tmp_path / "meshes").mkdir()
    trimesh.creation.icosphere(subdivisions=2, radius=0.4).export(tmp_path / "meshes" / "ball.obj")
    s = scene()
    s["body"] = {"mesh": "meshes/ball.obj", "density": 100.0}
    (tmp_path / "s.json").write_text(json.dumps(s))
    p = cli("simulate", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.json"), "-q")
    assert p.returncode == 0, p.stderr
    out = json.loads((tmp_path / "o.json").read_text())
    assert out["body"]["mass"] == pytest.approx(100.0 * out["body"]["volume"])


@pytest.mark.parametrize("patch,field", [
    ({"version": 2}, "version"),
    ({"body": {"mesh": {"primitive": "icosphere"}, "mass": -1}}, "body.mass"),
    ({"body": {"mesh": {"primitive": "cone"}, "mass": 1}}, "body.mesh.primitive"),
    ({"body": {"mesh": "missing.obj", "mass": 1}}, "body.mesh"),
    ({"colliders": [{"type": "plane", "normal": [0, 0, 0]}]}, "colliders[0].normal"),
    ({"initial": {"position": [0, 0]}}, "initial.position"),
    ({"contact": {"kappa": 0}}, "contact.kappa"),
    ({"segments": [{"kappa": 1e5, "damping": -2}]}, "segments[0].damping"),
    ({"time": {"duration": "long"}}, "time.duration"),
    ({"gravty": [0, 0, -9.81]}, "gravty"),
    ({"contact_model": "soft"}, "contact_model"),
    ({"contact": {"kappa": 1e5, "friction": -0.1}}, "contact.friction"),
    ({"segments": [{"kappa": 1e5, "friction": "high"}]}, "segments[0].friction"),
    ({"contact": {"kappa": 1e5, "mu": 0.3}}, "contact.mu"),
    ({"segments": [{"kappa": 1e5, "tilt_deg": [95, 0]}]}, "segments[0].tilt_deg"),
    ({"segments": [{"kappa": 1e5, "tilt_deg": 5}]}, "segments[0].tilt_deg"),
])
def test_bad_input_exits_2_with_one_line_naming_the_field(tmp_path, patch, field):
    (tmp_path / "s.json").write_text(json.dumps(scene(**patch)))
    p = cli("simulate", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.json"))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in p.stderr
    assert not (tmp_path / "o.json").exists()


def test_open_mesh_file_and_invalid_json(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=2)
    m.update_faces(np.arange(len(m.faces)) > 0)
    m.export(tmp_path / "open.obj")
    s = scene()
    s["body"] = {"mesh": "open.obj", "mass": 1.0}
    (tmp_path / "s.json").write_text(json.dumps(s))
    p = cli("simulate", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.json"))
    assert p.returncode == 2 and "boundary edges" in p.stderr
    (tmp_path / "bad.json").write_text("{not json")
    p = cli("simulate", str(tmp_path / "bad.json"), "-o", str(tmp_path / "o.json"))
    assert p.returncode == 2 and "JSON" in p.stderr
    p = cli("simulate", str(tmp_path / "nope.json"), "-o", str(tmp_path / "o.json"))
    assert p.returncode == 2 and "not found" in p.stderr
    p = cli("simulate")
    assert p.returncode == 2


def test_contact_model_and_velocities_in_the_output(tmp_path):
    """"contact_model": "paper" selects equation (1) (no friction key needed); the frames'
    velocities are the derivative of their positions, and a ball's spin after a PAPER bounce
    is its rolling."""
    outs = {}
    for model in ("paper", "rigid"):
        (tmp_path / "s.json").write_text(json.dumps(scene(contact_model=model, time={"duration": 1.5, "fps": 240})))
        p = cli("simulate", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.json"), "-q")
        assert p.returncode == 0, p.stderr
        outs[model] = out = json.loads((tmp_path / "o.json").read_text())
        assert out["contact_model"] == model
        pos = np.array([f["position"] for f in out["frames"]])
        vel = np.array([f["velocity"] for f in out["frames"]])
        mid = (pos[2:] - pos[:-2]) * 240 / 2
        touching = np.array([f["in_contact"] for f in out["frames"]])
        flying = ~(touching[:-2] | touching[1:-1] | touching[2:])       # the neighbours too
        np.testing.assert_allclose(mid[flying], vel[1:-1][flying], atol=2e-4)
    assert outs["paper"]["frames"][-1]["position"] != outs["rigid"]["frames"][-1]["position"]


@pytest.mark.skipif(not __import__("elastic_anim.jit").jit.ENABLED, reason="numba is off")
def test_the_command_line_skips_numbas_blas_probe_and_keeps_its_blas():
    """A command does not import scipy.linalg for numba's BLAS probe (no kernel calls BLAS),
    and numba still compiles ``np.dot`` afterwards in that process."""
    code = ("import runpy, sys\n"
            "sys.argv = ['elastic_anim', *sys.argv[1:]]\n"
            "try:\n    runpy.run_module('elastic_anim', run_name='__main__')\n"
            "except SystemExit as e:\n    assert e.code == 0, e.code\n"
            "print('scipy.linalg' in sys.modules)\n"
            "import numba, numpy as np\n"
            "print(numba.njit(lambda a: np.dot(a, a))(np.ones(3)))\n")
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        with open(os.path.join(d, "s.json"), "w") as fh:
            json.dump(scene(), fh)
        p = subprocess.run([sys.executable, "-c", code, "simulate", os.path.join(d, "s.json"), "-o",
                            os.path.join(d, "o.json")], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[-2:] == ["False", "3.0"]


def test_the_command_line_keeps_its_bytecode_where_python_is_told_not_to(tmp_path):
    """With PYTHONDONTWRITEBYTECODE set, a command still leaves the compiled bytecode of the
    engine modules it imported beside their sources (of the copy it ran from), so the next
    command does not compile them again; other Python processes still write none."""
    import shutil
    copy = tmp_path / "elastic_anim"
    shutil.copytree(os.path.join(ROOT, "elastic_anim"), copy,
                    ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "s.json").write_text(json.dumps(scene(time={"duration": 0.2, "fps": 24})))
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", ELASTIC_ANIM_NO_JIT="1")
    p = subprocess.run([sys.executable, "-m", "elastic_anim", "simulate", "s.json", "-o", "o.json", "-q"],
                       capture_output=True, text=True, cwd=tmp_path, env=env)
    assert p.returncode == 0, p.stderr
    tag = sys.implementation.cache_tag
    for module in ("cli", "scene", "dynamics/simulation", "dynamics/contact"):
        folder, name = os.path.split(module)
        assert (copy / folder / "__pycache__" / f"{name}.{tag}.pyc").is_file(), module
    # a plain import in the same environment still writes nothing (the setting is the user's)
    other = tmp_path / "other.py"
    other.write_text("X = 1\n")
    subprocess.run([sys.executable, "-c", "import other"], cwd=tmp_path, env=env, check=True)
    assert not (tmp_path / "__pycache__").exists()


LOADS_PROBE = """
import json, sys
from elastic_anim import jit
if sys.argv[1] == "first-use":
    jit.load_on_first_use()
from elastic_anim.dynamics import ContactParams, PlaneCollider, clip_kernels, rigid_kernel, simulate
from elastic_anim.mesh import ElasticBody, icosphere
body = ElasticBody(*icosphere(0.5, 2), mass=1.0)
t = simulate(body, [PlaneCollider()], (0, 0, -9.81), position=[0, 0, 1.0], velocity=[1.0, 0, 0],
             contact=ContactParams(5e4, 2.0, friction=0.3), duration=1.5)
print(json.dumps({"warmed": rigid_kernel._warm[0], "clearances": len(clip_kernels.clearances.signatures),
                  "ends": [c.end_time for c in t.contacts]}))
"""


def test_the_command_line_loads_each_compiled_loop_where_it_is_first_called(tmp_path):
    """The command line (``jit.load_on_first_use``, set by ``__main__``) skips the first
    contact's loading of every compiled loop that Blender wants ahead of a drag: a run that
    never needs a fine band's clearances does not load them, and its motion is the same."""
    from elastic_anim import jit
    if not jit.ENABLED:
        pytest.skip("numba is not installed or turned off")
    with open(os.path.join(ROOT, "elastic_anim", "__main__.py")) as fh:
        assert "load_on_first_use()" in fh.read()
    probe = tmp_path / "probe.py"
    probe.write_text(LOADS_PROBE)
    runs = {}
    for mode in ("ahead", "first-use"):
        p = subprocess.run([sys.executable, str(probe), mode], capture_output=True, text=True, cwd=ROOT,
                           env=dict(os.environ, PYTHONPATH=ROOT))
        assert p.returncode == 0, p.stderr
        runs[mode] = json.loads(p.stdout.strip().splitlines()[-1])
    assert runs["ahead"]["warmed"] and runs["ahead"]["clearances"] >= 1
    assert not runs["first-use"]["warmed"] and runs["first-use"]["clearances"] == 0
    assert runs["first-use"]["ends"] == runs["ahead"]["ends"] and len(runs["ahead"]["ends"]) >= 2
