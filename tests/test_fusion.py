"""Issue 22 (item 4): ``pose_source="fused"`` weighs the head's and the solver's poses by their
uncertainties: the solver's stated error per crop against the head's error calibrated on
validation crops.  Checked against hand-worked weights, the limits (a sure solver, a sure head),
the former equal-weight rule when uncalibrated, and an independent rotation-angle oracle."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

torch = pytest.importorskip("torch")

from geo6d.nn import functional as F  # noqa: E402
from geo6d.nn.head import ModelConfig  # noqa: E402
from geo6d.nn.regressor import build_regressor  # noqa: E402
from geo6d.nn.rotation import project_to_so3  # noqa: E402


def _solver(R, t, rot_se, rot_bias, t_se, t_bias, observable):
    B = len(R)
    z = torch.zeros(B, dtype=torch.float64)
    return F.TorchPoseSolution(R, t, z, torch.as_tensor(observable), z, torch.zeros(B, 6, 6, dtype=torch.float64),
                               torch.as_tensor(rot_se, dtype=torch.float64), torch.as_tensor(rot_bias, dtype=torch.float64),
                               torch.as_tensor(t_se, dtype=torch.float64), torch.as_tensor(t_bias, dtype=torch.float64), z)


def _poses(B, seed):
    R = torch.as_tensor(Rotation.random(B, random_state=seed).as_matrix())
    t = torch.as_tensor(np.random.default_rng(seed).uniform([-0.2, -0.2, 0.5], [0.2, 0.2, 1.5], (B, 3)))
    return R, t


@pytest.fixture
def model():
    return build_regressor(ModelConfig(width=8, hidden=8)).double()


def test_uncalibrated_fusion_is_the_equal_weight_rule(model):
    (Rh, th), (Rs, ts) = _poses(5, 0), _poses(5, 1)
    ok = [True, True, False, True, False]
    sol = _solver(Rs, torch.where(torch.tensor(ok)[:, None], ts, torch.nan), [0.1] * 5, [0.0] * 5, [0.01] * 5,
                  [0.0] * 5, ok)
    R, t, w_rot, w_t = model.fuse(Rh, th, sol)
    assert torch.equal(model.fusion_var, torch.tensor([-1.0, -1.0], dtype=torch.float64))
    np.testing.assert_allclose(R, project_to_so3(Rh + Rs), atol=1e-12)
    want_t = torch.where(torch.tensor(ok)[:, None], 0.5 * (th + ts), th)
    np.testing.assert_allclose(t, want_t, atol=1e-15)
    assert torch.all(w_rot == 0.5) and w_t.tolist() == [0.5, 0.5, 0.0, 0.5, 0.0]


def test_calibrated_weights_are_inverse_variance(model):
    (Rh, th), (Rs, ts) = _poses(4, 2), _poses(4, 3)
    model.fusion_var.copy_(torch.tensor([0.02, 4e-4], dtype=torch.float64))
    rot_se, rot_bias = [0.0, 0.1, 1e-6, 10.0], [0.0, 0.05, 0.0, 0.0]
    t_se, t_bias = [0.0, 0.01, 1e-7, 5.0], [0.0, 0.002, 0.0, 0.0]
    sol = _solver(Rs, ts, rot_se, rot_bias, t_se, t_bias, [True] * 4)
    R, t, w_rot, w_t = model.fuse(Rh, th, sol)
    # hand-worked: w = v / (v + 3 se² + bias²)
    want_rot = [1.0, 0.02 / (0.02 + 3 * 0.01 + 0.0025), 0.02 / (0.02 + 3e-12), 0.02 / (0.02 + 300.0)]
    want_t = [1.0, 4e-4 / (4e-4 + 3e-4 + 4e-6), 4e-4 / (4e-4 + 3e-14), 4e-4 / (4e-4 + 75.0)]
    np.testing.assert_allclose(w_rot, want_rot, rtol=1e-12)
    np.testing.assert_allclose(w_t, want_t, rtol=1e-12)
    # the limits: a sure solver gives its pose, an unsure one the head's
    np.testing.assert_allclose(R[0], Rs[0], atol=1e-12)
    np.testing.assert_allclose(t[0], ts[0], atol=1e-15)
    np.testing.assert_allclose(R[3], project_to_so3(Rh[3:] + w_rot[3] / (1 - w_rot[3]) * Rs[3:])[0], atol=1e-12)
    assert (Rotation.from_matrix(R[3].numpy()) * Rotation.from_matrix(Rh[3].numpy()).inv()).magnitude() < 1e-3
    np.testing.assert_allclose(t[1], (1 - want_t[1]) * th[1] + want_t[1] * ts[1], atol=1e-15)


def test_the_solver_without_t_leaves_the_head_translation(model):
    (Rh, th), (Rs, _) = _poses(2, 4), _poses(2, 5)
    model.fusion_var.copy_(torch.tensor([0.02, 4e-4], dtype=torch.float64))
    sol = _solver(Rs, torch.full((2, 3), torch.nan, dtype=torch.float64), [0.01, 0.01], [0.0, 0.0],
                  [float("nan")] * 2, [float("nan")] * 2, [False, False])
    _, t, _, w_t = model.fuse(Rh, th, sol)
    assert torch.equal(t, th) and torch.all(w_t == 0)


class _Source:
    def __init__(self, batch):
        self.b = batch

    def __len__(self):
        return len(self.b["R"])

    def batch(self, idx):
        return {k: v[idx] if torch.is_tensor(v) and v.ndim and len(v) == len(self) else v for k, v in self.b.items()}


def test_calibration_is_the_heads_mean_squared_error(model):
    rng = np.random.default_rng(6)
    B, N = 7, 64
    pts = torch.as_tensor(np.c_[rng.uniform(-0.05, 0.05, (B * N, 2)), rng.uniform(0.7, 0.9, B * N)].reshape(B, N, 3))
    Rg, tg = _poses(B, 7)
    src = _Source({"points": pts, "mask": torch.ones(B, N, dtype=torch.bool), "rgb": torch.zeros(B, N, 3,
                   dtype=torch.float64), "roi": None, "K": None, "R": Rg, "t": tg})
    v_rot, v_t = model.calibrate_fusion(src, batch_size=3)
    out = model(pts, src.b["mask"], src.b["rgb"], pose_source="head")
    ang = (Rotation.from_matrix(out.R_head.detach().numpy()).inv() * Rotation.from_matrix(Rg.numpy())).magnitude()
    np.testing.assert_allclose(v_rot, np.mean(ang ** 2), rtol=1e-9)
    np.testing.assert_allclose(v_t, np.mean(np.sum((out.t_head.detach().numpy() - tg.numpy()) ** 2, axis=1)), rtol=1e-9)
    assert model.fusion_var.tolist() == pytest.approx([v_rot, v_t])


def test_a_state_saved_before_the_calibration_loads_uncalibrated(model):
    state = {k: v for k, v in model.state_dict().items() if k != "fusion_var"}
    fresh = build_regressor(ModelConfig(width=8, hidden=8)).double()
    fresh.fusion_var.fill_(3.0)
    fresh.load_state_dict(state)
    assert fresh.fusion_var.tolist() == [-1.0, -1.0]


def test_training_calibrates_on_the_validation_split(tmp_path):
    from geo6d.nn.train import TrainConfig, load_checkpoint, train

    data = dict(n_train=16, n_val=6, n_test=4, n_gap=4, grid_side=16, n_model_points=32, lmo_root=None, seed=3)
    run = tmp_path / "runs" / "row" / "seed0"
    cfg = TrainConfig(benchmark="lmo_like", data=data, model=dict(host="dense", width=8, hidden=8), epochs=2,
                      batch_size=8, lr=3e-3, cache_dir=str(tmp_path / "cache"), out_dir=str(run),
                      progress=False, threads=1)
    res = train(cfg, verbose=False)
    v = res["model"].fusion_var.tolist()
    assert all(x > 0 for x in v) and res["history"][-1]["fusion_var"] == pytest.approx(v)
    assert "fusion_var" not in res["history"][0]
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["model"]["fusion_var"].tolist() == pytest.approx(v)
    # scripts/fusion_report.py on that run: its three sources agree with evaluate(), the table renders
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("fusion_report", Path(__file__).parents[1] / "scripts" /
                                                  "fusion_report.py")
    fr = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fr)
    doc = fr.collect(tmp_path / "runs")
    rec = doc["rows"]["row"]["seed0"]
    assert rec["calibrated_in_training"] and rec["fusion_var"] == pytest.approx(v)
    assert set(rec["splits"]) == {"test", "gap_lateral", "gap_depth"}
    from geo6d.nn.train import evaluate
    from geo6d.sim.synthetic import load_benchmark

    r = evaluate(res["model"], load_benchmark("lmo_like", cfg.data, cfg.cache_dir)["test"], pose_source="fused")
    assert rec["splits"]["test"]["fused"] == "".join("1" if e < 0.1 * d else "0" for e, d in zip(r["errors"],
                                                                                                 r["diameters"]))
    # evaluate's per-sample verdicts are those of the accuracy it reports
    assert r["correct"].dtype == bool and r["correct"].tolist() == [e < 0.1 * d for e, d in zip(r["errors"],
                                                                                             r["diameters"])]
    assert r["correct"].mean() == r["acc"]
    assert 0 <= rec["splits"]["test"]["refused"] <= 1
    table = fr.render(doc)
    assert [ln.split(" | ")[1] for ln in table.splitlines() if ln.startswith("| row | ")][1:] == \
        ["test", "gap_lateral", "gap_depth"] and "fused − head" in table
