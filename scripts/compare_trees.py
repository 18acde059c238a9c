"""Time two versions of geo6d side by side: the cold first ``sample`` or the study's training step.

    mkdir -p /tmp/before && git archive <commit> geo6d | tar -x -C /tmp/before   # the older tree (its geo6d/ only)
    python scripts/compare_trees.py /tmp/before . --what cold --repeat 3
    python scripts/compare_trees.py /tmp/before . --what step --repeat 3
    python scripts/compare_trees.py /tmp/before . --what weights --repeat 1

Each measurement is a fresh process with the tree's ``geo6d`` first on ``sys.path``; the two trees
alternate, so a slow spell of a shared machine hits both.  ``cold``: ``import geo6d`` and the README
snippet's first ``sample`` with an empty ``NUMBA_CACHE_DIR``.  ``step``: this checkout's
``benchmarks.bench_training.dense_step`` (ms per step of the study's dense host) run against the
tree's ``geo6d``.  ``weights``: 30 steps of row (4) (full Geo6D inputs, the Geo head, the dense host) on the
LM-O-like benchmark (``../shared/data/lmo``; its cache is rendered once per tree format), seed 0; prints the
SHA-256 of the trained weights and the val / test accuracies: a restructure that computes the same function
gives the same digest.  The config is spelled in the tree's own vocabulary (issue 21 renamed its keys).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks.bench_cold import BASELINE_CHILD as COLD  # noqa: E402  (the README snippet, timed: one owner)
from benchmarks.bench_training import STEP_CHILD as STEP  # noqa: E402
from benchmarks.harness import tree_child  # noqa: E402

WEIGHTS = r"""
import hashlib, json, os, sys, tempfile
import geo6d
from geo6d.nn.train import TrainConfig, train
old = not os.path.isdir(os.path.join(os.path.dirname(geo6d.__file__), "sim"))  # before the package split
data = dict(n_train=4000, n_val=400, n_test=400, n_gap=400, lmo_root=os.environ["GEO6D_LMO"])
data["size" if old else "grid_side"] = 32
model = dict(host="dense", width=32, hidden=64, input_scaling="standardised", geo_head=True, dd0=True,
             t0_over_dd0=True, rgb=True, translation="offset", lambda_geo=0.1)
model["inputs" if old else "kind"] = "geo6d"
cfg = TrainConfig(model=model, benchmark="lmo_like", data=data, out_dir=tempfile.mkdtemp(), epochs=3,
                  batch_size=40, lr=3e-3, seed=0, train_fraction=0.1, eval_splits=("val", "test"), eval_every=3,
                  threads=1, progress=False, plots=False)
res = train(cfg, verbose=False)
sd = res["model"].state_dict()
h = hashlib.sha256()
for k in sorted(sd):
    if k != "fusion_var":  # the fusion's calibration (issue 22) is newer than some trees
        h.update(k.encode())
        h.update(sd[k].detach().cpu().numpy().tobytes())
print(json.dumps({"geo6d": geo6d.__file__, "weights": h.hexdigest()[:16], "val_acc": res["history"][-1]["val_acc"],
                  "test_acc": res["eval"]["test"]["acc"]}))
"""


def _child(tree: Path, what: str) -> dict:
    code = {"cold": COLD, "step": STEP, "weights": WEIGHTS}[what]
    return tree_child(tree, code, extra_env={"GEO6D_LMO": os.environ.get(
        "GEO6D_LMO", str(ROOT.parent / "shared" / "data" / "lmo"))})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--what", choices=("cold", "step", "weights"), default="cold")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    trees = [a.before.resolve(), a.after.resolve()]
    for tree in trees:
        if not (tree / "geo6d" / "__init__.py").is_file():
            print(f"error: expected a tree holding geo6d/, got {tree}", file=sys.stderr)
            return 2
    for _ in range(a.repeat):
        for tree in trees:
            r = _child(tree, a.what)
            print(f"{tree}: " + "  ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()),
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
