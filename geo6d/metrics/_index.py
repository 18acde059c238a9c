"""The exact nearest-neighbour index of a model (:class:`ModelIndex`) and its cache.

Private module: :class:`ModelIndex` and :func:`model_index` are public as
``geo6d.metrics.ModelIndex`` / ``geo6d.metrics.model_index``.
"""
from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from typing import Any

import numpy as np

from geo6d import _validate as _v
from geo6d.metrics import _kernels as _k

__all__ = ["ModelIndex", "model_index"]


class ModelIndex:
    """Exact nearest-neighbour index over one object's model points (object frame).

    Built once per model and reused for every pose: a uniform grid (about
    ``cells_per_point`` cells per point) for queries near the model and a
    k-d tree (leaves of ``leaf_size`` points) for queries far from it.  Both
    return the exact nearest point — the same squared distance
    ``dx² + dy² + dz²`` (float64) a brute-force search finds.  ADD-S also
    uses a finer grid over the padded model box that lists per cell every
    point that can be nearest to a query in it (exact too); its cells are
    built as the queries of ADD-S calls first reach them, so the first call
    on a model pays only for the cells its poses touch.

    Parameters
    ----------
    points : (m, 3) float32/float64 array, metres
        Model points in the object frame; finite, m ≥ 1.
    leaf_size : int
        Points per k-d tree leaf.
    cells_per_point : float
        Grid resolution: the grid has at most ``cells_per_point × m`` cells.

    Attributes
    ----------
    points : (m, 3) array
        The model points (read-only copy, input dtype).
    dtype : numpy.dtype
        The model points' float dtype.
    """

    _MAX_COLUMNS = 36   # grid columns scanned before the k-d tree is preferred (measured)
    _CHUNK = 4096       # points per parallel work item (fixed: results do not depend on B)
    _CAND_PAD = 0.25    # candidate grid: box padding, fraction of the model's largest extent
    _CAND_CELLS = 16    # candidate grid: cells per model point (fewer make the first call quicker
                        # and every later one slower; benchmarks: adds, real models)
    _CAND_MAX_CELLS = 250_000  # ... at most (bounds its memory: 16 bytes per cell)
    _CAND_CAP = 64      # candidate grid: longest list kept (longer cells use the search)
    _SERIAL = 100_000   # ADD-S queries (B × m) below which one thread is faster: less work than
                        # waking a second thread costs on a loaded machine (benchmarks: adds)
    _SERIAL_CELLS = 256  # candidate cells built below which one thread is faster (the same reason)

    def __init__(self, points: Any, *, leaf_size: int = 16, cells_per_point: float = 2.0):
        pts = _v.points(points, "model_points")
        if not isinstance(leaf_size, (int, np.integer)) or leaf_size < 1:
            raise ValueError(f"expected a positive integer 'leaf_size', got {leaf_size!r}")
        cells_per_point = _v.positive_scalar(cells_per_point, "cells_per_point")
        self.dtype = pts.dtype
        self.points = pts.copy()
        self.points.flags.writeable = False
        p = pts.astype(np.float64)
        m = p.shape[0]
        origin = p.min(axis=0)
        ext = p.max(axis=0) - origin
        h = _cell_size(ext, max(1.0, cells_per_point * m))
        inv_h = 1.0 / h
        dims = (np.floor(ext * inv_h) + 1).astype(np.int64)
        # The kernels' cell rule (_kernels._cell), vectorised: floor((x - o) * inv_h), clamped.
        cell = np.clip(np.floor((p - origin) * inv_h), 0, dims - 1).astype(np.int64)
        ids = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
        order = np.argsort(ids, kind="stable")
        counts = np.bincount(ids, minlength=int(np.prod(dims)))
        offsets = np.zeros(counts.size + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        gp = np.ascontiguousarray(p[order])
        perm, lo, hi, start, end, left, right = _k._build_kdtree(gp, int(leaf_size))
        self._order = order  # grid index -> input index
        self._grid = (gp, origin, inv_h, dims, offsets)
        self._tree = (perm, np.ascontiguousarray(gp[perm]), lo, hi, start, end, left, right)
        self._cand_box = (origin, ext)
        self._cand = None  # ADD-S's candidate grid: its cells are built as queries reach them

    def __len__(self) -> int:
        return self.points.shape[0]

    def __repr__(self) -> str:
        return f"ModelIndex({len(self)} points, {self.dtype})"

    def _args(self) -> tuple:
        gp, origin, inv_h, dims, offsets = self._grid
        perm, tp, lo, hi, start, end, left, right = self._tree
        return (gp, origin, inv_h, dims, offsets, perm, tp, lo, hi, start, end, left, right,
                self._MAX_COLUMNS)

    def nearest(self, queries: Any) -> tuple[np.ndarray, np.ndarray]:
        """Exact nearest model point to each query (object frame).

        Parameters
        ----------
        queries : (n, 3) float array, metres

        Returns
        -------
        distances : (n,) float64
            ``min_j ||q − p_j||``.
        indices : (n,) int64
            Row of ``points`` attaining it (ties: any one of the tied rows).
        """
        q = _v.points(queries, "queries", min_points=0).astype(np.float64)
        dist = np.empty(q.shape[0], dtype=np.float64)
        idx = np.empty(q.shape[0], dtype=np.int64)
        if q.shape[0]:
            _k._nearest_kernel(q, *self._args(), self._CHUNK, dist, idx)
        return dist, self._order[idx]

    def _candidate_grid(self) -> tuple:
        """The candidate grid of ADD-S (see ``_kernels._cell_candidates``) as it stands.

        It covers the model's box padded by ``_CAND_PAD`` × its largest extent
        (where the queries of plausible poses fall) with about ``_CAND_CELLS``
        cells per point, at most ``_CAND_MAX_CELLS`` cells (fewer when the
        kernels run as plain Python).  Returns ``(origin, 1 / h, dims, ranges,
        rows)``: cell c's candidates are ``rows[ranges[c, 0]:ranges[c, 1]]``;
        ``ranges[c, 1] < 0`` while the cell is not built, and a built cell with
        an empty range (its list was too long) is left to the search.  Its
        size and which cells are built affect speed only: a query outside the
        grid, or in a cell without a list, takes the exact search instead.
        """
        if self._cand is None:
            origin, ext = self._cand_box
            top = float(ext.max())
            pad = self._CAND_PAD * top if top > 0.0 else 1.0
            cext = ext + 2.0 * pad
            max_cells = self._CAND_MAX_CELLS if not _numba_disabled() else 512
            ch = _cell_size(cext, max(1.0, min(self._CAND_CELLS * len(self), max_cells)))
            cdims = (np.floor(cext / ch) + 1).astype(np.int64)
            ranges = np.zeros((int(np.prod(cdims)), 2), dtype=np.int64)
            ranges[:, 1] = -1
            # Attribute assignment is atomic: threads sharing the index each see one whole state.
            self._cand = (origin - pad, 1.0 / ch, cdims, ranges, np.empty((0, 3)), ch)
        return self._cand[:5]

    def _candidates(self, cells: np.ndarray | None = None) -> tuple:
        """Build the candidate lists of ``cells`` (default: every cell); the grid as :meth:`_candidate_grid`.

        Cells already built are skipped.  The lists of the new cells are
        appended to the rows; the grid is replaced as a whole (never changed
        in place), so a concurrent ADD-S call keeps searching the state it
        started with — two threads building at once may lose one's new cells,
        which costs time only.
        """
        co, cinv_h, cdims, ranges, rows = self._candidate_grid()
        ch = self._cand[5]
        if cells is None:
            cells = np.flatnonzero(ranges[:, 1] < 0)
        else:
            cells = cells[ranges[cells, 1] < 0]
        if cells.size == 0:
            return self._cand[:5]
        cap = self._CAND_CAP
        _, tp, lo, hi, start, end, left, right = self._tree
        out = np.empty((cells.size, cap), dtype=np.int32)
        counts = np.zeros(cells.size, dtype=np.int64)
        kernel = _k._candidate_lists.serial if cells.size < self._SERIAL_CELLS else _k._candidate_lists
        kernel(cells, co, ch, cdims, tp, lo, hi, start, end, left, right, cap, out, counts)
        new_rows = tp[out[np.arange(cap) < counts[:, None]]]
        ranges = ranges.copy()
        first = rows.shape[0] + np.cumsum(counts) - counts
        ranges[cells, 0] = first
        ranges[cells, 1] = first + counts
        rows = np.concatenate([rows, new_rows]) if rows.shape[0] else np.ascontiguousarray(new_rows)
        self._cand = (co, cinv_h, cdims, ranges, rows, ch)
        return self._cand[:5]

    def _adds_args(self, A: np.ndarray | None = None, b: np.ndarray | None = None) -> tuple:
        """The arrays the ADD-S kernels search: grid, k-d tree, column limit, candidate grid.

        With the queries' poses ``A``, ``b`` (see :meth:`_mean_nn`), the
        candidate cells the queries fall in are built first (each cell once
        per index); without them, the whole candidate grid is.
        """
        if A is None:
            return self._args() + self._candidates()
        co, cinv_h, cdims, ranges, _ = self._candidate_grid()
        mark = np.zeros(ranges.shape[0], dtype=np.uint8)
        gp = self._grid[0]
        kernel = _k._touched_cells.serial if A.shape[0] * len(self) < self._SERIAL else _k._touched_cells
        kernel(A, b, gp, co, cinv_h, cdims, ranges, self._CHUNK, mark)
        return self._args() + self._candidates(np.flatnonzero(mark))

    def _mean_nn(self, A: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(B,) mean over model points p of min_j ||A p + b − p_j|| (float64)."""
        m = len(self)
        n_chunks = (m + self._CHUNK - 1) // self._CHUNK
        partial = np.zeros((A.shape[0], n_chunks), dtype=np.float64)
        if A.shape[0]:
            kernel = _k._adds_kernel.serial if A.shape[0] * m < self._SERIAL else _k._adds_kernel
            kernel(A, b, self._adds_args(A, b), self._CHUNK, partial)
        return partial.sum(axis=1) / m


def _numba_disabled() -> bool:
    """Whether the kernels run as plain Python (NUMBA_DISABLE_JIT=1)."""
    import numba

    return bool(numba.config.DISABLE_JIT)


def _cell_size(ext: np.ndarray, target: float) -> float:
    """About the smallest cell size h with prod(floor(ext / h) + 1) <= target (bisection)."""
    top = float(ext.max())
    if top == 0.0:
        return 1.0  # every point coincides: one cell of any size
    ex, ey, ez = (float(e) for e in ext)  # Python floats: numpy scalars would make each step far dearer
    lo, hi = top * 1e-9, top * 2.0
    for _ in range(80):
        mid = math.sqrt(lo * hi)
        if (math.floor(ex / mid) + 1.0) * (math.floor(ey / mid) + 1.0) * (math.floor(ez / mid) + 1.0) > target:
            lo = mid
        else:
            hi = mid
    return hi


_INDEX_CACHE: "OrderedDict[tuple, ModelIndex]" = OrderedDict()
_INDEX_CACHE_SIZE = 64


def model_index(points: Any) -> ModelIndex:
    """The :class:`ModelIndex` of ``points``, built once and cached.

    The cache (the 64 most recently used models) is keyed by the points'
    content (a BLAKE2 digest of dtype, shape and bytes), so passing the same
    model array for every pose, or an equal copy of it, never rebuilds it.
    A :class:`ModelIndex` passed in is returned as is.
    """
    if isinstance(points, ModelIndex):
        return points
    pts = _v.points(points, "model_points")
    digest = hashlib.blake2b(pts.tobytes(), digest_size=16).hexdigest()
    key = (pts.dtype.str, pts.shape, digest)
    hit = _INDEX_CACHE.get(key)
    if hit is not None:
        _INDEX_CACHE.move_to_end(key)
        return hit
    idx = ModelIndex(pts)
    _INDEX_CACHE[key] = idx
    while len(_INDEX_CACHE) > _INDEX_CACHE_SIZE:
        _INDEX_CACHE.popitem(last=False)
    return idx
