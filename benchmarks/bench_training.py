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

from .harness import timeit_many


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
            "description": f"PointNet width 64, batch {batch_size}, 1 thread, train_step over {n_batches} batches, "
                           "interleaved medians"}


def dense_step(quick: bool = False) -> dict:
    """The study's training step (issue 22): the dense host at the study's width 32, hidden 64,
    standardised inputs, batch 40 of 32×32 grids, row (1) offset XYD and the full Geo6D row with
    the Geo head, 1 thread; median seconds per ``train_step`` over a cycle of 4 batches.

    To compare two trees (before/after a change), run this function from each, e.g.
    ``PYTHONPATH=<tree> python -c "from benchmarks.bench_training import dense_step; print(dense_step())"``
    alternately (copy this benchmarks/ folder into the older tree)."""
    import time

    import torch

    from geo6d.nn.head import ModelConfig
    from geo6d.nn.losses import Geo6DLoss
    from geo6d.nn.regressor import build_regressor
    from geo6d.nn.train import train_step

    from .bench_compile import _batches

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out = {}
    try:
        for name, over in (("(1) offset XYD", dict(kind="offset", geo_head=False)),
                           ("Geo6D + Geo head", dict(kind="geo6d", geo_head=True))):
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
