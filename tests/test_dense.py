"""The dense (ES6D-style) host: its inference rule against hand-worked cases, its loss against a
brute-force loop, forward/backward on a tiny grid batch, gradcheck of its differentiable parts, and
the allocentric frame (ray rotation, equivariance, the identity in the rotated frame)."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
from scipy.spatial.transform import Rotation  # noqa: E402

from geo6d.nn import functional as F  # noqa: E402
from geo6d.nn.dense import DenseBackbone, DenseHead, dense_loss, dense_pose, grid_side, loss_pixels  # noqa: E402
from geo6d.nn.head import ModelConfig  # noqa: E402
from geo6d.nn.losses import Geo6DLoss, geo_squared_loss  # noqa: E402
from geo6d.nn.regressor import ablation_config, build_regressor  # noqa: E402
from geo6d.nn.rotation import ray_rotation  # noqa: E402

torch.set_num_threads(1)


def test_dense_pose_hand_worked():
    # 1 crop, 5 pixels; pixel 3 is invalid and has the highest score (must be ignored)
    R_pix = torch.as_tensor(Rotation.random(5, random_state=0).as_matrix())[None]
    t_pix = torch.tensor([[[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0], [9.0, 9, 9], [4.0, 4, 4]]], dtype=torch.float64)
    score = torch.tensor([[0.2, 0.6, 0.4, 0.99, 0.1]], dtype=torch.float64)
    mask = torch.tensor([[True, True, True, False, True]])
    R, t = dense_pose(R_pix, t_pix, score, mask, k=2)
    assert torch.equal(R[0], R_pix[0, 1])  # best valid score 0.6
    # top-2 valid: pixels 1 (0.6) and 2 (0.4): (0.6·(0,2,0) + 0.4·(0,0,3)) / 1.0
    assert torch.allclose(t[0], torch.tensor([0.0, 1.2, 1.2], dtype=torch.float64))
    # k beyond the valid count: the invalid pixel still gets no weight
    _, t_all = dense_pose(R_pix, t_pix, score, mask, k=5)
    want = (0.2 * t_pix[0, 0] + 0.6 * t_pix[0, 1] + 0.4 * t_pix[0, 2] + 0.1 * t_pix[0, 4]) / 1.3
    assert torch.allclose(t_all[0], want)
    with pytest.raises(ValueError, match="positive 'k'"):
        dense_pose(R_pix, t_pix, score, mask, k=0)


def test_loss_pixels_every_kth_valid_pixel():
    mask = torch.zeros(2, 12, dtype=torch.bool)
    mask[0, [1, 2, 4, 5, 7, 8, 10]] = True  # 7 valid → stride ceil(7/3) = 3 → valid ranks 0, 3, 6
    mask[1, [0, 3]] = True  # 2 valid ≤ 3 → both, and one empty slot
    idx, ok = loss_pixels(mask, 3)
    assert sorted(idx[0][ok[0]].tolist()) == [1, 5, 10]
    assert sorted(idx[1][ok[1]].tolist()) == [0, 3] and int(ok[1].sum()) == 2


def _brute_dense_loss(R_pix, t_pix, score, mask, R, t, pts, sym, pixels, w):
    idx, ok = loss_pixels(mask, pixels)
    losses, adds = [], []
    for b in range(mask.shape[0]):
        per, a_all = [], []
        for j in range(idx.shape[1]):
            if not ok[b, j]:
                continue
            i = int(idx[b, j])
            est = pts[b] @ R_pix[b, i].T + t_pix[b, i]
            gt = pts[b] @ R[b].T + t[b]
            if sym[b]:
                a = torch.stack([(est - g).norm(dim=-1).min() for g in gt]).mean()
            else:
                a = (est - gt).norm(dim=-1).mean()
            per.append(a * score[b, i] - w * torch.log(score[b, i]))
            a_all.append(a)
        losses.append(torch.stack(per).mean())
        adds.append(torch.stack(a_all).mean())
    return torch.stack(losses).mean(), torch.stack(adds).mean()


def test_dense_loss_matches_a_loop():
    g = np.random.default_rng(1)
    B, N, M = 3, 16, 20
    R_pix = torch.as_tensor(Rotation.random(B * N, random_state=1).as_matrix()).view(B, N, 3, 3)
    t_pix = torch.as_tensor(g.normal(size=(B, N, 3)) * 0.05 + [0, 0, 0.8])
    score = torch.as_tensor(g.uniform(0.05, 0.95, size=(B, N)))
    mask = torch.as_tensor(g.uniform(size=(B, N)) < 0.7)
    R = torch.as_tensor(Rotation.random(B, random_state=2).as_matrix())
    t = torch.as_tensor(g.normal(size=(B, 3)) * 0.05 + [0, 0, 0.8])
    pts = torch.as_tensor(g.uniform(-0.05, 0.05, size=(B, M, 3)))
    sym = torch.tensor([False, True, False])
    got = dense_loss(R_pix, t_pix, score, mask, R, t, pts, sym, pixels=5, score_weight=0.01)
    want = _brute_dense_loss(R_pix, t_pix, score, mask, R, t, pts, sym, 5, 0.01)
    assert torch.allclose(got[0], want[0], atol=1e-12) and torch.allclose(got[1], want[1], atol=1e-12)


def test_geo_squared_loss_is_the_official_masked_mse():
    pred = torch.tensor([[[1.0, 2, 3], [5, 5, 5]], [[0, 0, 0], [1, 1, 1]]])
    target = torch.zeros_like(pred)
    mask = torch.tensor([[True, False], [True, True]])
    # (1+4+9) + 0 + 3 over 3 valid pixels
    assert float(geo_squared_loss(pred, target, mask)) == pytest.approx(17.0 / 3)


def _grid_batch(B=4, S=8, seed=0):
    g = np.random.default_rng(seed)
    R = torch.as_tensor(Rotation.random(B, random_state=seed).as_matrix())
    t = torch.as_tensor(np.c_[g.uniform(-0.05, 0.05, (B, 2)), g.uniform(0.7, 0.9, B)])
    a = torch.as_tensor(g.uniform(-0.04, 0.04, size=(B, S * S, 3)))
    pts = torch.einsum("bij,bnj->bni", R, a) + t[:, None]
    mask = torch.as_tensor(g.uniform(size=(B, S * S)) < 0.6)
    rgb = torch.as_tensor(g.uniform(size=(B, S * S, 3)))
    mp = torch.as_tensor(g.uniform(-0.04, 0.04, size=(B, 30, 3)))
    return pts, mask, rgb, R, t, mp


@pytest.mark.parametrize("row", ["(1) absolute XYD", "(1) offset XYD", "(4) + t0/(D·d0)", "allocentric (4)"])
def test_dense_forward_backward_and_vote(row):
    torch.manual_seed(0)
    cfg = ablation_config(row, host="dense", width=8, hidden=8, top_k=4)
    assert cfg.rotation_repr == "quaternion" and cfg.scaling == "raw"  # the official host's conventions
    pts, mask, rgb, R, t, mp = _grid_batch()
    model = build_regressor(cfg).double()
    model.fit_normalizer(pts, mask, R, t, rgb)
    assert torch.equal(model.in_mean, torch.zeros_like(model.in_mean))  # raw inputs: nothing standardised
    out = model(pts, mask, rgb)
    assert out.R_pix.shape == (4, 64, 3, 3) and out.t_pix.shape == (4, 64, 3) and out.score.shape == (4, 64)
    assert bool(((out.score > 0) & (out.score < 1)).all())
    # the pose is the official rule applied to the per-pixel outputs
    R0, t0 = dense_pose(out.R_pix, out.t_pix, out.score, mask, cfg.top_k)
    assert torch.allclose(out.R, R0, atol=1e-12) and torch.allclose(out.t, t0, atol=1e-12)
    if cfg.translation_mode == "offset" and cfg.frame == "camera":  # the vote: own point + head output
        _, tr, _, _ = model.head(model.backbone(
            model.raw_inputs(pts, mask, out.t0, rgb).to(model.in_mean.dtype), mask), 8, False)
        assert torch.allclose(out.t_pix, pts + tr * model.t_std + model.t_mean, atol=1e-12)
    batch = {"R": R, "t": t, "model_points": mp, "symmetric": torch.tensor([False, True, False, False]),
             "mask": mask}
    if cfg.geo_head:
        batch["geo_target"] = model.geo_target(pts, mask, R, t, out.t0)
    loss, logs = Geo6DLoss.from_config(cfg)(out, batch)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    assert set(logs) >= {"add_s", "rot_part", "trans_part", "loss"} and (("geo" in logs) == cfg.geo_head)


def test_a_geo_head_batch_without_target_is_an_error():
    cfg = ModelConfig(host="dense", width=8, hidden=8, rgb=False)
    pts, mask, rgb, R, t, mp = _grid_batch()
    model = build_regressor(cfg).double()
    out = model(pts, mask)
    with pytest.raises(ValueError, match="geo_target"):
        Geo6DLoss.from_config(cfg)(out, {"R": R, "t": t, "model_points": mp, "mask": mask,
                                          "symmetric": torch.zeros(4, dtype=torch.bool)})


def test_dense_parts_gradcheck():
    g = np.random.default_rng(3)
    B, N, M = 2, 6, 5
    R_pix = torch.as_tensor(Rotation.random(B * N, random_state=3).as_matrix()).view(B, N, 3, 3)
    mask = torch.tensor([[True, True, False, True, True, True], [True, False, True, True, False, True]])
    R = torch.as_tensor(Rotation.random(B, random_state=4).as_matrix())
    t = torch.as_tensor(g.normal(size=(B, 3)) * 0.05 + [0, 0, 0.8])
    pts = torch.as_tensor(g.uniform(-0.05, 0.05, size=(B, M, 3)))
    t_pix = torch.as_tensor(g.normal(size=(B, N, 3)) * 0.05 + [0, 0, 0.8]).requires_grad_(True)
    s = torch.as_tensor(g.uniform(0.2, 0.8, size=(B, N))).requires_grad_(True)
    sym = torch.tensor([False, False])
    assert torch.autograd.gradcheck(lambda tp, sc: dense_loss(R_pix, tp, sc, mask, R, t, pts, sym, pixels=4)[0],
                                    (t_pix, s))
    w = torch.as_tensor(g.uniform(0.2, 0.8, size=(B, N))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda sc, tp: dense_pose(R_pix, tp, sc, mask, k=3)[1], (w, t_pix))
    t0 = torch.tensor([[0.2, -0.1, 0.9], [0.0, 0.05, 0.7]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(ray_rotation, (t0,))


def test_backbone_grid_contract():
    bb = DenseBackbone(5, 8).double()
    with pytest.raises(ValueError, match="S×S grid"):
        bb(torch.zeros(2, 50, 5, dtype=torch.float64), torch.ones(2, 50, dtype=torch.bool))
    assert grid_side(64) == 8
    out = bb(torch.zeros(2, 64, 5, dtype=torch.float64), torch.ones(2, 64, dtype=torch.bool))
    assert out.shape == (2, 16, bb.out_dim)  # stride 2: (S/2)² pixels


# ----------------------------------------------------------------------------- allocentric frame
def test_ray_rotation_is_the_smallest_rotation_onto_the_ray():
    g = np.random.default_rng(5)
    t0 = torch.as_tensor(np.c_[g.uniform(-0.5, 0.5, (50, 2)), g.uniform(0.3, 1.5, 50)])
    Rr = ray_rotation(t0)
    n = t0 / t0.norm(dim=-1, keepdim=True)
    assert torch.allclose(Rr[..., 2], n, atol=1e-12)
    assert torch.allclose(Rr.mT @ Rr, torch.eye(3, dtype=torch.float64).expand(50, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(Rr), torch.ones(50, dtype=torch.float64), atol=1e-12)
    # smallest: its angle equals the angle between e_z and the ray (scipy as the oracle)
    ang = Rotation.from_matrix(Rr.numpy()).magnitude()
    assert np.allclose(ang, np.arccos(n[:, 2].numpy()), atol=1e-9)
    # and its axis is perpendicular to both (no twist about the ray)
    axis = Rotation.from_matrix(Rr.numpy()).as_rotvec()
    assert np.allclose(axis[:, 2], 0, atol=1e-12)
    with pytest.raises(ValueError, match="in front of the camera"):
        ray_rotation(torch.tensor([[0.0, 0.0, -1.0]]))


@pytest.mark.parametrize("host", ["global", "dense"])
def test_allocentric_model_is_equivariant_to_moving_the_object_off_axis(host):
    """A crop whose t0 lies on the optical axis, swung about the camera centre onto another ray by
    exactly that ray's rotation, gives the same allocentric inputs: the pose swings with it."""
    torch.manual_seed(0)
    pts, mask, rgb, R, t, _ = _grid_batch(B=2, S=8, seed=7)
    t0 = F.reference_point(pts, mask=mask)
    # re-centre each crop so that t0 lies exactly on the optical axis
    Rc = ray_rotation(t0)
    pts, R, t = torch.einsum("bji,bnj->bni", Rc, pts), Rc.mT @ R, torch.einsum("bji,bj->bi", Rc, t)
    model = build_regressor(ablation_config("allocentric (4)", host=host, width=8, hidden=8)).double().eval()
    model.fit_normalizer(pts, mask, R, t, rgb)
    d = torch.tensor([[0.35, -0.2, 1.0], [-0.3, 0.25, 1.0]], dtype=torch.float64)
    Rs = ray_rotation(d)
    moved = torch.einsum("bij,bnj->bni", Rs, pts)
    a, b = model(pts, mask, rgb), model(moved, mask, rgb)
    assert torch.allclose(b.R, Rs @ a.R, atol=1e-9) and torch.allclose(b.t, torch.einsum("bij,bj->bi", Rs, a.t), atol=1e-9)
    # the camera-frame model does see the move (its t0/(d·d0) channels carry the lateral position)
    cam = build_regressor(ablation_config("(4) + t0/(D·d0)", host=host, width=8, hidden=8)).double().eval()
    x1 = cam.raw_inputs(pts, mask, F.reference_point(pts, mask=mask), rgb)
    x2 = cam.raw_inputs(moved, mask, F.reference_point(moved, mask=mask), rgb)
    assert not torch.allclose(x1, x2, atol=1e-6)


def test_identity_holds_for_the_allocentric_geo_target():
    pts, mask, rgb, R, t, _ = _grid_batch(B=3, S=8, seed=9)
    model = build_regressor(ablation_config("allocentric (4)", width=8, hidden=8)).double()
    t0 = F.reference_point(pts, mask=mask)
    q = model.geo_target(pts, mask, R, t, t0)
    P, t0f, Rr = model.to_frame(pts, t0)
    r = F.constraint_residual(P, t0f, q, Rr.mT @ R, torch.einsum("bji,bj->bi", Rr, t), mask=mask)
    assert float(r.abs().max()) < 1e-12
    # and the solver recovers the camera-frame pose from it after rotating back
    sol = F.solve_pose(P, t0f, q, mask=mask)
    assert torch.allclose(Rr @ sol.R, R, atol=1e-9)
    assert torch.allclose(torch.einsum("bij,bj->bi", Rr, sol.t), t, atol=1e-9)


def test_ray_rotation_twins_agree():
    """The benchmark's numpy ray rotation (which places the objects) and the model's torch one
    (which builds the allocentric frame) are the same function."""
    from geo6d.sim.poses import ray_rotation as ray_rotation_numpy

    t = np.random.default_rng(11).normal(size=(20, 3)) * [0.4, 0.4, 0.1] + [0, 0, 1.0]
    assert np.allclose(ray_rotation_numpy(t), ray_rotation(torch.as_tensor(t)).numpy(), atol=1e-14)


def test_split_features_and_channels_last_compute_the_same_function():
    """Issue 22's faster step computes what the plain path computes: the heads on the backbone's
    (local, global) split equal the heads on the concatenated features (W [d; g] = W_d d + W_g g),
    and the NHWC weights give the NCHW convolution's values; float64, to rounding (1e-12)."""
    torch.manual_seed(0)
    bb = DenseBackbone(5, 8).double()
    plain = DenseBackbone(5, 8).double()
    plain.load_state_dict(bb.state_dict())
    plain.to(memory_format=torch.contiguous_format)
    assert bb.enc1[0][0].weight.is_contiguous(memory_format=torch.channels_last)
    assert plain.enc1[0][0].weight.is_contiguous()
    x = torch.randn(3, 64, 5, dtype=torch.float64)
    mask = torch.rand(3, 64) > 0.3
    local, g = bb.forward_split(x, mask)
    feats = plain(x, mask)
    assert torch.allclose(torch.cat([local, g[:, None].expand(-1, local.shape[1], -1)], -1), feats, atol=1e-12)
    for geo in (True, False):
        head = DenseHead(bb.out_dim, 16, "quaternion", geo_head=True).double()
        a = head((local, g), 8, geo)
        b = head(feats, 8, geo)
        for u, v in zip(a, b):
            assert (u is None) == (v is None) and (u is None or torch.allclose(u, v, atol=1e-12))
    # and the gradients agree too
    head = DenseHead(bb.out_dim, 16, "quaternion", geo_head=True).double()
    (sum(o.sum() for o in head((local, g), 8, True))).backward()
    ga = [p.grad.clone() for p in head.parameters()]
    head.zero_grad()
    (sum(o.sum() for o in head(feats.detach(), 8, True))).backward()
    for u, p in zip(ga, head.parameters()):
        assert torch.allclose(u, p.grad, atol=1e-10)


def _step_outputs(cfg, dtype, pixels_from_loss: bool):
    """One forward/loss/backward of a seeded dense model on a fixed batch: (loss, logs, out, grads)."""
    from benchmarks.bench_compile import _batches

    torch.manual_seed(0)
    b = _batches(torch, 1, 6, 16, seed=3)[0]
    b = {k: (v.to(dtype) if isinstance(v, torch.Tensor) and v.is_floating_point() else v) for k, v in b.items()}
    model = build_regressor(cfg).to(dtype)
    model.fit_normalizer(b["points"], b["mask"], b["R"], b["t"])
    loss_fn = Geo6DLoss.from_config(cfg)
    pixels = loss_fn.pixel_index(b["mask"]) if pixels_from_loss else None
    out = model(b["points"], b["mask"], with_geo=cfg.geo_head, pose_source="head", pixels=pixels)
    if cfg.geo_head:
        b["geo_target"] = model.geo_target(b["points"], b["mask"], b["R"], b["t"], out.t0)
    loss, logs = loss_fn(out, b)
    loss.backward()
    return loss.detach(), logs, out, [p.grad.clone() for p in model.parameters()]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("over", [dict(kind="offset", geo_head=False),
                                  dict(kind="geo6d", geo_head=True, frame="allocentric"),
                                  dict(kind="absolute", geo_head=True, rotation="6d")])
def test_poses_at_the_loss_pixels_compute_the_same_step(dtype, over):
    """Issue 22's quicker step evaluates the per-pixel rotation and translation only at the loss's
    pixels and the pose rule's (``forward(pixels=...)``, as ``train_step`` does): the loss, every log,
    the pose, the scores and the Geo head are bit for bit those of the every-pixel forward (a pixel
    takes its cell's value either way), and the gradients differ by the order of their sums only:
    to a few float epsilons of the largest (float32 1.2e-7, float64 2.2e-16; 64 eps allowed)."""
    cfg = ModelConfig(host="dense", width=8, hidden=16, loss_pixels=10, top_k=5, **over)
    l0, logs0, o0, g0 = _step_outputs(cfg, dtype, False)
    l1, logs1, o1, g1 = _step_outputs(cfg, dtype, True)
    assert torch.equal(l0, l1) and logs0 == logs1
    for name in ("R", "t", "R_head", "t_head", "score", "dabc", "dt"):
        a, b = getattr(o0, name), getattr(o1, name)
        assert (a is None and b is None) or torch.equal(a, b), name
    assert o0.pixels is None and o1.pixels.shape == (6, 10) and o1.R_pix.shape == (6, 10, 3, 3)
    idx = o1.pixels
    assert torch.equal(torch.gather(o0.R_pix, 1, idx[..., None, None].expand(-1, -1, 3, 3)), o1.R_pix)
    assert torch.equal(torch.gather(o0.t_pix, 1, idx[..., None].expand(-1, -1, 3)), o1.t_pix)
    eps = torch.finfo(dtype).eps
    for a, b in zip(g0, g1):
        assert float((a - b).abs().max()) <= 64 * eps * max(float(a.abs().max()), 1e-30)


def test_pixels_argument_is_validated():
    mask = torch.ones(2, 64, dtype=torch.bool)
    pts = torch.randn(2, 64, 3) * 0.02 + torch.tensor([0.0, 0.0, 0.7])
    dense = build_regressor(ModelConfig(host="dense", width=8, hidden=8))
    with pytest.raises(ValueError, match=r"expected 'pixels' as a \(B=2, P\) long tensor, got torch.float32"):
        dense(pts, mask, pixels=torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"as a \(B=2, P\) long tensor, got torch.int64 of shape \(3, 1\)"):
        dense(pts, mask, pixels=torch.zeros(3, 1, dtype=torch.long))
    with pytest.raises(ValueError, match=r"expected 'pixels' in \[0, 64\), got \[0, 64\]"):
        dense(pts, mask, pixels=torch.tensor([[0, 64], [1, 2]]))
    with pytest.raises(ValueError, match="expected pixels=None for a host without per-pixel poses"):
        build_regressor(ModelConfig(width=8, hidden=8))(pts, mask, pixels=torch.zeros(2, 3, dtype=torch.long))
    # the loss refuses poses evaluated at pixels other than its own
    cfg = ModelConfig(host="dense", width=8, hidden=8, loss_pixels=4, geo_head=False)
    out = build_regressor(cfg)(pts, mask, pixels=torch.zeros(2, 4, dtype=torch.long))
    b = dict(R=torch.eye(3).expand(2, 3, 3), t=torch.zeros(2, 3), model_points=torch.randn(2, 5, 3),
             symmetric=torch.zeros(2, dtype=torch.bool), mask=mask)
    with pytest.raises(ValueError, match="expected the per-pixel poses at the loss's own 4 pixels per crop"):
        Geo6DLoss.from_config(cfg)(out, b)


@pytest.mark.parametrize("h, side", [(4, 8), (3, 5), (8, 8), (5, 9), (2, 7)])
def test_pixel_cells_are_nearest_upsampling(h, side):
    """The head picks each pixel's cell by the map of ``interpolate(mode="nearest")``, odd sizes too."""
    from geo6d.nn.dense import _pixel_cells

    x = torch.randn(2, 3, h, h)
    up = torch.nn.functional.interpolate(x, size=(side, side), mode="nearest").flatten(2)
    assert torch.equal(x.flatten(2)[:, :, _pixel_cells(h, side, x.device)], up)
