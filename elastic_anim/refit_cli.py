"""``python -m elastic_anim refit SCENE.json --targets TARGETS.json -o OUT.json``.

TARGETS.json::

    {"markers": [{"contact": 3, "kind": "end", "position": [x, y, z]}, ...],
     "pinned": [{"contact": 1, "kind": "start"}], "redistribute": true,
     "mode": "joint" | "sequential" | "auto", "fit_launch_velocity": false,
     "max_deflection_deg": 0}

OUT.json is the simulate output with the fitted ``segments``, plus ``targets`` (every marker
after redistribution), ``residuals`` and ``fit`` (mode, iterations, seconds, messages).
"""

from __future__ import annotations

import json
import time

import numpy as np

from .dynamics import BounceModel
from .errors import SceneError
from .refit import MODES, RefitOptions, refit, targets_from_moves
from .scene import _check_keys, _number, _obj, _vector, load_scene, trajectory_to_json, write_json
from .dynamics import initial_state, run


def parse_targets(data) -> tuple[dict, list, bool, RefitOptions]:
    """(moved {(kind, j): (3,)}, pinned [(kind, j)], redistribute, options) from TARGETS.json."""
    d = _obj(data, "targets")
    _check_keys(d, "", {"markers", "pinned", "redistribute", "mode", "fit_launch_velocity",
                        "max_deflection_deg"})
    moved = {}
    markers = d.get("markers", [])
    if not isinstance(markers, list) or not markers:
        raise SceneError("markers", "must be a non-empty list of {contact, kind, position}")
    for i, m in enumerate(markers):
        path = f"markers[{i}]"
        m = _obj(m, path)
        _check_keys(m, path, {"contact", "kind", "position"})
        key = _key(m, path)
        moved[key] = _vector(m.get("position"), f"{path}.position")
    pinned = [_key(_obj(p, f"pinned[{i}]"), f"pinned[{i}]") for i, p in enumerate(d.get("pinned", []))]
    mode = d.get("mode", "auto")
    if mode not in MODES:
        raise SceneError("mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    flv = d.get("fit_launch_velocity", False)
    red = d.get("redistribute", True)
    for name, val in (("fit_launch_velocity", flv), ("redistribute", red)):
        if not isinstance(val, bool):
            raise SceneError(name, f"must be true or false, got {val!r}")
    dev = _number(d.get("max_deflection_deg", 0.0), "max_deflection_deg", non_negative=True)
    if dev > 45:
        raise SceneError("max_deflection_deg", f"must be at most 45, got {dev}")
    return moved, pinned, red, RefitOptions(mode=mode, fit_launch_velocity=flv, max_deflection_deg=dev)


def _key(m: dict, path: str) -> tuple:
    kind = m.get("kind")
    if kind not in ("start", "end", "launch"):
        raise SceneError(f"{path}.kind", f"must be 'start', 'end' or 'launch', got {kind!r}")
    j = m.get("contact", -1 if kind == "launch" else None)
    if isinstance(j, bool) or not isinstance(j, int) or (j < 0 and kind != "launch"):
        raise SceneError(f"{path}.contact", f"must be a contact index 0, 1, ..., got {j!r}")
    return (kind, -1 if kind == "launch" else j)


def cmd_refit(args) -> int:
    t0 = time.perf_counter()
    scene = load_scene(args.scene)
    try:
        with open(args.targets, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise SceneError("targets", f"file not found: {args.targets}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SceneError("targets", f"not valid JSON: {exc}") from None
    moved, pinned, red, options = parse_targets(data)
    if ("launch", -1) in moved:
        # A moved launch point moves the initial position itself.
        scene.position = moved.pop(("launch", -1)) + 0.0
    model = BounceModel(scene.body, scene.colliders, scene.gravity, scene.air_drag, scene.rtol)
    start = initial_state(scene.position, scene.velocity, scene.orientation, scene.angular_velocity)
    original = run(model, start, scene.contact, scene.segments, scene.duration)
    targets = targets_from_moves(original, moved, pinned, red, options.fit_launch_velocity)
    result = refit(model, start, scene.contact, scene.segments, scene.duration, original, targets, options)
    out = trajectory_to_json(scene, result.trajectory)
    out["segments"] = [{"kappa": p.kappa, "damping": p.damping, "tilt_deg": list(np.degrees(p.tilt))}
                       for p in result.segments]
    out["launch_velocity"] = [float(v) for v in result.launch_velocity]
    out["targets"] = [{"contact": j, "kind": k, "position": [float(v) for v in pos]}
                      for (k, j), pos in sorted(result.targets.items(), key=lambda kv: (kv[0][1], kv[0][0] == "end"))]
    out["residuals"] = result.residuals
    out["fit"] = {"mode": result.mode, "iterations": result.iterations, "seconds": result.seconds,
                  "bounce_length": result.bounce_length, "messages": result.messages}
    write_json(out, args.output)
    if not args.quiet:
        worst = max((r["error"] or 0.0) for r in result.residuals) if result.residuals else 0.0
        print(f"elastic_anim: refit {len(result.segments)} bounces ({result.mode}) in "
              f"{time.perf_counter() - t0:.2f} s, worst marker error {worst:.3g} m, "
              f"{len(result.messages)} unreachable -> {args.output}")
    return 0


def register(sub):
    r = sub.add_parser("refit", help="refit per-bounce constants so markers reach targets")
    r.add_argument("scene", help="SCENE.json (version 1)")
    r.add_argument("--targets", required=True, help="TARGETS.json")
    r.add_argument("-o", "--output", required=True, help="OUT.json to write")
    r.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    r.set_defaults(func=cmd_refit)
