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

Fork safety: :func:`jit_parallel` returns a :class:`ParallelKernel`, which
compiles the function twice, with ``parallel=True`` and as its serial twin
(``prange`` as ``range``, the same work items in the same order, hence the
same bits), and calls the serial one whenever :func:`parallel_allowed` is
false.  That is the one route every parallel kernel takes, so no caller has to
remember the gate.

Cache location: numba writes its cache next to the source
(``__pycache__``), else in the user-wide cache (``~/.cache/numba``), or in
``NUMBA_CACHE_DIR`` when that is set.  Where none is writable (site-packages
and ``$HOME`` read-only, e.g. a container run as another user) numba raises
"cannot cache function" when the kernel is decorated, i.e. during
``import geo6d``.  geo6d then caches its kernels in a private folder of the
temporary directory (``geo6d-numba-cache-<uid>``, mode 0700, or a fresh
``mkdtemp`` one when that name is taken by someone else), or compiles without a cache
when no temporary folder is writable either, and says so in one
``RuntimeWarning``.  Only geo6d's kernels are affected (numba's
``config.CACHE_DIR`` is set only while they are decorated).

Kernel helpers: :data:`flat` is the 1-D view of a C-contiguous array inside a kernel (an intrinsic:
numba's own ``ravel`` compiles a shape-normalising routine on first use, a visible share of the
first ``geo6d.sample``'s compile); with the JIT off it is numpy's ``reshape(-1)``.

Kernels are compiled lazily, once per dtype signature: the validated
wrappers pass only C-contiguous float32 or float64 arrays, so each kernel
has at most two specialisations.  numba also types an array's read-only flag:
:func:`kernel_array` gives the small arguments (poses, cameras) one type whatever
the caller's flags, so that a read-only ``R`` (``LINEMOD_K``, a frozen record) does not compile
the same kernel again.  Setting ``NUMBA_DISABLE_JIT=1`` runs the
very same kernels as plain Python (the test suite does this once in CI).

Loop-carried integers and flags start as ``np.int64(0)`` / ``np.bool_(False)``, not ``0`` / ``False``
(``tests/test_kernel_typing.py`` checks every kernel): numba types a bare literal as its own
literal type, and a counter that starts as ``Literal[int](0)`` and becomes ``int64`` in the loop
makes type inference pass over the whole kernel once more per loop level (its typing rounds:
four instead of two for ``sample``'s kernel, 0.2 s each of the first sample's compile, issue 19).
The same holds for a literal passed to an inlined helper's loop-carried argument.
"""
from __future__ import annotations

import contextlib
import functools
import os
import stat
import tempfile
import types
import warnings

import numba
import numba.extending

__all__ = ["jit", "jit_parallel", "ParallelKernel", "prange", "NUMBA_VERSION", "threads",
           "parallel_allowed", "compiled_kernels", "compile_seconds", "flat", "kernel_array"]

NUMBA_VERSION: str = numba.__version__
prange = numba.prange

if not (os.environ.get("NUMBA_THREADING_LAYER") or os.environ.get("NUMBA_THREADING_LAYER_PRIORITY")):
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

#: The process that imported geo6d; see :func:`parallel_allowed`.
_IMPORT_PID = os.getpid()

_POLICY = dict(cache=True, nogil=True, error_model="numpy", fastmath=False)


#: The fallback cache folder once chosen ("" until needed; None: compile without a cache).
_FALLBACK_CACHE: str | None = ""


def _private_dir(path: str) -> bool:
    """Whether ``path`` is a real folder of ours that nobody else can write (POSIX), and writable."""
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.lstat(path)
        if not stat.S_ISDIR(st.st_mode):
            return False
        if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
            return False  # another user's folder could hold planted machine code
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def _fallback_cache() -> str | None:
    """The writable cache folder used when numba has none, chosen (and warned about) once."""
    global _FALLBACK_CACHE
    if _FALLBACK_CACHE == "":
        uid = os.getuid() if hasattr(os, "getuid") else "user"
        path: str | None = os.path.join(tempfile.gettempdir(), f"geo6d-numba-cache-{uid}")
        if not _private_dir(path):
            try:
                path = tempfile.mkdtemp(prefix="geo6d-numba-cache-")
            except OSError:
                path = None
        _FALLBACK_CACHE = path
        where = (f"caching geo6d's compiled kernels in {path}" if path else
                 "compiling geo6d's kernels without a cache (every process compiles on first use)")
        warnings.warn(f"numba cannot write its cache next to geo6d or in the user cache folder; {where}. "
                      "Set NUMBA_CACHE_DIR to a writable folder to choose where.", RuntimeWarning,
                      stacklevel=2)
    return _FALLBACK_CACHE


#: The modules whose kernels other modules' kernels inline or call (their machine code is copied into
#: the caller's).  numba stamps a kernel's cache with its own file only, so an edit to one of these
#: would leave every caller's cached code stale (the old helper, silently: seen when a pose check
#: edited in _validate.py kept running in sample.py's cached kernel); :func:`_stamp_shared_sources`
#: adds their contents to every geo6d kernel's stamp.
SHARED_KERNEL_SOURCES = ("_kernels.py", "_validate.py", "_small_linalg.py", "_numba.py", "metrics/_kernels.py")


@functools.lru_cache(maxsize=None)
def _shared_sources_digest() -> bytes:
    """sha256 over the contents of :data:`SHARED_KERNEL_SOURCES` (as numba hashes a kernel's own file)."""
    import hashlib

    h = hashlib.sha256()
    here = os.path.dirname(os.path.abspath(__file__))
    for name in SHARED_KERNEL_SOURCES:
        h.update(name.encode())
        with open(os.path.join(here, name), "rb") as f:
            h.update(f.read())
    return h.digest()


def _stamp_shared_sources(disp) -> None:
    """Make a cached kernel's index depend on the shared kernel sources too: the index file keeps
    ``(numba's own stamp, digest)``, and a changed digest makes numba recompile (and overwrite) instead of
    loading.  Quietly nothing where numba's cache internals differ (the kernel keeps numba's own stamp)."""
    cache_file = getattr(getattr(disp, "_cache", None), "_cache_file", None)
    if cache_file is not None and hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = (cache_file._source_stamp, _shared_sources_digest())


def _njit(func, options: dict):
    """``numba.njit(**options)(func)``; with ``cache=True`` and no writable cache, see the module doc.
    Cached kernels' indexes also depend on the shared kernel sources (:func:`_stamp_shared_sources`)."""
    disp = _njit_with_fallback(func, options)
    if options.get("cache"):
        _stamp_shared_sources(disp)
    return disp


def _njit_with_fallback(func, options: dict):
    try:
        return numba.njit(**options)(func)
    except RuntimeError as exc:
        if not options.get("cache") or "cannot cache function" not in str(exc):
            raise
    path = _fallback_cache()
    if path is not None:
        previous = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = path  # read when the cache locator is made, i.e. right here
        try:
            return numba.njit(**options)(func)
        except RuntimeError as exc:
            if "cannot cache function" not in str(exc):
                raise
        finally:
            numba.config.CACHE_DIR = previous
    return numba.njit(**{**options, "cache": False})(func)


def jit(func=None, **overrides):
    """``numba.njit`` with the package policy; usable bare or with overrides."""
    options = {**_POLICY, **overrides}
    if func is None:
        return lambda f: _njit(f, options)
    return _njit(func, options)


class ParallelKernel:
    """A ``prange`` kernel compiled twice: ``parallel`` and its serial twin ``serial``.

    Calling it runs ``parallel`` when :func:`parallel_allowed`, else
    ``serial`` (a forked child: GNU OpenMP does not survive ``fork``).  The
    twin is the same Python function with ``prange`` running as ``range``, so
    it does the same work items in the same order and gives the same bits; a
    caller that knows a call is too small to pay for a thread wake-up may call
    ``serial`` directly.  The twin is a copy of the function renamed
    ``<name>__serial``: numba's cache files are named after the function and
    do not record ``parallel``, so the two must not share a name.
    """

    def __init__(self, func, options: dict):
        twin = types.FunctionType(func.__code__, func.__globals__, func.__name__, func.__defaults__,
                                  func.__closure__)
        twin.__qualname__ = f"{func.__qualname__}__serial"
        twin.__doc__ = func.__doc__
        twin.__module__ = func.__module__
        self.py_func = func
        self.parallel = _njit(func, {**options, "parallel": True})
        self.serial = _njit(twin, {k: v for k, v in options.items() if k != "parallel"})
        functools.update_wrapper(self, func)

    def __call__(self, *args):
        if parallel_allowed():
            return self.parallel(*args)
        return self.serial(*args)

    def __repr__(self) -> str:
        return f"ParallelKernel({self.py_func.__qualname__})"


def jit_parallel(func=None, **overrides):
    """Like :func:`jit` with ``parallel=True``, as a :class:`ParallelKernel` (serial when forked)."""
    options = {**_POLICY, **overrides}
    if func is None:
        return lambda f: ParallelKernel(f, options)
    return ParallelKernel(func, options)


def _flat_naive(a):
    """The 1-D view of a C-contiguous array (``a.reshape(-1)``): :func:`flat`'s JIT-off twin and oracle."""
    return a.reshape(-1)


@numba.extending.intrinsic
def _flat_intrinsic(typingctx, a):
    # The same view built directly from a's data pointer, size and meminfo.  numba's own
    # ravel/reshape go through a compiled shape-normalising routine that costs ~0.2 s of the
    # first sample's compile (issue 19); this emits a few instructions and compiles nothing.
    if not (isinstance(a, numba.types.Array) and a.layout == "C"):
        return None  # numba then reports no matching signature
    sig = a.copy(ndim=1, layout="C")(a)

    def codegen(context, builder, sig, args):
        from numba.core import cgutils
        from numba.core.imputils import impl_ret_borrowed
        from numba.np.arrayobj import make_array, populate_array

        src = make_array(sig.args[0])(context, builder, args[0])
        dst = make_array(sig.return_type)(context, builder)
        size = context.get_constant(numba.types.intp, 1)
        for extent in cgutils.unpack_tuple(builder, src.shape):
            size = builder.mul(size, extent)
        populate_array(dst, data=src.data, shape=cgutils.pack_array(builder, [size]),
                       strides=cgutils.pack_array(builder, [src.itemsize]), itemsize=src.itemsize,
                       meminfo=src.meminfo, parent=src.parent)
        return impl_ret_borrowed(context, builder, sig.return_type, dst._getvalue())

    return sig, codegen


def kernel_array(a):
    """``a`` itself where it is writable and C-contiguous, else a C-contiguous copy: numba compiles a
    specialisation per layout and read-only flag, so a read-only or strided argument would compile the
    same kernel once more on first use (seconds).  For small arguments (a copy costs nanoseconds),
    not for images."""
    flags = a.flags
    return a if flags.writeable and flags.c_contiguous else a.copy(order="C")


#: ``flat(a)``: the 1-D view of a C-contiguous array, for kernels (``a.reshape(-1)`` with the JIT off).
flat = _flat_naive if numba.config.DISABLE_JIT else _flat_intrinsic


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
    should not each start threads anyway.  Every :class:`ParallelKernel`
    then runs its serial twin, which gives the same bits.  Within a process, parallel kernels
    use numba's setting for the calling thread (``numba.set_num_threads``,
    ``NUMBA_NUM_THREADS``, :func:`threads`).
    """
    return os.getpid() == _IMPORT_PID


def _dispatchers():
    """``(name, dispatcher)`` of every kernel of the imported geo6d modules, each variant of a
    :class:`ParallelKernel` as ``"module.function[parallel]"`` / ``"[serial]"``, re-exports once (at home)."""
    import sys

    from numba.core.registry import CPUDispatcher

    for name, mod in list(sys.modules.items()):
        if not (name == "geo6d" or name.startswith("geo6d.")) or mod is None:
            continue
        for obj in list(vars(mod).values()):
            if isinstance(obj, ParallelKernel):
                pairs = ((obj.parallel, "[parallel]"), (obj.serial, "[serial]"))
            elif isinstance(obj, CPUDispatcher):
                pairs = ((obj, ""),)
            else:
                continue
            for disp, tag in pairs:
                if disp.py_func.__module__ == name:
                    yield f"{name}.{obj.py_func.__name__}{tag}", disp


def compiled_kernels() -> dict[str, int]:
    """The kernels of the imported geo6d modules that this process has compiled or loaded from the cache.

    ``{"module.function": number of specialisations}``; a :class:`ParallelKernel` appears as
    ``"module.function[parallel]"`` and ``"module.function[serial]"``, each only once that
    variant has run.  For auditing what a call costs on first use (``benchmarks.bench_cold``,
    ``tests/test_numba_cache.py``): a call should compile only the kernels it uses, once per dtype.
    """
    return {name: len(disp.signatures) for name, disp in _dispatchers() if disp.signatures}


def compile_seconds() -> dict[str, dict[str, float]]:
    """Where this process's compile time went, per kernel it compiled (not those loaded from the cache).

    ``{"module.function": {"typing": s, "lowering": s, "total": s}}``, summed over its
    specialisations, from numba's own pass timings: *typing* is type inference (which also
    compiles any non-inlined kernel the kernel calls), *lowering* is code generation, LLVM's
    optimisation included, *total* every pass.  The part of a first call that is in none of these
    is numba's one-time start-up in the process (its target, registries and LLVM) and the call
    itself.  For the cold-start benchmark (``benchmarks.bench_cold``, issue 19).
    """
    out: dict[str, dict[str, float]] = {}
    for name, disp in _dispatchers():
        for cres in list(disp.overloads.values()):
            passes = (getattr(cres, "metadata", None) or {}).get("pipeline_times", {}).get("nopython")
            if not passes:  # loaded from the cache: nothing was compiled
                continue
            row = out.setdefault(name, {"typing": 0.0, "lowering": 0.0, "total": 0.0})
            for key, timing in passes.items():
                row["total"] += timing.run
                if key.endswith("nopython_type_inference"):
                    row["typing"] += timing.run
                elif key.endswith("native_lowering"):
                    row["lowering"] += timing.run
    return out
