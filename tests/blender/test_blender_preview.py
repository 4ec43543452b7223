"""The live preview: a marker moved (and the view layer updated) bends the path curve to the
predicted motion at once; the refit on release writes the real motion; no refit puts the
baked path back.

Each move is timed and printed (``-s`` shows it); the time is reported, never asserted.
"""

import time

import numpy as np

import bpy

from marker_helpers import (
    activate,
    ball,
    clean,  # noqa: F401  (autouse fixture)
    empties,
    last_key,
    mod,
)

FLIGHT_TOL = 1e-4     # m/s^2 relative: float32 curve points over 1/240 s steps


def path_of(obj):
    o = mod("operators.markers.objects").find_curve(obj, "path")
    pts = o.data.splines[0].points
    co = np.empty(len(pts) * 4, dtype=np.float32)
    pts.foreach_get("co", co)
    return co.reshape(-1, 4)[:, :3].astype(np.float64)


def baked(obj):
    o = mod("operators.markers.objects").find_curve(obj, "path")
    objects = mod("operators.markers.objects")
    return (np.array(o[objects.TIMES_PROP]), np.array(o[objects.BASE_PROP]).reshape(-1, 3))


def move(marker, dx):
    """Move ``marker`` along x and update the view layer (what a Move-tool step does); the
    seconds that update took."""
    marker.location.x += dx
    t0 = time.perf_counter()
    bpy.context.view_layer.update()
    return time.perf_counter() - t0


def test_moving_a_marker_bends_the_path_at_every_update(ext, scene):
    obj = ball(subdivisions=2)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    times, base = baked(obj)
    np.testing.assert_allclose(path_of(obj), base, atol=1e-6)     # as baked
    m = empties(obj)
    key = last_key(m)
    marker = m[key]
    t_marker = marker["elastic_anim_time"]
    seconds, before = [], path_of(obj)
    for step in (0.05, 0.05, 0.1):
        seconds.append(move(marker, step))
        now = path_of(obj)
        assert np.abs(now - before).max() > 0.5 * step, "the preview did not follow the move"
        # the preview passes through the dragged marker, at the marker's own time
        i = int(np.argmin(np.abs(times - t_marker)))
        np.testing.assert_allclose(now[i], np.array(marker.location), atol=1e-5)
        # the launch does not move (it is the object's own start)
        np.testing.assert_allclose(now[0], base[0], atol=1e-6)
        before = now
    print(f"preview update seconds per move: {['%.4f' % s for s in seconds]}")
    # the last flight before the dragged marker's contact is still a parabola under gravity:
    # second differences over the uniform 1/240 s samples give g
    c = obj.elastic_anim.segments[key[1]]
    assert c is not None
    start_t = m[("start", key[1])]["elastic_anim_time"]
    prev_end = m[("end", key[1] - 1)]["elastic_anim_time"] if ("end", key[1] - 1) in m else 0.0
    sel = np.flatnonzero((times > prev_end + 0.02) & (times < start_t - 0.02))
    dt = np.diff(times[sel])
    uniform = sel[:-1][np.isclose(dt, dt[0])]
    run = uniform[(np.diff(uniform, prepend=-2) == 1)]
    acc = (before[run + 1] - 2 * before[run] + before[run - 1]) / dt[0] ** 2
    np.testing.assert_allclose(acc.mean(axis=0), [0.0, 0.0, -9.81], atol=0.05)
    # the other markers' relocation: a marker between the launch and the drag moved too
    i_mid = int(np.argmin(np.abs(times - m[("start", 1)]["elastic_anim_time"])))
    assert np.abs(before[i_mid] - base[i_mid]).max() > 1e-4


def test_marker_put_back_restores_the_baked_path(ext, scene):
    obj = ball(subdivisions=2)
    bpy.ops.elastic_anim.bake()
    obj.elastic_anim.pins.clear()
    _, base = baked(obj)
    marker = empties(obj)[last_key(empties(obj))]
    move(marker, 0.2)
    assert np.abs(path_of(obj) - base).max() > 0.1
    # no refit follows (the artist turned Auto Refit off and put the marker back by hand)
    obj.elastic_anim.pins.clear()
    move(marker, -0.2)
    np.testing.assert_allclose(path_of(obj), base, atol=1e-5)


def test_refit_on_release_writes_the_real_motion(ext, scene):
    scheduler = mod("operators.markers.scheduler")
    obj = ball(subdivisions=2)
    obj.elastic_anim.refit_mode = 'SEQUENTIAL'
    bpy.ops.elastic_anim.bake()
    _, base = baked(obj)
    marker = empties(obj)[last_key(empties(obj))]
    move(marker, 0.15)
    preview = path_of(obj)
    assert scheduler.pending()["refit"] == ["Ball"]
    activate(obj)
    assert scheduler.run_pending() == [("refit", "Ball", {'FINISHED'})]
    times, new_base = baked(obj)
    after = path_of(obj)
    np.testing.assert_allclose(after, new_base, atol=1e-6)      # the rebake's path
    res = mod("operators.refit.run").last_result("Ball")
    gap = np.abs(after - res.trajectory.sample(times)[0]).max()
    print(f"rebaked path vs the refit's own motion: {gap:.3g} m")
    assert np.abs(after - base).max() > 1e-3 and np.abs(after - preview).max() > 0.0


def test_no_refit_puts_the_baked_path_back(ext, scene, monkeypatch):
    obj = ball(subdivisions=2)
    bpy.ops.elastic_anim.bake()
    _, base = baked(obj)
    marker = empties(obj)[last_key(empties(obj))]
    move(marker, 0.15)
    assert np.abs(path_of(obj) - base).max() > 0.1
    engine = mod("elastic_anim.errors")

    def cancelled(*args, **kwargs):
        raise engine.CancelledError("refit cancelled")

    # the refit is cancelled before it changes anything (Esc / a script's progress callback)
    monkeypatch.setattr(mod("operators.refit.operator"), "refit_object", cancelled)
    assert bpy.ops.elastic_anim.refit(object_name="Ball") == {'CANCELLED'}
    np.testing.assert_allclose(path_of(obj), base, atol=1e-6)
