"""The compiled closest point on a triangle (``bem.geometry_kernel``) against the numpy region
tests it replaces: the same arithmetic in the same order, so the same bits, on random
points around random, thin and degenerate triangles (every Voronoi region taken)."""

import numpy as np
import pytest

from elastic_anim.bem import geometry, geometry_kernel

pytestmark = pytest.mark.skipif(geometry_kernel.closest is None, reason="numba is not installed or turned off")


def cases(seed=5, m=4000):
    rng = np.random.default_rng(seed)
    a, b, c = (rng.normal(size=(m, 3)) for _ in range(3))
    p = rng.normal(size=(m, 3)) * 2.0
    thin = slice(0, m // 8)
    c[thin] = a[thin] + 1e-9 * rng.normal(size=(m // 8, 3)) + 0.5 * (b[thin] - a[thin])
    flat = slice(m // 8, m // 4)
    b[flat] = a[flat]
    c[flat] = a[flat]                                  # a point: 0/0 everywhere
    line = slice(m // 4, 3 * m // 8)
    c[line] = 2.0 * b[line] - a[line]                  # collinear corners
    return p, a, b, c


def test_the_compiled_closest_points_are_the_numpy_ones_bit_for_bit(monkeypatch):
    p, a, b, c = cases()
    compiled = geometry.closest_point_barycentric(p, a, b, c)
    monkeypatch.setattr(geometry_kernel, "closest", None)
    with np.errstate(invalid="ignore"):               # the degenerate rows' 0 * inf
        reference = geometry.closest_point_barycentric(p, a, b, c)
    assert np.array_equal(compiled, reference)
    regions = {(bool(r[0] == 0), bool(r[1] == 0), bool(r[2] == 0)) for r in reference}
    assert len(regions) >= 7                           # vertices, edges and the face inside


def test_a_broadcast_triangle_gives_the_rows_of_the_full_arrays():
    p, a, b, c = cases(m=50)
    one = geometry.closest_point_barycentric(p, a[0], b[0], c[0])
    full = geometry.closest_point_barycentric(p, *(np.repeat(x[:1], len(p), axis=0) for x in (a, b, c)))
    assert np.array_equal(one, full)
