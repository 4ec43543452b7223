"""The squash strip of ``make demo``: rendered frames around two contacts of two bodies.

Run after ``tools/demo.py`` (the Makefile's ``demo`` target does), with the venv's Python::

    .venv/bin/python tools/demo_strip.py [--out out] [--blend out/demo.blend] [--zip ZIP]

1. installs the built extension zip into a throwaway user folder (as ``tools/demo.py``) and
   opens ``out/demo.blend`` (the demo ball as ``tools/demo.py`` baked it, before its refit),
2. adds Blender's Suzanne thrown the same way and bakes it: an open mesh, so the extension
   bakes it through its physics proxy (``physics_proxy`` 'AUTO'),
3. picks the frames of each body from its bake: the shape keys ``EA <frame>`` are the
   squashed frames, a run of consecutive ones is a contact; per contact the frame just
   before touching, the deepest squash, one between and the frame just after (``pick_frames``),
4. renders them with Cycles on the CPU at a few samples (a low side camera, the floor a thin
   band, a sun for the contact shadow), saves ``out/squash_strip.blend`` and composes
   ``out/squash_strip.png`` (matplotlib: one row per body, each tile labelled with its frame).

The frame picking is plain Python (no bpy) so ``tests/test_demo_strip.py`` checks it alone.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time
from dataclasses import dataclass

#: ``EA 0023``: the extension's squash keys (operators/squash/keys.py names them so).
SQUASH_KEY = re.compile(r"^EA (-?\d{4,})$")
#: Contacts shown per body: two, so the strip shows that the squash repeats and shrinks.
CONTACTS = 2
#: Tile size in pixels; 8 tiles of 240 px make a 1920 px wide strip that stays < 400 KB.
TILE_PX = 240
#: Cycles samples: with the denoiser 16 is clean on these diffuse scenes (~2.3 s a tile here,
#: most of it the denoiser); without it (a Blender built without OpenImageDenoise) 48 samples
#: take about as long, grainy but readable.
SAMPLES_DENOISED = 16
SAMPLES_RAW = 48
#: The silhouettes without the squash only need their alpha: a few samples do.
SAMPLES_SILHOUETTE = 4
#: Side camera: lens (mm; long, so the view is nearly a side elevation) and eye height (m):
#: level and just above the floor, so the floor behind the body is a line at its foot.
CAM_LENS = 135.0
CAM_HEIGHT = 0.1
#: The square view: its side is the bodies' span times VIEW_MARGIN; VIEW_BELOW of it lies
#: under the floor (the near floor, a band at the bottom of each tile).
VIEW_MARGIN = 1.08
VIEW_BELOW = 0.1
#: Suzanne is thrown like the ball, 6 m beside it (out of the ball's tiles, hidden anyway).
SUZANNE_OFFSET_Y = 6.0
COLORS = {"Ball": (0.8, 0.12, 0.06, 1.0), "Suzanne": (0.85, 0.5, 0.08, 1.0)}
#: The floor's two checker greys and the sky (RGBA, linear): the floor lighter and warmer
#: than the sky, so the line where they meet reads.
FLOOR = ((0.6, 0.58, 0.52, 1.0), (0.45, 0.44, 0.4, 1.0))
SKY = (0.35, 0.5, 0.75, 1.0)


class StripError(ValueError):
    """The bake gives nothing to show (no contact inside the frame range)."""


@dataclass(frozen=True)
class Pick:
    """One tile of the strip: ``frame`` and its ``role`` in contact ``contact`` (0-based)."""

    frame: int
    role: str          # "before", "between", "deepest", "after"
    contact: int


def contact_runs(frames) -> list[list[int]]:
    """Runs of consecutive frames: ``[22, 23, 55, 86, 87]`` -> ``[[22, 23], [55], [86, 87]]``."""
    runs: list[list[int]] = []
    for f in sorted(set(int(f) for f in frames)):
        if runs and f == runs[-1][-1] + 1:
            runs[-1].append(f)
        else:
            runs.append([f])
    return runs


def _between(run: list[int], deepest: int) -> int | None:
    """A contact frame other than the deepest: the middle of the longer side of the deepest
    (the compression or the rebound), None for a one-frame contact."""
    i = run.index(deepest)
    before, after = run[:i], run[i + 1:]
    side = after if len(after) >= len(before) else before
    return side[(len(side) - 1) // 2] if side else None


def pick_frames(depth: dict[int, float], frame_start: int, frame_end: int,
                contacts: int = CONTACTS) -> list[Pick]:
    """The tiles of one body: per contact before, between, deepest, after, in frame order.

    ``depth``: {frame: squash depth (m, e.g. the largest vertex offset of key ``EA <frame>``)}
    for every squashed frame. A contact is a run of consecutive squashed frames; only runs
    whose frame before and frame after lie in ``frame_start .. frame_end`` count (a body
    still in contact at the end has no "after"). The first ``contacts`` runs of two or more
    frames are taken (they have a "between"), topped up by one-frame runs (three tiles) when
    there are fewer. Raises StripError when no run qualifies.
    """
    if contacts < 1:
        raise StripError(f"contacts must be at least 1, got {contacts}")
    runs = [r for r in contact_runs(depth) if r[0] - 1 >= frame_start and r[-1] + 1 <= frame_end]
    if not runs:
        raise StripError(f"no contact with a free frame before and after it in frames "
                         f"{frame_start}..{frame_end} (squashed frames: {sorted(depth)}): "
                         "bake with Deform on and a range that holds a whole bounce")
    long_runs = [r for r in runs if len(r) >= 2]
    chosen = long_runs[:contacts]
    chosen += [r for r in runs if len(r) == 1][:contacts - len(chosen)]
    picks: list[Pick] = []
    for k, run in enumerate(sorted(chosen)):
        deepest = max(run, key=lambda f: (depth[f], -f))
        roles = {run[0] - 1: "before", deepest: "deepest", run[-1] + 1: "after"}
        between = _between(run, deepest)
        if between is not None:
            roles[between] = "between"
        picks += [Pick(f, roles[f], k) for f in sorted(roles)]
    return picks


# ---------------------------------------------------------------- Blender side (bpy passed in)

def squash_depths(obj) -> dict[int, float]:
    """{frame: largest vertex offset (m, object space) of shape key ``EA <frame>``}."""
    import numpy as np
    keys = obj.data.shape_keys
    if keys is None:
        return {}
    n = len(obj.data.vertices)
    basis = np.empty(3 * n, dtype=np.float32)
    keys.reference_key.data.foreach_get("co", basis)
    co = np.empty_like(basis)
    out = {}
    for kb in keys.key_blocks:
        m = SQUASH_KEY.match(kb.name)
        if m:
            kb.data.foreach_get("co", co)
            out[int(m.group(1))] = float(np.linalg.norm((co - basis).reshape(n, 3), axis=1).max())
    return out


def _use_nodes(bpy, idblock) -> None:
    """Node shading on: ``use_nodes`` before Blender 5.0; from 5.0 it is always on, and
    reading it warns of its removal."""
    if bpy.app.version < (5, 0, 0):
        idblock.use_nodes = True


def _node_material(bpy, name, color, checker=None):
    """A Principled material of ``color`` (RGBA); ``checker`` (second RGBA): a 0.5 m checker
    in object space, so the floor reads as a floor."""
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    _use_nodes(bpy, mat)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next(n for n in nodes if n.type == 'BSDF_PRINCIPLED')
    bsdf.inputs["Base Color"].default_value = color
    bsdf.inputs["Roughness"].default_value = 0.6
    if checker is not None:
        coords = nodes.new("ShaderNodeTexCoord")
        tex = nodes.new("ShaderNodeTexChecker")
        tex.inputs["Scale"].default_value = 2.0
        tex.inputs["Color1"].default_value = color
        tex.inputs["Color2"].default_value = checker
        links.new(coords.outputs["Object"], tex.inputs["Vector"])
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def _look(bpy, scene, floor, bodies) -> int:
    """Cycles on the CPU at a few samples, materials, a sun and a sky; returns the samples."""
    import _cycles
    scene.render.engine, scene.cycles.device = 'CYCLES', 'CPU'
    denoise = bool(_cycles.with_openimagedenoise)
    scene.cycles.use_denoising = denoise
    scene.cycles.samples = SAMPLES_DENOISED if denoise else SAMPLES_RAW
    scene.cycles.use_adaptive_sampling, scene.cycles.max_bounces = True, 4
    scene.render.resolution_x = scene.render.resolution_y = TILE_PX
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGBA'
    scene.view_settings.view_transform = 'Standard'    # the body colours as chosen

    world = scene.world or bpy.data.worlds.new("Strip World")
    scene.world = world
    _use_nodes(bpy, world)
    bg = next(n for n in world.node_tree.nodes if n.type == 'BACKGROUND')
    bg.inputs["Color"].default_value = SKY
    bg.inputs["Strength"].default_value = 0.55

    floor.data.materials.clear()
    floor.data.materials.append(_node_material(bpy, "Strip Floor", FLOOR[0], checker=FLOOR[1]))
    for body in bodies:
        body.data.materials.clear()
        body.data.materials.append(_node_material(bpy, f"Strip {body.name}", COLORS[body.name]))

    sun = scene.objects.get("Sun")
    if sun is None or sun.type != 'LIGHT':
        sun = bpy.data.objects.new("Strip Sun", bpy.data.lights.new("Strip Sun", type='SUN'))
        scene.collection.objects.link(sun)
    sun.data.type, sun.data.energy = 'SUN', 2.6
    sun.data.angle = math.radians(4.0)
    # from the camera's side (-y), high and from the left: lit faces, the shadow under the body
    sun.rotation_euler = (math.radians(35.0), 0.0, math.radians(-35.0))
    return scene.cycles.samples


def _add_suzanne(bpy, ball, floor):
    """Suzanne (size 2 m, about the ball's size) thrown like the ball, 6 m beside it."""
    x, y, z = ball.matrix_world.translation
    bpy.ops.object.select_all(action='DESELECT')
    bpy.ops.mesh.primitive_monkey_add(size=2.0, location=(x, y + SUZANNE_OFFSET_Y, z))
    monkey = bpy.context.active_object
    monkey.name = "Suzanne"
    bpy.ops.object.shade_smooth()
    s, b = monkey.elastic_anim, ball.elastic_anim
    s.mass, s.kappa, s.damping = b.mass, b.kappa, b.damping
    s.initial_velocity = tuple(b.initial_velocity)
    s.collider = floor
    s.physics_proxy = 'AUTO'
    return monkey


def _extent(bpy, body):
    """World (min, max) corners, shape (3,) each in m, of the evaluated body at this frame."""
    import numpy as np
    ev = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mw = np.array(ev.matrix_world, dtype=np.float64)
    corners = np.array([tuple(c) for c in ev.bound_box], dtype=np.float64) @ mw[:3, :3].T + mw[:3, 3]
    return corners.min(axis=0), corners.max(axis=0)


def _framing(bpy, scene, body, picks):
    """One square view per row: {contact: x centre (m)} and the view's side (m), the largest
    of the contacts' spans (x over its frames; z from the floor to the highest top), so both
    contacts of a body are seen at one scale."""
    centres, side = {}, 0.0
    for k in sorted({p.contact for p in picks}):
        boxes = []
        for p in (p for p in picks if p.contact == k):
            scene.frame_set(p.frame)
            boxes.append(_extent(bpy, body))
        lo, hi, top = (min(b[0][0] for b in boxes), max(b[1][0] for b in boxes),
                       max(b[1][2] for b in boxes))
        centres[k] = 0.5 * (lo + hi)
        side = max(side, hi - lo, top / (1.0 - VIEW_BELOW))
    return centres, VIEW_MARGIN * side, float(body.matrix_world.translation[1])


def _place_camera(cam, x, y, side) -> None:
    """Level camera (verticals stay vertical, the horizon at eye height just above the
    floor); the lens shift lifts the square view of ``side`` m to start VIEW_BELOW under it."""
    distance = 0.5 * side * cam.data.lens / (0.5 * cam.data.sensor_width)
    cam.location = (x, y - distance, CAM_HEIGHT)
    cam.rotation_euler = (0.5 * math.pi, 0.0, 0.0)       # level, looking along +y
    cam.data.shift_x, cam.data.shift_y = 0.0, (side * (0.5 - VIEW_BELOW) - CAM_HEIGHT) / side


def _render_body(bpy, scene, cam, floor, body, picks, folder) -> list[tuple[str, str | None]]:
    """Render each picked frame of ``body`` (the only body visible) to ``folder``, then per
    frame in contact the silhouette of the same pose without the squash (Basis only, floor
    hidden, transparent film, a few samples). Returns [(tile png, silhouette png or None)]."""
    centres, side, y = _framing(bpy, scene, body, picks)

    def render(p, suffix):
        _place_camera(cam, centres[p.contact], y, side)
        scene.frame_set(p.frame)
        scene.render.filepath = os.path.join(folder, f"{body.name}_{p.frame:04d}{suffix}.png")
        bpy.ops.render.render(write_still=True)
        return scene.render.filepath

    tiles = [render(p, "") for p in picks]
    saved = (scene.cycles.samples, scene.cycles.use_denoising, body.active_shape_key_index)
    scene.cycles.samples, scene.cycles.use_denoising = SAMPLES_SILHOUETTE, False
    scene.render.film_transparent = floor.hide_render = body.show_only_shape_key = True
    body.active_shape_key_index = 0
    try:
        rigid = [render(p, "_rigid") if p.role in ("between", "deepest") else None for p in picks]
    finally:
        scene.cycles.samples, scene.cycles.use_denoising, body.active_shape_key_index = saved
        scene.render.film_transparent = floor.hide_render = body.show_only_shape_key = False
    return list(zip(tiles, rigid))


def compose(path: str, rows, note: str) -> None:
    """The strip: one row per body (``rows``: [(title, picks, [(tile png, silhouette png or
    None)])]), each tile titled with its frame and role, a gap between contacts, the
    silhouette without the squash dashed over its tile, ``note`` at the bottom. Saved as an
    adaptive 256-colour PNG (the renders' noise makes a true-colour PNG ~3x larger)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt
    from PIL import Image

    head, title, gap, foot = 26, 18, 10, 24           # px: row name, tile title, contact gap, note
    ncol = max(len(picks) for _, picks, _ in rows)
    ncontact = max(p.contact for _, picks, _ in rows for p in picks) + 1
    width = ncol * TILE_PX + (ncontact - 1) * gap
    row_h = head + title + TILE_PX
    height = len(rows) * row_h + foot
    dpi = 100
    fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    for r, (name, picks, tiles) in enumerate(rows):
        y_row = r * row_h
        fig.text(6 / width, 1 - (y_row + head * 0.6) / height, name, fontsize=12, weight="bold",
                 va="center", ha="left")
        for c, (pick, (tile, rigid)) in enumerate(zip(picks, tiles)):
            x = c * TILE_PX + pick.contact * gap
            y = y_row + head + title
            ax = fig.add_axes((x / width, 1 - (y + TILE_PX) / height, TILE_PX / width,
                               TILE_PX / height))
            ax.imshow(mpimg.imread(tile)[..., :3], interpolation="nearest")
            if rigid is not None:
                ax.contour(mpimg.imread(rigid)[..., 3], levels=[0.5], colors="k",
                           linestyles="--", linewidths=0.9)
            ax.set_axis_off()
            ax.set_title(f"frame {pick.frame} · {pick.role}", fontsize=9, pad=3)
    fig.text(6 / width, foot * 0.45 / height, note, fontsize=9, va="center", ha="left")
    tmp = path + ".rgb.png"
    fig.savefig(tmp, dpi=dpi, facecolor="white")
    plt.close(fig)
    try:
        Image.open(tmp).convert("RGB").quantize(256).save(path, optimize=True)
    finally:
        os.remove(tmp)


def run(bpy, blend: str, out: str, log) -> dict:
    """Reopen ``blend``, bake Suzanne beside its ball, render and compose the strip.

    Returns {"png", "blend", "picks" ({body: [frame, ...]}), "tiles", "bake_seconds",
    "render_seconds" (the tiles and the silhouettes)}.
    """
    bpy.ops.wm.open_mainfile(filepath=blend)
    scene = bpy.context.scene
    ball, floor = bpy.data.objects.get("Ball"), bpy.data.objects.get("Floor")
    if ball is None or floor is None or scene.camera is None:
        raise StripError(f"{blend} has no Ball, Floor or camera: it is not tools/demo.py's "
                         "bake; run tools/demo.py (make demo) to make it")
    monkey = _add_suzanne(bpy, ball, floor)
    log("baking Suzanne through her physics proxy (an open mesh)")
    t0 = time.perf_counter()
    assert bpy.ops.elastic_anim.bake(object_name=monkey.name) == {'FINISHED'}
    bake_s = time.perf_counter() - t0

    bodies = {ball: "Ball: the demo's icosphere",
              monkey: "Suzanne: an open mesh, squashed through its physics proxy"}
    samples = _look(bpy, scene, floor, bodies)
    cam = scene.camera
    cam.data.lens, cam.data.sensor_fit, cam.data.sensor_width = CAM_LENS, 'HORIZONTAL', 36.0
    for obj in scene.objects:     # markers, paths, the bodies: out of the picture for now
        obj.hide_render = obj not in (floor, cam) and obj.type != 'LIGHT'
    folder = os.path.join(out, "strip")
    os.makedirs(folder, exist_ok=True)
    rows = []
    t0 = time.perf_counter()
    for body, title in bodies.items():
        picks = pick_frames(squash_depths(body), scene.frame_start, scene.frame_end)
        log(f"{body.name}: rendering frames " + ", ".join(f"{p.frame} ({p.role})" for p in picks))
        body.hide_render = False
        rows.append((title, picks, _render_body(bpy, scene, cam, floor, body, picks, folder)))
        body.hide_render = True
    render_s = time.perf_counter() - t0
    for body in bodies:
        body.hide_render = False
    scene.frame_set(scene.frame_start)
    png = os.path.join(out, "squash_strip.png")
    compose(png, rows, f"Cycles (CPU, {samples} samples), a level camera {CAM_HEIGHT:g} m above "
                       "the floor. Dashed: the same pose without its shape key, the rigid body "
                       "the squash keeps out of the floor.")
    strip_blend = os.path.join(out, "squash_strip.blend")
    bpy.ops.wm.save_as_mainfile(filepath=strip_blend)
    return {"png": png, "blend": strip_blend, "bake_seconds": bake_s,
            "render_seconds": render_s, "tiles": sum(len(picks) for _, picks, _ in rows),
            "picks": {body.name: [p.frame for p in picks] for body, (_, picks, _) in zip(bodies, rows)}}


def main(argv=None) -> int:
    import demo  # tools/ is on sys.path (this script's folder): the zip finder and the log

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=os.path.join(demo.ROOT, "out"))
    parser.add_argument("--blend", default=None, help="the demo's bake (default OUT/demo.blend)")
    parser.add_argument("--zip", default=None)
    args = parser.parse_args(argv)
    out = os.path.abspath(args.out)
    blend = os.path.abspath(args.blend or os.path.join(out, "demo.blend"))
    if not os.path.isfile(blend):
        parser.error(f"{blend} does not exist: run tools/demo.py first (make demo runs both)")
    zip_path = demo.find_zip(args.zip)

    import extension_zip  # tools/ is on sys.path: a user folder removed at exit
    extension_zip.throwaway_user_folder("elastic_anim_strip_user_")  # before bpy is imported
    import bpy

    demo.log(f"installing {os.path.relpath(zip_path, demo.ROOT)} for the squash strip")
    extension_zip.install(zip_path)
    res = run(bpy, blend, out, demo.log)
    demo.log(f"Suzanne baked in {res['bake_seconds']:.1f} s; {res['tiles']} tiles rendered "
             f"in {res['render_seconds']:.1f} s")
    demo.log(f"wrote {os.path.relpath(res['png'], demo.ROOT)} and "
             f"{os.path.relpath(res['blend'], demo.ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
