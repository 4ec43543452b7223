"""The directing half of ``make demo`` (called by ``tools/demo.py`` after the bake).

Drags the last collision marker of the baked ball 30 % farther along x, exactly as a script
would (``marker.location``, ``view_layer.update()``, ``bpy.ops.elastic_anim.refit()``), with
the launch velocity and the floor tilt allowed, and plots the before/after figure
``out/demo_refit.png`` from the Blender data the refit left behind: the ghost and the new path
curves, the marker Empties (circles) and the relocated targets (triangles).
"""

from __future__ import annotations

import importlib
import os

EXT_MODULE = "bl_ext.user_default.elastic_anim"


def _curve_points(bpy, name):
    import numpy as np
    obj = bpy.data.objects[name]
    pts = obj.data.splines[0].points
    co = np.empty(len(pts) * 4, dtype=np.float32)
    pts.foreach_get("co", co)
    return co.reshape(-1, 4)[:, :3].astype(np.float64)


def run(bpy, ball, out: str, log) -> dict:
    """Drag, refit, rebake; write ``demo_refit.png``. Returns numbers for the log."""
    import numpy as np
    markers = importlib.import_module(EXT_MODULE + ".operators.markers.objects")
    refit_mod = importlib.import_module(EXT_MODULE + ".operators.refit.run")

    s = ball.elastic_anim
    s.auto_refit = False             # the script path: refit explicitly
    s.fit_launch_velocity = True
    s.use_deflection = True
    found = markers.find_markers(ball)
    last = max((k for k in found if k[0] != "launch"), key=lambda k: (k[1], k[0] == "end"))
    launch_x = found[("launch", -1)].location.x
    before = {k: np.array(o.location, dtype=np.float64) for k, o in found.items()}
    empty = found[last]
    empty.location.x = launch_x + 1.3 * (empty.location.x - launch_x)
    dragged = np.array(empty.location, dtype=np.float64)
    bpy.context.view_layer.update()
    log(f"dragged {empty.name} from x = {before[last][0]:.3f} to {dragged[0]:.3f} m; refitting")
    assert bpy.ops.elastic_anim.refit(object_name=ball.name) == {'FINISHED'}
    res = refit_mod.last_result(ball.name)
    after = {k: np.array(o.location, dtype=np.float64)
             for k, o in markers.find_markers(ball).items()}
    errors = [r["error"] for r in res.residuals if r["error"] is not None]
    worst = max(errors, default=0.0)
    log(f"refit {len(res.segments)} bounces ({res.mode}) in {res.seconds:.2f} s; farthest "
        f"marker {worst * 1000:.2f} mm from its target ({100 * worst / res.bounce_length:.2f}% "
        f"of a bounce), {len(res.messages)} reported")

    ghost = _curve_points(bpy, markers.curve_name(ball, "ghost"))
    path = _curve_points(bpy, markers.curve_name(ball, "path"))
    relocated = {k: v for k, v in res.targets.items() if k != last}
    png = os.path.join(out, "demo_refit.png")
    plot(png, ghost, path, before, after, relocated, last, dragged,
         f"Last marker dragged 30 % farther: {len(res.segments)} bounces refit "
         f"({res.mode}, launch velocity + floor tilt \u2264 {s.max_deflection_deg:g}\u00b0), "
         f"worst marker {worst * 1000:.1f} mm off")
    return {"png": png, "seconds": res.seconds, "worst": worst, "bounce": res.bounce_length}


def plot(path, ghost, new, before, after, relocated, last, dragged, title) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(10.0, 4.0), dpi=110)
    ax.axhline(0.0, color="0.35", lw=1.2)
    ax.plot(ghost[:, 0], ghost[:, 2], "--", color="0.45", lw=1.2, label="before (ghost path)")
    ax.plot(new[:, 0], new[:, 2], "-", color="tab:blue", lw=1.5, label="after the refit")
    b = np.array([v for k, v in sorted(before.items())])
    ax.plot(b[:, 0], b[:, 2], "o", mfc="none", mec="0.45", ms=6, label="markers before")
    a = np.array([v for k, v in sorted(after.items())])
    ax.plot(a[:, 0], a[:, 2], "o", mfc="white", mec="tab:blue", ms=6, mew=1.4,
            label="simulated markers after")
    if relocated:
        r = np.array(list(relocated.values()))
        ax.plot(r[:, 0], r[:, 2], "^", mfc="none", mec="tab:orange", ms=9, mew=1.3,
                label="relocated targets")
    ax.plot([dragged[0]], [dragged[2]], "^", color="tab:red", ms=10, label="dragged marker")
    ax.annotate("", xy=(dragged[0], dragged[2] + 0.35), xytext=(before[last][0], before[last][2] + 0.35),
                arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.2))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(title, fontsize=9.5)
    top = max(float(ghost[:, 2].max()), float(new[:, 2].max()))
    ax.set_ylim(-0.3, 1.3 * top)
    ax.grid(alpha=0.25)
    ax.legend(loc="upper right", fontsize=7.5, frameon=False, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
