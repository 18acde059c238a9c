"""Peak memory of ``geo6d train --bop-root`` against the size of the split (README: "memory stays
bounded by the batch").

The shared LM-O copy has one RGB-D frame (scene 2, image 3), so a split of any size is built
in a temporary folder by listing that frame under new image ids (the PNGs are symbolic links,
the JSON entries copies).  Each size trains one epoch in a fresh process (2 DataLoader workers,
batch 16, global host); the peak resident memory of the training process and of its workers
(``ru_maxrss`` of ``RUSAGE_SELF`` and ``RUSAGE_CHILDREN``) is printed per size.

    .venv/bin/python scripts/measure_real_memory.py [--sizes 25 250] [--lmo ../shared/data/lmo]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = """
import resource, sys, time, json
from geo6d.cli import main
t = time.perf_counter()
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "seconds": time.perf_counter() - t,
                  "self_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "workers_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def build_split(lmo: Path, n_images: int, out: Path) -> tuple[Path, int]:
    """A BOP folder whose scene 2 lists image 3 of ``lmo`` ``n_images`` times, and its instance count."""
    src = lmo / "test" / "000002"
    root = out / f"lmo{n_images}"
    scene = root / "test" / "000002"
    for sub in ("depth", "rgb", "mask_visib_derived"):
        (scene / sub).mkdir(parents=True, exist_ok=True)
    for name in ("models", "models_eval"):
        if not (root / name).exists():
            os.symlink((lmo / name).resolve(), root / name)
    if not (root / "camera.json").exists():
        os.symlink((lmo / "camera.json").resolve(), root / "camera.json")
    gt = json.loads((src / "scene_gt.json").read_text())["3"]
    info = json.loads((src / "scene_gt_info.json").read_text())["3"]
    cam = json.loads((src / "scene_camera.json").read_text())["3"]
    masks = sorted((src / "mask_visib_derived").glob("000003_*.png"))
    for im in range(n_images):
        for sub, name in (("depth", "000003.png"), ("rgb", "000003.png")):
            dst = scene / sub / f"{im:06d}.png"
            if not dst.exists():
                os.symlink((src / sub / name).resolve(), dst)
        for m in masks:
            dst = scene / "mask_visib_derived" / f"{im:06d}_{m.name.split('_')[1]}"
            if not dst.exists():
                os.symlink(m.resolve(), dst)
    ids = [str(i) for i in range(n_images)]
    (scene / "scene_gt.json").write_text(json.dumps({i: gt for i in ids}))
    (scene / "scene_gt_info.json").write_text(json.dumps({i: info for i in ids}))
    (scene / "scene_camera.json").write_text(json.dumps({i: cam for i in ids}))
    return root, len(gt) * n_images


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 250], help="images per split")
    ap.add_argument("--lmo", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo"))
    args = ap.parse_args()
    lmo = Path(args.lmo)
    if not (lmo / "test" / "000002" / "depth" / "000003.png").is_file():
        print(f"error: expected the shared LM-O frame under {lmo}, got none", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            root, n_inst = build_split(lmo, n, Path(tmp))
            cmd = [sys.executable, "-c", _CHILD, "train", "--bop-root", str(root), "--mask-dir",
                   "mask_visib_derived", "--models-dir", "models_eval", "--epochs", "1", "--batch-size", "16",
                   "--workers", "2", "--threads", "1", "--no-plots", "--no-progress", "--out", str(Path(tmp) / f"run{n}")]
            t = time.perf_counter()
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                print(res.stderr[-2000:], file=sys.stderr)
                return 1
            r = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"{n:5d} images, {n_inst:6d} instances: train process peak {r['self_mib']:.0f} MiB, "
                  f"largest worker peak {r['workers_mib']:.0f} MiB, one epoch {r['seconds']:.1f} s "
                  f"(wall {time.perf_counter() - t:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
