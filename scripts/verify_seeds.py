"""Sweep ``geo6d verify`` over many seeds and record, per row, how close each seed came to its bound.

    python scripts/verify_seeds.py --seeds 0-99 --out docs/verify_seeds.json [--only GROUP ...] [--jobs 2]

Resumable: seeds already in ``--out`` are skipped (the file is rewritten atomically after each seed).
The summary (seeds passed, per row the worst ``worst/tolerance`` and on which seed) is printed and stored.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _one(args):
    seed, only = args
    from verification import run_all

    rep = run_all(seed=seed, checks=only, progress=False)
    rows = []
    for r in rep.rows:
        w = float(r.worst)
        ratio = None
        if math.isfinite(w) and r.comparison == "<=" and r.tolerance > 0:
            ratio = w / r.tolerance
        elif math.isfinite(w) and r.comparison == ">=" and w > 0:
            ratio = r.tolerance / w
        rows.append({"group": r.group, "check": r.check, "status": r.status,
                     "worst": w if math.isfinite(w) else None, "tolerance": r.tolerance, "ratio": ratio})
    return seed, {"ok": rep.ok, "seconds": round(rep.seconds, 2), "rows": rows}


def summarise(runs: dict) -> dict:
    per_row: dict = {}
    for seed, run in sorted(runs.items(), key=lambda kv: int(kv[0])):
        for r in run["rows"]:
            key = f"[{r['group']}] {r['check']}"
            s = per_row.setdefault(key, {"failed_seeds": [], "worst_ratio": 0.0, "worst_seed": None})
            if r["status"] == "FAIL":
                s["failed_seeds"].append(int(seed))
            if r["ratio"] is not None and r["ratio"] > s["worst_ratio"]:
                s["worst_ratio"], s["worst_seed"] = r["ratio"], int(seed)
    passed = sorted(int(s) for s, r in runs.items() if r["ok"])
    return {"seeds": len(runs), "passed": len(passed),
            "failed_seeds": sorted(int(s) for s, r in runs.items() if not r["ok"]), "rows": per_row}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="0-99")
    p.add_argument("--only", action="append", default=None)
    p.add_argument("--out", required=True)
    p.add_argument("--jobs", type=int, default=1)
    a = p.parse_args(argv)
    from geo6d._io import atomic_write_text

    doc = {"runs": {}}
    if os.path.exists(a.out):
        with open(a.out) as f:
            doc = json.load(f)
    only = None if not a.only else tuple(a.only)
    if doc.get("only") not in (None, list(only) if only else None) and doc["runs"]:
        raise SystemExit(f"error: {a.out} holds a sweep of other groups ({doc.get('only')})")
    todo = [s for s in _seeds(a.seeds) if str(s) not in doc["runs"]]
    doc["only"] = list(only) if only else None
    doc["machine"] = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                      "python": platform.python_version()}
    t0 = time.time()
    with ProcessPoolExecutor(max(1, a.jobs)) as ex:
        for seed, run in ex.map(_one, [(s, only) for s in todo]):
            doc["runs"][str(seed)] = run
            doc["summary"] = summarise(doc["runs"])
            atomic_write_text(a.out, json.dumps(doc, indent=1) + "\n")
            print(f"seed {seed}: {'pass' if run['ok'] else 'FAIL'} ({run['seconds']} s)", flush=True)
    doc["summary"] = summarise(doc["runs"])
    atomic_write_text(a.out, json.dumps(doc, indent=1) + "\n")
    s = doc["summary"]
    print(f"{s['passed']} of {s['seeds']} seeds pass ({time.time() - t0:.0f} s)")
    for k, v in s["rows"].items():
        if v["failed_seeds"] or v["worst_ratio"] > 0.5:
            print(f"  {k}: worst/tol {v['worst_ratio']:.3g} (seed {v['worst_seed']}), failed on {len(v['failed_seeds'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
