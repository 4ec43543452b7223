"""SCENE.json (version 1) in, OUT.json out. SI units; positions are centre-of-mass positions.

Every malformed value raises ``SceneError`` whose ``field`` is the JSON path of the value
(``body.mass``, ``colliders[1].normal``), so the CLI can print one line a user can act on.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from .dynamics import (
    CONTACT_MODELS,
    DEFAULT_CONTACT_MODEL,
    DEFAULT_FRICTION,
    DEFAULT_RTOL,
    ContactParams,
    MeshCollider,
    PlaneCollider,
)
from .errors import MeshError, ParameterError, SceneError
from .limits import check_scene
from .mesh import PROXY_PROBLEMS, ElasticBody, FollowerBody, check_arrays, icosphere

SCENE_VERSION = 1

#: Schema defaults of SCENE.json (and of ``Scene``): duration s, frames per second, the
#: integrator's relative tolerance.
DEFAULT_DURATION = 3.0
DEFAULT_FPS = 24.0
#: (``DEFAULT_RTOL``, imported from the engine: contact times within 1e-5 s.)
#: A segment's tilt_deg must stay below this (degrees): at 90 the push would lie in the floor.
MAX_TILT_DEG = 90.0

#: Largest icosphere subdivision a scene may ask for (level 7: 163842 vertices).
MAX_SUBDIVISIONS = 7

#: A collider normal or an orientation quaternion shorter than this is "zero" (no direction).
ZERO_LENGTH = 1e-12

#: Slack (frames) when counting the frames in a duration: 2.0 s at 24 fps has frame 48 even if
#: duration * fps rounds to 47.999999.
FRAME_SLACK = 1e-9


@dataclass
class Scene:
    """A parsed scene: everything ``simulate`` needs, plus the frame rate for output."""

    body: ElasticBody
    colliders: list
    gravity: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    orientation: np.ndarray
    angular_velocity: np.ndarray
    contact: ContactParams
    segments: list = field(default_factory=list)
    air_drag: float = 0.0
    duration: float = DEFAULT_DURATION
    fps: float = DEFAULT_FPS
    rtol: float = DEFAULT_RTOL
    contact_model: str = DEFAULT_CONTACT_MODEL
    follower: FollowerBody | None = None    # body.mesh's vertices when body.proxy is the body

    def simulate_kwargs(self) -> dict:
        """Keyword arguments of ``dynamics.simulate`` (after the body) for this scene."""
        return dict(colliders=self.colliders, gravity=self.gravity, position=self.position,
                    velocity=self.velocity, orientation=self.orientation,
                    angular_velocity=self.angular_velocity, contact=self.contact,
                    segments=self.segments, air_drag=self.air_drag, duration=self.duration,
                    rtol=self.rtol, contact_model=self.contact_model)

    def frame_times(self) -> np.ndarray:
        """Times (k,) s of frames 0..floor(duration*fps)."""
        n = int(math.floor(self.duration * self.fps + FRAME_SLACK))
        return np.arange(n + 1) / self.fps


# ---------------------------------------------------------------- typed readers
# Shared with refit_cli.py (TARGETS.json): each checks one decoded JSON value and raises
# ``SceneError(path, ...)`` naming its JSON path when it is not what is expected.
def json_object(value, path: str) -> dict:
    """``value`` if it is a JSON object (dict), else SceneError."""
    if not isinstance(value, dict):
        raise SceneError(path, f"must be an object, got {type(value).__name__}")
    return value


def check_keys(d: dict, path: str, allowed: set):
    """SceneError naming the first key of the object ``d`` (at ``path``) not in ``allowed``."""
    unknown = sorted(set(d) - allowed)
    if unknown:
        where = f"{path}.{unknown[0]}" if path else unknown[0]
        raise SceneError(where, f"unknown field (allowed: {', '.join(sorted(allowed))})")


def json_number(value, path: str, positive=False, non_negative=False) -> float:
    """``value`` as a float if it is a finite JSON number (not a bool), > 0 with ``positive``,
    >= 0 with ``non_negative``; else SceneError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SceneError(path, f"must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise SceneError(path, f"must be greater than 0, got {value!r}")
    if non_negative and value < 0:
        raise SceneError(path, f"must be 0 or more, got {value!r}")
    return float(value)


def json_vector(value, path: str, size: int = 3) -> np.ndarray:
    """``value`` as a (size,) float array if it is a list of ``size`` finite numbers."""
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise SceneError(path, f"must be a list of {size} numbers, got {value!r}")
    return np.array([json_number(v, f"{path}[{i}]") for i, v in enumerate(value)])


def _params(value, path: str) -> ContactParams:
    """``{"kappa": N/m^3, "damping": N s/m, "friction": mu, "tilt_deg": [a, b]}`` at ``path``
    (friction: RIGID model only, default ``DEFAULT_FRICTION``; tilt_deg: the refit's
    deflection of the push about the collider's two tangents, degrees, default none), so a
    refit's ``segments`` can be simulated again as they are."""
    d = json_object(value, path)
    check_keys(d, path, {"kappa", "damping", "friction", "tilt_deg"})
    if "kappa" not in d:
        raise SceneError(f"{path}.kappa", "is required (contact stiffness, N/m^3)")
    tilt = json_vector(d.get("tilt_deg", [0.0, 0.0]), f"{path}.tilt_deg", 2)
    if np.abs(tilt).max() >= MAX_TILT_DEG:
        raise SceneError(f"{path}.tilt_deg", f"must be two angles within +-{MAX_TILT_DEG:g} degrees, "
                                              f"got {list(tilt)}")
    return ContactParams(json_number(d["kappa"], f"{path}.kappa", positive=True),
                         json_number(d.get("damping", 0.0), f"{path}.damping", non_negative=True),
                         tilt=tuple(np.radians(tilt)),
                         friction=json_number(d.get("friction", DEFAULT_FRICTION), f"{path}.friction",
                                              non_negative=True))


def _contact_model(value) -> str:
    """The scene's ``contact_model``: "rigid" (default) or "paper"."""
    if value not in CONTACT_MODELS:
        raise SceneError("contact_model", f"must be one of {', '.join(CONTACT_MODELS)}, got {value!r}")
    return value


def _mesh(value, path: str, base_dir: str):
    """(vertices (V,3) m, faces (F,3) int64) from ``body.mesh``: a file path (relative to
    ``base_dir``), {"vertices", "faces"} or {"primitive": "icosphere" | "box", ...}.

    trimesh is imported here, not at the top: it is slow to import and only file meshes and
    boxes need it.
    """
    if isinstance(value, str):
        full = value if os.path.isabs(value) else os.path.join(base_dir, value)
        if not os.path.isfile(full):
            raise SceneError(path, f"mesh file not found: {full}")
        import trimesh
        try:
            m = trimesh.load(full, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types for unreadable files
            raise SceneError(path, f"cannot read mesh file {full}: {exc}") from None
        if not hasattr(m, "faces") or len(m.faces) == 0:
            raise SceneError(path, f"no triangles in {full}")
        # Merge duplicated vertices (OBJ/STL seams) so the surface is closed by index.
        m.merge_vertices()
        return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    d = json_object(value, path)
    if "vertices" in d or "faces" in d:
        check_keys(d, path, {"vertices", "faces"})
        try:
            return np.asarray(d.get("vertices"), float), np.asarray(d.get("faces"), np.int64)
        except (TypeError, ValueError):
            raise SceneError(path, "vertices must be [[x,y,z],...] and faces [[i,j,k],...]") from None
    check_keys(d, path, {"primitive", "radius", "subdivisions", "extents"})
    kind = d.get("primitive")
    if kind == "icosphere":
        r = json_number(d.get("radius", 0.5), f"{path}.radius", positive=True)
        sub = d.get("subdivisions", 3)
        if isinstance(sub, bool) or not isinstance(sub, int) or not 0 <= sub <= MAX_SUBDIVISIONS:
            raise SceneError(f"{path}.subdivisions", f"must be an integer 0..{MAX_SUBDIVISIONS}, got {sub!r}")
        return icosphere(r, sub)
    if kind == "box":
        import trimesh
        ext = json_vector(d.get("extents", [1, 1, 1]), f"{path}.extents")
        if (ext <= 0).any():
            raise SceneError(f"{path}.extents", "must be positive")
        m = trimesh.creation.box(extents=ext)
        return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    raise SceneError(f"{path}.primitive", f"must be 'icosphere' or 'box', got {kind!r}")


#: what to do about the mesh problems a closed proxy (``body.proxy``) gets round, after the validator's message
PROXY_HINT = ('; or give "body": {"mesh": ..., "proxy": CLOSED_MESH}, a closed surface around '
              "it that is the physics body (the mesh follows it)")


def _body(d: dict, base_dir: str) -> tuple[ElasticBody, FollowerBody | None]:
    """The scene's ``body`` (mesh, optional closed proxy, and mass or density), and the mesh's
    vertices following the proxy (None without ``body.proxy``)."""
    body_d = json_object(d.get("body"), "body")
    check_keys(body_d, "body", {"mesh", "proxy", "mass", "density"})
    if ("mass" in body_d) == ("density" in body_d):
        raise SceneError("body.mass", "give exactly one of body.mass (kg) or body.density (kg/m^3)")
    mass = json_number(body_d["mass"], "body.mass", positive=True) if "mass" in body_d else None
    density = json_number(body_d["density"], "body.density", positive=True) if "density" in body_d else None
    if "mesh" not in body_d:
        raise SceneError("body.mesh", "is required (a file path or {\"primitive\": ...})")
    verts, faces = _mesh(body_d["mesh"], "body.mesh", base_dir)
    if "proxy" not in body_d:
        try:
            return ElasticBody(verts, faces, mass=mass, density=density), None
        except MeshError as exc:
            hint = PROXY_HINT if exc.problem in PROXY_PROBLEMS else ""
            raise SceneError("body.mesh", f"{exc}{hint}") from None
    try:
        verts, _ = check_arrays(verts, faces)
    except (MeshError, ParameterError) as exc:
        raise SceneError("body.mesh", str(exc)) from None
    proxy_v, proxy_f = _mesh(body_d["proxy"], "body.proxy", base_dir)
    try:
        body = ElasticBody(proxy_v, proxy_f, mass=mass, density=density)
    except MeshError as exc:
        raise SceneError("body.proxy", f"{exc} (the proxy must be a closed solid)") from None
    from .physics_proxy import check_fit  # here: the BEM and scipy it imports are slow to load
    try:
        check_fit(body.vertices, body.faces, verts)
    except MeshError as exc:
        raise SceneError("body.proxy", str(exc)) from None
    return body, FollowerBody(body, verts)


def _colliders(d: dict, base_dir: str = ".") -> list:
    """The scene's ``colliders``: planes {"type": "plane", "point", "normal"} and static
    meshes {"type": "mesh", "mesh": PATH} (a file trimesh reads: OBJ, PLY, STL, glTF; world
    coordinates, m; relative to ``base_dir``) or {"type": "mesh", "vertices", "faces"}.
    Default: the floor z = 0."""
    raw = d.get("colliders", [{"type": "plane"}])
    if not isinstance(raw, list) or not raw:
        raise SceneError("colliders", "must be a non-empty list")
    colliders = []
    for i, c in enumerate(raw):
        path = f"colliders[{i}]"
        c = json_object(c, path)
        kind = c.get("type", "plane")
        if kind == "mesh":
            colliders.append(_mesh_collider(c, path, base_dir))
            continue
        check_keys(c, path, {"type", "point", "normal"})
        if kind != "plane":
            raise SceneError(f"{path}.type", f"must be 'plane' or 'mesh', got {kind!r}")
        normal = json_vector(c.get("normal", [0, 0, 1]), f"{path}.normal")
        if np.linalg.norm(normal) < ZERO_LENGTH:
            raise SceneError(f"{path}.normal", "must not be the zero vector")
        colliders.append(PlaneCollider(json_vector(c.get("point", [0, 0, 0]), f"{path}.point"), normal))
    return colliders


def _mesh_collider(c: dict, path: str, base_dir: str) -> MeshCollider:
    """A ``MeshCollider`` from {"type": "mesh", "mesh": PATH} or {"type": "mesh",
    "vertices": [[x, y, z], ...] m, "faces": [[i, j, k], ...]}; SceneError names the field."""
    if "mesh" in c:
        check_keys(c, path, {"type", "mesh"})
        if not isinstance(c["mesh"], str) or not c["mesh"]:
            raise SceneError(f"{path}.mesh", "must be the path of a mesh file (OBJ, PLY, STL, glTF)")
        field = f"{path}.mesh"
        vertices, faces = _mesh(c["mesh"], field, base_dir)
    else:
        check_keys(c, path, {"type", "vertices", "faces"})
        for key in ("vertices", "faces"):
            if not isinstance(c.get(key), list):
                raise SceneError(f"{path}.{key}", "is required: a list of [x, y, z] vertices (m) "
                                                  "and of [i, j, k] faces, or give \"mesh\": PATH")
        field, vertices, faces = path, c["vertices"], c["faces"]
        if any(isinstance(x, bool) for row in faces if isinstance(row, list) for x in row):
            raise SceneError(f"{path}.faces", "must be integer vertex indices")
    try:
        return MeshCollider(vertices, faces)
    except ParameterError as exc:
        where = exc.field.replace("collider", path, 1) if field == path else field
        raise SceneError(where, str(exc).split(": ", 1)[-1]) from None
    except MeshError as exc:
        raise SceneError(field, str(exc)) from None


def parse_scene(data, base_dir: str = ".") -> Scene:
    """Build a ``Scene`` from the decoded SCENE.json ``data``; mesh paths relative to base_dir."""
    d = json_object(data, "scene")
    check_keys(d, "", {"version", "body", "colliders", "gravity", "initial", "contact",
                        "contact_model", "segments", "air_drag", "time", "tolerance"})
    if d.get("version") != SCENE_VERSION:
        raise SceneError("version", f"must be {SCENE_VERSION}, got {d.get('version')!r}")
    body, follower = _body(d, base_dir)
    colliders = _colliders(d, base_dir)
    init = json_object(d.get("initial", {}), "initial")
    check_keys(init, "initial", {"position", "velocity", "orientation", "angular_velocity"})
    q = json_vector(init.get("orientation", [1, 0, 0, 0]), "initial.orientation", 4)
    if np.linalg.norm(q) < ZERO_LENGTH:
        raise SceneError("initial.orientation", "quaternion must not be zero")

    segments_d = d.get("segments", [])
    if not isinstance(segments_d, list):
        raise SceneError("segments", "must be a list of {\"kappa\", \"damping\", \"friction\"}")
    time_d = json_object(d.get("time", {}), "time")
    check_keys(time_d, "time", {"duration", "fps"})
    return Scene(
        body=body, colliders=colliders,
        gravity=json_vector(d.get("gravity", [0, 0, -9.81]), "gravity"),
        position=json_vector(init.get("position", [0, 0, 1.5]), "initial.position"),
        velocity=json_vector(init.get("velocity", [0, 0, 0]), "initial.velocity"),
        orientation=q / np.linalg.norm(q),
        angular_velocity=json_vector(init.get("angular_velocity", [0, 0, 0]), "initial.angular_velocity"),
        contact=_params(d.get("contact", {"kappa": 2.5e5}), "contact"),
        segments=[_params(s, f"segments[{j}]") for j, s in enumerate(segments_d)],
        air_drag=json_number(d.get("air_drag", 0.0), "air_drag", non_negative=True),
        duration=json_number(time_d.get("duration", DEFAULT_DURATION), "time.duration", positive=True),
        fps=json_number(time_d.get("fps", DEFAULT_FPS), "time.fps", positive=True),
        rtol=json_number(d.get("tolerance", DEFAULT_RTOL), "tolerance", positive=True),
        contact_model=_contact_model(d.get("contact_model", DEFAULT_CONTACT_MODEL)),
        follower=follower,
    )


def read_json(path: str, what: str):
    """The decoded JSON file at ``path``; SceneError(``what``, ...) if it is missing or not JSON."""
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise SceneError(what, f"file not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise SceneError(what, f"not valid JSON: {exc}") from None


def load_scene(path: str) -> Scene:
    """Read and parse SCENE.json at ``path``."""
    data = read_json(path, "scene")
    scene = parse_scene(data, os.path.dirname(os.path.abspath(path)))
    check_scene(scene)
    return scene


def _list(a) -> list:
    """Any array as a flat list of Python floats (for JSON)."""
    return [float(v) for v in np.asarray(a, dtype=float).reshape(-1)]


def trajectory_to_json(scene: Scene, traj) -> dict:
    """OUT.json (version 1) for a simulated scene: body, contacts, segments and every frame
    (positions m, orientations as (w, x, y, z) quaternions, centre-of-mass velocity m/s,
    world angular velocity rad/s, times s)."""
    times = scene.frame_times()
    pos, ori, contact = traj.sample(times)
    vel, omega = traj.sample_velocities(times)
    b = scene.body
    body = {"mass": b.mass, "volume": b.volume, "center_of_mass": _list(b.center_of_mass),
            "inertia": [_list(r) for r in b.inertia]}
    if scene.follower is not None:    # the physics body is body.proxy; the mesh follows it
        body["proxy_vertices"] = len(b.vertices)
        body["mesh_vertices"] = len(scene.follower.vertices)
    return {
        "version": SCENE_VERSION,
        "body": body,
        "contacts": [{"index": c.index, "start_time": c.start_time, "end_time": c.end_time,
                      "start_position": _list(c.start_position), "end_position": _list(c.end_position),
                      "peak_volume": c.peak_volume, "collider": c.collider}
                     for c in traj.contacts],
        "contact_model": scene.contact_model,
        "segments": [{"kappa": c.kappa, "damping": c.damping, "friction": c.friction} for c in traj.contacts],
        "frames": [{"frame": i, "time": float(t), "position": _list(pos[i]),
                    "orientation": _list(ori[i]), "velocity": _list(vel[i]),
                    "angular_velocity": _list(omega[i]), "in_contact": bool(contact[i])}
                   for i, t in enumerate(times)],
    }


def write_json(data: dict, path: str):
    """Write JSON atomically (a temp file renamed over the target: never a half-written file)."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1)
        fh.write("\n")
    os.replace(tmp, path)


__all__ = ["SCENE_VERSION", "Scene", "check_keys", "json_number", "json_object", "json_vector",
           "load_scene", "parse_scene", "read_json", "trajectory_to_json", "write_json"]
