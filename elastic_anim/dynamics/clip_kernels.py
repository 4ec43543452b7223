"""Compiled face loops of the exact plane clip, when numba is installed (else None).

The clip of a contact band (``clip_faces.DirectBand``, ``clip_tree.TreeBand``) is a few
hundred to a few thousand faces, each classified by its three corner heights and adding
either its whole-face term or a small corner triangle (``clip_tree.crossing_terms``'
closed form). In numpy that is about twenty array operations per clip, and at the sizes of
a contact band each costs more in call overhead than in arithmetic: a 572-face band took
50 us in numpy and 3.6 us in one compiled loop on this project's 2-core machine. The
integrator makes ~330 such clips per contact, so this is most of a rigid contact's cost.

The loops compute the same closed form as the numpy code (``FaceSet.weights``,
``crossing_terms``), summed face by face in another order: equal to rounding (the engine
tests compare both on random poses). Where numba is missing or turned off (``jit``) these
are None and the callers keep their numpy path.

Shapes: vertices (n,3) m in the body frame, faces (F,3) local vertex indices, area (F,3)
m^2 area vectors, offset (F,) m^3 (centre . area), centre4 (F,4) [centroid, 1]; the sums
are [4 M (3), 3 V] (4,) about the apex on the plane (``penetration.ClippingMesh``).
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit


def _corner_sums(out, s0, s1, s2, p0, p1, p2, d, c0, c1, c2):
    """Add one face's terms to out (4,): corner heights s0..s2 (m), corners p0..p2 (3 floats
    each, m), d = offset + h area . nb (m^3), centroid (c0, c1, c2) m. A face wholly inside
    adds d [centroid, 1]; one with a corner alone on its side adds that corner's small
    triangle (signed: + when the corner is inside, - when it is outside, and then the whole
    face). Corners travel as floats, not array views: a view per face costs more than the
    face's arithmetic."""
    code = (1 if s0 < 0.0 else 0) + (2 if s1 < 0.0 else 0) + (4 if s2 < 0.0 else 0)
    if code == 0:
        return
    outside = code == 3 or code == 5 or code == 6       # the lone corner is outside
    if code == 7 or outside:                            # the whole face counts
        out[0] += d * c0
        out[1] += d * c1
        out[2] += d * c2
        out[3] += d
        if code == 7:
            return
    # the corner alone on its side, then the next two (corner order kept)
    if code == 1 or code == 6:
        sp, sj, sl, pp, pj, pl = s0, s1, s2, p0, p1, p2
    elif code == 2 or code == 5:
        sp, sj, sl, pp, pj, pl = s1, s2, s0, p1, p2, p0
    else:
        sp, sj, sl, pp, pj, pl = s2, s0, s1, p2, p0, p1
    tj = sp / (sp - sj)
    tl = sp / (sp - sl)
    small = tj * tl * d
    if outside:
        small = -small
    third_j = small * tj / 3.0
    third_l = small * tl / 3.0
    wp = small - third_j - third_l
    out[0] += wp * pp[0] + third_j * pj[0] + third_l * pl[0]
    out[1] += wp * pp[1] + third_j * pj[1] + third_l * pl[1]
    out[2] += wp * pp[2] + third_j * pj[2] + third_l * pl[2]
    out[3] += small


def _band_sums(vertices, faces, area, offset, centre4, h, nb):
    """[4 M, 3 V] (4,) of a ``DirectBand`` at one pose: h (m) the centre of mass's height,
    nb (3,) the plane normal in the body frame."""
    n = vertices.shape[0]
    s = np.empty(n)
    for i in range(n):
        s[i] = vertices[i, 0] * nb[0] + vertices[i, 1] * nb[1] + vertices[i, 2] * nb[2] + h
    out = np.zeros(4)
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        s0, s1, s2 = s[i0], s[i1], s[i2]
        if s0 >= 0.0 and s1 >= 0.0 and s2 >= 0.0:
            continue
        d = offset[f] + h * (area[f, 0] * nb[0] + area[f, 1] * nb[1] + area[f, 2] * nb[2])
        corner_sums(out, s0, s1, s2, _point(vertices, i0), _point(vertices, i1), _point(vertices, i2),
                    d, centre4[f, 0], centre4[f, 1], centre4[f, 2])
    return out


def _band_sums_batch(s, vertices, faces, area, offset, centre4, h, nb):
    """``_band_sums`` for B poses from their vertex heights s (B,n) m: h (B,), nb (B,3) ->
    (B,4)."""
    b_count = s.shape[0]
    out = np.zeros((b_count, 4))
    row = np.zeros(4)
    for b in range(b_count):
        hb, n0, n1, n2 = h[b], nb[b, 0], nb[b, 1], nb[b, 2]
        row[:] = 0.0
        for f in range(faces.shape[0]):
            i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
            s0, s1, s2 = s[b, i0], s[b, i1], s[b, i2]
            if s0 >= 0.0 and s1 >= 0.0 and s2 >= 0.0:
                continue
            d = offset[f] + hb * (area[f, 0] * n0 + area[f, 1] * n1 + area[f, 2] * n2)
            corner_sums(row, s0, s1, s2, _point(vertices, i0), _point(vertices, i1),
                        _point(vertices, i2), d, centre4[f, 0], centre4[f, 1], centre4[f, 2])
        out[b] = row
    return out


#: Columns of a leaf row (``FaceTree.leaf_rows``): its slab's centre (3) m, unit normal
#: (3), half thickness m and radius m (``clip_tree._slabs``), its faces' 16 whole-face
#: sums [whole_const (4), whole_area (12)], then its first face and the face after its last
#: (rows of the tree's face arrays, exact in a float64).
LEAF_COLUMNS = 26


def _face_sums(leaves, corners, data, h, nb, out):
    """Add the faces' terms at one pose to out (4,): corners (F,3,3) m, data (F,8) [area
    (3), offset, centre4 (4)] (``FaceTree.face_data``' layout). With leaves (K,26) (the
    band's leaf rows, ``LEAF_COLUMNS``, naming their faces' rows of corners and data: a
    ``TreeBand`` passes the whole tree's, nothing copied), a leaf whose slab lies wholly
    above the plane adds nothing (each of its faces would be skipped), one wholly below adds
    its whole-face sums (linear in h nb: the same terms summed in another order), and only
    the faces of leaves the plane may cut are classified: a large mesh's contact band is
    mostly leaves near but off the waterline. No leaves (K = 0): every face is classified.
    (One loop, written out: a face helper called per face, even inlined, was 10x slower.)"""
    n0, n1, n2 = nb[0], nb[1], nb[2]
    count = leaves.shape[0]
    for k in range(max(count, 1)):
        first, end = 0, corners.shape[0]
        if count:
            s = leaves[k, 0] * n0 + leaves[k, 1] * n1 + leaves[k, 2] * n2 + h
            c = leaves[k, 3] * n0 + leaves[k, 4] * n1 + leaves[k, 5] * n2
            r = leaves[k, 6] * abs(c) + leaves[k, 7] * math.sqrt(max(1.0 - c * c, 0.0))
            if s - r >= 0.0:
                continue
            if s + r < 0.0:
                for i in range(4):
                    out[i] += leaves[k, 8 + i] + h * (leaves[k, 12 + 3 * i] * n0 + leaves[k, 13 + 3 * i] * n1
                                                       + leaves[k, 14 + 3 * i] * n2)
                continue
            first, end = int(leaves[k, 24]), int(leaves[k, 25])
        for f in range(first, end):
            s0 = corners[f, 0, 0] * n0 + corners[f, 0, 1] * n1 + corners[f, 0, 2] * n2 + h
            s1 = corners[f, 1, 0] * n0 + corners[f, 1, 1] * n1 + corners[f, 1, 2] * n2 + h
            s2 = corners[f, 2, 0] * n0 + corners[f, 2, 1] * n1 + corners[f, 2, 2] * n2 + h
            if s0 >= 0.0 and s1 >= 0.0 and s2 >= 0.0:
                continue
            d = data[f, 3] + h * (data[f, 0] * n0 + data[f, 1] * n1 + data[f, 2] * n2)
            corner_sums(out, s0, s1, s2, _point(corners[f], 0), _point(corners[f], 1),
                        _point(corners[f], 2), d, data[f, 4], data[f, 5], data[f, 6])
    return out


def _point(rows, i):
    """Row i of a (k,3) array as a tuple of three floats."""
    return rows[i, 0], rows[i, 1], rows[i, 2]


def _clearances(s, norms2, h, m, top, turns, out):
    """``penetration.LocalClip._clearances``' per-vertex bound in one pass: out (T,) the
    least of s - rho turn - |s - h| turn^2 / 2 over the vertices with heights m <= s < top
    (s (n,) m, norms2 (n,) m^2 their squared distances from the centre of mass, h m the
    centre's height, turns (T,)); inf where there is none."""
    count = turns.shape[0]
    for t in range(count):
        out[t] = np.inf
    for i in range(s.shape[0]):
        si = s[i]
        if si >= m and si < top:
            along = si - h
            rho = math.sqrt(max(norms2[i] - along * along, 0.0))
            half = 0.5 * abs(along)
            for t in range(count):
                turn = turns[t]
                value = si - rho * turn - half * (turn * turn)
                if value < out[t]:
                    out[t] = value


def _band_faces(vertices, faces, centres, radii, members, n0, n1, n2, h, base, per_depth, s, out):
    """``clip_faces.FaceBlocks.band`` in one pass: the vertices' heights s (n,) m over the plane
    at the pose (h m, body-frame normal (n0, n1, n2)), the band's margin m (``base``, or
    ``per_depth`` times the deepest vertex's depth where that is more) and in out (F,) the
    increasing indices of the faces with a corner below m, among the faces of the blocks
    (centres (K,3) m, radii (K,) m, members (K,b), -1 padding) that may reach below m;
    returns (face count, m). vertices (n,3) m, faces (F,3) vertex indices."""
    low = np.inf
    for i in range(vertices.shape[0]):
        height = vertices[i, 0] * n0 + vertices[i, 1] * n1 + vertices[i, 2] * n2 + h
        s[i] = height
        low = min(low, height)
    m = max(base, per_depth * -low)
    mark = np.zeros(faces.shape[0], dtype=np.bool_)
    for k in range(centres.shape[0]):
        if centres[k, 0] * n0 + centres[k, 1] * n1 + centres[k, 2] * n2 + h - radii[k] < m:
            for j in range(members.shape[1]):
                if members[k, j] >= 0:
                    mark[members[k, j]] = True
    count = 0
    for f in range(faces.shape[0]):
        if mark[f] and min(s[faces[f, 0]], s[faces[f, 1]], s[faces[f, 2]]) < m:
            out[count] = f
            count += 1
    return count, m


def _slab_bounds(centres, normals, thick, radii, i, h, n0, n1, n2):
    """Lowest and highest heights (m) over the plane that slab i's points can have:
    ``clip_tree.slab_reach`` around its centre's height."""
    s = centres[i, 0] * n0 + centres[i, 1] * n1 + centres[i, 2] * n2 + h
    c = normals[i, 0] * n0 + normals[i, 1] * n1 + normals[i, 2] * n2
    r = thick[i] * abs(c) + radii[i] * math.sqrt(max(1.0 - c * c, 0.0))
    return s - r, s + r


def _tree_lowest(top_centres, top_normals, top_thick, top_radii, leaf_centres, leaf_normals,
                 leaf_thick, leaf_radii, group, corners, h, n0, n1, n2):
    """``FaceTree.lowest`` in one pass: (height m, index into corners (K2 * C, 3) of the
    lowest corner) over the leaves, grouped ``group`` per top block, whose bounds can reach
    below the lowest top of the blocks (then of the leaves) met; corners (K2, C, 3). The
    contact loop asks it at every step of a large mesh's contact: 20 us here against 80-97 us
    for the numpy walk at 2e5 faces (1536 top blocks)."""
    k1 = top_centres.shape[0]
    low1 = np.empty(k1)
    best = np.inf
    for t in range(k1):
        low1[t], high = _slab_bounds(top_centres, top_normals, top_thick, top_radii, t, h, n0, n1, n2)
        best = min(best, high)
    top = best
    low2 = np.empty(k1 * group)
    best = np.inf
    for t in range(k1):
        if low1[t] <= top:
            for leaf in range(t * group, (t + 1) * group):
                low2[leaf], high = _slab_bounds(leaf_centres, leaf_normals, leaf_thick,
                                                leaf_radii, leaf, h, n0, n1, n2)
                best = min(best, high)
    low, arg = np.inf, -1
    per = corners.shape[1]
    for t in range(k1):
        if low1[t] <= top:
            for leaf in range(t * group, (t + 1) * group):
                if low2[leaf] <= best:
                    for c in range(per):
                        s = corners[leaf, c, 0] * n0 + corners[leaf, c, 1] * n1 + corners[leaf, c, 2] * n2
                        if s < low:
                            low, arg = s, leaf * per + c
    return h + low, arg


def _tree_band(top_centres, top_normals, top_thick, top_radii, top_sums, leaf_centres,
               leaf_normals, leaf_thick, leaf_radii, leaf_sums, group, h, n0, n1, n2, margin,
               base, leaves):
    """``clip_tree.TreeBand``'s walk in one pass: fills base (16,) with the sums of the top
    blocks, then of the leaves of the blocks met, lying deeper than their reach plus
    ``margin`` (m) below the plane, and leaves (K2,) with the leaves within it, in order;
    returns how many leaves it kept."""
    for j in range(16):
        base[j] = 0.0
    kept = 0
    for t in range(top_centres.shape[0]):
        low, high = _slab_bounds(top_centres, top_normals, top_thick, top_radii, t, h, n0, n1, n2)
        if high < -margin:                    # s + r < -margin: the block is wholly inside
            for j in range(16):
                base[j] += top_sums[t, j]
        elif low <= margin:                   # it may meet the plane within the margin
            for leaf in range(t * group, (t + 1) * group):
                low2, high2 = _slab_bounds(leaf_centres, leaf_normals, leaf_thick, leaf_radii,
                                           leaf, h, n0, n1, n2)
                if high2 < -margin:
                    for j in range(16):
                        base[j] += leaf_sums[leaf, j]
                elif low2 <= margin:
                    leaves[kept] = leaf
                    kept += 1
    return kept


#: The compiled loops are in use (numba installed and not turned off: ``jit``); a test sets
#: it False to run the numpy loops instead.
ENABLED = jit.ENABLED
if ENABLED:
    _point = jit.compile_kernel(_point)
    corner_sums = jit.compile_kernel(_corner_sums)
    band_sums = jit.compile_kernel(_band_sums)
    band_sums_batch = jit.compile_kernel(_band_sums_batch)
    face_sums = jit.compile_kernel(_face_sums)
    clearances = jit.compile_kernel(_clearances)
    band_faces = jit.compile_kernel(_band_faces)
    _slab_bounds = jit.compile_kernel(_slab_bounds, inline=True)
    tree_lowest = jit.compile_kernel(_tree_lowest)
    tree_band = jit.compile_kernel(_tree_band)
else:
    corner_sums = band_sums = band_sums_batch = face_sums = clearances = band_faces = None
    tree_lowest = tree_band = None
