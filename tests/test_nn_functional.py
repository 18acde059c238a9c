"""geo6d.nn.functional against the numpy core (an independent, per-crop
implementation): float64 to 1e-10, float32 to 1e-5, on padded batches whose
rows have different valid counts; gradcheck in float64."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
from hypothesis import given, settings, strategies as st  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import geo6d  # noqa: E402
from geo6d.nn import functional as F  # noqa: E402

torch.set_num_threads(1)
K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
TOL = {np.float64: 1e-10, np.float32: 1e-5}


def _crop(rng, n):
    """A random object (points in a 0.15 m box) in a random pose, 0.5–1.2 m away."""
    R = Rotation.random(random_state=rng).as_matrix()
    t = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.5, 1.2)])
    a = rng.uniform(-0.075, 0.075, size=(n, 3))
    return a @ R.T + t, R, t


def _batch(seed, counts, dtype=np.float64, n_pad=None):
    """Rows with different valid counts, padded with junk (finite, even negative depth)."""
    rng = np.random.default_rng(seed)
    crops = [_crop(rng, n) for n in counts]
    N = max(counts) if n_pad is None else n_pad
    pts = rng.normal(size=(len(counts), N, 3)) * 5.0  # junk in the padding
    mask = np.zeros((len(counts), N), bool)
    for b, (p, _, _) in enumerate(crops):
        pts[b, : len(p)] = p
        mask[b, : len(p)] = True
    R = np.stack([c[1] for c in crops])
    t = np.stack([c[2] for c in crops])
    T = lambda x: torch.as_tensor(np.asarray(x, dtype=dtype))  # noqa: E731
    return crops, T(pts), torch.as_tensor(mask), T(R), T(t)


COUNTS = [7, 40, 3, 25]


def _roi(p):
    uv = geo6d.project(p, K)
    return np.concatenate([uv.min(0), uv.max(0)])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("strategy", geo6d.STRATEGIES)
def test_reference_point_agrees(dtype, strategy):
    crops, pts, mask, _, _ = _batch(1, COUNTS, dtype)
    rois = torch.as_tensor(np.stack([_roi(c[0]) for c in crops]), dtype=pts.dtype)
    got = F.reference_point(pts, strategy, mask=mask, roi=rois, K=torch.as_tensor(K))
    assert got.dtype == pts.dtype
    for b, (p, _, _) in enumerate(crops):
        want = geo6d.reference_point(p.astype(dtype), strategy, roi=_roi(p), K=K)
        np.testing.assert_allclose(got[b].numpy(), want, rtol=TOL[dtype], atol=TOL[dtype])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("kind,exact", [("geo6d", False), ("geo6d", True), ("offset", False), ("absolute", False)])
def test_camera_features_and_targets_agree(dtype, kind, exact):
    crops, pts, mask, R, t = _batch(2, COUNTS, dtype)
    t0 = F.reference_point(pts, mask=mask)
    feats = F.camera_features(pts, t0, kind, mask=mask, exact=exact)
    targ = F.object_targets(pts, R, t, t0, kind, mask=mask)
    assert feats.shape[-1] == F.feature_count(kind, exact) == len(geo6d.feature_names(kind, exact))
    for b, (p, Rb, tb) in enumerate(crops):
        n = len(p)
        p = p.astype(dtype)
        t0b = t0[b].numpy()
        np.testing.assert_allclose(feats[b, :n].numpy(), geo6d.camera_features(p, t0b, kind, exact=exact),
                                   rtol=TOL[dtype], atol=TOL[dtype])
        np.testing.assert_allclose(targ[b, :n].numpy(), geo6d.object_targets(p, Rb.astype(dtype), tb.astype(dtype), t0b, kind),
                                   rtol=TOL[dtype], atol=TOL[dtype])
        assert torch.all(feats[b, n:] == 0) and torch.all(targ[b, n:] == 0)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_residual_and_solver_agree(dtype):
    crops, pts, mask, R, t = _batch(3, [12, 60, 5, 33], dtype)
    rng = np.random.default_rng(0)
    t0 = F.reference_point(pts, mask=mask)
    q = F.object_targets(pts, R, t, t0, mask=mask)
    q_noisy = q + torch.as_tensor(rng.normal(scale=1e-3, size=q.shape), dtype=q.dtype) * mask[..., None]
    w = torch.as_tensor(rng.uniform(0.2, 2.0, size=mask.shape), dtype=pts.dtype)
    res = F.constraint_residual(pts, t0, q_noisy, R, t, mask=mask)
    sol = F.solve_pose(pts, t0, q_noisy, w, mask=mask, gate=False)  # the closed forms, compared as they are
    gated = F.solve_pose(pts, t0, q_noisy, w, mask=mask)
    exact = F.solve_pose(pts, t0, q, mask=mask)
    assert sol.observable.all()
    for b, (p, Rb, tb) in enumerate(crops):
        n = len(p)
        p = p.astype(dtype)
        t0b, qb, wb = t0[b].numpy(), q_noisy[b, :n].numpy(), w[b, :n].numpy()
        np.testing.assert_allclose(res[b, :n].numpy(),
                                   geo6d.constraint_residual(p, t0b, qb, Rb.astype(dtype), tb.astype(dtype)),
                                   rtol=TOL[dtype], atol=TOL[dtype])
        ref = geo6d.solve_pose(p, t0b, qb, wb, gate=False)
        # the twins decide alike, and state the same uncertainty
        assert bool(gated.observable[b]) == geo6d.solve_pose(p, t0b, qb, wb).observable
        np.testing.assert_allclose(sol.translation_se[b].numpy(), ref.translation_se, rtol=1e-3 if dtype == np.float32 else 1e-9)
        np.testing.assert_allclose(sol.rotation_bias[b].numpy(), ref.rotation_bias, rtol=1e-3 if dtype == np.float32 else 1e-9)
        np.testing.assert_allclose(sol.R[b].numpy(), ref.R, atol=TOL[dtype])
        np.testing.assert_allclose(sol.t[b].numpy(), ref.t, atol=TOL[dtype])
        np.testing.assert_allclose(float(sol.rms[b]), ref.rms, rtol=1e-3 if dtype == np.float32 else 1e-9)
        # exact targets: the ground-truth pose back
        np.testing.assert_allclose(exact.R[b].numpy(), Rb, atol=1e-10 if dtype == np.float64 else 2e-4)
        np.testing.assert_allclose(exact.t[b].numpy(), tb, atol=1e-10 if dtype == np.float64 else 2e-3)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n1=st.integers(5, 30), n2=st.integers(5, 30))
def test_solver_property_matches_core(seed, n1, n2):
    crops, pts, mask, R, t = _batch(seed, [n1, n2])
    t0 = F.reference_point(pts, "median", mask=mask)
    q = F.object_targets(pts, R, t, t0, mask=mask)
    sol = F.solve_pose(pts, t0, q, mask=mask)
    for b, (p, Rb, tb) in enumerate(crops):
        ref = geo6d.solve_pose(p, t0[b].numpy(), q[b, : len(p)].numpy())
        np.testing.assert_allclose(sol.R[b].numpy(), ref.R, atol=1e-9)
        np.testing.assert_allclose(sol.t[b].numpy(), ref.t, atol=1e-9)
        np.testing.assert_allclose(sol.t[b].numpy(), tb, atol=1e-9)


def test_translation_round_trip_and_padding_is_ignored():
    crops, pts, mask, R, t = _batch(4, [9, 20])
    t0 = F.reference_point(pts, mask=mask)
    dt = F.translation_target(t, t0)
    np.testing.assert_allclose(dt.numpy(), np.stack([geo6d.translation_target(c[2], t0[b].numpy())
                                                     for b, c in enumerate(crops)]), atol=1e-15)
    assert torch.allclose(F.recover_translation(dt, t0), t, atol=1e-15)
    # changing the padding changes nothing
    pts2 = pts.clone()
    pts2[~mask] = 123.0
    for fn in (lambda p: F.camera_features(p, t0, mask=mask, exact=True), lambda p: F.object_targets(p, R, t, t0, mask=mask)):
        assert torch.equal(fn(pts), fn(pts2))


def test_unobservable_translation_is_flagged():
    rng = np.random.default_rng(5)
    a = rng.uniform(-0.05, 0.05, size=(20, 3))
    a[:, 2] = 0.0
    pts = torch.as_tensor(a + [0.0, 0.0, 0.8])[None]  # a fronto-parallel plane: κ = 0
    R = torch.eye(3, dtype=torch.float64)[None]
    t = torch.tensor([[0.0, 0.0, 0.8]], dtype=torch.float64)
    t0 = F.reference_point(pts)
    sol = F.solve_pose(pts, t0, F.object_targets(pts, R, t, t0))
    assert not bool(sol.observable[0]) and torch.isnan(sol.t).all()
    assert torch.allclose(sol.R[0], R[0], atol=1e-10)
    ref = geo6d.solve_pose(pts[0].numpy(), t0[0].numpy(), F.object_targets(pts, R, t, t0)[0].numpy())
    assert ref.t is None and not ref.observable


def test_gradcheck_float64():
    crops, pts, mask, R, t = _batch(6, [6, 4])
    rng = np.random.default_rng(1)
    pts = pts.clone().requires_grad_(True)
    t0 = F.reference_point(pts.detach(), mask=mask).requires_grad_(True)
    roi = torch.tensor([[300.0, 200.0, 350.0, 260.0], [310.0, 190.0, 340.0, 250.0]], dtype=torch.float64)
    gc = torch.autograd.gradcheck
    for strategy in ("mean", "median", "trimmed_mean", "roi_center_mean_depth", "roi_center_nearest_depth"):
        assert gc(lambda p: F.reference_point(p, strategy, mask=mask, roi=roi, K=torch.as_tensor(K), trim=0.2), (pts,))
    assert gc(lambda p, c: F.camera_features(p, c, mask=mask, exact=True), (pts, t0))
    Rg = R.clone().requires_grad_(True)
    tg = t.clone().requires_grad_(True)
    assert gc(lambda p, r, tt, c: F.object_targets(p, r, tt, c, mask=mask), (pts, Rg, tg, t0))
    q = (F.object_targets(pts.detach(), R, t, t0.detach(), mask=mask)
         + torch.as_tensor(rng.normal(scale=1e-2, size=(2, 6, 3))) * mask[..., None]).requires_grad_(True)
    assert gc(lambda p, c, qq, r, tt: F.constraint_residual(p, c, qq, r, tt, mask=mask), (pts, t0, q, Rg, tg))
    w = torch.as_tensor(rng.uniform(0.5, 1.5, size=(2, 6))).requires_grad_(True)
    # the closed form's gradient (gate=False: a 6-point noisy crop is not vouched for, its t would be NaN)
    assert gc(lambda qq, ww: F.solve_pose(pts.detach(), t0.detach(), qq, ww, mask=mask, gate=False)[:3], (q, w))
    assert gc(lambda p, c: F.solve_pose(p, c, q.detach(), mask=mask, gate=False)[:2], (pts, t0))


def test_padding_gradients_are_zero_and_finite():
    crops, pts, mask, R, t = _batch(7, [5, 9])
    pts = pts.clone().requires_grad_(True)
    t0 = F.reference_point(pts, mask=mask)
    q = F.object_targets(pts, R, t, t0, mask=mask)
    sol = F.solve_pose(pts, t0, q * 1.01, mask=mask)
    (F.camera_features(pts, t0, mask=mask).sum() + sol.t.sum() + sol.R.sum()).backward()
    assert torch.isfinite(pts.grad).all() and torch.all(pts.grad[~mask] == 0)


def test_validation_errors():
    _, pts, mask, R, t = _batch(8, [5, 9])
    t0 = F.reference_point(pts, mask=mask)
    with pytest.raises(TypeError, match="torch.Tensor for 'points'"):
        F.reference_point(pts.numpy(), mask=mask)
    with pytest.raises(ValueError, match=r"shape \(B, N, 3\)"):
        F.reference_point(pts[0], mask=mask)
    with pytest.raises(TypeError, match="bool tensor for 'mask'"):
        F.reference_point(pts, mask=mask.int())
    bad = mask.clone()
    bad[0] = False
    bad[0, :2] = True
    with pytest.raises(ValueError, match="at least 3 valid"):
        F.camera_features(pts, t0, mask=bad)
    neg = pts.clone()
    neg[0, 0, 2] = -1.0
    with pytest.raises(ValueError, match="positive depth"):
        F.camera_features(neg, t0, mask=mask)
    with pytest.raises(ValueError, match="'strategy'"):
        F.reference_point(pts, "nope", mask=mask)
    with pytest.raises(ValueError, match="'roi' and 'K'"):
        F.reference_point(pts, "roi_center_mean_depth", mask=mask)
    with pytest.raises(ValueError, match="κ channel"):
        F.camera_features(pts, t0, "offset", mask=mask, exact=True)
    with pytest.raises(TypeError, match="dtype torch.float64"):
        F.object_targets(pts, R.float(), t, t0, mask=mask)
    with pytest.raises(ValueError, match="'R' of shape"):
        F.object_targets(pts, R[0], t, t0, mask=mask)
    with pytest.raises(ValueError, match="non-negative 'weights'"):
        F.solve_pose(pts, t0, pts, -torch.ones(mask.shape, dtype=pts.dtype), mask=mask)
    with pytest.raises(ValueError, match="'n'"):
        F.pad_points([np.ones((4, 3))], n=2)
    with pytest.raises(ValueError, match="'mask' of shape"):
        F.camera_features(pts, t0, mask=mask[:, :3])


def test_solve_pose_twins_agree_on_a_degenerate_crop():
    """All-zero ΔABC leaves the rotation undetermined: both twins raise the same error (the torch
    one used to return R = I and call it observable)."""
    import geo6d

    g = np.random.default_rng(4)
    pts = np.c_[g.uniform(-0.05, 0.05, (40, 2)), g.uniform(0.75, 0.85, 40)]
    t0 = pts.mean(0)
    with pytest.raises(geo6d.DegenerateConfiguration, match="degenerate configuration"):
        geo6d.solve_pose(pts, t0, np.zeros_like(pts))
    good = torch.as_tensor(g.normal(size=(1, 40, 3)) * 0.05)
    dabc = torch.cat([good, torch.zeros(1, 40, 3, dtype=torch.float64)])
    with pytest.raises(geo6d.DegenerateConfiguration, match=r"degenerate configuration in rows \[1\]"):
        F.solve_pose(torch.as_tensor(pts)[None].expand(2, -1, -1), torch.as_tensor(t0)[None].expand(2, -1), dabc)


@pytest.mark.parametrize("seed", [0, 1])
def test_twin_withholds_what_numpy_withholds_on_planes_and_answers_curved(seed):
    """Per item of a batch: the torch flag equals numpy's on planes, near-planes and curved crops
    (verification.checks.solver draws them), and no item is confident and wrong."""
    from verification.checks.solver import curved_crops, planar_crops

    rng = np.random.default_rng(seed)
    crops = [c for c in planar_crops(rng, 24) + curved_crops(rng, 24) if c.points.dtype == np.float64]
    keep = []
    for c in crops:  # a crop the numpy twin refuses as degenerate would make the whole batch raise
        try:
            keep.append((c, geo6d.solve_pose(c.points, c.t0, c.dabc)))
        except geo6d.DegenerateConfiguration:
            pass
    sol = F.solve_pose(torch.as_tensor(np.stack([c.points for c, _ in keep])),
                       torch.as_tensor(np.stack([c.t0 for c, _ in keep])),
                       torch.as_tensor(np.stack([c.dabc for c, _ in keep])))
    flags = [bool(f) for f in sol.observable]
    assert flags == [ref.observable for _, ref in keep]
    assert not any(flags[j] for j, (c, _) in enumerate(keep) if c.kind == "plane")
    assert sum(flags[j] for j, (c, _) in enumerate(keep) if c.kind == "curved") >= 0.9 * sum(
        c.kind == "curved" for c, _ in keep)
    for j, (c, _) in enumerate(keep):
        if flags[j]:
            er = np.linalg.norm(Rotation.from_matrix(sol.R[j].numpy().T @ c.R).as_rotvec())
            et = np.linalg.norm(sol.t[j].numpy() - c.t)
            assert er <= float(sol.rotation_bias[j] + geo6d.constraints.Z_SE * sol.rotation_se[j])
            assert et <= float(sol.translation_bias[j] + geo6d.constraints.Z_SE * sol.translation_se[j])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_solver_tol_and_kappa_variance_match_the_core(dtype):
    """The torch twin takes the numpy solver's tol and kappa_variance (issue 21) and gives, per item,
    the numpy answer: the corrected t, the decision (a crop whose stated κ variance eats its depth
    spread becomes unobservable) and the bias bound with the correction's share."""
    crops, pts, mask, R, t = _batch(11, [40, 25, 60], dtype)
    rng = np.random.default_rng(4)
    t0 = F.reference_point(pts, mask=mask)
    q = F.object_targets(pts, R, t, t0, mask=mask)
    q = q + torch.as_tensor(rng.normal(scale=1e-4, size=q.shape), dtype=q.dtype) * mask[..., None]
    k = F.kappa(pts, t0, mask=mask)
    S = (k * k).sum(1)
    kv = torch.as_tensor(rng.uniform(0.5, 1.5, size=mask.shape), dtype=pts.dtype) * mask
    kv = kv * (torch.tensor([0.02, 0.5, 0.99], dtype=pts.dtype) * S / (kv.sum(1)))[:, None]  # row 2: S' ≈ 0.01 S
    for tol in (None, 1e-2):
        sol = F.solve_pose(pts, t0, q, mask=mask, kappa_variance=kv, tol=tol, gate=False)
        for b, (p, _, _) in enumerate(crops):
            n = len(p)
            ref = geo6d.solve_pose(p.astype(dtype), t0[b].numpy(), q[b, :n].numpy(), kappa_variance=kv[b, :n].numpy(),
                                   tol=tol, gate=False)
            assert bool(sol.observable[b]) == ref.observable
            rtol = 1e-3 if dtype == np.float32 else 1e-9
            if ref.t is not None:
                np.testing.assert_allclose(sol.t[b].numpy(), ref.t, rtol=rtol, atol=1e-6 if dtype == np.float32 else 1e-12)
                np.testing.assert_allclose(float(sol.translation_bias[b]), ref.translation_bias, rtol=rtol)
            else:
                assert bool(torch.isnan(sol.t[b]).all())
    assert not bool(F.solve_pose(pts, t0, q, mask=mask, kappa_variance=kv, gate=False).observable[2])
    with pytest.raises(ValueError, match="expected 'kappa_variance' of shape"):
        F.solve_pose(pts, t0, q, mask=mask, kappa_variance=kv[:, :3])
    with pytest.raises(ValueError, match="non-negative 'kappa_variance'"):
        F.solve_pose(pts, t0, q, mask=mask, kappa_variance=-kv - 1)
