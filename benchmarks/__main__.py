"""Run every benchmark, write results.json, README.md and scaling.png.

    python -m benchmarks            # the full set (a few minutes on 2 cores)
    python -m benchmarks --quick    # smaller sizes, for a smoke run
    python -m benchmarks --only features,pose
    python -m benchmarks --render-readme README.md   # the main README's section, from the files (no run)

Each full (not ``--quick``) run also appends its target values to ``history.json`` (when, which CPU, which code),
so the tables give the range every recorded run saw, not one run's figure.
"""
from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

import json

from geo6d import _provenance

from .harness import machine, write_json_atomic
from .render import README_MARKERS, history_entry, readme_section, render_readme

HERE = Path(__file__).resolve().parent
MODULES = ("cold", "loader", "features", "adds", "pose", "training", "compile")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", default=",".join(MODULES))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--render-readme", type=Path, metavar="README",
                    help="fill README's generated benchmarks section from results.json and history.json (no run)")
    args = ap.parse_args(argv)
    history_path = args.out / "history.json"
    history = json.loads(history_path.read_text()) if history_path.is_file() else []
    if args.render_readme:
        from geo6d._io import write_section

        results = json.loads((args.out / "results.json").read_text())
        write_section(args.render_readme, README_MARKERS, readme_section(results, history))
        print(f"[bench] wrote the benchmarks section of {args.render_readme}")
        return 0
    results = {"machine": machine(), "quick": args.quick, "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    previous = args.out / "results.json"
    only = args.only.split(",")
    if set(only) != set(MODULES) and previous.is_file():  # a partial run keeps the other benchmarks' results
        old = json.loads(previous.read_text())
        if old.get("machine") == results["machine"]:
            results = {**old, **{k: results[k] for k in ("quick", "started")}}
    code = _provenance.source()  # once: the code does not change during the run
    for name in only:
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", flush=True)
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        results[name] = mod.run(quick=args.quick)
        results.setdefault("sources", {})[name] = code  # the code this module measured
        print(f"[bench] {name} done in {time.perf_counter() - t0:.0f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "results.json", results)
    if not args.quick:
        history.append(history_entry(results, only))
        write_json_atomic(history_path, history)
    render_readme(results, args.out, history)
    print(f"[bench] wrote {args.out / 'results.json'}, README.md, scaling.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
