"""ADD-S (gt_to_pred) for B poses × m model points, float64.

* ``geo6d``                   — ``geo6d.metrics.adds`` on the batch (one index of the
  model, built once per object, queried for every pose)
* ``scipy cKDTree per pose``  — the bop_toolkit ``adi`` recipe: pose both sets, build a
  k-d tree of the estimated-posed points, query the ground-truth-posed ones
* ``torch cdist``             — brute force ``torch.cdist`` + min, in chunks of poses
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .harness import timeit, timeit_many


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


def run(quick: bool = False) -> dict:
    from geo6d import metrics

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
    return {"rows": rows}
