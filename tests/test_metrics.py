"""Tests of geo6d.metrics against independent computations.

Oracles: brute-force O(m²) nearest neighbours (numpy, in the camera frame as
bop_toolkit does, and in the object frame with the kernels' formula),
scipy cKDTree / pdist / Rotation, a step-by-step numpy transcription of the
YCB-Video toolbox's VOCap, and hand-worked values.
"""
from __future__ import annotations

import json
from pathlib import Path

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

import geo6d.metrics as M
from geo6d.metrics import _kernels as K

DATA = Path("/work/shared/data")
YCB_MODELS = DATA / "ycbv_original" / "models"
LMO_MODELS = DATA / "lmo" / "models_eval"

SETTINGS = settings(max_examples=25, deadline=None)
#: The suite also runs once with NUMBA_DISABLE_JIT=1 (kernels as plain Python): shrink sizes there.
NO_JIT = bool(numba.config.DISABLE_JIT)


# --------------------------------------------------------------------------- oracles (_naive twins)


def _posed(R, t, p):
    return p @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)


def _add_naive(R_est, t_est, R_gt, t_gt, p):
    return float(np.linalg.norm(_posed(R_est, t_est, p) - _posed(R_gt, t_gt, p), axis=1).mean())


def _adds_naive(R_est, t_est, R_gt, t_gt, p, direction="gt_to_pred"):
    """Brute force in the camera frame: full distance matrix, min per query."""
    pe, pg = _posed(R_est, t_est, p), _posed(R_gt, t_gt, p)
    queries, refs = (pg, pe) if direction == "gt_to_pred" else (pe, pg)
    d = np.linalg.norm(queries[:, None, :] - refs[None, :, :], axis=2)
    return float(d.min(axis=1).mean())


def _nn_naive(q, p):
    """Brute-force nearest neighbour with the kernels' exact formula dx*dx + dy*dy + dz*dz."""
    q = np.asarray(q, np.float64)
    p = np.asarray(p, np.float64)
    dx = q[:, None, 0] - p[None, :, 0]
    dy = q[:, None, 1] - p[None, :, 1]
    dz = q[:, None, 2] - p[None, :, 2]
    d2 = dx * dx + dy * dy + dz * dz
    return np.sqrt(d2.min(axis=1)), d2


def _vocap_naive(errors, max_threshold=0.1):
    """The YCB-Video toolbox's steps transcribed one by one (MATLAB semantics)."""
    D = np.array(errors, dtype=np.float64)
    if D.size == 0:
        return 0.0
    D[D > max_threshold] = np.inf
    d = np.sort(D)
    n = d.size
    acc = np.arange(1, n + 1) / n
    keep = np.isfinite(d)
    d, acc = d[keep], acc[keep]
    if d.size == 0:
        return 0.0
    mrec = np.concatenate([[0.0], d, [max_threshold]])
    mpre = np.concatenate([[0.0], acc, [acc[-1]]])
    for i in range(1, mpre.size):
        mpre[i] = max(mpre[i], mpre[i - 1])
    i = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_threshold * 100)


def _auc_exact_naive(errors, max_threshold=0.1, steps=200001):
    """Numerical integral of acc(x) = #{e < x}/n on a fine grid (midpoint rule)."""
    e = np.asarray(errors, np.float64)
    x = (np.arange(steps) + 0.5) * (max_threshold / steps)
    acc = (e[None, :] < x[:, None]).mean(axis=1)
    return float(acc.mean() * 100)


def _rotation_deg_naive(R_est, R_gt):
    return float(np.degrees(Rotation.from_matrix(np.asarray(R_est).T @ np.asarray(R_gt)).magnitude()))


def _decomp_naive(R_est, t_est, R_gt, t_gt, p):
    dR, dt = R_est - R_gt, t_est - t_gt
    rp = p @ dR.T
    return ((rp ** 2).sum(1).mean(), dt @ dt, 2 * dt @ rp.mean(0),
            (np.linalg.norm(_posed(R_est, t_est, p) - _posed(R_gt, t_gt, p), axis=1) ** 2).mean())


def _rand_pose(seed, scale_r=0.1, scale_t=0.02):
    rng = np.random.default_rng(seed)
    R_gt = Rotation.random(random_state=seed).as_matrix()
    t_gt = rng.normal(size=3) * 0.1 + [0, 0, 0.8]
    R_est = Rotation.from_rotvec(rng.normal(size=3) * scale_r).as_matrix() @ R_gt
    t_est = t_gt + rng.normal(size=3) * scale_t
    return R_est, t_est, R_gt, t_gt


def _batch(n, seed=0, **kw):
    poses = [_rand_pose(seed + i, **kw) for i in range(n)]
    return [np.stack([p[k] for p in poses]) for k in range(4)]


def _cloud(m, seed=0):
    """A surface-like model: noisy ellipsoid shell plus a flat patch (metres)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(m, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v *= [0.06, 0.04, 0.03]
    v[: m // 5, 2] = 0.03
    return v + rng.normal(scale=5e-4, size=v.shape)


CLOUD = _cloud(700)


def _cube_grid(k=4, s=0.02):
    """Points of a cubic lattice centred on 0: invariant under 90° turns about the axes."""
    g = (np.arange(k) - (k - 1) / 2) * s
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


# --------------------------------------------------------------------------- spatial index


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), spread=st.sampled_from([0.001, 0.02, 0.3, 5.0]))
def test_index_nearest_equals_brute_force_exactly(seed, spread):
    rng = np.random.default_rng(seed)
    idx = M.ModelIndex(CLOUD)
    q = CLOUD[rng.integers(0, len(CLOUD), 300)] + rng.normal(scale=spread, size=(300, 3))
    dist, i = idx.nearest(q)
    ref, d2 = _nn_naive(q, CLOUD)
    np.testing.assert_array_equal(dist, ref)  # exact, not approximate
    np.testing.assert_array_equal(np.sqrt(d2[np.arange(len(q)), i]), ref)


def test_index_degenerate_models():
    for pts in (np.zeros((5, 3)), np.array([[0.0, 0, 0], [1, 0, 0]]),
                np.c_[np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)],  # a line
                np.c_[np.random.default_rng(1).random((300, 2)), np.zeros(300)],  # a plane
                np.repeat(CLOUD[:50], 7, axis=0)):  # duplicated points
        q = np.random.default_rng(2).normal(size=(100, 3))
        dist, _ = M.ModelIndex(pts).nearest(q)
        np.testing.assert_array_equal(dist, _nn_naive(q, pts)[0])


def test_kdtree_kernel_structure():
    perm, lo, hi, start, end, left, right = K._build_kdtree(CLOUD, 8)
    assert sorted(perm.tolist()) == list(range(len(CLOUD)))
    for n in range(len(lo)):
        p = CLOUD[perm[start[n]:end[n]]]
        np.testing.assert_array_equal(p.min(0), lo[n])
        np.testing.assert_array_equal(p.max(0), hi[n])
        if left[n] >= 0:
            assert start[left[n]] == start[n] and end[right[n]] == end[n]
            assert end[left[n]] == start[right[n]]
        else:
            assert end[n] - start[n] <= 8


def test_model_index_is_cached_and_reused(monkeypatch):
    pts = _cloud(300, seed=5)
    a = M.model_index(pts)
    assert M.model_index(pts.copy()) is a
    assert M.model_index(a) is a
    built = []
    orig = M.ModelIndex.__init__

    def counting(self, *args, **kw):
        built.append(1)
        orig(self, *args, **kw)

    monkeypatch.setattr(M.ModelIndex, "__init__", counting)
    Re, te, Rg, tg = _batch(20)
    for k in range(20):
        M.adds(Re[k], te[k], Rg[k], tg[k], pts)
    M.adds(Re, te, Rg, tg, pts)
    assert built == []  # the cached index served every pose


def _candidate_queries(idx, seed):
    """Queries around the model (near, far, inside, outside the candidate grid) and their cells."""
    rng = np.random.default_rng(seed)
    pts = idx.points.astype(np.float64)
    q = np.concatenate([pts[rng.integers(0, len(pts), 400)] + rng.normal(scale=s, size=(400, 3))
                        for s in (1e-4, 3e-3, 0.01, 0.03, 0.3)])
    co, inv_h, dims, _, _ = idx._candidate_grid()
    v = np.floor((q - co) * inv_h)  # the kernels' cell rule
    inside = np.all((v >= 0) & (v < dims), axis=1)
    ids = np.full(len(q), -1)
    iv = v[inside].astype(np.int64)
    ids[inside] = (iv[:, 0] * dims[1] + iv[:, 1]) * dims[2] + iv[:, 2]
    return q, ids


@pytest.mark.parametrize("pts", [CLOUD, _cloud(120, seed=9), np.repeat(CLOUD[:40], 3, axis=0),
                                 np.c_[np.random.default_rng(1).random((200, 2)) * 0.1, np.zeros(200)]],
                         ids=["cloud", "small", "duplicates", "plane"])
def test_candidate_grid_lists_hold_the_exact_nearest(pts):
    """Each listed cell's candidates attain the brute-force minimum of dx²+dy²+dz², bit for bit."""
    idx = M.ModelIndex(pts)
    _, _, _, ranges, cp = idx._candidates()  # every cell
    assert (ranges[:, 1] >= ranges[:, 0]).all() and ranges[:, 1].max() <= len(cp) and cp.shape[1] == 3
    assert np.diff(ranges, axis=1).max() <= M.ModelIndex._CAND_CAP
    q, ids = _candidate_queries(idx, seed=len(pts))
    _, d2 = _nn_naive(q, pts)
    listed = 0
    for j in np.nonzero(ids >= 0)[0]:
        s, e = ranges[ids[j]]
        if e > s:
            listed += 1
            dx, dy, dz = q[j, 0] - cp[s:e, 0], q[j, 1] - cp[s:e, 1], q[j, 2] - cp[s:e, 2]
            assert (dx * dx + dy * dy + dz * dz).min() == d2[j].min()
    assert listed > len(q) // 2  # the grid, not the fallback, answered most queries


def _query_cells(idx, A, b):
    """Candidate-grid cells (-1: outside) of the ADD-S queries A[k] @ gp + b[k], in numpy."""
    co, inv_h, dims, _, _ = idx._candidate_grid()
    gp = idx._grid[0]
    q = np.stack([A[:, r, 0, None] * gp[:, 0] + A[:, r, 1, None] * gp[:, 1] + A[:, r, 2, None] * gp[:, 2]
                  + b[:, r, None] for r in range(3)], axis=-1).reshape(-1, 3)
    v = np.floor((q - co) * inv_h)
    inside = np.all((v >= 0) & (v < dims), axis=1)
    iv = np.where(inside[:, None], v, 0).astype(np.int64)
    return np.where(inside, (iv[:, 0] * dims[1] + iv[:, 1]) * dims[2] + iv[:, 2], -1)


def _poses_Ab(Re, te, Rg, tg):
    A = np.ascontiguousarray(np.einsum("bji,bjk->bik", Re, Rg))
    b = np.ascontiguousarray(np.einsum("bji,bj->bi", Re, tg - te))
    return A, b


def test_candidate_grid_is_built_lazily_for_the_cells_queries_reach():
    """A call builds exactly the unbuilt cells its queries fall in, with the lists a full build gives."""
    pts = _cloud(400, seed=21)
    lazy, full = M.ModelIndex(pts), M.ModelIndex(pts)
    _, _, _, franges, fcp = full._candidates()
    assert (lazy._candidate_grid()[3][:, 1] == -1).all()  # nothing built before the first call
    built = np.zeros(len(franges), dtype=bool)
    for seed, off in ((61, 0.0), (62, 0.01), (63, 0.0)):
        A, b = _poses_Ab(*_batch(4, seed=seed, scale_r=0.2, scale_t=0.01))
        b = b + off
        got = lazy._mean_nn(A, b)
        np.testing.assert_array_equal(got, full._mean_nn(A, b))  # a partly built grid: same bits
        cells = _query_cells(lazy, A, b)
        built[cells[cells >= 0]] = True
        _, _, _, ranges, cp = lazy._candidate_grid()
        np.testing.assert_array_equal(ranges[:, 1] >= 0, built)  # these cells, and no others
        for c in np.flatnonzero(built):
            np.testing.assert_array_equal(cp[ranges[c, 0]:ranges[c, 1]], fcp[franges[c, 0]:franges[c, 1]])
    assert 0 < built.sum() < len(built)


@pytest.mark.slow_without_jit  # as plain Python both twins are the same code
def test_candidate_kernels_parallel_and_serial_agree_exactly():
    idx = M.ModelIndex(CLOUD)
    co, inv_h, dims, ranges, _ = idx._candidate_grid()
    A, b = _poses_Ab(*_batch(60, seed=71, scale_r=0.3, scale_t=0.02))
    marks = [np.zeros(len(ranges), dtype=np.uint8) for _ in range(2)]
    for kernel, mark in zip((K._touched_cells.parallel, K._touched_cells.serial), marks):
        kernel(A, b, idx._grid[0], co, inv_h, dims, ranges, 64, mark)  # many work items
    np.testing.assert_array_equal(marks[0], marks[1])
    cells = _query_cells(idx, A, b)
    np.testing.assert_array_equal(np.flatnonzero(marks[0]), np.unique(cells[cells >= 0]))
    cells = np.flatnonzero(marks[0])
    _, tp, lo, hi, start, end, left, right = idx._tree
    cap = idx._CAND_CAP
    outs = [np.full((len(cells), cap), -1, dtype=np.int32) for _ in range(2)]
    counts = [np.zeros(len(cells), dtype=np.int64) for _ in range(2)]
    for kernel, out, n in zip((K._candidate_lists.parallel, K._candidate_lists.serial), outs, counts):
        kernel(cells, co, 1.0 / inv_h, dims, tp, lo, hi, start, end, left, right, cap, out, n)
    np.testing.assert_array_equal(counts[0], counts[1])
    np.testing.assert_array_equal(outs[0], outs[1])
    assert len(cells) > 4 * K._CELL_BLOCK  # several work items


def test_grid_order_follows_the_kernels_cell_rule():
    """The vectorised grid build puts every point in the cell the kernels' rule (_cell) gives."""
    for pts in (CLOUD, np.c_[np.random.default_rng(3).random((300, 2)), np.zeros(300)]):
        idx = M.ModelIndex(pts)
        gp, origin, inv_h, dims, offsets = idx._grid
        np.testing.assert_array_equal(gp, pts[idx._order])
        for i in range(len(gp)):
            ix, iy, iz = (K._cell(gp[i, a], origin[a], inv_h, dims[a]) for a in range(3))
            c = (ix * dims[1] + iy) * dims[2] + iz
            assert offsets[c] <= i < offsets[c + 1]


@pytest.mark.parametrize("ext, target", [((0.1, 0.05, 0.02), 1400.0), ((0.3, 0.0, 0.0), 50.0),
                                         ((0.26, 0.19, 0.11), 163_440.0), ((1.0, 1.0, 1.0), 1.0)])
def test_cell_size_is_the_smallest_that_fits(ext, target):
    from geo6d.metrics._index import _cell_size

    ext = np.array(ext)
    h = _cell_size(ext, target)
    assert np.prod(np.floor(ext / h) + 1) <= target  # numpy's arithmetic as the check
    assert np.prod(np.floor(ext / (h * (1 - 1e-6))) + 1) > target or h >= 2 * ext.max() * (1 - 1e-6)


def test_adds_mean_equals_ordered_brute_force_bit_for_bit():
    """The kernel's per-chunk sum equals the same sum of brute-force distances, in the same order."""
    idx = M.ModelIndex(CLOUD)
    gp = idx._grid[0]
    for off in (0.0, 0.03, 0.2, 3.0):  # candidate grid, its edge, and the search fallback
        Re, te, Rg, tg = _batch(3, seed=31, scale_r=0.3)
        te = te + off
        A = np.ascontiguousarray(np.einsum("bji,bjk->bik", Re, Rg))
        b = np.ascontiguousarray(np.einsum("bji,bj->bi", Re, tg - te))
        got = idx._mean_nn(A, b)
        for k in range(3):
            q = np.stack([A[k, r, 0] * gp[:, 0] + A[k, r, 1] * gp[:, 1] + A[k, r, 2] * gp[:, 2]
                          + b[k, r] for r in range(3)], axis=1)
            s = 0.0
            for v in _nn_naive(q, gp)[0]:
                s += v
            assert got[k] == s / len(gp)


@pytest.mark.slow_without_jit  # ~20 s as plain Python, where both kernels are the same code
def test_adds_parallel_and_serial_kernels_agree_exactly():
    idx = M.ModelIndex(CLOUD)
    Re, te, Rg, tg = _batch(150, seed=41)
    A = np.ascontiguousarray(np.einsum("bji,bjk->bik", Re, Rg))
    b = np.ascontiguousarray(np.einsum("bji,bj->bi", Re, tg - te))
    par, ser = np.zeros((150, 1)), np.zeros((150, 1))
    K._adds_kernel(A, b, idx._adds_args(), idx._CHUNK, par)
    K._adds_kernel.serial(A, b, idx._adds_args(), idx._CHUNK, ser)
    np.testing.assert_array_equal(par, ser)
    assert len(CLOUD) * 150 >= M.ModelIndex._SERIAL  # the batch below takes the parallel kernel
    np.testing.assert_array_equal(M.adds(Re, te, Rg, tg, CLOUD),
                                  [M.adds(Re[k], te[k], Rg[k], tg[k], CLOUD) for k in range(150)])


# --------------------------------------------------------------------------- ADD / ADD-S values


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), direction=st.sampled_from(M.DIRECTIONS),
       scale=st.sampled_from([0.01, 0.1, 1.0]))
def test_adds_equals_brute_force_both_directions(seed, direction, scale):
    Re, te, Rg, tg = _rand_pose(seed, scale_r=scale, scale_t=0.05 * scale)
    got = M.adds(Re, te, Rg, tg, CLOUD, direction)
    assert got == pytest.approx(_adds_naive(Re, te, Rg, tg, CLOUD, direction), rel=1e-12, abs=1e-15)
    assert got <= M.add(Re, te, Rg, tg, CLOUD) + 1e-15
    assert M.add(Re, te, Rg, tg, CLOUD) == pytest.approx(_add_naive(Re, te, Rg, tg, CLOUD), rel=1e-12)


def test_adds_far_poses_use_tree_and_stay_exact():
    Re, te, Rg, tg = _rand_pose(3, scale_r=2.0)
    for off in (0.2, 3.0, 100.0):
        for d in M.DIRECTIONS:
            got = M.adds(Re, te + off, Rg, tg, CLOUD, d)
            assert got == pytest.approx(_adds_naive(Re, te + off, Rg, tg, CLOUD, d), rel=1e-12)


def test_adds_matches_bop_toolkit_style_ckdtree():
    """bop_toolkit adi: a cKDTree of the estimated points queried by the GT points."""
    Re, te, Rg, tg = _batch(10, seed=11)
    got = M.adds(Re, te, Rg, tg, CLOUD)
    for k in range(10):
        ref = cKDTree(_posed(Re[k], te[k], CLOUD)).query(_posed(Rg[k], tg[k], CLOUD))[0].mean()
        assert got[k] == pytest.approx(ref, rel=1e-12)


def test_pure_shift_hand_worked():
    R = Rotation.random(random_state=4).as_matrix()
    t = np.array([0.1, -0.2, 0.9])
    delta = np.array([0.003, -0.004, 0.0])  # |delta| = 0.005
    assert M.add(R, t + delta, R, t, CLOUD) == pytest.approx(0.005, rel=1e-12)
    for d in M.DIRECTIONS:
        assert M.adds(R, t + delta, R, t, CLOUD, d) <= 0.005 + 1e-15
    assert M.adds(R, t, R, t, CLOUD) == pytest.approx(0.0, abs=1e-15)  # RᵀR = I to rounding
    assert M.add(R, t, R, t, CLOUD) == 0.0


def test_directions_differ_hand_worked():
    # A tight pair of points and a lone one; the estimate is shifted by 1 along x.
    p = np.array([[0.0, 0, 0], [0.0, 0, 0.01], [1.0, 0, 0]])
    I = np.eye(3)
    shift = np.array([1.0, 0, 0])
    # GT points (0,0,0), (0,0,.01), (1,0,0); estimated (1,0,0), (1,0,.01), (2,0,0).
    # gt_to_pred: 1, 1, 0 -> 2/3.  pred_to_gt: 0, 0.01, 1 -> 1.01/3.
    assert M.adds(I, shift, I, np.zeros(3), p, "gt_to_pred") == pytest.approx(2 / 3, rel=1e-14)
    assert M.adds(I, shift, I, np.zeros(3), p, "pred_to_gt") == pytest.approx(1.01 / 3, rel=1e-14)
    assert M.add(I, shift, I, np.zeros(3), p) == pytest.approx(1.0)


def test_symmetric_object_turned_by_its_symmetry():
    cube = _cube_grid()
    Rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t = np.array([0.0, 0.1, 0.7])
    assert M.adds(Rz90, t, np.eye(3), t, cube) == 0.0
    assert M.add(Rz90, t, np.eye(3), t, cube) > 0.01
    Rg = Rotation.random(random_state=8).as_matrix()
    for d in M.DIRECTIONS:
        assert M.adds(Rg @ Rz90, t, Rg, t, cube, d) == pytest.approx(0.0, abs=1e-15)
        assert M.add_s(Rg @ Rz90, t, Rg, t, cube, True, d) == pytest.approx(0.0, abs=1e-15)
    assert M.add_s(Rg @ Rz90, t, Rg, t, cube, False) == pytest.approx(M.add(Rg @ Rz90, t, Rg, t, cube))


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1))
def test_add_and_adds_invariant_to_shared_rigid_motion(seed):
    Re, te, Rg, tg = _rand_pose(seed)
    G = Rotation.random(random_state=seed + 1).as_matrix()
    g = np.random.default_rng(seed).normal(size=3)
    moved = (G @ Re, G @ te + g, G @ Rg, G @ tg + g)
    assert M.add(*moved, CLOUD) == pytest.approx(M.add(Re, te, Rg, tg, CLOUD), rel=1e-10)
    assert M.adds(*moved, CLOUD) == pytest.approx(M.adds(Re, te, Rg, tg, CLOUD), rel=1e-10)


def test_batch_equals_loop_exactly_and_broadcasting():
    Re, te, Rg, tg = _batch(12, seed=21)
    for fn in (M.add, M.adds, lambda *a: M.adds(*a, "pred_to_gt")):
        batch = fn(Re, te, Rg, tg, CLOUD)
        assert batch.shape == (12,) and batch.dtype == np.float64
        loop = [fn(Re[k], te[k], Rg[k], tg[k], CLOUD) for k in range(12)]
        assert all(isinstance(x, float) for x in loop)
        np.testing.assert_array_equal(batch, loop)
    shared = M.adds(Re, te, Rg[0], tg[0], CLOUD)  # one GT for many estimates
    np.testing.assert_array_equal(shared, [M.adds(Re[k], te[k], Rg[0], tg[0], CLOUD) for k in range(12)])
    assert M.adds(Re[:0], te[:0], Rg[:0], tg[:0], CLOUD).shape == (0,)


def test_large_model_chunks_and_explicit_index():
    big = _cloud(9000, seed=3)  # > one 4096-point chunk
    idx = M.ModelIndex(big)
    Re, te, Rg, tg = _rand_pose(5)
    got = M.adds(Re, te, Rg, tg, big, index=idx)
    assert got == M.adds(Re, te, Rg, tg, idx)
    ref = cKDTree(_posed(Re, te, big)).query(_posed(Rg, tg, big))[0].mean()
    assert got == pytest.approx(ref, rel=1e-12)
    with pytest.raises(ValueError, match="built from 'model_points'"):
        M.adds(Re, te, Rg, tg, CLOUD, index=idx)
    with pytest.raises(TypeError, match="ModelIndex"):
        M.adds(Re, te, Rg, tg, CLOUD, index=CLOUD)


def test_float32_inputs_keep_dtype():
    Re, te, Rg, tg = _batch(6, seed=31)
    args32 = [a.astype(np.float32) for a in (Re, te, Rg, tg)]
    p32 = CLOUD.astype(np.float32)
    for fn in (M.add, M.adds):
        out = fn(*args32, p32)
        assert out.dtype == np.float32
        ref = fn(*[a.astype(np.float64) for a in args32], p32.astype(np.float64))
        np.testing.assert_allclose(out, ref, rtol=1e-6)
    assert M.adds(*args32, CLOUD).dtype == np.float64  # mixed -> float64
    assert M.rotation_error_deg(args32[0], args32[2]).dtype == np.float32
    assert M.translation_error(args32[1], args32[3]).dtype == np.float32
    assert M.add_loss_decomposition(*args32, p32).total.dtype == np.float32


def test_bad_inputs_raise_clear_errors():
    Re, te, Rg, tg = _batch(3)
    with pytest.raises(ValueError, match="same batch size"):
        M.adds(Re, te[:2], Rg, tg, CLOUD)
    with pytest.raises(ValueError, match="same batch size"):
        M.add(Re[:2], te[:2], Rg, tg, CLOUD)
    with pytest.raises(ValueError, match="at least 1 points"):
        M.adds(Re, te, Rg, tg, np.zeros((0, 3)))
    bad = CLOUD.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        M.adds(Re, te, Rg, tg, bad)
    with pytest.raises(ValueError, match="finite"):
        M.add(Re, te, Rg, tg, np.array([[0.0, np.inf, 0]]))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        M.add(Re, te, Rg, tg, CLOUD[:, :2])
    nan_t = te.copy()
    nan_t[1, 0] = np.nan
    with pytest.raises(ValueError, match="t_est"):
        M.adds(Re, nan_t, Rg, tg, CLOUD)
    nan_R = Re.copy()
    nan_R[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="R_est"):
        M.add(nan_R, te, Rg, tg, CLOUD)
    with pytest.raises(ValueError, match="rotation"):
        M.add(Re * 1.1, te, Rg, tg, CLOUD)
    with pytest.raises(ValueError, match="direction"):
        M.adds(Re, te, Rg, tg, CLOUD, "both")
    with pytest.raises(TypeError, match="symmetric"):
        M.add_s(Re, te, Rg, tg, CLOUD, "yes")


# --------------------------------------------------------------------------- symmetric tables


def test_symmetry_tables():
    assert set(M.LINEMOD_SYMMETRIC) == {10, 11}
    assert set(M.LM_BOP_SYMMETRIC) == {3, 7, 10, 11}
    assert set(M.LMO_BOP_SYMMETRIC) == {10, 11}
    assert set(M.YCBV_POSECNN_SYMMETRIC) == {13, 16, 19, 20, 21}
    assert set(M.YCBV_BOP_SYMMETRIC) == {1, 13, 14, 16, 18, 19, 20, 21}
    assert M.LINEMOD_SYMMETRIC[10] == "eggbox" and M.LINEMOD_SYMMETRIC[11] == "glue"
    for name, table in M.SYMMETRY_TABLES.items():
        assert table.name == name and table.source and table.source in table.__doc__
        assert isinstance(table, dict)
        with pytest.raises(TypeError, match="read-only"):
            table[99] = "x"
    assert "bop_toolkit" in M.YCBV_BOP_SYMMETRIC.source
    assert "PoseCNN" in M.YCBV_POSECNN_SYMMETRIC.source
    classes = DATA / "ycbv_original" / "image_sets" / "classes.txt"
    if classes.exists():
        names = classes.read_text().split()
        for table in (M.YCBV_POSECNN_SYMMETRIC, M.YCBV_BOP_SYMMETRIC):
            for i, n in table.items():
                assert names[i - 1] == n


# --------------------------------------------------------------------------- diameter


def test_diameter_small_equals_pdist():
    for pts in (CLOUD, _cube_grid(), np.array([[1.0, 2, 3]]), np.array([[0.0, 0, 0], [3, 4, 0]])):
        ref = pdist(pts).max() if len(pts) > 1 else 0.0
        assert M.diameter(pts) == pytest.approx(ref, rel=1e-15, abs=0)
    assert M.diameter(np.array([[0.0, 0, 0], [3, 4, 0]])) == 5.0


def test_diameter_hull_path_exact_and_fast_on_100k():
    import time

    pts = _cloud(4_000 if NO_JIT else 20_000, seed=9)
    # Hull path vs brute force over every pair (the kernel is checked against pdist below).
    ref = pdist(pts).max() if NO_JIT else K._max_pairwise_kernel(pts)
    assert M.diameter(pts) == pytest.approx(ref, rel=1e-15)
    if NO_JIT:
        return  # the 100k timing below is about the compiled kernel
    big = _cloud(100_000, seed=10)
    sizes = []
    kernel = K._max_pairwise_kernel

    def counting(p):
        sizes.append(len(p))
        return kernel(p)

    import geo6d.metrics.scores as scores

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(scores._k, "_max_pairwise_kernel", counting)
        d = M.diameter(big)
    far = big[np.argsort(np.linalg.norm(big - big.mean(0), axis=1))[-3000:]]
    assert d == pytest.approx(pdist(far).max(), rel=1e-15)  # the tips hold the farthest pair
    # the O(h²) pass ran over the hull's vertices only, not over 100k points (was a wall-clock bound,
    # which a busy machine broke)
    assert sizes and max(sizes) < 0.05 * len(big)
    # Flat (Qhull-degenerate) large input falls back to brute force.
    flat = np.c_[np.random.default_rng(0).random((2500, 2)), np.zeros(2500)]
    assert M.diameter(flat) == pytest.approx(pdist(flat).max(), rel=1e-15)


def test_max_pairwise_kernel_vs_pdist():
    pts = np.random.default_rng(3).normal(size=(400, 3))
    assert K._max_pairwise_kernel(pts) == pytest.approx(pdist(pts).max(), rel=1e-15)


# --------------------------------------------------------------------------- scores


def test_accuracy_strict_and_grouped():
    e = np.array([0.0, 0.05, 0.049, np.inf, 0.2])
    assert M.accuracy(e, 0.5, 0.1) == pytest.approx(2 / 5)  # 0.05 is not < 0.05
    assert M.accuracy(np.array([0.5]), 1.0, 0.5) == 0.0
    assert M.accuracy(np.array([np.nextafter(0.5, 0)]), 1.0, 0.5) == 1.0
    s = M.accuracy(e, {1: 0.5, 2: 2.0}, labels=[1, 1, 1, 2, 2])
    assert s.per_object == {1: pytest.approx(2 / 3), 2: 0.0}
    assert s.counts == {1: 3, 2: 2}
    assert s.pooled == pytest.approx(2 / 5)
    assert s.class_mean == pytest.approx(1 / 3)
    per_sample = M.accuracy(e, np.array([0.5, 0.5, 0.5, 2.0, 2.0]), labels=[1, 1, 1, 2, 2])
    assert per_sample == s
    assert M.accuracy([], 0.1) == 0.0
    with pytest.raises(ValueError, match="negative"):
        M.accuracy([0.1, -0.01], 1.0)
    with pytest.raises(ValueError, match="NaN"):
        M.accuracy([np.nan], 1.0)
    with pytest.raises(ValueError, match="diameters"):
        M.accuracy([0.1], 0.0)
    with pytest.raises(ValueError, match="diameter for every label"):
        M.accuracy([0.1], {2: 1.0}, labels=[1])


def test_vocap_hand_computed():
    # finite d = .01, .03, .05 with acc 1/4, 2/4, 3/4; 0.2 is a failure but counts in n:
    # .01*.25 + .02*.5 + .02*.75 + .05*.75 = .065 -> / 0.1 -> 65 %.
    e = [0.05, 0.2, 0.01, 0.03]
    assert M.auc_vocap(e) == pytest.approx(65.0, rel=1e-13)
    # exact area: mean(max(0, .1 - e)) / .1 = (.09 + .07 + .05 + 0) / 4 / .1 = 52.5 %.
    assert M.auc_exact(e) == pytest.approx(52.5, rel=1e-13)
    # VOCap - exact = d_k / (n max) = .05 / .4 = 12.5 %.
    assert M.auc_vocap(e) - M.auc_exact(e) == pytest.approx(12.5, rel=1e-12)
    assert M.auc_vocap([0.05]) == pytest.approx(100.0)
    assert M.auc_exact([0.05]) == pytest.approx(50.0)
    # ties, zeros and an error exactly at the maximum (kept: only > max becomes inf)
    e2 = [0.0, 0.02, 0.02, 0.1, np.inf]
    # mrec 0,0,.02,.02,.1,.1 ; mpre 0,.2,.4,.6,.8,.8 -> .02*.4 + .08*.8 = .072 -> 72 %.
    assert M.auc_vocap(e2) == pytest.approx(72.0, rel=1e-13)
    assert M.auc_vocap(e2) == pytest.approx(_vocap_naive(e2), rel=1e-14)
    assert M.auc_vocap([np.inf, 0.5]) == 0.0
    assert M.auc_vocap([]) == 0.0 and M.auc_exact([]) == 0.0
    assert M.fraction_below([]) == 0.0
    with pytest.raises(ValueError, match="NaN"):
        M.auc_vocap([0.01, np.nan])
    with pytest.raises(ValueError, match="negative"):
        M.auc_exact([-1e-9])
    with pytest.raises(ValueError, match="max_threshold"):
        M.auc_vocap([0.01], 0.0)


@SETTINGS
@given(e=st.lists(st.one_of(st.floats(0, 0.15), st.just(np.inf), st.sampled_from([0.0, 0.05, 0.1])),
                  min_size=1, max_size=60),
       mx=st.sampled_from([0.1, 0.05, 0.2]))
def test_vocap_equals_toolbox_transcription_and_gap_formula(e, mx):
    got = M.auc_vocap(e, mx)
    assert got == pytest.approx(_vocap_naive(e, mx), rel=1e-12, abs=1e-12)
    ea = np.asarray(e)
    finite = ea[ea <= mx]
    dk = finite.max() if finite.size else 0.0
    gap = dk / (ea.size * mx) * 100 if finite.size else 0.0
    assert got - M.auc_exact(e, mx) == pytest.approx(gap, rel=1e-9, abs=1e-9)
    assert 0.0 <= M.auc_exact(e, mx) <= got <= 100.0


def test_auc_exact_equals_numerical_integral():
    e = np.random.default_rng(4).exponential(0.03, size=50)
    e[::7] = np.inf
    assert M.auc_exact(e) == pytest.approx(_auc_exact_naive(e), abs=1e-3)


def test_pooled_and_class_mean_auc():
    e = np.array([0.01, 0.03, 0.05, 0.2, 0.002])
    lab = np.array(["a", "a", "b", "b", "b"])
    s = M.auc_vocap(e, labels=lab)
    assert s.pooled == pytest.approx(M.auc_vocap(e))
    assert s.per_object["a"] == pytest.approx(M.auc_vocap(e[:2]))
    assert s.per_object["b"] == pytest.approx(M.auc_vocap(e[2:]))
    assert s.class_mean == pytest.approx((s.per_object["a"] + s.per_object["b"]) / 2)
    assert s.class_mean != pytest.approx(s.pooled)
    se = M.auc_exact(e, labels=lab)
    assert se.pooled == pytest.approx(M.auc_exact(e))
    fb = M.fraction_below(e, 0.02, labels=lab)
    assert fb.per_object == {"a": 0.5, "b": pytest.approx(1 / 3)} and fb.pooled == pytest.approx(0.4)
    assert M.fraction_below([0.02, 0.0199, np.inf]) == pytest.approx(1 / 3)  # strict
    with pytest.raises(ValueError, match="labels"):
        M.auc_vocap(e, labels=lab[:2])
    empty = M.auc_vocap([], labels=[])
    assert empty.pooled == 0.0 and empty.class_mean == 0.0 and empty.per_object == {}


# --------------------------------------------------------------------------- R / t errors, Eq. 7


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1))
def test_rotation_and_translation_errors(seed):
    Re, te, Rg, tg = _rand_pose(seed, scale_r=1.5)
    assert M.rotation_error_deg(Re, Rg) == pytest.approx(_rotation_deg_naive(Re, Rg), abs=1e-9)
    assert M.translation_error(te, tg) == pytest.approx(float(np.linalg.norm(te - tg)), rel=1e-14)


def test_rotation_error_edge_angles_and_batch():
    R = Rotation.random(random_state=2).as_matrix()
    assert M.rotation_error_deg(R, R) == pytest.approx(0.0, abs=1e-6)
    tiny = Rotation.from_rotvec([1e-7, 0, 0]).as_matrix()
    assert M.rotation_error_deg(R @ tiny, R) == pytest.approx(np.degrees(1e-7), rel=1e-6)
    flip = Rotation.from_rotvec([0, np.pi, 0]).as_matrix()
    assert M.rotation_error_deg(flip, np.eye(3)) == pytest.approx(180.0, abs=1e-9)
    Re, te, Rg, tg = _batch(5)
    got = M.rotation_error_deg(Re, Rg)
    np.testing.assert_allclose(got, [_rotation_deg_naive(Re[k], Rg[k]) for k in range(5)], atol=1e-9)
    np.testing.assert_allclose(M.translation_error(te, tg), np.linalg.norm(te - tg, axis=1))
    with pytest.raises(ValueError, match="same batch size"):
        M.rotation_error_deg(Re, Rg[:2])
    with pytest.raises(ValueError, match="same batch size"):
        M.translation_error(te, tg[:2])


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1))
def test_add_loss_decomposition(seed):
    Re, te, Rg, tg = _rand_pose(seed, scale_r=0.5)
    pts = CLOUD + [0.01, -0.02, 0.03]  # off-centre: non-zero cross term
    parts = M.add_loss_decomposition(Re, te, Rg, tg, pts)
    ref = _decomp_naive(Re, te, Rg, tg, pts)
    for got, want in zip(parts, ref):
        assert got == pytest.approx(want, rel=1e-10, abs=1e-18)
    assert parts.rotation + parts.translation + parts.cross == pytest.approx(parts.total, rel=1e-12)
    centred = M.add_loss_decomposition(Re, te, Rg, tg, CLOUD - CLOUD.mean(0))
    assert centred.cross == pytest.approx(0.0, abs=1e-15)


def test_add_loss_decomposition_batch():
    Re, te, Rg, tg = _batch(4)
    parts = M.add_loss_decomposition(Re, te, Rg, tg, CLOUD)
    for k in range(4):
        one = M.add_loss_decomposition(Re[k], te[k], Rg[k], tg[k], CLOUD)
        for a, b in zip(parts, one):
            assert a[k] == b


# --------------------------------------------------------------------------- report


def test_report_linemod_and_ycbv_formats(capsys):
    errs = {1: np.array([0.001, 0.02, np.inf]), 10: np.array([0.005, 0.004])}
    text = M.report(errs, style="linemod", diameters={1: 0.1, 10: 0.2},
                    names={1: "ape", 10: "eggbox"}, symmetric=M.LINEMOD_SYMMETRIC)
    lines = text.splitlines()
    assert lines[0].split() == ["Object", "N", "ADD(S)-0.1d"]
    row = {ln.split()[0]: ln.split() for ln in lines if ln and not ln.startswith("-")}
    assert row["ape"][2] == f"{100 / 3:.2f}" and row["eggbox*"][2] == "100.00"
    assert row["Average"][2] == f"{(100 / 3 + 100) / 2:.2f}"
    assert capsys.readouterr().out == ""
    adds_e = {1: np.array([0.001, 0.01, 0.5]), 10: np.array([0.005, 0.004])}
    text = M.report(errs, style="ycbv", adds_errors=adds_e, below=0.02, show=True)
    assert capsys.readouterr().out.strip() == text.strip()
    row = {ln.split()[0]: ln.split() for ln in text.splitlines() if ln and not ln.startswith("-")}
    all_s = np.concatenate(list(adds_e.values()))
    all_e = np.concatenate(list(errs.values()))
    assert row["ALL"][1:] == ["5", f"{M.auc_vocap(all_s):.2f}", f"{M.auc_vocap(all_e):.2f}",
                              f"{M.fraction_below(all_s) * 100:.2f}"]
    assert row["1"][2] == f"{M.auc_vocap(adds_e[1]):.2f}"
    exact = M.report(errs, style="ycbv", adds_errors=adds_e, auc="exact")
    assert f"{M.auc_exact(all_e):.2f}" in exact.splitlines()[-1]
    with pytest.raises(ValueError, match="style"):
        M.report(errs, style="bop")
    with pytest.raises(ValueError, match="diameters"):
        M.report(errs, style="linemod", diameters={1: 0.1})
    with pytest.raises(ValueError, match="adds_errors"):
        M.report(errs, style="ycbv")


# --------------------------------------------------------------------------- real models


@pytest.mark.skipif(not YCB_MODELS.exists(), reason="shared YCB-Video data absent")
def test_real_ycb_model_adds_vs_ckdtree_and_diameter():
    pts = np.loadtxt(YCB_MODELS / "024_bowl" / "points.xyz")
    Re, te, Rg, tg = _batch(8, seed=40, scale_r=0.05, scale_t=0.01)
    got = M.adds(Re, te, Rg, tg, pts)
    got_p = M.adds(Re, te, Rg, tg, pts, "pred_to_gt")
    for k in range(8):
        pe, pg = _posed(Re[k], te[k], pts), _posed(Rg[k], tg[k], pts)
        assert got[k] == pytest.approx(cKDTree(pe).query(pg)[0].mean(), rel=1e-12)
        assert got_p[k] == pytest.approx(cKDTree(pg).query(pe)[0].mean(), rel=1e-12)
    assert M.diameter(pts) == pytest.approx(pdist(pts).max(), rel=1e-15)


@pytest.mark.skipif(not LMO_MODELS.exists(), reason="shared LM-O data absent")
def test_real_lmo_diameter_matches_bop_models_info():
    o3d = pytest.importorskip("open3d")
    info = json.loads((LMO_MODELS / "models_info.json").read_text())
    for obj in ("1", "10"):
        v = np.asarray(o3d.io.read_point_cloud(str(LMO_MODELS / f"obj_{int(obj):06d}.ply")).points)
        d = M.diameter(v)
        assert d == pytest.approx(pdist(v).max(), rel=1e-15)
        assert d == pytest.approx(info[obj]["diameter"], abs=1.0)  # mm; BOP rounds / resamples


@SETTINGS
@given(n=st.sampled_from([0, 1, 2, 31, 32, 33, 63, 64, 65, 100, 257, 1000]), levels=st.integers(1, 40),
       seed=st.integers(0, 2 ** 32 - 1))
def test_argsort_stable_is_numpys_stable_argsort(n, levels, seed):
    """The kd-tree's and candidate lists' sort (issue 19: numba's mergesort compiled 1.5 s on first use)
    against numpy's stable argsort: the unique stable permutation, with many ties (``levels`` distinct
    keys), -0.0 beside 0.0 and ±inf, at sizes around the insertion runs and the merge widths."""
    rng = np.random.default_rng(seed)
    keys = rng.integers(0, levels, n).astype(np.float64) - levels // 2
    if n > 4:
        keys[rng.integers(0, n, 3)] = [-0.0, np.inf, -np.inf]
    order, tmp = np.full(n, -7, np.int64), np.full(n, -7, np.int64)
    K._argsort_stable(keys, order, tmp)
    np.testing.assert_array_equal(order, np.argsort(keys, kind="stable"))
