"""The compiled decimation loops (``bem.decimate_kernel``: collapse targets and collapse
validity) against the numpy code they replace: the same operations in the same order, so
the same decimated mesh bit for bit, on a round sphere, a non-convex blob, a UV sphere with
needle triangles at its poles (the quality rule) and a voxel box (sharp edges)."""

import numpy as np
import pytest
import trimesh
from shapes import bumpy_blob, voxel_surface

from elastic_anim.bem import decimate, decimate_kernel
from elastic_anim.mesh import edges_of, icosphere

pytestmark = pytest.mark.skipif(decimate_kernel.valid is None, reason="numba is not installed or turned off")


def numpy_loops(monkeypatch):
    monkeypatch.setattr(decimate_kernel, "collapse_targets", None)
    monkeypatch.setattr(decimate_kernel, "valid", None)


def uv_sphere():
    m = trimesh.creation.uv_sphere(radius=1.0, count=[40, 80])
    return np.asarray(m.vertices), np.asarray(m.faces)


MESHES = {
    "sphere": (lambda: icosphere(0.5, 4), 400),
    "blob": (lambda: (bumpy_blob(4).vertices, bumpy_blob(4).faces), 300),
    "uv sphere": (uv_sphere, 300),
    "voxel box": (lambda: voxel_surface([(0, 0, 0), (1, 0, 0), (0, 1, 0)], 4), 150),
}


@pytest.mark.parametrize("name", MESHES)
def test_the_compiled_decimation_is_the_numpy_decimation(monkeypatch, name):
    make, target = MESHES[name]
    v, f = make()
    v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
    assert len(v) > target
    fast = decimate.decimate(v, f, target)
    with monkeypatch.context() as m:
        numpy_loops(m)
        slow = decimate.decimate(v, f, target)
    assert len(fast[0]) <= 1.05 * target
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[1], slow[1])


def test_the_compiled_checks_of_one_round_are_the_numpy_checks(monkeypatch):
    """Every edge of a perturbed sphere moved to its collapse target: the same valid set
    (and some of each kind, so the checks are exercised)."""
    v, f = icosphere(0.5, 3)
    v = v * (1.0 + 0.04 * np.random.default_rng(2).normal(size=(len(v), 1)))
    edges = edges_of(f, len(v))
    q = decimate._quadrics(v, f)
    x, _ = decimate._collapse_targets(v, q, edges, 1e-3)
    x = x + 0.06 * np.random.default_rng(3).normal(size=x.shape)      # some flip or crush
    import scipy.sparse as sp
    adj = sp.csr_matrix((np.ones(2 * len(edges)), (np.concatenate([edges[:, 0], edges[:, 1]]),
                         np.concatenate([edges[:, 1], edges[:, 0]]))), shape=(len(v), len(v)))
    fast = decimate._valid(v, f, edges, x, adj)
    with monkeypatch.context() as m:
        numpy_loops(m)
        slow = decimate._valid(v, f, edges, x, adj)
    np.testing.assert_array_equal(fast, slow)
    assert 0.05 * len(edges) < fast.sum() < 0.95 * len(edges)
