"""Static collider meshes split into "sheets": face sets seen along one projection axis.

The solid of a sheet is the set of points whose ray along its axis ``d`` crosses the sheet's
faces a net positive number of times, counting a face +1 when its normal points along ``d``
and -1 against it (``sign``):

* the closed components of a mesh form one sheet; for a closed solid the count is exactly 1
  inside and 0 outside for ANY axis, so ``d`` is chosen (``pick_axis``) so that no face is
  seen edge-on, and a clip may look along ``-d`` instead (fewer faces in its column);
* each open component (grouped with others of the same mean normal) is a one-sided sheet
  whose axis is its area-weighted mean normal: its solid is everything behind it along
  ``-d``, exactly the solid behind each face for a floor, a ramp, a wall, a bowl, a
  staircase or any surface that is a height field over its mean normal (a surface folding
  back over itself counts its layers with signs).

``Sheet.query`` is the spatial index: the faces whose projection meets a disc, from a
k-d tree of the projected centroids of the ordinary faces plus a short list of the large
ones. Units: m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import rotation as rot

#: A closed sheet's axis is the least of these tilts (rad) from +z (each at AXIS_AZIMUTHS)
#: that sees every face at a cosine of at least AXIS_MIN_COSINE, else the one that sees
#: the most edge-on face best. A small tilt keeps the columns over a contact short.
AXIS_TILTS = (0.0, 0.2, 0.35, 0.5, 0.7)
AXIS_AZIMUTHS = 8
AXIS_MIN_COSINE = 0.1
#: Faces whose projected circumradius exceeds this multiple of the median skip the tree.
LARGE_FACE_FACTOR = 8.0


def pick_axis(unit_normals: np.ndarray, frame=None) -> np.ndarray:
    """The axis (3,) a closed sheet of faces (unit normals (F,3)) is seen along (see
    AXIS_TILTS), tilted away from the base direction of ``frame`` (three orthonormal rows
    (3,3): the tilt's two tangents and the base; default x, y, z)."""
    basis = np.eye(3) if frame is None else np.asarray(frame, dtype=np.float64)
    best, best_score = basis[2].copy(), -1.0
    for tilt in AXIS_TILTS:
        for k in range(AXIS_AZIMUTHS if tilt else 1):
            phi = 2.0 * np.pi * (k + 0.5) / AXIS_AZIMUTHS
            d = np.array([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), np.cos(tilt)]) @ basis
            score = float(np.abs(unit_normals @ d).min())
            if score >= AXIS_MIN_COSINE:
                return d
            if score > best_score + 1e-9:
                best, best_score = d, score
    return best


@dataclass
class SheetFrame:
    """A sheet's faces projected along one orientation of its axis.

    ``d``, ``e1``, ``e2`` (3,) the right-handed frame; ``sign`` (F,) +-1 (0 edge-on);
    ``uv`` (F,3,2) counter-clockwise projected corners and ``h`` (F,3) their heights, m,
    relative to the world origin; ``normal_weight`` (F,3) = unit normal / |n . d|.
    """

    d: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    sign: np.ndarray
    uv: np.ndarray
    h: np.ndarray
    normal_weight: np.ndarray


class Sheet:
    """Faces ``faces`` (F,) of a collider (vertices (k,3), triangles (f,3)) along axis ``d``.

    ``closed``: a closed solid (either orientation of ``d`` may be used) or a one-sided
    surface (only ``d``).
    """

    def __init__(
        self,
        vertices: np.ndarray,
        triangles: np.ndarray,
        faces: np.ndarray,
        d: np.ndarray,
        closed: bool,
    ):
        self.faces = faces
        self.closed = closed
        self.corners = vertices[triangles[faces]]  # (F,3,3)
        area = 0.5 * np.cross(
            self.corners[:, 1] - self.corners[:, 0], self.corners[:, 2] - self.corners[:, 0]
        )
        self.area = np.linalg.norm(area, axis=1)  # (F,) m^2
        self.unit_normal = area / self.area[:, None]
        self.frames = [self._frame(d, *rot.tangent_basis(d))]
        if closed:
            e1, e2 = self.frames[0].e1, self.frames[0].e2
            self.frames.append(self._frame(-d, e2, e1))
        up = self.frames[0]
        self.h_range = np.stack([up.h.min(axis=1), up.h.max(axis=1)], axis=1)  # (F,2) along d
        self.lo = up.uv.min(axis=1)  # (F,2) boxes
        self.hi = up.uv.max(axis=1)
        self._index(up.uv)

    def _frame(self, d, e1, e2) -> SheetFrame:
        c = self.corners
        uv = np.stack([c @ e1, c @ e2], axis=2)
        h = c @ d
        cos = self.unit_normal @ d
        twice = (uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1]) - (
            uv[:, 1, 1] - uv[:, 0, 1]
        ) * (uv[:, 2, 0] - uv[:, 0, 0])
        sign = np.sign(twice)
        flip = sign < 0
        uv[flip] = uv[flip][:, [0, 2, 1]]
        h[flip] = h[flip][:, [0, 2, 1]]
        weight = self.unit_normal / np.where(sign != 0, np.abs(cos), 1.0)[:, None]
        weight[sign == 0] = 0.0
        return SheetFrame(d, e1, e2, sign, uv, h, weight)

    def _index(self, uv: np.ndarray):
        centre = uv.mean(axis=1)
        radius = np.sqrt(((uv - centre[:, None]) ** 2).sum(axis=2)).max(axis=1)
        large = radius > LARGE_FACE_FACTOR * max(float(np.median(radius)), 1e-300)
        self.large = np.flatnonzero(large)
        self.small = np.flatnonzero(~large)
        self.small_radius = float(radius[self.small].max()) if len(self.small) else 0.0
        from scipy.spatial import cKDTree  # here: a scene without a mesh collider never loads scipy

        self.tree = cKDTree(centre[self.small]) if len(self.small) else None

    def query(self, centre: np.ndarray, radius: float) -> np.ndarray:
        """Indices (into this sheet) of the faces whose projected box meets the disc
        (centre (2,) m in the ``d`` frame's plane, radius m), sorted."""
        found = [self.large]
        if self.tree is not None:
            near = self.tree.query_ball_point(centre, radius + self.small_radius)
            found.append(self.small[np.asarray(near, dtype=np.int64)])
        cand = np.concatenate(found).astype(np.int64)
        gap = np.maximum(np.maximum(self.lo[cand] - centre, centre - self.hi[cand]), 0.0)
        return np.sort(cand[(gap * gap).sum(axis=1) <= radius * radius])
