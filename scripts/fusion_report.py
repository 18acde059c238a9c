"""Does the uncertainty-weighted fusion beat the head? Issue 22, item 4, on trained runs.

    python scripts/fusion_report.py runs/curves/runs --out docs/curves/fusion.json
    python scripts/fusion_report.py --render docs/curves/fusion.json > docs/curves/fusion.md

For every run (``ROW/seedN/checkpoint.pt``) whose model has the Geo head with the ΔABC target:
the fusion is calibrated on the run's ``val`` split (:meth:`geo6d.nn.head.Geo6D.calibrate_fusion`,
unless the checkpoint already is), then each evaluation split is scored with the head's pose, the
solver's and the fused one.  Per row and split: the accuracy (ADD(S)-0.1d) of each source over
seeds, fused − head and solver − head with their paired 95 % intervals (seeds × instances, the
study's bootstrap), how often the solver refuses (``observable`` False: no stated bound within its
tolerances) and the fusion's mean weights on the solver.  Needs the runs' benchmark cache.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SOURCES = ("head", "solver", "fused")
SPLITS = ("test", "gap_lateral", "gap_depth", "lmo_poses", "real")


def _run(ck: Path) -> dict:
    import torch

    from geo6d.nn.batches import make_source
    from geo6d.nn.train import evaluate, model_from_checkpoint
    from geo6d.sim.synthetic import load_benchmark

    model, cfg = model_from_checkpoint(ck)
    mc = model.config
    if not (mc.geo_head and mc.geo_target == "geo6d"):
        return {}
    data = load_benchmark(cfg.benchmark, cfg.data, cfg.cache_dir)
    calibrated = bool((model.fusion_var >= 0).all())
    if not calibrated:
        model.calibrate_fusion(make_source(data["val"]))
    out = {"fusion_var": model.fusion_var.tolist(), "calibrated_in_training": calibrated, "splits": {}}
    for split in SPLITS:
        if split not in data or not len(data[split]):
            continue
        src = make_source(data[split])
        rec = {}
        for s in SOURCES:
            r = evaluate(model, src, pose_source=s)
            rec[s] = "".join("1" if e < 0.1 * d else "0" for e, d in zip(r["errors"], r["diameters"]))
        refused, w_rot, w_t = [], [], []
        with torch.no_grad():
            for lo in range(0, len(src), 256):
                b = src.batch(torch.arange(lo, min(len(src), lo + 256)))
                o = model(b["points"], b["mask"], b["rgb"], b["roi"], b["K"], pose_source="fused")
                _, _, wr, wt = model.fuse(o.R_head, o.t_head, o.solver)
                refused += (~o.solver.observable).tolist()
                w_rot += wr.tolist()
                w_t += wt.tolist()
        rec.update(refused=float(np.mean(refused)), w_rot=float(np.mean(w_rot)), w_t=float(np.mean(w_t)))
        out["splits"][split] = rec
    return out


def collect(runs: Path) -> dict:
    doc = {"runs": str(runs), "rows": {}}
    for row in sorted(p for p in runs.iterdir() if p.is_dir()):
        seeds = {}
        for seed in sorted(p for p in row.iterdir() if (p / "checkpoint.pt").is_file()):
            r = _run(seed / "checkpoint.pt")
            if r:
                seeds[seed.name] = r
                print(f"[fusion] {row.name}/{seed.name}: done", flush=True)
        if seeds:
            doc["rows"][row.name] = seeds
    return doc


def render(doc: dict) -> str:
    from geo6d.app.stats import paired_bootstrap
    from geo6d.app.study import correct_bits

    def iv(d) -> str:
        s = f"{d.mean * 100:+.1f} [{d.lo * 100:+.1f}, {d.hi * 100:+.1f}]"
        return f"**{s}**" if d.verdict != "unresolved" else s

    lines = [f"Head, solver and uncertainty-weighted fusion (`scripts/fusion_report.py {doc['runs']}`): "
             "ADD(S)-0.1d accuracy (%) mean over seeds; fused − head and solver − head with paired 95 % "
             "intervals (bold: the interval excludes 0); the solver's refusals (% of crops) and the fusion's "
             "mean weight on the solver's rotation / translation.", "",
             "| row | split | head | solver | fused | fused − head | solver − head | solver refuses | w rot / w t |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row, seeds in doc["rows"].items():
        first = next(iter(seeds.values()))
        for split in first["splits"]:
            recs = [s["splits"][split] for s in seeds.values()]
            bits = {src: correct_bits([r[src] for r in recs]) for src in SOURCES}
            acc = {src: 100 * bits[src].mean() for src in SOURCES}
            dfh = paired_bootstrap(bits["fused"], bits["head"], n_boot=2000, seed=0)
            dsh = paired_bootstrap(bits["solver"], bits["head"], n_boot=2000, seed=0)
            lines.append(f"| {row} | {split} | {acc['head']:.1f} | {acc['solver']:.1f} | {acc['fused']:.1f} | "
                         f"{iv(dfh)} | {iv(dsh)} | {100 * np.mean([r['refused'] for r in recs]):.0f} | "
                         f"{np.mean([r['w_rot'] for r in recs]):.3f} / {np.mean([r['w_t'] for r in recs]):.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="?", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--render", type=Path, help="print the table of a written report")
    a = ap.parse_args(argv)
    if a.render:
        print(render(json.loads(a.render.read_text())), end="")
        return 0
    if a.runs is None or a.out is None:
        ap.error("expected RUNS and --out (or --render FILE)")
    from geo6d._io import atomic_write_text

    atomic_write_text(a.out, json.dumps(collect(a.runs), indent=1))
    print(f"[fusion] wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
