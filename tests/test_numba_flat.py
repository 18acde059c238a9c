"""geo6d._numba.flat: the 1-D view of a C-contiguous array inside kernels (issue 19: it replaces
numba's ravel, whose shape-normalising routine was a visible share of the first sample's compile).

Oracle: numpy's own ``reshape(-1)``.  Run with the JIT on and off (the Makefile's JIT-off list).
"""
from __future__ import annotations

import numpy as np
import pytest

from geo6d._numba import _flat_naive, flat, jit


@jit(cache=False)  # no cache files in tests/ (they would travel in the sdist)
def _flat_and_write(a, k, value):
    p = flat(a)
    p[k] = value  # through the view: visible in a
    return p


@jit(cache=False)  # no cache files in tests/ (they would travel in the sdist)
def _flat_sum(a):
    p = flat(a)
    s = 0.0
    for i in range(p.size):
        s += p[i]
    return s


@pytest.mark.parametrize("shape", [(7,), (5, 3), (2, 3, 4), (0, 3), (4, 0)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64])
def test_flat_is_numpys_reshape(shape, dtype):
    a = np.arange(int(np.prod(shape)), dtype=dtype).reshape(shape) + 1
    want = a.reshape(-1).copy()
    if a.size:
        p = _flat_and_write(a, a.size - 1, -5)
        want[-1] = -5
        assert p.shape == (a.size,) and p.dtype == a.dtype and p.strides == (a.itemsize,)
        np.testing.assert_array_equal(p, want)
        np.testing.assert_array_equal(a.reshape(-1), want)  # the same memory, not a copy
        assert np.shares_memory(p, a)
    assert _flat_sum(a) == float(want.sum())


def test_flat_view_outlives_the_kernel_and_its_source_name():
    # The returned view holds a reference to the data (numba's meminfo): no use after free.
    import gc

    p = _flat_and_write(np.ones((64, 3)), 0, 2.0)
    gc.collect()
    big = [np.zeros((64, 3)) for _ in range(50)]  # reuse freed memory if it had been freed
    assert p[0] == 2.0 and p[1:].tolist() == [1.0] * 191
    del big


def test_flat_of_a_strided_view_is_refused():
    # Only C-contiguous arrays have a flat view of the same memory; numba refuses the rest at typing.
    a = np.ones((4, 6))[:, ::2]
    if flat is _flat_naive:  # JIT off: numpy copies instead of failing, which the kernels never rely on
        pytest.skip("the JIT-off twin is numpy's reshape")
    with pytest.raises(Exception, match="(?i)flat|no implementation|signature"):
        _flat_sum(a)
