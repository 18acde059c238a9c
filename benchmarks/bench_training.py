"""Training throughput of the reference regressor with Geo6D inputs vs absolute XYD.

The same PointNet regressor, batches, optimiser and thread count; only the input
kind differs (the Geo6D channels are computed inside the model from the points,
as a user's data loader would not have to).  Rows: absolute XYD, full Geo6D
inputs without the Geo head (the paper's "no extra time" claim is about the
inputs), and full Geo6D with the Geo head (an extra per-point head, shown for
reference).  Each row times ``geo6d.nn.train.train_step`` (forward, loss,
backward, Adam step) over the same cycle of batches, the rows' samples
interleaved (``timeit_many``), so a slow spell of the machine hits all alike.
"""
from __future__ import annotations

import itertools
import tempfile

import numpy as np

from .harness import NO_BASELINE, alternate_trees, archive_tree, timeit_many, tree_child

#: The tree issue 22 timed the study's step on ("at least 1.5× faster", its item 3): the commit
#: before the first change made for it (9c9f2e0).
STEP_BASELINE = "5edd2973e6282f52b2f51ba7dd25bed8d401c0e9"

#: A fresh process's :func:`dense_step` against the geo6d first on its path (ms per step by row).
STEP_CHILD = r"""
import json
from benchmarks.bench_training import dense_step
import geo6d
r = dense_step()
print(json.dumps({"geo6d": geo6d.__file__, **{k + " ms": v * 1e3 for k, v in r["seconds_per_step"].items()}}))
"""


def run(quick: bool = False) -> dict:
    import torch

    from geo6d.nn.losses import Geo6DLoss
    from geo6d.nn.head import ModelConfig
    from geo6d.nn.regressor import build_regressor
    from geo6d.nn.batches import make_source
    from geo6d.nn.train import TrainConfig, load_data, train_step

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    batch_size, n_batches = 32, 8
    data = dict(n_train=batch_size * n_batches, n_test=32, n_gap=32)
    rows = {"absolute XYD": dict(kind="absolute", geo_head=False),
            "Geo6D inputs (no Geo head)": dict(kind="geo6d", geo_head=False),
            "Geo6D inputs + Geo head": {}}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            splits = load_data(TrainConfig(data=data, cache_dir=tmp, out_dir=tmp))
        src = make_source(splits["train"], "cpu")
        tr = src.batch(torch.arange(len(src)))
        batches = [src.batch(torch.arange(k * batch_size, (k + 1) * batch_size)) for k in range(n_batches)]
        steps = {}
        for name, over in rows.items():
            torch.manual_seed(0)
            mcfg = ModelConfig(**over)  # the full Geo6D global host, then the row
            model = build_regressor(mcfg)
            model.fit_normalizer(tr["points"], tr["mask"], tr["R"], tr["t"], tr["rgb"], tr["roi"], tr["K"])
            opt = torch.optim.Adam(model.parameters(), lr=1e-3)
            cycle = itertools.cycle(batches)
            loss_fn = Geo6DLoss.from_config(mcfg)
            steps[name] = (lambda m=model, o=opt, c=cycle, f=loss_fn: train_step(m, m, f, o, dict(next(c))))
        seconds = timeit_many(steps, repeat=11 if quick else 21, min_time=0.1 if quick else 0.25, warmup=3)
    finally:
        torch.set_num_threads(threads)
    out = {name: {"seconds_per_step": s, "steps_per_s": 1.0 / s, "samples_per_s": batch_size / s}
           for name, s in seconds.items()}
    base = seconds["absolute XYD"]
    geo = seconds["Geo6D inputs (no Geo head)"]
    return {"kinds": out, "overhead": geo / base - 1.0, "dense_step": dense_step(quick),
            "dense_step_vs_baseline": versus_baseline(quick),
            "description": f"PointNet width 64, batch {batch_size}, 1 thread, train_step over {n_batches} batches, "
                           "interleaved medians"}


def dense_step(quick: bool = False) -> dict:
    """The study's training step (issue 22): the dense host at the study's width 32, hidden 64,
    standardised inputs, batch 40 of 32×32 grids, row (1) offset XYD and the full Geo6D row with
    the Geo head, 1 thread; median seconds per ``train_step`` over a cycle of 4 batches.

    It runs against older trees too (:func:`versus_baseline`, ``scripts/compare_trees.py --what
    step``)."""
    import time

    import torch

    from geo6d.nn.head import ModelConfig
    from geo6d.nn.losses import Geo6DLoss
    from geo6d.nn.regressor import build_regressor
    from geo6d.nn.train import train_step

    from .bench_compile import _batches

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    # the base channels' key, in the tree's own vocabulary (issue 21 renamed "inputs" to "kind")
    kind = "kind" if "kind" in ModelConfig.__dataclass_fields__ else "inputs"
    out = {}
    try:
        for name, over in (("(1) offset XYD", {kind: "offset", "geo_head": False}),
                           ("Geo6D + Geo head", {kind: "geo6d", "geo_head": True})):
            torch.manual_seed(0)
            cfg = ModelConfig(host="dense", width=32, hidden=64, input_scaling="standardised", **over)
            batches = _batches(torch, 4, 40, 32)
            model = build_regressor(cfg)
            model.fit_normalizer(batches[0]["points"], batches[0]["mask"], batches[0]["R"], batches[0]["t"])
            loss_fn, opt = Geo6DLoss.from_config(cfg), torch.optim.Adam(model.parameters(), lr=1e-3)
            cycle = itertools.cycle(batches)
            ts = []
            for k in range(3 + (6 if quick else 15)):
                t0 = time.perf_counter()
                train_step(model, model, loss_fn, opt, dict(next(cycle)))
                if k >= 3:  # after warm-up
                    ts.append(time.perf_counter() - t0)
            ts.sort()
            out[name] = ts[len(ts) // 2]
    finally:
        torch.set_num_threads(threads)
    return {"seconds_per_step": out, "setup": "dense host, width 32, hidden 64, batch 40, 32×32 grid, 1 thread"}


def versus_baseline(quick: bool = False, baseline: str = STEP_BASELINE) -> dict:
    """The study's step (:func:`dense_step`) of this checkout against ``baseline``'s geo6d, in fresh
    processes that alternate between the two trees (3 each, 2 when quick), so that a slow spell of
    the machine hits both: ``{"baseline", "before_ms", "after_ms" (lists by row), "speedup" (median
    before / median after, by row), "speedup_range" (the rounds' ratios, lowest and highest)}``,
    or ``{"baseline", "skipped": why}`` where this checkout has no git history holding the commit."""
    runs = alternate_trees(baseline, STEP_CHILD, 2 if quick else 3, swap=False, archive=archive_tree,
                           child=tree_child)
    if runs is None:
        return {"baseline": baseline, "skipped": NO_BASELINE}
    before_runs, after_runs = runs
    runs = {key: {row.removesuffix(" ms"): [r[row] for r in results] for row in results[0]}
            for key, results in (("before_ms", before_runs), ("after_ms", after_runs))}
    before = runs["before_ms"]
    speedup = {row: float(np.median(before[row]) / np.median(ms)) for row, ms in runs["after_ms"].items()}
    rounds = {row: [b / a for b, a in zip(before[row], ms)] for row, ms in runs["after_ms"].items()}
    paired = {row: [float(min(r)), float(max(r))] for row, r in rounds.items()}  # each round's ratio: its range
    return {"baseline": baseline, **runs, "speedup": speedup, "speedup_range": paired,
            "description": "dense_step in fresh processes alternating between the baseline's geo6d and this one"}
