"""The BEM's large work arrays (``bem.memory``): zeroed, writable, C-ordered, their own."""

import numpy as np
import pytest

from elastic_anim.bem import memory


@pytest.mark.parametrize("make", [memory.zeroed, memory.lazy_zeros])
@pytest.mark.parametrize("shape", [(7, 5), (1200, 700), (40, 3, 120)])   # small: numpy's own
def test_work_arrays_are_zero_writable_and_independent(make, shape):
    a, b = make(shape), make(shape)
    assert a.shape == shape and a.dtype == np.float64 and a.flags["C_CONTIGUOUS"]
    assert a.flags["WRITEABLE"] and not a.any()
    a[...] = 1.5
    b.flat[::97] = -2.0
    assert np.all(a == 1.5) and not np.shares_memory(a, b)
    assert np.count_nonzero(b) == len(range(0, b.size, 97))
    # views keep the storage alive after the array is dropped
    view = a[1:, :3]
    del a
    assert np.all(view == 1.5)
