"""Nested ``blas.Threads`` blocks: the innermost cap holds, the outer counts come back."""

import pytest

from elastic_anim import blas


def counts():
    return [lib["threads"] for lib in blas.info()]


@pytest.mark.skipif(not blas.info(), reason="threadpoolctl or a BLAS library is not loaded")
def test_nested_caps_restore_each_level():
    before = counts()
    with blas.Threads(2):
        outer = counts()
        assert all(c <= 2 for c in outer)
        with blas.Threads(1):
            assert all(c == 1 for c in counts())
            with blas.Threads(2):            # a looser inner cap changes nothing
                assert all(c == 1 for c in counts())
            assert all(c == 1 for c in counts())
        assert counts() == outer
    assert counts() == before


@pytest.mark.skipif(not blas.info(), reason="threadpoolctl or a BLAS library is not loaded")
def test_a_decorated_function_inside_a_cap_runs_capped_and_leaves_it():
    seen = []

    @blas.limited(1)
    def work():
        seen.append(counts())

    before = counts()
    with blas.Threads(1):
        work()
        assert all(c == 1 for c in counts())
    work()
    assert all(c == 1 for c in seen[0]) and all(c == 1 for c in seen[1])
    assert counts() == before


def test_no_cap_changes_nothing():
    before = counts()
    with blas.Threads(None):
        assert counts() == before


@pytest.mark.skipif(not blas.info(), reason="threadpoolctl or a BLAS library is not loaded")
def test_an_exact_count_holds_inside_a_lower_cap_and_the_cap_comes_back():
    # dense work must run on its own count wherever it is called from (its bits depend on it)
    before = counts()
    with blas.Threads(1):
        with blas.Threads(2, exact=True):
            assert all(c == 2 for c in counts())
            with blas.Threads(1):                # a cap inside it still holds
                assert all(c == 1 for c in counts())
            assert all(c == 2 for c in counts())
        assert all(c == 1 for c in counts())
    assert counts() == before
