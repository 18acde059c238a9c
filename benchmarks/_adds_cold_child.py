"""One fresh process of the ADD-S cold-start benchmark (run by path, see ``bench_adds.cold``).

    python benchmarks/_adds_cold_child.py {geo6d|ckdtree} DATA.npz

It imports only what its implementation needs (geo6d, or scipy's cKDTree),
then evaluates ADD-S (gt_to_pred) of the B poses in DATA.npz on each model in
turn, and prints one JSON line: the import time, each model's first call and,
for geo6d, each model's later call (median of 3; the index is built by then).
"""
import time

T0 = time.perf_counter()
import json  # noqa: E402
import sys  # noqa: E402

MODE, PATH = sys.argv[1], sys.argv[2]
if MODE == "geo6d":
    from geo6d import metrics
else:
    from scipy.spatial import cKDTree
T1 = time.perf_counter()

import numpy as np  # noqa: E402

data = np.load(PATH)
names = [k[:-4] for k in data.files if k.endswith("_pts")]
Re, te, Rg, tg = data["Re"], data["te"], data["Rg"], data["tg"]


def ckdtree_per_pose(pts):
    """bop_toolkit's adi: a tree of the estimated-posed model per pose, queried by the GT-posed one."""
    out = np.empty(len(Re))
    for k in range(len(Re)):
        out[k] = cKDTree(pts @ Re[k].T + te[k]).query(pts @ Rg[k].T + tg[k], k=1)[0].mean()
    return out


def geo6d_adds(pts):
    return metrics.adds(Re, te, Rg, tg, pts)


fn = geo6d_adds if MODE == "geo6d" else ckdtree_per_pose
first, later, values = {}, {}, {}
for n in names:
    pts = data[n + "_pts"]
    t = time.perf_counter()
    values[n] = fn(pts)
    first[n] = time.perf_counter() - t
for n in names if MODE == "geo6d" else ():
    pts = data[n + "_pts"]
    s = []
    for _ in range(3):
        t = time.perf_counter()
        fn(pts)
        s.append(time.perf_counter() - t)
    later[n] = sorted(s)[1]
print(json.dumps({"import": T1 - T0, "first": first, "later": later,
                  "values": {n: v.tolist() for n, v in values.items()}}))
