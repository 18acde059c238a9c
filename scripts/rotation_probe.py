"""Why does rotation lag? Issue 22, item 2: one factor at a time on the study's baseline row.

    python scripts/rotation_probe.py --out runs/rotation-probe --steps 1000 --variants base 6d no-score lr1e-3
    python scripts/rotation_probe.py --out runs/rotation-probe --summary

Each variant changes one thing of ``(1) offset XYD`` as the learning curves train it (dense host,
width 32, 10 % data, batch 40, lr 3e-3 with cosine decay over the run, seed 0) and is trained for
``--steps`` steps (resumable: train's checkpoint), then scored on the ``val`` split: ADD(S)-0.1d,
the median rotation error of the head (degrees) and its median translation error (mm), and the
ADD² loss's rotation and translation parts of the last epoch.  Variants: ``base``; ``6d`` (the
continuous 6D rotation instead of the quaternion); ``no-score`` (the per-pixel confidence term off,
``score_weight=0``); ``lr1e-3``; ``raw`` (the official raw input scaling); ``top1`` (the pose of the
single best pixel instead of the top-32 vote).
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
}


def _probe(variant: str, out: Path, steps: int) -> dict:
    import numpy as np
    import torch

    from geo6d.app.study import BASELINE, StudyConfig
    from geo6d.nn.regressor import ABLATIONS
    from geo6d.nn.batches import make_source
    from geo6d.nn.train import TrainConfig, evaluate, train
    from geo6d.sim.synthetic import load_benchmark

    study = StudyConfig()
    data = {**study.data, "lmo_root": str(ROOT.parent / "shared" / "data" / "lmo")}
    model_over, train_over = VARIANTS[variant]
    n_train = int(data["n_train"] * 0.1)
    epochs = max(1, steps * study.batch_size // n_train)
    cfg = TrainConfig(model={**study.model, **ABLATIONS[BASELINE], **model_over}, benchmark="lmo_like", data=data,
                      out_dir=str(out / variant), epochs=epochs, batch_size=study.batch_size,
                      lr=train_over.get("lr", 3e-3), seed=0, train_fraction=0.1, eval_splits=("val",),
                      eval_every=epochs, threads=1, progress=False, plots=False)
    splits = load_benchmark("lmo_like", cfg.data, cfg.cache_dir)
    res = train(cfg, resume=(out / variant / "checkpoint.pt").is_file(), data=splits, verbose=False)
    model, src = res["model"], make_source(splits["val"])
    r = evaluate(model, src)
    b = src.batch(torch.arange(len(src)))
    with torch.no_grad():
        o = model(b["points"], b["mask"], b["rgb"], b["roi"], b["K"])
    cos = (((o.R_head.double().mT @ b["R"].double()).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    last = res["history"][-1]
    return {"variant": variant, "steps": epochs * n_train // study.batch_size, "acc": r["acc"],
            "median_rotation_deg": float(np.median(np.degrees(np.arccos(cos.numpy())))),
            "median_translation_mm": float(np.median((o.t_head.double() - b["t"].double()).norm(dim=-1).numpy()) * 1e3),
            "train_rot_part": last.get("train_rot_part"), "train_trans_part": last.get("train_trans_part"),
            "seconds": res["seconds"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=["base"])
    ap.add_argument("--summary", action="store_true", help="print the table of the variants done")
    a = ap.parse_args(argv)
    from geo6d._io import atomic_write_text

    if a.summary:
        print("| variant | steps | ADD(S)-0.1d val | median rotation error | median translation error | "
              "rotation / translation part of ADD² |\n|---|---|---|---|---|---|")
        for f in sorted(a.out.glob("*/probe.json")):
            d = json.loads(f.read_text())
            print(f"| {d['variant']} | {d['steps']} | {100 * d['acc']:.1f} % | {d['median_rotation_deg']:.1f}° | "
                  f"{d['median_translation_mm']:.1f} mm | {d['train_rot_part'] / d['train_trans_part']:.1f} |")
        return 0
    for v in a.variants:
        d = _probe(v, a.out, a.steps)
        atomic_write_text(a.out / v / "probe.json", json.dumps(d, indent=1))
        print(f"[probe] {v}: {d}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
