"""How well a trained study run's Geo head and rotation head learnt, on the first N crops of a split.

    python scripts/diagnose_geo_head.py runs/study/runs/full/4-plus-t0-dxd0/seed0 [--split test] [--n 64]

Prints the median per-pixel ΔABC error against the median target norm, the median rotation /
translation errors of the head's pose and of the closed-form solver's pose (its translation over the
crops where it states a bound, and how many those are), and the solver's
errors given the exact ΔABC (which must be ~0).  Needs the run's checkpoint and the benchmark cache.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from geo6d.sim.synthetic import load_benchmark
from geo6d.nn import functional as F
from geo6d.nn.batches import make_source
from geo6d.nn.train import model_from_checkpoint


def _rot_deg(A, B):
    cos = (((A.mT @ B).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.rad2deg(torch.arccos(cos))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("run_dir")
    p.add_argument("--split", default="test")
    p.add_argument("--n", type=int, default=64)
    a = p.parse_args()
    model, cfg = model_from_checkpoint(Path(a.run_dir) / "checkpoint.pt")
    data = load_benchmark(cfg.benchmark, cfg.data, cfg.cache_dir)
    b = make_source(data[a.split]).batch(torch.arange(min(a.n, len(data[a.split]))))
    with torch.no_grad():
        o = model(b["points"], b["mask"], b["rgb"], b["roi"], b["K"], pose_source="solver")
        target = model.geo_target(b["points"], b["mask"], b["R"], b["t"], o.t0)
        m = b["mask"]
        exact = F.solve_pose(b["points"], o.t0, target, mask=m)
    mm = lambda t, gt=b["t"]: float(((t - gt).norm(dim=-1) * 1000).median())  # noqa: E731
    print(f"ΔABC: median error {float((o.dabc - target)[m].norm(dim=-1).median()):.3f}, "
          f"median |target| {float(target[m].norm(dim=-1).median()):.3f}")
    print(f"head:   rotation {float(_rot_deg(o.R_head, b['R']).median()):.1f}°, translation {mm(o.t_head):.1f} mm")
    ok = o.solver.observable
    # the solver's t is NaN where it states no bound (the study's solver row takes the head's t there)
    t_ok = f"{mm(o.solver.t[ok], b['t'][ok]):.1f} mm over those" if bool(ok.any()) else "none stated"
    print(f"solver: rotation {float(_rot_deg(o.solver.R, b['R']).median()):.1f}°; a bound stated for "
          f"{int(ok.sum())} of {ok.numel()} crops, translation {t_ok}")
    print(f"solver on the exact ΔABC: rotation {float(_rot_deg(exact.R, b['R']).median()):.2g}°, "
          f"translation {mm(exact.t):.2g} mm")


if __name__ == "__main__":
    main()
