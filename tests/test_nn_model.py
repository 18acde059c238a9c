"""Rotation representations, losses (against brute force and geo6d.metrics),
the Geo6D plug-in, the reference regressor and its ablation switches."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
from hypothesis import given, settings, strategies as st  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import geo6d  # noqa: E402
from geo6d.nn import functional as F  # noqa: E402
from geo6d.nn import losses as L  # noqa: E402
from geo6d.nn.head import Geo6D, ModelConfig  # noqa: E402
from geo6d.nn.regressor import ABLATIONS, TABLE6, PointNetBackbone, ablation_config, build_regressor  # noqa: E402
from geo6d.nn.rotation import (matrix_to_rotation_6d, project_to_so3, quaternion_to_matrix,  # noqa: E402
                               ray_rotation, rotation_6d_to_matrix)

torch.set_num_threads(1)


def _rots(seed, n):
    return torch.as_tensor(Rotation.random(n, random_state=seed).as_matrix())


# ----------------------------------------------------------------------------- rotations
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_6d_round_trip_and_gram_schmidt(seed):
    R = _rots(seed, 8)
    assert torch.allclose(rotation_6d_to_matrix(matrix_to_rotation_6d(R)), R, atol=1e-12)
    x = torch.as_tensor(np.random.default_rng(seed).normal(size=(8, 6)))
    M = rotation_6d_to_matrix(x)
    assert torch.allclose(M.mT @ M, torch.eye(3, dtype=M.dtype).expand(8, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(M), torch.ones(8, dtype=M.dtype), atol=1e-12)
    # the first column is the normalised first 3-vector (Zhou et al.'s column convention)
    assert torch.allclose(M[..., 0], x[:, :3] / x[:, :3].norm(dim=-1, keepdim=True), atol=1e-12)


def test_quaternion_matches_scipy_and_projection_matches_core():
    q = np.random.default_rng(0).normal(size=(10, 4))  # (w, x, y, z), unnormalised
    want = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    assert np.allclose(quaternion_to_matrix(torch.as_tensor(q)).numpy(), want, atol=1e-12)
    M = np.random.default_rng(1).normal(size=(10, 3, 3))
    assert np.allclose(project_to_so3(torch.as_tensor(M)).numpy(), geo6d.orthonormalize(M), atol=1e-12)


def test_rotation_gradcheck():
    x = torch.as_tensor(np.random.default_rng(2).normal(size=(3, 6))).requires_grad_(True)
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (x,))
    q = torch.as_tensor(np.random.default_rng(3).normal(size=(3, 4))).requires_grad_(True)
    assert torch.autograd.gradcheck(quaternion_to_matrix, (q,))


# ----------------------------------------------------------------------------- losses
def _poses(seed, B=6, M=50):
    rng = np.random.default_rng(seed)
    R_gt, R_pr = _rots(seed, B), _rots(seed + 1, B)
    t_gt = torch.as_tensor(rng.normal(scale=0.1, size=(B, 3)) + [0, 0, 0.8])
    t_pr = t_gt + torch.as_tensor(rng.normal(scale=0.01, size=(B, 3)))
    pts = torch.as_tensor(rng.uniform(-0.05, 0.05, size=(B, M, 3)))
    return R_pr, t_pr, R_gt, t_gt, pts


def test_add_and_adds_against_brute_force():
    R_pr, t_pr, R_gt, t_gt, pts = _poses(0)
    add = L.add(R_pr, t_pr, R_gt, t_gt, pts).numpy()
    adds = L.adds(R_pr, t_pr, R_gt, t_gt, pts).numpy()
    for b in range(pts.shape[0]):
        P = pts[b].numpy()
        est = P @ R_pr[b].numpy().T + t_pr[b].numpy()
        gt = P @ R_gt[b].numpy().T + t_gt[b].numpy()
        assert np.isclose(add[b], np.mean(np.linalg.norm(est - gt, axis=1)), rtol=1e-12)
        nn = [min(np.linalg.norm(est - g, axis=1)) for g in gt]  # each GT point's nearest estimate
        assert np.isclose(adds[b], np.mean(nn), rtol=1e-13)  # direct differences: a few eps of float64
    sym = torch.tensor([True, False, True, False, False, True])
    both = L.add_or_adds(R_pr, t_pr, R_gt, t_gt, pts, sym).numpy()
    assert np.allclose(both, np.where(sym.numpy(), adds, add))
    assert np.all(adds <= add + 1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("direction", ["gt_to_pred", "pred_to_gt"])
def test_adds_exact_in_float32_near_convergence(seed, direction):
    """The losses' ADD-S (and the dense host's, which shares its search) is exact to rounding in
    float32 where training ends: objects 0.8 m from the camera, estimates 0.1–3 mm and a little
    rotation off.  Error model: the nearest neighbour is ranked in float64 in the object frame
    (2⁻⁵² of the model's squared extent, far below any gap between candidates here), and each
    distance is the norm of a difference of float32 camera-frame points of size 0.85 m, each
    rounded once (2 · 2⁻²⁴ · 0.85 ≈ 1e-7 m): within 2e-7 m of the float64 brute force per point,
    so the mean too.  cdist's default distances miss by up to the whole distance here.  The
    gradient is the nearest pair's (that of the brute force's min), to the same 1e-7 m over the
    smallest distance (0.1 mm): 1e-3 of its size."""
    rng = np.random.default_rng(seed)
    B, M = 4, 64
    pts64 = rng.uniform(-0.05, 0.05, (B, M, 3))
    R_gt = Rotation.random(B, random_state=seed).as_matrix()
    R_pr = (Rotation.from_rotvec(rng.normal(size=(B, 3)) * 1e-3) * Rotation.from_matrix(R_gt)).as_matrix()
    t_gt = rng.normal(scale=0.05, size=(B, 3)) + [0.0, 0.0, 0.8]
    t_pr = t_gt + rng.normal(size=(B, 3)) * rng.uniform(1e-4, 3e-3, (B, 1))
    f32 = [torch.tensor(x, dtype=torch.float32) for x in (R_pr, t_pr, R_gt, t_gt, pts64)]
    f32[1].requires_grad_()
    d = L.adds(*f32, direction=direction)
    P = f32[4].double().numpy()
    est = np.einsum("bij,bmj->bmi", f32[0].double().numpy(), P) + f32[1].detach().double().numpy()[:, None]
    gt = np.einsum("bij,bmj->bmi", f32[2].double().numpy(), P) + f32[3].double().numpy()[:, None]
    q, s = (gt, est) if direction == "gt_to_pred" else (est, gt)
    brute = np.linalg.norm(q[:, :, None] - s[:, None], axis=-1).min(-1)
    assert np.max(np.abs(d.detach().double().numpy() - brute.mean(-1))) <= 2e-7
    cd = torch.cdist(torch.tensor(q, dtype=torch.float32), torch.tensor(s, dtype=torch.float32)).min(-1).values
    assert float((cd.double() - torch.tensor(brute)).abs().max()) > 1e-5  # what the default would have given
    d.sum().backward()
    t64 = torch.tensor(f32[1].detach().double().numpy(), requires_grad=True)
    e = torch.einsum("bij,bmj->bmi", f32[0].double(), f32[4].double()) + t64[:, None]
    g = torch.tensor(gt)
    qq, ss = (g, e) if direction == "gt_to_pred" else (e, g)
    torch.cdist(qq, ss, compute_mode="donot_use_mm_for_euclid_dist").min(-1).values.mean(-1).sum().backward()
    assert torch.allclose(f32[1].grad.double(), t64.grad, atol=1e-3 * float(t64.grad.abs().max()))


@pytest.mark.parametrize("B, P, M", [(5, 8, 128), (3, 1, 40), (7, 3, 17)])
def test_nearest_model_points_equal_a_brute_force(B, P, M):
    """The neighbour search of ADD-S against a float64 brute force in the camera frame, with one
    query pose per sample and P searched poses; (5, 8, 128) makes each sample's products 1 MiB, so
    the search runs sample by sample (chunks of one), the others in one chunk or a few."""
    rng = np.random.default_rng(B * 100 + P)
    pts = torch.tensor(rng.uniform(-0.05, 0.05, (B, M, 3)))
    Rq = torch.tensor(Rotation.random(B, random_state=1).as_matrix())
    Rs = torch.tensor(Rotation.random(B * P, random_state=2).as_matrix()).view(B, P, 3, 3)
    tq = torch.tensor(rng.normal(scale=0.05, size=(B, 3)) + [0, 0, 0.8])
    ts = tq[:, None] + torch.tensor(rng.normal(scale=0.01, size=(B, P, 3)))
    got = F.nearest_model_points(Rq, tq, Rs, ts, pts)
    q = torch.einsum("bij,bmj->bmi", Rq, pts) + tq[:, None]
    s = torch.einsum("bpij,bmj->bpmi", Rs, pts) + ts[:, :, None]
    d = (q[:, None, :, None] - s[:, :, None]).norm(dim=-1)  # (B, P, M queries, M candidates)
    assert got.shape == (B, P, M) and torch.equal(got, d.argmin(-1))


def test_decomposition_sums_and_matches_closed_form():
    R_pr, t_pr, R_gt, t_gt, pts = _poses(1)
    parts = L.add_loss_decomposition(R_pr, t_pr, R_gt, t_gt, pts)
    assert torch.allclose(parts["rotation"] + parts["translation"] + parts["cross"], parts["total"], atol=1e-14)
    d = torch.einsum("bij,bmj->bmi", R_pr, pts) + t_pr[:, None] - torch.einsum("bij,bmj->bmi", R_gt, pts) - t_gt[:, None]
    assert torch.allclose(parts["total"], (d**2).sum(-1).mean(-1), atol=1e-14)
    # a pure translation error has no rotation part, and vice versa
    p0 = L.add_loss_decomposition(R_gt, t_pr, R_gt, t_gt, pts)
    assert torch.all(p0["rotation"] == 0) and torch.allclose(p0["translation"], ((t_pr - t_gt) ** 2).sum(-1))


def test_losses_agree_with_geo6d_metrics():
    metrics = pytest.importorskip("geo6d.metrics")
    if not all(hasattr(metrics, n) for n in ("add", "adds", "add_loss_decomposition")):
        pytest.skip("geo6d.metrics API not available")
    R_pr, t_pr, R_gt, t_gt, pts = _poses(2)
    add = L.add(R_pr, t_pr, R_gt, t_gt, pts).numpy()
    adds = L.adds(R_pr, t_pr, R_gt, t_gt, pts).numpy()
    parts = L.add_loss_decomposition(R_pr, t_pr, R_gt, t_gt, pts)
    for b in range(pts.shape[0]):
        args = (R_pr[b].numpy(), t_pr[b].numpy(), R_gt[b].numpy(), t_gt[b].numpy(), pts[b].numpy())
        assert np.isclose(float(np.squeeze(metrics.add(*args))), add[b], rtol=1e-10)
        assert np.isclose(float(np.squeeze(metrics.adds(*args))), adds[b], rtol=1e-10)
        dec = metrics.add_loss_decomposition(*args)
        get = (lambda k: dec[k]) if isinstance(dec, dict) else (lambda k: getattr(dec, k))
        for k in ("rotation", "translation", "cross", "total"):
            assert np.isclose(float(np.squeeze(get(k))), float(parts[k][b]), rtol=1e-10, atol=1e-15)


def test_geo_loss_masked_mean_of_norms():
    rng = np.random.default_rng(4)
    p = torch.as_tensor(rng.normal(size=(2, 5, 3)))
    q = torch.as_tensor(rng.normal(size=(2, 5, 3)))
    mask = torch.tensor([[1, 1, 0, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    g = L.geo_loss(p, q, mask).numpy()
    n = np.linalg.norm((p - q).numpy(), axis=-1)
    assert np.allclose(g, [n[0, :2].mean(), n[1].mean()], rtol=1e-12)
    with pytest.raises(ValueError, match="same shape"):
        L.geo_loss(p, q[:, :3])
    with pytest.raises(ValueError, match="lambda_geo"):
        L.Geo6DLoss(-1.0)


# ----------------------------------------------------------------------------- model
def _crops(seed=0, B=4, N=40):
    rng = np.random.default_rng(seed)
    R = _rots(seed, B)
    t = torch.as_tensor(np.c_[rng.uniform(-0.1, 0.1, (B, 2)), rng.uniform(0.6, 0.9, B)])
    a = torch.as_tensor(rng.uniform(-0.05, 0.05, size=(B, N, 3)))
    pts = torch.einsum("bij,bnj->bni", R, a) + t[:, None]
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[0, N // 2:] = False
    mask[2, 10:] = False
    rgb = torch.as_tensor(rng.uniform(size=(B, N, 3)))
    K = torch.tensor([[143.0, 0, 81], [0, 143.0, 60], [0, 0, 1]], dtype=torch.float64)
    uv = torch.stack([pts[..., 0] / pts[..., 2] * 143 + 81, pts[..., 1] / pts[..., 2] * 143 + 60], -1)
    roi = torch.cat([uv.min(1).values, uv.max(1).values], -1)
    return pts, mask, rgb, R, t, roi, K


def _expected_inputs(cfg, pts, mask, t0, rgb):
    """The row's input channels recomputed from the channel definitions (docs/design.md §4), per point."""
    if cfg.frame == "allocentric":
        Rr = ray_rotation(t0)
        pts, t0 = torch.einsum("bji,bnj->bni", Rr, pts), torch.einsum("bji,bj->bi", Rr, t0)
    x, x0 = pts, t0[:, None, :]
    d, d0 = pts[..., 2:3], t0[:, None, 2:3]
    base = {"absolute": x, "offset": x - x0,
            "geo6d": torch.cat([x[..., :2] / d - x0[..., :2] / d0, d - d0], -1)}[cfg.kind]
    chans = [base]
    if cfg.use_dd0:
        chans.append(d * d0)
    if cfg.use_t0_over_dd0:
        chans.append(x0 / (d * d0))
    if cfg.exact_kappa:
        chans.append((d - d0) / (d * d0))
    if cfg.rgb:
        chans.append(rgb)
    return torch.where(mask[..., None], torch.cat(chans, -1), torch.zeros(()).double())


@pytest.mark.parametrize("name", list(ABLATIONS))
def test_every_ablation_row_runs_and_selects_its_channels(name):
    cfg = ablation_config(name, width=16, hidden=16)
    pts, mask, rgb, R, t, roi, K = _crops()
    model = build_regressor(cfg).double()
    model.fit_normalizer(pts, mask, R, t, rgb, roi, K)
    model.train()
    out = model(pts, mask, rgb, roi, K)
    assert out.R.shape == (4, 3, 3) and out.t.shape == (4, 3)
    assert (out.dabc is not None) == cfg.geo_head
    t0 = F.reference_point(pts, cfg.strategy, mask=mask, roi=roi, K=K)
    assert torch.allclose(out.t0, t0)
    P, t0f, _ = model.to_frame(pts, t0)
    raw = model.raw_inputs(P, mask, t0f, rgb)
    assert raw.shape[-1] == cfg.in_channels == len(cfg.channel_names) + 3 * cfg.rgb
    assert torch.allclose(raw, _expected_inputs(cfg, pts, mask, t0, rgb), atol=1e-12)
    # translation: offset mode adds t0 back
    if cfg.translation_mode == "offset":
        assert torch.allclose(out.t_head, out.dt + t0)
    else:
        assert torch.allclose(out.t_head, out.dt)
    # the Geo head is off at inference unless the pose comes from it
    model.eval()
    assert (model(pts, mask, rgb, roi, K).dabc is None) == (cfg.pose_source == "head")


def test_table_rows_follow_the_paper():
    """Each row against the paper's definition (Table 5 of Chen et al. 2024), one switch per step."""
    c = {n: ablation_config(n) for n in ABLATIONS}
    names = lambda n: c[n].channel_names  # noqa: E731
    assert names("(1) absolute XYD") == ["x", "y", "d"] and c["(1) absolute XYD"].translation_mode == "absolute"
    assert names("(1) offset XYD") == ["x−x0", "y−y0", "d−d0"] and c["(1) offset XYD"].translation_mode == "offset"
    assert not c["(1) absolute XYD"].geo_head and not c["(1) offset XYD"].geo_head
    for n, target in (("(2) + Geo head a", "absolute"), ("(2) + Geo head a−a0", "offset"),
                      ("(2) + Geo head ΔABC", "geo6d")):
        assert names(n) == names("(1) offset XYD") and c[n].geo_head and c[n].geo_target == target
    assert names("(3) vanilla XYD + D·d0") == ["x−x0", "y−y0", "d−d0", "d·d0"]
    assert names("(3) proposed ΔXYD + D·d0") == ["Δx", "Δy", "Δd", "d·d0"]
    assert names("(4) + t0/(D·d0)") == ["Δx", "Δy", "Δd", "d·d0", "x0/(d·d0)", "y0/(d·d0)", "d0/(d·d0)"]
    for n in ("(3) vanilla XYD + D·d0", "(3) proposed ΔXYD + D·d0", "(4) + t0/(D·d0)"):
        assert c[n].geo_head and c[n].geo_target == "geo6d"
    # RGB on in every row but (5), which is (4) without it
    assert all(c[n].rgb for n in ABLATIONS if n != "(5) − RGB") and not c["(5) − RGB"].rgb
    assert replace(c["(5) − RGB"], rgb=True) == c["(4) + t0/(D·d0)"]
    # consecutive rows of the ladder differ in exactly one thing
    def diff(a, b):
        return {k for k in c[a].to_dict() if c[a].to_dict()[k] != c[b].to_dict()[k]}
    assert diff("(1) absolute XYD", "(1) offset XYD") == {"kind", "translation"}  # x vs x − t0 (and its t)
    assert diff("(1) offset XYD", "(2) + Geo head ΔABC") == {"geo_head"}
    assert diff("(2) + Geo head ΔABC", "(3) vanilla XYD + D·d0") == {"dd0"}
    assert diff("(3) vanilla XYD + D·d0", "(3) proposed ΔXYD + D·d0") == {"kind"}
    assert diff("(3) proposed ΔXYD + D·d0", "(4) + t0/(D·d0)") == {"t0_over_dd0"}
    assert {c[n].strategy for n in TABLE6} == {"mean", "roi_center_mean_depth", "roi_center_nearest_depth"}
    assert all(diff(n, "(4) + t0/(D·d0)") <= {"strategy"} for n in TABLE6)
    assert diff("pose from solver", "(4) + t0/(D·d0)") == {"pose_source"}
    assert diff("+ exact κ", "(4) + t0/(D·d0)") == {"exact_kappa"} and c["+ exact κ"].in_channels == 11
    assert diff("allocentric (4)", "(4) + t0/(D·d0)") == {"frame"}
    assert diff("allocentric offset XYD + Geo ΔABC", "(2) + Geo head ΔABC") == {"frame"}


def test_any_switch_combination_is_honoured_or_refused():
    # dd0 / t0/(d·d0) / κ with offset or absolute inputs are honoured (the paper's row 3 needs it)
    assert ModelConfig(kind="offset", dd0=True).channel_names[-1] == "d·d0"
    assert ModelConfig(kind="absolute", t0_over_dd0=True, exact_kappa=True).in_channels == 3 + 3 + 1
    assert ModelConfig(kind="geo6d", dd0=False).channel_names == ["Δx", "Δy", "Δd", "x0/(d·d0)", "y0/(d·d0)",
                                                                     "d0/(d·d0)"]
    with pytest.raises(ValueError, match="geo_head=True for geo_target"):
        ModelConfig(geo_head=False, geo_target="offset")
    with pytest.raises(ValueError, match="geo_head=True for lambda_geo"):
        ModelConfig(geo_head=False, lambda_geo=0.5)
    with pytest.raises(ValueError, match="translation 'offset' for frame 'allocentric'"):
        ModelConfig(kind="absolute", frame="allocentric")
    with pytest.raises(ValueError, match="'host'"):
        ModelConfig(host="cnn")
    with pytest.raises(ValueError, match="'dd0' as True, False or None"):
        ModelConfig(dd0=1)


class _ExactGeo(torch.nn.Module):
    """A head whose Geo output is the exact ΔABC (so the solver must return the true pose)."""

    def __init__(self, head, target):
        super().__init__()
        self.inner, self.target = head, target

    def forward(self, feats, mask, with_geo=True):
        dt, rot, _ = self.inner(feats, mask, with_geo)
        return dt, rot, (self.target if with_geo else None)


def test_solver_and_fused_pose_sources():
    pts, mask, rgb, R, t, roi, K = _crops(3)
    model = build_regressor(ModelConfig(width=16, hidden=16, pose_source="solver")).double().eval()
    t0 = F.reference_point(pts, mask=mask)
    model.head = _ExactGeo(model.head, F.object_targets(pts, R, t, t0, mask=mask) / model.geo_std)
    out = model(pts, mask)
    assert out.dabc is not None and out.solver.observable.all()
    assert torch.allclose(out.R, R, atol=1e-9) and torch.allclose(out.t, t, atol=1e-9)
    fused = model(pts, mask, pose_source="fused")
    assert torch.allclose(fused.R, project_to_so3(fused.R_head + R), atol=1e-9)
    assert torch.allclose(fused.t, 0.5 * (fused.t_head + t), atol=1e-9)
    head = model(pts, mask, pose_source="head")
    assert head.dabc is None and torch.equal(head.R, head.R_head)


def test_plugin_wraps_any_backbone_and_learns():
    torch.manual_seed(0)

    class PerPoint(torch.nn.Module):  # a "user" backbone: no pooling at all
        def __init__(self, c, w):
            super().__init__()
            self.net = torch.nn.Sequential(torch.nn.Linear(c, w), torch.nn.ReLU(), torch.nn.Linear(w, w))

        def forward(self, x, mask):
            return self.net(x)

    cfg = ModelConfig(hidden=32)
    model = Geo6D(PerPoint(cfg.in_channels, 32), 32, cfg).double()
    pts, mask, rgb, R, t, roi, K = _crops(5, B=8)
    model.fit_normalizer(pts, mask, R, t)
    opt = torch.optim.Adam(model.parameters(), 1e-2)
    loss_fn = L.Geo6DLoss(1.0)
    batch = {"R": R, "t": t, "model_points": torch.as_tensor(np.random.default_rng(0).uniform(-0.05, 0.05, (8, 30, 3))),
             "symmetric": torch.zeros(8, dtype=torch.bool), "mask": mask}
    first = None
    for _ in range(60):
        out = model(pts, mask)
        batch["geo_target"] = model.geo_target(pts, mask, R, t, out.t0)
        loss, logs = loss_fn(out, batch)
        first = logs if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert logs["loss"] < 0.5 * first["loss"]
    assert set(logs) >= {"add_s", "geo", "rot_part", "trans_part", "cross_part", "loss"}


def test_config_validation():
    with pytest.raises(ValueError, match="'kind'"):
        ModelConfig(kind="xyz")
    with pytest.raises(ValueError, match="geo_target='geo6d'"):
        ModelConfig(geo_target="absolute", pose_source="solver")
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({"widht": 3})
    with pytest.raises(ValueError, match="ablation row"):
        ablation_config("nope")
    model = build_regressor(ModelConfig(rgb=True, width=8, hidden=8))
    pts, mask, *_ = _crops()
    with pytest.raises(ValueError, match="'rgb'"):
        model(pts.float(), mask)
    with pytest.raises(ValueError, match="positive 'in_channels'"):
        PointNetBackbone(0)
