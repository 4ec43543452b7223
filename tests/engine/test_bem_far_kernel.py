"""The compiled passes of the BEM assembly (``bem.far_kernel``: the far rule, and the near,
touching and own-face corrections) against the numpy passes they replace, on a smooth sphere
(nodal tractions) and on a box (traction copies at its sharp edges, m != n): the same terms
summed in another order, so H and G agree to rounding."""

import numpy as np
import pytest
from shapes import voxel_surface

from elastic_anim.bem import assembly, far_kernel, memory
from elastic_anim.bem.sharp import traction_layout
from elastic_anim.dynamics import clip_kernels
from elastic_anim.mesh import icosphere

pytestmark = pytest.mark.skipif(not clip_kernels.ENABLED, reason="numba is not installed or turned off")


def surface(shape: str):
    """(vertices, faces int64, layout): a smooth sphere (nodal layout: None) or a box of two
    cubes with traction copies at its sharp edges (m > n)."""
    if shape == "sphere":
        v, f = icosphere(0.5, 2)
        layout = None
    else:
        v, f = voxel_surface([(0, 0, 0), (1, 0, 0)], 2)
        layout = traction_layout(v, f)
        assert layout.m > len(v)
    return v, np.asarray(f, dtype=np.int64), layout


@pytest.mark.parametrize("passes", [("far_pass",), ("pair_pass",), ("far_pass", "pair_pass")])
@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_the_compiled_passes_equal_the_numpy_passes(shape, passes, monkeypatch):
    v, f, layout = surface(shape)
    h_fast, g_fast = assembly.assemble(v, f, 0.3, layout)
    for name in passes:
        monkeypatch.setattr(far_kernel, name, None)
    h_ref, g_ref = assembly.assemble(v, f, 0.3, layout)
    assert np.abs(h_fast - h_ref).max() <= 1e-13 * np.abs(h_ref).max()
    assert np.abs(g_fast - g_ref).max() <= 1e-13 * np.abs(g_ref).max()
    assert np.abs(h_ref).max() > 0.0 and np.abs(g_ref).max() > 0.0


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_the_compiled_passes_give_the_same_bits_on_any_number_of_threads(shape, monkeypatch):
    # each thread owns the columns of a range of collocation points and adds their terms in
    # the serial order, so H and G must not change in a single bit with the thread count
    v, f, layout = surface(shape)
    results = []
    for threads in (1, 2, 3):
        monkeypatch.setattr(assembly, "FAR_THREADS", threads)
        results.append(assembly.assemble(v, f, 0.3, layout))
    for h, g in results[1:]:
        assert np.array_equal(h, results[0][0]) and np.array_equal(g, results[0][1])


@pytest.mark.parametrize("compiled", [True, False])
def test_h_assembled_inside_a_border_is_the_same_and_the_border_stays_zero(compiled, monkeypatch):
    # the nodal layout's H is assembled inside the bordered system's storage so the LU can
    # run there; its block views must reach that storage on both the compiled and numpy paths
    if not compiled:
        monkeypatch.setattr(far_kernel, "far_pass", None)
        monkeypatch.setattr(far_kernel, "pair_pass", None)
    v, f, _ = surface("sphere")
    h, g = assembly.assemble(v, f, 0.3)
    storage = memory.zeroed((h.shape[1] + 6, h.shape[0] + 6))
    hb, gb = assembly.assemble(v, f, 0.3, h_storage=storage)
    assert np.array_equal(h, hb) and np.array_equal(g, gb)
    full = storage.T
    assert full.shape == (h.shape[0] + 6, h.shape[1] + 6) and full.flags["F_CONTIGUOUS"]
    assert np.shares_memory(full, hb) and np.array_equal(full[:h.shape[0], :h.shape[1]], h)
    assert not full[h.shape[0]:].any() and not full[:, h.shape[1]:].any()


def test_a_compliance_factorised_in_h_s_memory_is_the_same_and_h_is_gone():
    from elastic_anim.bem.solver import ElastostaticBEM
    from elastic_anim.errors import ParameterError
    v, f = icosphere(0.5, 2)
    kept, consumed = ElastostaticBEM(v, f, 1.0, 0.3), ElastostaticBEM(v, f, 1.0, 0.3)
    nodes = np.arange(0, len(v), 7)
    expected = kept.compliance_factors().row_blocks(nodes)
    assert np.array_equal(consumed.compliance_factors(consume_h=True).row_blocks(nodes), expected)
    assert kept.H is not None and consumed.H is None
    kept.tractions_from_displacements(np.zeros((len(v), 3)))        # H still there
    with pytest.raises(ParameterError, match="factorised in place"):
        consumed.tractions_from_displacements(np.zeros((len(v), 3)))
