"""ADD-S (gt_to_pred) for B poses × m model points, float64.

* ``geo6d``                   — ``geo6d.metrics.adds`` on the batch (one index of the
  model, built once per object, queried for every pose)
* ``scipy cKDTree per pose``  — the bop_toolkit ``adi`` recipe: pose both sets, build a
  k-d tree of the estimated-posed points, query the ground-truth-posed ones
* ``torch cdist``             — brute force ``torch.cdist`` + min, in chunks of poses

On random ellipsoid clouds (``rows``) and on the real models of the shared data
(``real``: LM-O's driller, 10,215 vertices of ``models_eval``, and YCB-V's power
drill, 2,621 points, B = 100), warm: the index is built in the warm-up.

``cold``: the first call in a fresh process (``subprocess``), which pays for
``import geo6d``, loading (or compiling) the kernels and building the index,
against a fresh process running the cKDTree loop; with the numba cache warm,
and with an empty one (``NUMBA_CACHE_DIR`` a new folder: the compile time).
The processes of the implementations alternate, repeat after repeat.

    python -m benchmarks.bench_adds [--quick]   # runs this module only, merges its
                                                # results into results.json, re-renders README.md
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .harness import ROOT, fresh_process_env, timeit, timeit_many

DATA = Path(os.environ.get("GEO6D_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
LMO_MODELS = DATA / "lmo" / "models_eval"
YCBV_DRILL = DATA / "ycbv_original" / "models" / "035_power_drill" / "points.xyz"
CHILD = Path(__file__).resolve().parent / "_adds_cold_child.py"


def model(m: int, seed: int = 0) -> np.ndarray:
    # points on an ellipsoid surface ~ the size of a YCB object
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(m, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * [0.08, 0.05, 0.03]


def poses(b: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    Rg = Rotation.random(b, random_state=seed).as_matrix()
    tg = rng.uniform(-0.1, 0.1, (b, 3)) + [0, 0, 0.8]
    Re = (Rotation.from_matrix(Rg) * Rotation.from_rotvec(rng.normal(0, 0.1, (b, 3)))).as_matrix()
    te = tg + rng.normal(0, 0.01, (b, 3))
    return Re, te, Rg, tg


def ckdtree_per_pose(Re, te, Rg, tg, pts):
    out = np.empty(len(Re))
    for k in range(len(Re)):
        est = pts @ Re[k].T + te[k]
        gt = pts @ Rg[k].T + tg[k]
        out[k] = cKDTree(est).query(gt, k=1)[0].mean()
    return out


def torch_cdist(Re, te, Rg, tg, pts, chunk: int = 8):
    import torch

    P = torch.from_numpy(pts)
    Re_, te_, Rg_, tg_ = (torch.from_numpy(a) for a in (Re, te, Rg, tg))
    out = []
    for s in range(0, len(Re), chunk):
        est = P @ Re_[s:s + chunk].transpose(1, 2) + te_[s:s + chunk, None]
        gt = P @ Rg_[s:s + chunk].transpose(1, 2) + tg_[s:s + chunk, None]
        out.append(torch.cdist(gt, est).min(-1).values.mean(-1))
    return torch.cat(out).numpy()


def real_models() -> dict[str, dict[str, np.ndarray]]:
    """The model sets of the shared data (metres), by set name; empty when the data is absent."""
    from geo6d.readers.bop import read_ply_vertices
    from geo6d.readers.ycbv import read_xyz

    sets: dict[str, dict[str, np.ndarray]] = {}
    lmo = sorted(LMO_MODELS.glob("obj_*.ply")) if LMO_MODELS.is_dir() else []
    if any(p.name == "obj_000008.ply" for p in lmo):
        sets["LM-O driller"] = {"obj_000008": read_ply_vertices(LMO_MODELS / "obj_000008.ply")[0] / 1000.0}
    if YCBV_DRILL.is_file():
        sets["YCB-V power drill"] = {"035_power_drill": read_xyz(YCBV_DRILL)}
    if len(lmo) == 8:
        sets["LM-O, 8 models in turn"] = {p.stem: read_ply_vertices(p)[0] / 1000.0 for p in lmo}
    return sets


def _child(mode: str, data: str, cache_dir: str | None = None) -> dict:
    """Run one fresh process of ``_adds_cold_child.py``; its JSON plus the process's wall time."""
    env = fresh_process_env(**({} if cache_dir is None else {"NUMBA_CACHE_DIR": cache_dir}))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, str(CHILD), mode, data], env=env, cwd=ROOT, capture_output=True,
                       text=True, check=False)
    wall = time.perf_counter() - t0
    if r.returncode:
        raise RuntimeError(f"{CHILD.name} {mode} failed:\n{r.stderr[-2000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["wall"] = wall
    return out


def cold(sets: dict[str, dict[str, np.ndarray]], b: int = 100, repeat: int = 3,
         empty_cache_repeat: int = 1) -> dict:
    """First ADD-S calls in fresh processes: geo6d (warm / empty numba cache) vs cKDTree per pose.

    Per set and implementation, medians over ``repeat`` processes (the
    implementations' processes alternate) of: the import, the first call on
    each model in turn, their sum, and for geo6d the later calls.
    """
    Re, te, Rg, tg = poses(b)
    out: dict = {"b": b, "repeat": repeat, "empty_cache_repeat": empty_cache_repeat, "bytecode": True, "sets": {}}
    with tempfile.TemporaryDirectory() as tmp:
        files = {}
        for name, models in sets.items():
            files[name] = os.path.join(tmp, f"set{len(files)}.npz")
            np.savez(files[name], Re=Re, te=te, Rg=Rg, tg=tg, **{k + "_pts": v for k, v in models.items()})
        if files:  # compile / load once: numba's cache and both sides' Python bytecode are warm
            _child("geo6d", list(files.values())[-1])
            _child("ckdtree", list(files.values())[-1])
        runs: dict = {name: {"geo6d": [], "scipy cKDTree per pose": [], "geo6d, empty numba cache": []}
                      for name in sets}
        for rep in range(repeat):
            for name, data in files.items():
                plan = [("geo6d", None), ("scipy cKDTree per pose", None)]
                if rep < empty_cache_repeat:
                    plan.append(("geo6d, empty numba cache", tempfile.mkdtemp(dir=tmp)))
                for impl, cache in plan:
                    res = _child("geo6d" if impl.startswith("geo6d") else "ckdtree", data, cache)
                    runs[name][impl].append(res)
        for name, models in sets.items():
            ref = runs[name]["scipy cKDTree per pose"][0]["values"]
            for res in runs[name]["geo6d"]:
                for k in models:
                    np.testing.assert_allclose(res["values"][k], ref[k], rtol=1e-10)
            summary = {}
            for impl, rs in runs[name].items():
                first = [sum(r["first"].values()) for r in rs]
                summary[impl] = {
                    "processes": len(rs),
                    "import_s": float(np.median([r["import"] for r in rs])),
                    "first_calls_s": float(np.median(first)),
                    "import_and_first_s": float(np.median([r["import"] + f for r, f in zip(rs, first)])),
                    "process_wall_s": float(np.median([r["wall"] for r in rs])),
                    "later_calls_s": (float(np.median([sum(r["later"].values()) for r in rs]))
                                      if rs[0]["later"] else None),
                    "first_call_per_model_s": {k: float(np.median([r["first"][k] for r in rs])) for k in models},
                }
            out["sets"][name] = {"models": {k: int(len(v)) for k, v in models.items()}, "seconds": summary}
    return out


def real_warm(sets: dict[str, dict[str, np.ndarray]], b: int = 100, repeat: int = 5) -> list[dict]:
    """Warm (index built in the warm-up) geo6d vs cKDTree per pose on each single real model."""
    from geo6d import metrics

    Re, te, Rg, tg = poses(b)
    rows = []
    for name, models in sets.items():
        if len(models) != 1:
            continue
        (obj, pts), = models.items()
        np.testing.assert_allclose(metrics.adds(Re, te, Rg, tg, pts), ckdtree_per_pose(Re, te, Rg, tg, pts),
                                   rtol=1e-10)
        seconds = timeit_many({
            "geo6d": lambda: metrics.adds(Re, te, Rg, tg, pts),
            "scipy cKDTree per pose": lambda: ckdtree_per_pose(Re, te, Rg, tg, pts),
        }, repeat=repeat, warmup=1)
        rows.append({"set": name, "model": obj, "m": int(len(pts)), "b": b, "seconds": seconds})
    return rows


def run(quick: bool = False) -> dict:
    from geo6d import metrics

    sets = real_models()
    result = {"started": time.strftime("%Y-%m-%d %H:%M:%S"),
              "real": real_warm(sets, repeat=3 if quick else 5),
              "cold": cold(sets, repeat=1 if quick else 3, empty_cache_repeat=1)}
    rows = []
    for m in (500, 2600):
        pts = model(m)
        for b in ((1, 100) if quick else (1, 100, 1000)):
            Re, te, Rg, tg = poses(b)
            ours = metrics.adds(Re, te, Rg, tg, pts)
            np.testing.assert_allclose(ours, ckdtree_per_pose(Re, te, Rg, tg, pts), rtol=1e-10)
            rep = 3 if b == 1000 else 7
            slow = dict(repeat=1, warmup=0) if b == 1000 and m > 1000 else dict(repeat=rep, warmup=1)
            seconds = timeit_many({
                "geo6d": lambda: metrics.adds(Re, te, Rg, tg, pts),
                "scipy cKDTree per pose": lambda: ckdtree_per_pose(Re, te, Rg, tg, pts),
            }, repeat=rep, warmup=1)
            # brute force is O(B m²): at B=1000, m=2600 one call takes tens of seconds, so it is timed once
            seconds["torch cdist"] = timeit(lambda: torch_cdist(Re, te, Rg, tg, pts), **slow)
            rows.append({"b": b, "m": m, "seconds": seconds})
    result["rows"] = rows
    return result


def main(argv=None) -> int:
    """Run this module only and merge its results into results.json; re-render README.md."""
    import argparse

    from .harness import machine, write_json_atomic
    from .render import render_readme

    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_adds")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = ap.parse_args(argv)
    path = args.out / "results.json"
    results = json.loads(path.read_text()) if path.is_file() else {
        "machine": machine(), "quick": args.quick, "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    results["adds"] = run(quick=args.quick)
    results["adds"]["quick"] = args.quick
    write_json_atomic(path, results)
    render_readme(results, args.out)
    print(f"[bench] adds merged into {path}; README.md and scaling.png re-rendered")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
