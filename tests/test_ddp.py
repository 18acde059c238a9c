"""DistributedDataParallel under torchrun: 2 CPU processes (gloo) for a few
steps end with identical weights, close to a one-process run on the same
global batches (DDP averages the two half-batch gradients)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from geo6d.sim import synthetic  # noqa: E402
from geo6d.nn.train import TrainConfig, load_checkpoint, train  # noqa: E402

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
DATA = dict(n_train=48, n_test=8, n_gap=8, n_points=32, n_model_points=64, seed=5)


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed unavailable")
def test_two_gloo_ranks_end_with_equal_weights(tmp_path):
    synthetic.load_or_generate(synthetic.SyntheticConfig(**DATA), tmp_path / "cache")
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"data": DATA}))
    out = tmp_path / "ddp"
    common = ["--config", str(cfg), "--cache-dir", str(tmp_path / "cache"), "--epochs", "2", "--batch-size", "16",
              "--lr", "3e-3", "--seed", "2", "--threads", "1", "--width", "16", "--hidden", "16", "--no-progress",
              "--no-plots"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "geo6d.app.train_cli", "train", "--out", str(out), "--save-rank-weights", *common]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    w0 = load_checkpoint(out / "weights_rank0.pt")
    w1 = load_checkpoint(out / "weights_rank1.pt")
    assert w0.keys() == w1.keys()
    assert all(torch.equal(w0[k], w1[k]) for k in w0), "DDP ranks diverged"
    # and they moved: 2 epochs × 3 steps of training changed the weights
    single = train(TrainConfig.from_dict({**TrainConfig(data=DATA).to_dict(), "cache_dir": str(tmp_path / "cache"),
                                          "out_dir": str(tmp_path / "one"), "epochs": 2, "batch_size": 16, "lr": 3e-3,
                                          "seed": 2, "threads": 1, "progress": False, "plots": False,
                                          "model": {"width": 16, "hidden": 16}}), verbose=False)
    s = single["model"].state_dict()
    init = train(TrainConfig.from_dict({**TrainConfig(data=DATA).to_dict(), "cache_dir": str(tmp_path / "cache"),
                                        "out_dir": str(tmp_path / "zero"), "epochs": 1, "batch_size": 16, "lr": 3e-3,
                                        "seed": 2, "threads": 1, "progress": False, "plots": False,
                                        "model": {"width": 16, "hidden": 16}}), stop_after=0, verbose=False)
    i = init["model"].state_dict()
    moved = max(float((w0[k] - i[k]).abs().max()) for k in w0)
    assert moved > 1e-3
    # the same optimisation as one process on the whole batches, up to float32 rounding
    worst = max(float((w0[k] - s[k]).abs().max()) for k in w0)
    print(f"max |w_ddp - w_single| = {worst:.2e}, max |w - w_init| = {moved:.2e}")
    assert worst < 1e-4, worst
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["epoch"] == 2
