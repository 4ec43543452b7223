# SPDX-License-Identifier: GPL-3.0-or-later
"""Markers readable at any zoom: a screen-space outline where a marker gets too small.

A marker Empty's size is relative to the body (``objects.MARKER_SIZES``), so zoomed far out it
shrinks to a few pixels. A ``SpaceView3D`` draw callback (``POST_PIXEL``, drawing only, it
writes no data) draws, around every visible marker whose drawn radius is under
``MIN_RADIUS_PX``, an outline of that radius in the shape of its look: a circle for a sphere
(start), an X for a plain cross (end), a triangle for a cone (relocated; pointing up or down
as the cone does), a square for a cube (unreachable). Nothing runs in background mode (no
drawing there); ``glyph`` is plain numpy and testable anywhere.
"""

from __future__ import annotations

import numpy as np

import bpy

from . import objects

#: Smallest drawn radius of a marker (px at UI scale 1): below it the outline is drawn.
MIN_RADIUS_PX = 8.0
#: Segments of the circle outline.
CIRCLE_SEGMENTS = 16
#: Outline colour (RGBA): the selected / active colours come from the theme.
COLOR = (1.0, 1.0, 1.0, 0.9)

_handle = [None]


def _ring(center, radius: float, angles) -> np.ndarray:
    pts = center + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)


def glyph(shape: str, tilt: float, center, radius: float) -> np.ndarray:
    """(k, 2, 2) line segments (pixels) of the outline of a marker of Empty display type
    ``shape`` (x-rotation ``tilt``, rad) centred at ``center`` (2,), of ``radius`` px; (0, 2, 2)
    for shapes without one (the launch's axes)."""
    c = np.asarray(center, dtype=np.float64)
    if shape == 'SPHERE':
        return _ring(c, radius, np.linspace(0.0, 2.0 * np.pi, CIRCLE_SEGMENTS, endpoint=False))
    if shape == 'CUBE':
        return _ring(c, radius * np.sqrt(2.0), np.pi * (0.25 + 0.5 * np.arange(4)))
    if shape == 'CONE':
        up = 0.5 * np.pi if tilt >= 0.0 else -0.5 * np.pi
        return _ring(c, radius, up + 2.0 * np.pi / 3.0 * np.arange(3))
    if shape == 'PLAIN_AXES':
        d = radius * np.array([[1.0, 1.0], [1.0, -1.0]])
        return np.stack([np.stack([c - v, c + v]) for v in d])
    return np.zeros((0, 2, 2))


def _screen(region, rv3d, co):
    from bpy_extras import view3d_utils
    p = view3d_utils.location_3d_to_region_2d(region, rv3d, co)
    return None if p is None else np.array((p.x, p.y))


def outlines(context) -> list:
    """[(segments (k, 2, 2), selected)] of the markers drawn smaller than ``MIN_RADIUS_PX`` in
    the context's region."""
    region, rv3d = context.region, context.region_data
    if region is None or rv3d is None:
        return []
    min_px = MIN_RADIUS_PX * context.preferences.system.ui_scale
    right = rv3d.view_rotation.to_matrix().col[0]
    out = []
    for o in context.visible_objects:
        if o.type != 'EMPTY' or o.get(objects.MARKER_PROP) not in objects.KINDS:
            continue
        loc = o.matrix_world.translation
        p = _screen(region, rv3d, loc)
        edge = _screen(region, rv3d, loc + right * o.empty_display_size)
        if p is None or edge is None or np.linalg.norm(edge - p) >= min_px:
            continue
        segs = glyph(o.empty_display_type, o.rotation_euler[0], p, min_px)
        if len(segs):
            out.append((segs, o.select_get()))
    return out


def draw() -> None:
    """The ``POST_PIXEL`` callback: the outlines of the too small markers."""
    import gpu
    from gpu_extras.batch import batch_for_shader
    try:
        found = outlines(bpy.context)
    except ReferenceError:
        return                                         # data went away (undo) mid-redraw
    if not found:
        return
    theme = bpy.context.preferences.themes[0].view_3d
    shader = gpu.shader.from_builtin('UNIFORM_COLOR')
    gpu.state.blend_set('ALPHA')
    for segs, selected in found:
        color = (*theme.object_selected, 1.0) if selected else COLOR
        batch = batch_for_shader(shader, 'LINES', {"pos": segs.reshape(-1, 2).tolist()})
        shader.uniform_float("color", color)
        batch.draw(shader)
    gpu.state.blend_set('NONE')


def register() -> None:
    """Add the draw callback (window sessions only: nothing draws in background mode)."""
    if bpy.app.background or _handle[0] is not None:
        return
    _handle[0] = bpy.types.SpaceView3D.draw_handler_add(draw, (), 'WINDOW', 'POST_PIXEL')


def unregister() -> None:
    if _handle[0] is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle[0], 'WINDOW')
        _handle[0] = None
