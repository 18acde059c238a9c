"""Why does rotation lag? Issue 22, item 2: one factor at a time on the study's baseline row.

    python scripts/rotation_probe.py --out runs/rotation-probe --steps 1000 --variants base 6d no-score lr1e-3
    python scripts/rotation_probe.py --out runs/rotation-probe --gap       # eval mode on the training crops
    python scripts/rotation_probe.py --out runs/rotation-probe --summary

Each variant changes one thing of ``(1) offset XYD`` as the learning curves train it (dense host,
width 32, 10 % data, batch 40, lr 3e-3 with cosine decay over the run, seed 0) and is trained for
``--steps`` steps at each of ``--seeds`` (resumable: train's checkpoint), then scored on the ``val`` split: ADD(S)-0.1d,
the median rotation error of the head (degrees) and its median translation error (mm), the
ADD² loss's rotation and translation parts of the last epoch, and the mean ADD(S) on the training
crops (the last epoch's, as trained) beside val's: the generalisation gap.  Variants: ``base``; ``6d`` (the
continuous 6D rotation instead of the quaternion); ``no-score`` (the per-pixel confidence term off,
``score_weight=0``); ``lr1e-3``; ``raw`` (the official raw input scaling); ``top1`` (the pose of the
single best pixel instead of the top-32 vote); ``full-data`` (all 4000 training crops instead of 10 %:
is rotation short of data rather than of optimisation?).  ``a+b`` combines two variants.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: variant → (model overrides, train overrides)
VARIANTS = {
    "base": ({}, {}),
    "6d": ({"rotation": "6d"}, {}),
    "no-score": ({"score_weight": 0.0}, {}),
    "lr1e-3": ({}, {"lr": 1e-3}),
    "raw": ({"input_scaling": "raw"}, {}),
    "top1": ({"top_k": 1}, {}),
    "full-data": ({}, {"train_fraction": 1.0}),
}


def _overrides(variant: str) -> tuple[dict, dict]:
    """The merged (model, train) overrides of ``variant``, whose parts are joined by ``+``."""
    model, train = {}, {}
    for part in variant.split("+"):
        if part not in VARIANTS:
            raise SystemExit(f"rotation_probe: expected variants among {sorted(VARIANTS)} joined by '+', got {variant!r}")
        model.update(VARIANTS[part][0])
        train.update(VARIANTS[part][1])
    return model, train


def _probe(variant: str, out: Path, steps: int, seed: int) -> dict:
    import numpy as np
    import torch

    from geo6d.app.study import BASELINE, StudyConfig
    from geo6d.nn.regressor import ABLATIONS
    from geo6d.nn.batches import make_source
    from geo6d.nn.train import TrainConfig, evaluate, train
    from geo6d.sim.synthetic import load_benchmark

    study = StudyConfig()
    data = {**study.data, "lmo_root": str(ROOT.parent / "shared" / "data" / "lmo")}
    model_over, train_over = _overrides(variant)
    fraction = train_over.get("train_fraction", 0.1)
    n_train = int(data["n_train"] * fraction)
    run = out / variant / f"seed{seed}"
    epochs = max(1, steps * study.batch_size // n_train)
    cfg = TrainConfig(model={**study.model, **ABLATIONS[BASELINE], **model_over}, benchmark="lmo_like", data=data,
                      out_dir=str(run), epochs=epochs, batch_size=study.batch_size,
                      lr=train_over.get("lr", 3e-3), seed=seed, train_fraction=fraction, eval_splits=("val",),
                      eval_every=epochs, threads=1, progress=False, plots=False)
    splits = load_benchmark("lmo_like", cfg.data, cfg.cache_dir)
    res = train(cfg, resume=(run / "checkpoint.pt").is_file(), data=splits, verbose=False)
    model, src = res["model"], make_source(splits["val"])
    rot, trans = _head_errors(model, src, torch.arange(len(src)))
    last = res["history"][-1]
    return {"variant": variant, "seed": seed, "steps": epochs * n_train // study.batch_size,
            "acc": evaluate(model, src)["acc"], "median_rotation_deg": float(np.median(rot)),
            "median_translation_mm": float(np.median(trans)),
            "train_rot_part": last.get("train_rot_part"), "train_trans_part": last.get("train_trans_part"),
            "seconds": res["seconds"]}


def _head_errors(model, src, idx) -> tuple:
    """The head's rotation errors (degrees) and translation errors (mm) on the crops ``idx`` of ``src``,
    in eval mode (BatchNorm's running statistics, as ``evaluate`` scores)."""
    import numpy as np
    import torch

    model.eval()
    b = src.batch(idx)
    with torch.no_grad():
        o = model(b["points"], b["mask"], b["rgb"], b["roi"], b["K"])
    cos = (((o.R_head.double().mT @ b["R"].double()).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return (np.degrees(np.arccos(cos.numpy())),
            (o.t_head.double() - b["t"].double()).norm(dim=-1).numpy() * 1e3)


def _rescore(run: Path) -> dict:
    """``probe.json`` of a finished run with its head errors measured again from the checkpoint in eval
    mode (runs probed before that fix measured them in train mode, on the batch's statistics)."""
    import numpy as np
    import torch

    from geo6d.nn.batches import make_source
    from geo6d.nn.train import evaluate, model_from_checkpoint
    from geo6d.sim.synthetic import load_benchmark

    d = json.loads((run / "probe.json").read_text())
    model, cfg = model_from_checkpoint(run / "checkpoint.pt", "cpu")
    src = make_source(load_benchmark("lmo_like", cfg.data, cfg.cache_dir)["val"])
    rot, trans = _head_errors(model, src, torch.arange(len(src)))
    return {**d, "acc": evaluate(model, src)["acc"], "median_rotation_deg": float(np.median(rot)),
            "median_translation_mm": float(np.median(trans))}


def _gap(run: Path) -> dict:
    """The trained model in eval mode on its own training crops and on val: is the gap BatchNorm's
    train / eval switch (then the training crops score as badly as val) or generalisation?"""
    import numpy as np
    import torch

    from geo6d.nn.batches import make_source
    from geo6d.nn.train import _train_indices, evaluate, model_from_checkpoint
    from geo6d.sim.synthetic import load_benchmark

    import csv

    with open(run / "metrics.csv", newline="") as fh:
        last = list(csv.DictReader(fh))[-1]  # the last epoch as trained (train mode) beside val
    out = {"last_epoch": {"train_adds_mm": 1e3 * float(last["train_add_s"]),
                          "val_adds_mm": 1e3 * float(last["val_adds_mean"])}}
    model, cfg = model_from_checkpoint(run / "checkpoint.pt", "cpu")
    splits = load_benchmark("lmo_like", cfg.data, cfg.cache_dir)
    for name in ("train", "val"):
        src = make_source(splits[name])
        r = evaluate(model, src)
        idx = _train_indices(len(src), cfg) if name == "train" else torch.arange(len(src))
        out[name] = {"n": int(len(idx)), "acc": float(np.mean(r["correct"][idx.numpy()])),
                     "adds_mean_mm": 1e3 * float(np.mean(r["errors"][idx.numpy()])),
                     "median_rotation_deg": float(np.median(_head_errors(model, src, idx)[0]))}
    return out


def _summary(out: Path) -> str:
    """Markdown table, one row per (variant, steps): the mean over its seeds, with the seeds' range."""
    import numpy as np

    rows: dict = {}
    for f in sorted(out.glob("*/seed*/probe.json")):
        d = json.loads(f.read_text())
        gap = f.with_name("gap.json")
        if gap.is_file():
            g = json.loads(gap.read_text())
            d["eval_train_acc"], d["eval_train_rot"] = 100 * g["train"]["acc"], g["train"]["median_rotation_deg"]
            d["train_adds_mm"], d["val_adds_mm"] = g["last_epoch"]["train_adds_mm"], g["last_epoch"]["val_adds_mm"]
        rows.setdefault((d["variant"], d["steps"]), []).append(d)

    def cell(ds, key, scale=1.0, fmt="{:.1f}"):
        v = np.array([scale * d[key] for d in ds])
        return fmt.format(v.mean()) + ("" if len(v) == 1 else f" [{fmt.format(v.min())}, {fmt.format(v.max())}]")

    lines = ["| variant | steps | seeds | ADD(S)-0.1d val % | median rotation error ° | median translation error mm | "
             "rotation / translation part of ADD² | mean ADD(S) train / val mm | its training crops in eval mode: "
             "ADD(S)-0.1d % / median rotation error ° |", "|---|---|---|---|---|---|---|---|---|"]
    for (variant, steps), ds in sorted(rows.items()):
        for d in ds:
            d["ratio"] = d["train_rot_part"] / d["train_trans_part"]
        lines.append(f"| {variant} | {steps} | {','.join(str(d['seed']) for d in ds)} | {cell(ds, 'acc', 100)} | "
                     f"{cell(ds, 'median_rotation_deg')} | {cell(ds, 'median_translation_mm')} | {cell(ds, 'ratio')} | "
                     + (f"{cell(ds, 'train_adds_mm')} / {cell(ds, 'val_adds_mm')} | "
                        f"{cell(ds, 'eval_train_acc')} / {cell(ds, 'eval_train_rot')} |"
                        if all("eval_train_acc" in d for d in ds) else "– | – |"))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--variants", nargs="+", default=["base"], help=f"among {sorted(VARIANTS)}, or a+b")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--summary", action="store_true", help="print the table of the variants done")
    ap.add_argument("--rescore", action="store_true", help="measure the finished runs' head errors on val "
                    "again from their checkpoints, in eval mode (probe.json rewritten)")
    ap.add_argument("--gap", action="store_true", help="score the finished runs in eval mode on their own "
                    "training crops (gap.json beside probe.json)")
    a = ap.parse_args(argv)
    from geo6d._io import atomic_write_text

    if a.summary:
        print(_summary(a.out))
        return 0
    if a.rescore:
        for f in sorted(a.out.glob("*/seed*/probe.json")):
            atomic_write_text(f, json.dumps(_rescore(f.parent), indent=1))
            print(f"[probe] rescored {f}", flush=True)
        return 0
    if a.gap:
        for f in sorted(a.out.glob("*/seed*/probe.json")):
            if not f.with_name("gap.json").is_file():
                atomic_write_text(f.with_name("gap.json"), json.dumps(_gap(f.parent), indent=1))
                print(f"[probe] gap {f.parent}: {f.with_name('gap.json').read_text()}", flush=True)
        return 0
    for v in a.variants:
        _overrides(v)  # a misspelt variant fails before hours of training
    for seed in a.seeds:
        for v in a.variants:
            done = a.out / v / f"seed{seed}" / "probe.json"
            if done.is_file():
                continue
            d = _probe(v, a.out, a.steps, seed)
            atomic_write_text(done, json.dumps(d, indent=1))
            print(f"[probe] {v} seed {seed}: {d}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
