"""The one place that sets how geo6d compiles its kernels.

Every private kernel in the package is decorated with :func:`jit` (serial)
or :func:`jit_parallel` (``prange`` loops), never with ``numba.njit``
directly, so the policy below holds everywhere:

* ``cache=True``: the first call compiles and writes the machine code next
  to the module; later processes load it (benchmarks still warm up).
* ``nogil=True``: kernels release the GIL, so callers may thread over crops.
* ``error_model="numpy"``: division by zero gives inf/nan like numpy instead
  of raising inside the kernel; the public wrappers validate their inputs so
  that valid input never reaches such a case.
* ``fastmath=False``: results must match the numpy oracles to rounding, and
  reassociation would break the float32 guarantees the tests check.

Threading layer: open3d ships an old ``libtbb`` that numba rejects (with a
warning on every first parallel call).  Unless the user chose a layer
(``NUMBA_THREADING_LAYER`` or ``NUMBA_THREADING_LAYER_PRIORITY``), geo6d asks
numba to prefer OpenMP, then its own workqueue, then TBB.  This is the only
process-wide setting geo6d touches.

Kernels are compiled lazily, once per dtype signature: the validated
wrappers pass only C-contiguous float32 or float64 arrays, so each kernel
has at most two specialisations.  Setting ``NUMBA_DISABLE_JIT=1`` runs the
very same kernels as plain Python (the test suite does this once in CI).
"""
from __future__ import annotations

import contextlib
import os

import numba

__all__ = ["jit", "jit_parallel", "prange", "NUMBA_VERSION", "threads", "parallel_allowed"]

NUMBA_VERSION: str = numba.__version__
prange = numba.prange

if not (os.environ.get("NUMBA_THREADING_LAYER") or os.environ.get("NUMBA_THREADING_LAYER_PRIORITY")):
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

#: The process that imported geo6d; see :func:`parallel_allowed`.
_IMPORT_PID = os.getpid()

_POLICY = dict(cache=True, nogil=True, error_model="numpy", fastmath=False)


def jit(func=None, **overrides):
    """``numba.njit`` with the package policy; usable bare or with overrides."""
    options = {**_POLICY, **overrides}
    if func is None:
        return lambda f: numba.njit(**options)(f)
    return numba.njit(**options)(func)


def jit_parallel(func=None, **overrides):
    """Like :func:`jit` but with ``parallel=True`` for kernels that use ``prange``."""
    return jit(func, parallel=True, **overrides)


@contextlib.contextmanager
def threads(n: int):
    """Run the parallel kernels called inside with at most ``n`` threads.

    ``numba.set_num_threads`` applies to the calling thread only, and the
    previous value is restored on exit, so callers' settings are untouched.
    """
    prev = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(prev)


def parallel_allowed() -> bool:
    """Whether a parallel kernel may be called from this process.

    False in a process forked from the one that imported geo6d: GNU OpenMP's
    thread pool does not survive ``fork`` (numba ends such a child on its
    first parallel call), and forked workers, such as a torch DataLoader's,
    should not each start threads anyway.  Callers then take their serial
    kernels, which give the same bits.  Within a process, parallel kernels
    use numba's setting for the calling thread (``numba.set_num_threads``,
    ``NUMBA_NUM_THREADS``, :func:`threads`).
    """
    return os.getpid() == _IMPORT_PID
