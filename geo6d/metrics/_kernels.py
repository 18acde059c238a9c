"""numba kernels behind :mod:`geo6d.metrics` (private; inputs are validated by the wrappers).

Every kernel computes in float64 (float32 inputs are widened exactly by the
wrappers) and has a slow numpy twin in ``tests/test_metrics.py``.

The nearest-neighbour search is exact and uses two structures over the
model points in the object frame, both built once per model:

* a uniform grid (about two cells per point, z the fastest cell axis) whose
  cells are contiguous runs of the grid-ordered points; a query with a first
  guess at squared distance ``best`` scans the cells meeting the box
  ``q ± sqrt(best)`` (widened by a margin that covers rounding).  The cell
  rule ``floor((x - o) * (1 / h))`` is monotone in x, so every point that could
  beat the guess is scanned;
* a median-split k-d tree with tight boxes, used when the guess is too loose
  for the grid (queries far from the model: bad poses).  A subtree is
  skipped only when the squared distance from the query to its box is >=
  the best so far; rounding is monotone, so the box distance is a true lower
  bound in floating point.

Either way the result is the exact minimum of ``dx*dx + dy*dy + dz*dz``
over all model points, the value a brute-force loop computes.

ADD-S, which needs only the distance, first tries a third structure: a
candidate grid over the model's padded box that lists, per cell, every point
that can be the nearest neighbour of some point of the cell (see
:func:`_cell_candidates`), so that a query costs one cell lookup and a scan of
a few points.  Queries outside it take the search above; they are the model's
own points moved rigidly, processed in grid order, so the previous query's
neighbour is a tight first guess.  The candidate grid is built lazily: a call
first marks the cells its queries fall in (:func:`_touched_cells`) and builds
the lists of those not built yet (:func:`_candidate_lists`), so a model costs
the cells its poses reach (about a fifth of the grid for 100 poses of a
10k-point model), not the whole padded box.

The helpers are plain ``@jit`` functions, not ``inline="always"``: numba's
IR-level inlining multiplied the compile time of the ``prange`` kernels
(measured 2-5× with an empty cache) while LLVM inlines the small ones anyway
(the steady state measured the same).
"""
from __future__ import annotations

import numpy as np

from geo6d._numba import jit, jit_parallel, prange

#: Candidate-grid build: points gathered around a cell, at most this many times the list cap.
_GATHER = 16

#: Candidate-grid build: cells per parallel work item (scratch arrays are allocated per item).
_CELL_BLOCK = 64

#: :func:`_argsort_stable`: runs of this many keys are insertion-sorted before the merges.
_SORT_RUN = 32


@jit
def _argsort_stable(keys, order, tmp):
    """``order[:] = np.argsort(keys, kind="stable")`` for 1-D float64 ``keys`` without NaN (the kernels'
    keys are coordinates and squared distances of validated points); ``order``, ``tmp``: int64 of the
    same length.  A bottom-up merge sort: runs of _SORT_RUN by insertion, then merges between the two
    buffers, each keeping the left run's key first on ties, so the permutation is the unique stable one,
    numpy's own.  Written here because numba's ``np.argsort(kind="mergesort")`` compiled its sort
    routine in 1.5 s on the first ADD-S of a process with an empty cache (issue 19); this compiles in a fifth of that."""
    n = keys.size
    for lo in range(0, n, _SORT_RUN):
        hi = lo + _SORT_RUN if lo + _SORT_RUN < n else n
        for i in range(lo, hi):
            key = keys[i]
            j = i
            while j > lo and keys[order[j - 1]] > key:  # strict: an equal key stays after
                order[j] = order[j - 1]
                j -= 1
            order[j] = i
    src, dst = order, tmp
    in_tmp = np.bool_(False)
    width = np.int64(_SORT_RUN)
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = lo + width if lo + width < n else n
            hi = lo + 2 * width if lo + 2 * width < n else n
            i, j = lo, mid
            for k in range(lo, hi):
                if j < hi and (i >= mid or keys[src[j]] < keys[src[i]]):
                    dst[k] = src[j]
                    j += 1
                else:
                    dst[k] = src[i]
                    i += 1
        src, dst = dst, src
        in_tmp = not in_tmp
        width *= 2
    if in_tmp:
        for k in range(n):
            order[k] = tmp[k]


#: Depth of the traversal stack: a median-split tree over 2**40 points has depth < 40
#: and the stack holds at most one pending sibling per level (plus the root).
_STACK = 128


@jit
def _build_kdtree(pts, leaf_size):
    """Median-split k-d tree over ``pts`` (m, 3) float64.

    Returns ``perm`` (m,) int64 (tree order -> input index) and per node
    ``lo``/``hi`` (n, 3) bounding boxes, ``start``/``end`` (n,) ranges into
    tree order, ``left``/``right`` (n,) children (-1 for leaves).
    """
    m = pts.shape[0]
    max_nodes = 2 * m + 1
    lo = np.empty((max_nodes, 3), dtype=np.float64)
    hi = np.empty((max_nodes, 3), dtype=np.float64)
    start = np.empty(max_nodes, dtype=np.int64)
    end = np.empty(max_nodes, dtype=np.int64)
    left = np.empty(max_nodes, dtype=np.int64)
    right = np.empty(max_nodes, dtype=np.int64)
    perm = np.empty(m, dtype=np.int64)
    # loops, not np.full / np.arange().astype / a slice's copy(): routines less to compile on the first
    # ADD-S (with the argsort below, this kernel's compile went from 3.0-3.5 s to 1.4-1.5 s)
    for i in range(max_nodes):
        left[i] = -1
        right[i] = -1
    for i in range(m):
        perm[i] = i

    todo = np.empty(max_nodes, dtype=np.int64)
    n_nodes = np.int64(1)
    start[0] = 0
    end[0] = m
    n_todo = np.int64(1)
    todo[0] = 0
    while n_todo > 0:
        n_todo -= 1
        node = todo[n_todo]
        s = start[node]
        e = end[node]
        for k in range(3):
            lo[node, k] = np.inf
            hi[node, k] = -np.inf
        for i in range(s, e):
            p = perm[i]
            for k in range(3):
                v = pts[p, k]
                if v < lo[node, k]:
                    lo[node, k] = v
                if v > hi[node, k]:
                    hi[node, k] = v
        if e - s <= leaf_size:
            continue
        dim = np.int64(0)
        width = hi[node, 0] - lo[node, 0]
        for k in range(1, 3):
            w = hi[node, k] - lo[node, k]
            if w > width:
                width = w
                dim = k
        if width == 0.0:  # all points coincide: splitting cannot separate them
            continue
        keys = np.empty(e - s, dtype=np.float64)
        for i in range(s, e):
            keys[i - s] = pts[perm[i], dim]
        order = np.empty(e - s, dtype=np.int64)
        seg = np.empty(e - s, dtype=np.int64)  # the sort's scratch, then the node's slice of perm
        _argsort_stable(keys, order, seg)  # stable: deterministic trees
        for i in range(e - s):
            seg[i] = perm[s + i]
        for i in range(e - s):
            perm[s + i] = seg[order[i]]
        mid = (s + e) // 2
        a = n_nodes
        b = n_nodes + 1
        n_nodes += 2
        start[a] = s
        end[a] = mid
        start[b] = mid
        end[b] = e
        left[node] = a
        right[node] = b
        todo[n_todo] = b
        todo[n_todo + 1] = a
        n_todo += 2
    return (perm, lo[:n_nodes].copy(), hi[:n_nodes].copy(), start[:n_nodes].copy(),
            end[:n_nodes].copy(), left[:n_nodes].copy(), right[:n_nodes].copy())


@jit
def _box_dist2(qx, qy, qz, lo, hi, node):
    """Squared distance from q to the box of ``node`` (0 inside): a lower bound."""
    d = 0.0
    v = lo[node, 0] - qx
    if v > 0.0:
        d += v * v
    else:
        v = qx - hi[node, 0]
        if v > 0.0:
            d += v * v
    v = lo[node, 1] - qy
    if v > 0.0:
        d += v * v
    else:
        v = qy - hi[node, 1]
        if v > 0.0:
            d += v * v
    v = lo[node, 2] - qz
    if v > 0.0:
        d += v * v
    else:
        v = qz - hi[node, 2]
        if v > 0.0:
            d += v * v
    return d


@jit
def _scan_rows(qx, qy, qz, pts, lo, hi, best, besti):
    """Closest of pts[lo:hi] to q if it beats ``best`` (squared distances); both searches scan with it."""
    for j in range(lo, hi):
        dx = qx - pts[j, 0]
        dy = qy - pts[j, 1]
        dz = qz - pts[j, 2]
        d = dx * dx + dy * dy + dz * dz
        if d < best:
            best = d
            besti = j
    return best, besti


@jit
def _nn_search(qx, qy, qz, best, besti, tp, lo, hi, start, end, left, right, stack, stack_lb):
    """Exact nearest point of ``tp`` (tree order) to q, improving on (best, besti).

    ``best`` is a squared distance already achieved by point ``besti`` (or
    inf / -1).  Returns the final (best squared distance, tree index).
    """
    stack[0] = 0
    stack_lb[0] = _box_dist2(qx, qy, qz, lo, hi, 0)
    top = np.int64(1)
    while top > 0:
        top -= 1
        node = stack[top]
        if stack_lb[top] >= best:
            continue
        a = left[node]
        if a < 0:
            best, besti = _scan_rows(qx, qy, qz, tp, start[node], end[node], best, besti)
            continue
        b = right[node]
        da = _box_dist2(qx, qy, qz, lo, hi, a)
        db = _box_dist2(qx, qy, qz, lo, hi, b)
        # Push the farther child first so that the nearer one is searched first.
        if da <= db:
            if db < best:
                stack[top] = b
                stack_lb[top] = db
                top += 1
            if da < best:
                stack[top] = a
                stack_lb[top] = da
                top += 1
        else:
            if da < best:
                stack[top] = a
                stack_lb[top] = da
                top += 1
            if db < best:
                stack[top] = b
                stack_lb[top] = db
                top += 1
    return best, besti


@jit
def _cell(x, o, inv_h, n):
    """Cell index of coordinate x on one axis: floor((x - o) * inv_h) clamped to [0, n-1].

    Monotone non-decreasing in x (fp subtraction and multiplication by a
    positive constant are monotone), which is what makes the grid search exact.
    """
    v = np.floor((x - o) * inv_h)
    if v < 0.0:
        return 0
    if v > n - 1:
        return n - 1
    return int(v)


@jit
def _hybrid_nn(qx, qy, qz, best, besti, gp, origin, inv_h, dims, offsets, t2g,
               tp, lo, hi, start, end, left, right, stack, stack_lb, max_columns):
    """Exact nearest model point (grid index) to q, given a first guess (best, besti).

    The grid cells scanned are those meeting the box [q - r, q + r], r =
    sqrt(best), widened by a margin that covers the rounding of r and of the
    cell arithmetic: a point that can beat ``best`` lies in that slab on every
    axis and, the cell rule being monotone, in a scanned cell.  z is the
    fastest cell axis, so each (ix, iy) column is one contiguous run of
    ``gp``.  A tight guess means a few columns; a loose one (a query far from
    the model, e.g. a bad pose) goes to the k-d tree instead.
    """
    r = np.sqrt(best)
    mr = 1e-9 * r + 1e-300
    ox = origin[0]
    oy = origin[1]
    oz = origin[2]
    mx = mr + 1e-12 * (abs(qx) + abs(ox))
    my = mr + 1e-12 * (abs(qy) + abs(oy))
    nx = dims[0]
    ny = dims[1]
    nz = dims[2]
    lx = _cell(qx - r - mx, ox, inv_h, nx)
    hx = _cell(qx + r + mx, ox, inv_h, nx)
    ly = _cell(qy - r - my, oy, inv_h, ny)
    hy = _cell(qy + r + my, oy, inv_h, ny)
    if (hx - lx + 1) * (hy - ly + 1) > max_columns:
        b2, ti = _nn_search(qx, qy, qz, best, np.int64(-1), tp, lo, hi, start, end, left, right,
                            stack, stack_lb)
        if ti >= 0:
            return b2, t2g[ti]
        return best, besti
    mz = mr + 1e-12 * (abs(qz) + abs(oz))
    lz = _cell(qz - r - mz, oz, inv_h, nz)
    hz = _cell(qz + r + mz, oz, inv_h, nz)
    for ix in range(lx, hx + 1):
        for iy in range(ly, hy + 1):
            base = (ix * ny + iy) * nz
            best, besti = _scan_rows(qx, qy, qz, gp, offsets[base + lz], offsets[base + hz + 1], best, besti)
    return best, besti


@jit_parallel
def _nearest_kernel(queries, gp, origin, inv_h, dims, offsets, t2g, tp, lo, hi, start, end,
                    left, right, max_columns, chunk, dist, index):
    """For each query (n, 3) the exact nearest model point: distance and grid index.

    Queries are processed in fixed chunks; within a chunk the previous
    query's neighbour is the first guess (exact whatever the guess).
    """
    n = queries.shape[0]
    n_chunks = (n + chunk - 1) // chunk
    for c in prange(n_chunks):
        stack = np.empty(_STACK, dtype=np.int64)
        stack_lb = np.empty(_STACK, dtype=np.float64)
        prev = np.int64(0)
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            qx = queries[i, 0]; qy = queries[i, 1]; qz = queries[i, 2]
            dx = qx - gp[prev, 0]; dy = qy - gp[prev, 1]; dz = qz - gp[prev, 2]
            best, besti = _hybrid_nn(qx, qy, qz, dx * dx + dy * dy + dz * dz, prev, gp, origin,
                                     inv_h, dims, offsets, t2g, tp, lo, hi, start, end, left, right,
                                     stack, stack_lb, max_columns)
            dist[i] = np.sqrt(best)
            index[i] = besti
            prev = besti


# --------------------------------------------------------------------------- candidate grid
#
# A second, finer grid over the model's box padded on every side stores, per
# cell, every model point that can be the nearest neighbour of some point of
# the cell (a superset of the Voronoi regions meeting the cell).  A query in
# a listed cell then needs one cell lookup and a scan of a short list, with
# no bound bookkeeping.  Cells whose list would exceed ``cap`` (deep inside a
# round model, where many points are almost equidistant) are left empty and
# such queries take the grid / k-d tree search above.


@jit
def _gather_ball(cx, cy, cz, r2, tp, lo, hi, start, end, left, right, stack, buf, cap):
    """Tree indices of the points with squared distance <= r2 to c into ``buf``.

    Returns the count, or cap + 1 as soon as more than ``cap`` points qualify.
    """
    n = np.int64(0)
    stack[0] = 0
    top = np.int64(1)
    while top > 0:
        top -= 1
        node = stack[top]
        if _box_dist2(cx, cy, cz, lo, hi, node) > r2:
            continue
        a = left[node]
        if a >= 0:
            stack[top] = a
            stack[top + 1] = right[node]
            top += 2
            continue
        for i in range(start[node], end[node]):
            dx = cx - tp[i, 0]
            dy = cy - tp[i, 1]
            dz = cz - tp[i, 2]
            if dx * dx + dy * dy + dz * dz <= r2:
                if n == cap:
                    return cap + 1
                buf[n] = i
                n += 1
    return n


@jit
def _cell_candidates(c, origin, h, dims, tp, lo, hi, start, end, left, right, cap,
                     stack, stack_lb, buf, key, keep):
    """Candidates of cell ``c`` (tree indices into ``keep``); returns their count (0: too many).

    With cell centre z and half-widths w (the cell inflated by a margin that
    covers the rounding of the query's cell rule), a point p can be the
    nearest neighbour of a query x of the cell only if |p - z| <= d0 + 2|w|,
    d0 the nearest-neighbour distance of z (triangle inequality).  Among
    those, p is dropped when a kept point q is closer to every x of the cell
    by more than a margin far above the rounding of dx² + dy² + dz²:
    min_x (|x - p|² - |x - q|²) = |p'|² - |q'|² - 2 Σ_k w_k |p'_k - q'_k|
    with p' = p - z, q' = q - z.  Candidates are visited by increasing |p'|,
    and a point cannot be dominated by a farther one (take x = z), so testing
    against kept points only is as strong as testing every pair.  Exact
    duplicates are kept once.
    """
    ny = dims[1]
    nz = dims[2]
    ix = c // (ny * nz)
    iy = (c // nz) % ny
    iz = c % nz
    zx = origin[0] + (ix + 0.5) * h
    zy = origin[1] + (iy + 0.5) * h
    zz = origin[2] + (iz + 0.5) * h
    wx = 0.5 * h + 1e-9 * (abs(origin[0]) + h * (dims[0] + 1))
    wy = 0.5 * h + 1e-9 * (abs(origin[1]) + h * (dims[1] + 1))
    wz = 0.5 * h + 1e-9 * (abs(origin[2]) + h * (dims[2] + 1))
    rho2 = wx * wx + wy * wy + wz * wz
    rho = np.sqrt(rho2)
    scale = abs(zx) + abs(zy) + abs(zz) + h
    d2, _ = _nn_search(zx, zy, zz, np.inf, np.int64(-1), tp, lo, hi, start, end, left, right,
                       stack, stack_lb)
    r = (np.sqrt(d2) + 2.0 * rho) * (1.0 + 1e-9) + 1e-9 * scale
    n = _gather_ball(zx, zy, zz, r * r, tp, lo, hi, start, end, left, right, stack, buf,
                     buf.shape[0] - 1)
    if n >= buf.shape[0]:
        return 0
    for j in range(n):
        i = buf[j]
        dx = tp[i, 0] - zx
        dy = tp[i, 1] - zy
        dz = tp[i, 2] - zz
        key[j] = dx * dx + dy * dy + dz * dz
    order = np.empty(n, dtype=np.int64)
    _argsort_stable(key[:n], order, np.empty(n, dtype=np.int64))
    k = np.int64(0)
    for jj in range(n):
        i = buf[order[jj]]
        px = tp[i, 0] - zx
        py = tp[i, 1] - zy
        pz = tp[i, 2] - zz
        a = px * px + py * py + pz * pz
        ra = np.sqrt(a)
        dominated = np.bool_(False)
        for t in range(k):
            q = keep[t]
            qx = tp[q, 0] - zx
            qy = tp[q, 1] - zy
            qz = tp[q, 2] - zz
            if tp[q, 0] == tp[i, 0] and tp[q, 1] == tp[i, 1] and tp[q, 2] == tp[i, 2]:
                dominated = True
                break
            bq = qx * qx + qy * qy + qz * qz
            gap = a - bq - 2.0 * (wx * abs(px - qx) + wy * abs(py - qy) + wz * abs(pz - qz))
            margin = 1e-9 * (a + bq + rho2 + (ra + np.sqrt(bq)) * scale)
            if gap > margin:
                dominated = True
                break
        if not dominated:
            if k == cap:
                return 0
            keep[k] = i
            k += 1
    return k


@jit_parallel
def _candidate_lists(cells, origin, h, dims, tp, lo, hi, start, end, left, right, cap, out, counts):
    """Candidate lists of the cells ``cells`` (k,) int64 of the candidate grid, in one pass.

    Row i of ``out`` (k, cap) int32 receives the tree indices of cell
    ``cells[i]``'s candidates in its first ``counts[i]`` entries (0: too many,
    the cell is left to the search).  Cells are processed in fixed blocks of
    ``_CELL_BLOCK``, each with its own scratch arrays; every cell's list
    depends on that cell alone, so the result does not depend on the threads.
    """
    n = cells.shape[0]
    m = tp.shape[0]
    nb = min(m, _GATHER * cap) + 1
    n_blocks = (n + _CELL_BLOCK - 1) // _CELL_BLOCK
    for blk in prange(n_blocks):
        stack = np.empty(_STACK, dtype=np.int64)
        stack_lb = np.empty(_STACK, dtype=np.float64)
        buf = np.empty(nb, dtype=np.int64)
        key = np.empty(nb, dtype=np.float64)
        keep = np.empty(nb, dtype=np.int64)
        for i in range(blk * _CELL_BLOCK, min(n, (blk + 1) * _CELL_BLOCK)):
            k = _cell_candidates(cells[i], origin, h, dims, tp, lo, hi, start, end, left, right,
                                 cap, stack, stack_lb, buf, key, keep)
            counts[i] = k
            for j in range(k):
                out[i, j] = keep[j]


@jit_parallel
def _touched_cells(A, b, gp, corigin, cinv_h, cdims, ranges, chunk, mark):
    """``mark[c] = 1`` for every candidate-grid cell c not yet built that a query falls in.

    The queries are those of :func:`_adds_kernel` (same formula, so the same
    cells); a cell is unbuilt while ``ranges[c, 1] < 0``.  Work items only
    ever write 1, so the marks do not depend on the threads.
    """
    m = gp.shape[0]
    n_chunks = (m + chunk - 1) // chunk
    for w in prange(A.shape[0] * n_chunks):
        k = w // n_chunks
        c = w - k * n_chunks
        a00 = A[k, 0, 0]; a01 = A[k, 0, 1]; a02 = A[k, 0, 2]
        a10 = A[k, 1, 0]; a11 = A[k, 1, 1]; a12 = A[k, 1, 2]
        a20 = A[k, 2, 0]; a21 = A[k, 2, 1]; a22 = A[k, 2, 2]
        b0 = b[k, 0]; b1 = b[k, 1]; b2 = b[k, 2]
        for i in range(c * chunk, min(m, (c + 1) * chunk)):
            px = gp[i, 0]; py = gp[i, 1]; pz = gp[i, 2]
            qx = a00 * px + a01 * py + a02 * pz + b0
            qy = a10 * px + a11 * py + a12 * pz + b1
            qz = a20 * px + a21 * py + a22 * pz + b2
            cell = _candidate_cell(qx, qy, qz, corigin, cinv_h, cdims)
            if cell >= 0 and ranges[cell, 1] < 0:
                mark[cell] = 1


@jit
def _candidate_cell(qx, qy, qz, corigin, cinv_h, cdims):
    """Candidate-grid cell of q (same rule as the build), or -1 outside the grid."""
    vx = np.floor((qx - corigin[0]) * cinv_h)
    vy = np.floor((qy - corigin[1]) * cinv_h)
    vz = np.floor((qz - corigin[2]) * cinv_h)
    if not (vx >= 0.0 and vy >= 0.0 and vz >= 0.0):
        return -1
    if vx >= cdims[0] or vy >= cdims[1] or vz >= cdims[2]:
        return -1
    return (int(vx) * cdims[1] + int(vy)) * cdims[2] + int(vz)


@jit
def _scan_min(qx, qy, qz, cp, s, e):
    """min over rows s <= j < e of ``cp`` of dx*dx + dy*dy + dz*dz (e > s).

    Rows of (x, y, z), not three coordinate arrays: lists average 4-6 points,
    too short to vectorise, and one stream of cache lines per query measured
    faster than three.  Compiled with the package policy (no fastmath): a
    vectorised min under ``fastmath={"nnan", "nsz"}`` was no faster either.
    """
    dx = qx - cp[s, 0]
    dy = qy - cp[s, 1]
    dz = qz - cp[s, 2]
    best = dx * dx + dy * dy + dz * dz
    for j in range(s + 1, e):
        dx = qx - cp[j, 0]
        dy = qy - cp[j, 1]
        dz = qz - cp[j, 2]
        d = dx * dx + dy * dy + dz * dz
        best = min(best, d)
    return best


@jit
def _adds_work(w, A, b, ix, chunk, partial):
    """Work item w = k * n_chunks + c: ``partial[k, c]`` = sum over chunk c of pose k.

    ``ix`` is the index's arrays (grid, k-d tree, candidate grid; see
    ``ModelIndex._adds_args``).  A query in a candidate-grid cell with a list
    (rows ``ranges[cell, 0]:ranges[cell, 1]`` of ``cp``) scans it; any other
    (outside the padded box, in a cell left empty or not built) takes the
    grid / k-d tree search, with the previous such
    query's neighbour and the query's own source point as first guesses.
    """
    (gp, origin, inv_h, dims, offsets, t2g, tp, lo, hi, start, end, left, right, max_columns,
     corigin, cinv_h, cdims, ranges, cp) = ix
    n_chunks = partial.shape[1]
    k = w // n_chunks
    c = w - k * n_chunks
    i0 = c * chunk
    i1 = min(gp.shape[0], i0 + chunk)
    stack = np.empty(_STACK, dtype=np.int64)
    stack_lb = np.empty(_STACK, dtype=np.float64)
    a00 = A[k, 0, 0]; a01 = A[k, 0, 1]; a02 = A[k, 0, 2]
    a10 = A[k, 1, 0]; a11 = A[k, 1, 1]; a12 = A[k, 1, 2]
    a20 = A[k, 2, 0]; a21 = A[k, 2, 1]; a22 = A[k, 2, 2]
    b0 = b[k, 0]; b1 = b[k, 1]; b2 = b[k, 2]
    prev = i0
    s = 0.0
    for i in range(i0, i1):
        px = gp[i, 0]; py = gp[i, 1]; pz = gp[i, 2]
        qx = a00 * px + a01 * py + a02 * pz + b0
        qy = a10 * px + a11 * py + a12 * pz + b1
        qz = a20 * px + a21 * py + a22 * pz + b2
        cell = _candidate_cell(qx, qy, qz, corigin, cinv_h, cdims)
        if cell >= 0 and ranges[cell, 1] > ranges[cell, 0]:
            s += np.sqrt(_scan_min(qx, qy, qz, cp, ranges[cell, 0], ranges[cell, 1]))
            continue
        dx = qx - gp[prev, 0]; dy = qy - gp[prev, 1]; dz = qz - gp[prev, 2]
        best = dx * dx + dy * dy + dz * dz
        besti = prev
        dx = qx - px; dy = qy - py; dz = qz - pz
        d = dx * dx + dy * dy + dz * dz
        if d < best:
            best = d
            besti = i
        best, besti = _hybrid_nn(qx, qy, qz, best, besti, gp, origin, inv_h, dims, offsets,
                                 t2g, tp, lo, hi, start, end, left, right, stack, stack_lb,
                                 max_columns)
        s += np.sqrt(best)
        prev = besti
    partial[k, c] = s


@jit_parallel
def _adds_kernel(A, b, ix, chunk, partial):
    """Partial sums of nearest-neighbour distances for rigidly moved model points.

    For pose k the queries are ``q_i = A[k] @ gp[i] + b[k]`` (the other posed
    copy of the model, mapped into this model's frame), in grid order.  Work
    is split into fixed chunks of ``chunk`` points (independent of the batch
    size and the thread count, so results are bit-identical however the
    batch is cut); ``partial[k, c]`` receives the sum over chunk c.  ``_adds_kernel.serial``
    (the serial twin, see ``geo6d._numba.ParallelKernel``) runs the same items on one thread.
    """
    for w in prange(A.shape[0] * partial.shape[1]):
        _adds_work(w, A, b, ix, chunk, partial)


@jit_parallel
def _add_kernel(dR, dt, pts, out):
    """ADD per pose: mean_i ||dR[k] @ p_i + dt[k]|| with dR = R_est - R_gt, dt = t_est - t_gt."""
    B = dR.shape[0]
    m = pts.shape[0]
    for k in prange(B):
        s = 0.0
        for i in range(m):
            px = pts[i, 0]; py = pts[i, 1]; pz = pts[i, 2]
            x = dR[k, 0, 0] * px + dR[k, 0, 1] * py + dR[k, 0, 2] * pz + dt[k, 0]
            y = dR[k, 1, 0] * px + dR[k, 1, 1] * py + dR[k, 1, 2] * pz + dt[k, 1]
            z = dR[k, 2, 0] * px + dR[k, 2, 1] * py + dR[k, 2, 2] * pz + dt[k, 2]
            s += np.sqrt(x * x + y * y + z * z)
        out[k] = s / m


@jit_parallel
def _add_decomposition_kernel(dR, dt, pts, rot, trans, cross, total):
    """Eq. 7 parts per pose: mean||dR p||², ||dt||², 2 dtᵀ mean(dR p), mean||dR p + dt||²."""
    B = dR.shape[0]
    m = pts.shape[0]
    for k in prange(B):
        sr = 0.0
        sc = 0.0
        st = 0.0
        t0 = dt[k, 0]; t1 = dt[k, 1]; t2 = dt[k, 2]
        for i in range(m):
            px = pts[i, 0]; py = pts[i, 1]; pz = pts[i, 2]
            x = dR[k, 0, 0] * px + dR[k, 0, 1] * py + dR[k, 0, 2] * pz
            y = dR[k, 1, 0] * px + dR[k, 1, 1] * py + dR[k, 1, 2] * pz
            z = dR[k, 2, 0] * px + dR[k, 2, 1] * py + dR[k, 2, 2] * pz
            sr += x * x + y * y + z * z
            sc += x * t0 + y * t1 + z * t2
            ex = x + t0; ey = y + t1; ez = z + t2
            st += ex * ex + ey * ey + ez * ez
        rot[k] = sr / m
        trans[k] = t0 * t0 + t1 * t1 + t2 * t2
        cross[k] = 2.0 * sc / m
        total[k] = st / m


@jit_parallel
def _max_pairwise_kernel(pts):
    """Largest Euclidean distance between two rows of ``pts`` (h, 3); 0 for h < 2."""
    h = pts.shape[0]
    row = np.zeros(h, dtype=np.float64)
    for i in prange(h):
        best = 0.0
        xi = pts[i, 0]; yi = pts[i, 1]; zi = pts[i, 2]
        for j in range(i + 1, h):
            dx = xi - pts[j, 0]; dy = yi - pts[j, 1]; dz = zi - pts[j, 2]
            d = dx * dx + dy * dy + dz * dz
            if d > best:
                best = d
        row[i] = best
    best = 0.0
    for i in range(h):
        if row[i] > best:
            best = row[i]
    return np.sqrt(best)


@jit
def _vocap_kernel(d, max_threshold):
    """YCB-Video toolbox VOCap on ``d``: all n errors sorted ascending, failures as +inf.

    mrec = [0, finite d..., max]; mpre = [0, (1..k)/n, k/n], made non-decreasing
    by a forward running max; area = sum over i with mrec[i] != mrec[i-1] of
    (mrec[i] - mrec[i-1]) * mpre[i]; returned unnormalised (0 when k = 0).
    """
    n = d.shape[0]
    k = np.int64(0)
    while k < n and np.isfinite(d[k]):
        k += 1
    if k == 0:
        return 0.0
    mrec = np.empty(k + 2, dtype=np.float64)
    mpre = np.empty(k + 2, dtype=np.float64)
    mrec[0] = 0.0
    mpre[0] = 0.0
    for j in range(k):
        mrec[j + 1] = d[j]
        mpre[j + 1] = (j + 1.0) / n
    mrec[k + 1] = max_threshold
    mpre[k + 1] = mpre[k]
    for j in range(1, k + 2):
        if mpre[j - 1] > mpre[j]:
            mpre[j] = mpre[j - 1]
    ap = 0.0
    for j in range(1, k + 2):
        if mrec[j] != mrec[j - 1]:
            ap += (mrec[j] - mrec[j - 1]) * mpre[j]
    return ap


@jit_parallel
def _rotation_angle_kernel(Ra, Rb, out):
    """Angle (radians) of Raᵀ Rb per pose, as atan2(sin, cos) for accuracy at 0 and π."""
    B = Ra.shape[0]
    for k in prange(B):
        M = np.zeros((3, 3), dtype=np.float64)
        for i in range(3):
            for j in range(3):
                v = 0.0
                for l in range(3):
                    v += Ra[k, l, i] * Rb[k, l, j]
                M[i, j] = v
        c = 0.5 * (M[0, 0] + M[1, 1] + M[2, 2] - 1.0)
        sx = M[2, 1] - M[1, 2]
        sy = M[0, 2] - M[2, 0]
        sz = M[1, 0] - M[0, 1]
        s = 0.5 * np.sqrt(sx * sx + sy * sy + sz * sz)
        out[k] = np.arctan2(s, c)
