"""``python -m elastic_anim refit SCENE.json --targets TARGETS.json -o OUT.json``.

TARGETS.json::

    {"markers": [{"contact": 3, "kind": "end", "position": [x, y, z]}, ...],
     "pinned": [{"contact": 1, "kind": "start"}], "redistribute": true,
     "mode": "joint" | "sequential" | "auto", "fit_launch_velocity": false,
     "max_deflection_deg": 0, "fit_friction": false}

OUT.json is the simulate output with the fitted ``segments``, plus ``targets`` (every marker
after redistribution), ``residuals``, ``fit`` (mode, iterations, seconds, messages) and
``scene``: the input SCENE.json with the fitted segments and launch, which ``simulate`` runs
again to the same motion (mesh paths made absolute, so it can be saved anywhere).
"""

from __future__ import annotations

import copy
import os
import time

import numpy as np

from .dynamics import BounceModel, initial_state, run
from .errors import SceneError
from .refit import MAX_DEFLECTION_DEG, MODES, RefitOptions, marker_order, refit, targets_from_moves
from .scene import (
    check_keys,
    json_number,
    json_object,
    json_vector,
    load_scene,
    read_json,
    trajectory_to_json,
    write_json,
)


def parse_targets(data) -> tuple[dict, list, bool, RefitOptions]:
    """(moved {(kind, j): (3,)}, pinned [(kind, j)], redistribute, options) from TARGETS.json."""
    d = json_object(data, "targets")
    check_keys(d, "", {"markers", "pinned", "redistribute", "mode", "fit_launch_velocity",
                        "max_deflection_deg", "fit_friction"})
    moved = {}
    markers = d.get("markers", [])
    if not isinstance(markers, list) or not markers:
        raise SceneError("markers", "must be a non-empty list of {contact, kind, position}")
    for i, m in enumerate(markers):
        path = f"markers[{i}]"
        m = json_object(m, path)
        check_keys(m, path, {"contact", "kind", "position"})
        key = _key(m, path)
        moved[key] = json_vector(m.get("position"), f"{path}.position")
    if not isinstance(d.get("pinned", []), list):
        raise SceneError("pinned", "must be a list of {contact, kind}")
    pinned = [_key(json_object(p, f"pinned[{i}]"), f"pinned[{i}]") for i, p in enumerate(d.get("pinned", []))]
    mode = d.get("mode", "auto")
    if mode not in MODES:
        raise SceneError("mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    flv = d.get("fit_launch_velocity", False)
    red = d.get("redistribute", True)
    ffr = d.get("fit_friction", False)
    for name, val in (("fit_launch_velocity", flv), ("redistribute", red), ("fit_friction", ffr)):
        if not isinstance(val, bool):
            raise SceneError(name, f"must be true or false, got {val!r}")
    dev = json_number(d.get("max_deflection_deg", 0.0), "max_deflection_deg", non_negative=True)
    if dev > MAX_DEFLECTION_DEG:
        raise SceneError("max_deflection_deg", f"must be at most {MAX_DEFLECTION_DEG:g}, got {dev}")
    return moved, pinned, red, RefitOptions(mode=mode, fit_launch_velocity=flv, max_deflection_deg=dev,
                                            fit_friction=ffr)


def _key(m: dict, path: str) -> tuple:
    """The marker key (kind, j) of a TARGETS.json marker or pin at ``path`` (launch: j = -1)."""
    kind = m.get("kind")
    if kind not in ("start", "end", "launch"):
        raise SceneError(f"{path}.kind", f"must be 'start', 'end' or 'launch', got {kind!r}")
    j = m.get("contact", -1 if kind == "launch" else None)
    if isinstance(j, bool) or not isinstance(j, int) or (j < 0 and kind != "launch"):
        raise SceneError(f"{path}.contact", f"must be a contact index 0, 1, ..., got {j!r}")
    return (kind, -1 if kind == "launch" else j)


def cmd_refit(args) -> int:
    """``refit``: SCENE.json + TARGETS.json -> OUT.json (module docstring); exit code 0."""
    t0 = time.perf_counter()
    scene = load_scene(args.scene)
    data = read_json(args.scene, "scene")
    moved, pinned, red, options = parse_targets(read_json(args.targets, "targets"))
    if ("launch", -1) in moved:
        # A moved launch point moves the initial position itself.
        scene.position = moved.pop(("launch", -1)) + 0.0
    model = BounceModel(scene.body, scene.colliders, scene.gravity, scene.air_drag, scene.rtol,
                        contact_model=scene.contact_model)
    start = initial_state(scene.position, scene.velocity, scene.orientation, scene.angular_velocity)
    original = run(model, start, scene.contact, scene.segments, scene.duration)
    targets = targets_from_moves(original, moved, pinned, red, options.fit_launch_velocity)
    result = refit(model, start, scene.contact, scene.segments, scene.duration, original, targets, options)
    out = refit_to_json(scene, result)
    out["scene"] = rerun_scene(data, os.path.dirname(os.path.abspath(args.scene)), scene, result)
    write_json(out, args.output)
    if not args.quiet:
        worst = max((r["error"] or 0.0) for r in result.residuals) if result.residuals else 0.0
        print(f"elastic_anim: refit {len(result.segments)} bounces ({result.mode}) in "
              f"{time.perf_counter() - t0:.2f} s, worst marker error {worst:.3g} m, "
              f"{len(result.messages)} unreachable -> {args.output}")
    return 0


def refit_to_json(scene, result) -> dict:
    """OUT.json of a refit: ``trajectory_to_json`` of the refit motion plus the fitted
    ``segments`` (tilt in degrees), ``launch_velocity`` m/s, ``targets``, ``residuals`` and
    ``fit``."""
    out = trajectory_to_json(scene, result.trajectory)
    out["segments"] = [segment_json(p) for p in result.segments]
    out["launch_velocity"] = [float(v) for v in result.launch_velocity]
    out["targets"] = [{"contact": j, "kind": k, "position": [float(v) for v in pos]}
                      for (k, j), pos in sorted(result.targets.items(), key=lambda kv: marker_order(kv[0]))]
    out["residuals"] = result.residuals
    out["fit"] = {"mode": result.mode, "iterations": result.iterations, "seconds": result.seconds,
                  "bounce_length": result.bounce_length, "messages": result.messages}
    return out


def segment_json(p) -> dict:
    """One fitted ``ContactParams`` as a SCENE.json segment (tilt in degrees)."""
    return {"kappa": p.kappa, "damping": p.damping, "friction": p.friction,
            "tilt_deg": [float(a) for a in np.degrees(p.tilt)]}


def rerun_scene(data: dict, base_dir: str, scene, result) -> dict:
    """SCENE.json (a new dict) that simulates the refit motion: ``data`` (the decoded input
    scene) with the fitted ``segments`` (tilt in degrees), the launch point and velocity the
    refit used, and every relative mesh path made absolute against ``base_dir``."""
    out = copy.deepcopy(data)
    out["segments"] = [segment_json(p) for p in result.segments]
    initial = out.setdefault("initial", {})
    initial["position"] = [float(v) for v in scene.position]
    initial["velocity"] = [float(v) for v in result.launch_velocity]
    holders = [out.get("body", {})] + [c for c in out.get("colliders", []) if isinstance(c, dict)]
    for holder in holders:
        if isinstance(holder.get("mesh"), str):
            holder["mesh"] = os.path.join(base_dir, holder["mesh"])
    return out


def register(sub):
    """Add the ``refit`` subcommand to ``sub`` (the CLI's argparse subparsers)."""
    r = sub.add_parser("refit", help="refit per-bounce constants so markers reach targets")
    r.add_argument("scene", help="SCENE.json (version 1)")
    r.add_argument("--targets", required=True, help="TARGETS.json")
    r.add_argument("-o", "--output", required=True, help="OUT.json to write")
    r.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    r.set_defaults(func=cmd_refit)
