"""Training steps eager vs ``torch.compile(fullgraph=True)`` (inductor, CPU), both hosts.

Each row times ``geo6d.nn.train.train_step`` (forward, the Geo head's target, loss,
backward, Adam step) over the same cycle of synthetic batches: ``"eager"`` with the
model and the loss as they are, ``"compiled"`` with ``torch.compile(model,
fullgraph=True)`` and ``torch.compile(loss, fullgraph=True)`` (the backward is the
compiled graph's; the optimiser step stays eager).  The two copies of a host start
from the same weights; samples are interleaved (``timeit_many``) after warm-up calls
outside the timed region, and the first compiled call (the compilation itself) is
timed on its own.
"""
from __future__ import annotations

import copy
import itertools
import time

from .harness import timeit_many


def _batches(torch, n_batches: int, B: int, S: int, seed: int = 0) -> list[dict]:
    """Crops of S·S points of random objects (an S×S grid, as the dense host needs), 20 % masked out."""
    from geo6d.nn.rotation import quaternion_to_matrix

    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n_batches):
        R = quaternion_to_matrix(torch.randn(B, 4, generator=g))
        t = 0.05 * torch.randn(B, 3, generator=g) + torch.tensor([0.0, 0.0, 0.8])
        a = 0.1 * torch.rand(B, S * S, 3, generator=g) - 0.05
        out.append(dict(points=torch.einsum("bij,bnj->bni", R, a) + t[:, None],
                        mask=torch.rand(B, S * S, generator=g) > 0.2, rgb=torch.rand(B, S * S, 3, generator=g),
                        roi=None, K=None, R=R, t=t, model_points=0.1 * torch.rand(B, 64, 3, generator=g) - 0.05,
                        symmetric=torch.arange(B) % 3 == 0))
    return out


def run(quick: bool = False) -> dict:
    import torch

    from geo6d.nn.head import ModelConfig
    from geo6d.nn.losses import Geo6DLoss
    from geo6d.nn.regressor import build_regressor
    from geo6d.nn.train import train_step

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    hosts = {"global": dict(B=32, S=16, width=64, hidden=64), "dense": dict(B=8, S=16, width=16, hidden=32)}
    out = {}
    try:
        for host, h in hosts.items():
            torch.manual_seed(0)
            cfg = ModelConfig(host=host, width=h["width"], hidden=h["hidden"])
            batches = _batches(torch, 4, h["B"], h["S"])
            eager = build_regressor(cfg)
            tr = batches[0]
            eager.fit_normalizer(tr["points"], tr["mask"], tr["R"], tr["t"])
            twin = copy.deepcopy(eager)
            loss_fn = Geo6DLoss.from_config(cfg)
            net, closs = torch.compile(twin, fullgraph=True), torch.compile(loss_fn, fullgraph=True)
            opts = {"eager": torch.optim.Adam(eager.parameters(), lr=1e-3),
                    "compiled": torch.optim.Adam(twin.parameters(), lr=1e-3)}
            t0 = time.perf_counter()
            train_step(net, twin, closs, opts["compiled"], dict(batches[0]))
            first = time.perf_counter() - t0
            c_eager, c_comp = itertools.cycle(batches), itertools.cycle(batches)
            steps = {"eager": lambda: train_step(eager, eager, loss_fn, opts["eager"], dict(next(c_eager))),
                     "compiled": lambda: train_step(net, twin, closs, opts["compiled"], dict(next(c_comp)))}
            seconds = timeit_many(steps, repeat=7 if quick else 15, min_time=0.1 if quick else 0.25, warmup=3)
            out[host] = {"seconds_per_step": seconds, "speedup": seconds["eager"] / seconds["compiled"],
                         "first_compiled_step_s": first,
                         "setup": f"batch {h['B']}, {h['S']}×{h['S']} points, width {h['width']}, "
                                  f"hidden {h['hidden']}"}
    finally:
        torch.set_num_threads(threads)
    return {"hosts": out, "started": time.strftime("%Y-%m-%d %H:%M:%S"), "description": "train_step, 1 thread, torch.compile(fullgraph=True) of the model and "
                                         "the loss (inductor, CPU), float32, interleaved medians"}
