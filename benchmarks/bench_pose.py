"""Closed-form pose estimators.

* Umeyama/Kabsch over B problems of N = 500 correspondences:
  ``verification.umeyama`` on (B, N, 3) (one compiled call) against a Python loop
  of Open3D ``TransformationEstimationPointToPoint`` and a loop of the plain
  numpy SVD recipe; and, for one problem, the call against its compiled kernel
  alone (what the call's validation and result building cost).
* ``geo6d.solve_pose`` for one crop of N points against ``verification.umeyama``
  on the same N (the issue asks for "the same order").
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

import geo6d

from .harness import timeit_many


def _problems(b: int, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.1, 0.1, (b, n, 3))
    R = Rotation.random(b, random_state=seed).as_matrix()
    t = rng.uniform(-0.2, 0.2, (b, 3)) + [0, 0, 1.0]
    dst = np.einsum("bij,bnj->bni", R, src) + t[:, None] + rng.normal(0, 1e-3, (b, n, 3))
    return src, dst


def numpy_kabsch(src, dst):
    ms, md = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((dst - md).T @ (src - ms))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    return R, md - R @ ms


def run(quick: bool = False) -> dict:
    import open3d as o3d

    from verification import umeyama

    est = o3d.pipelines.registration.TransformationEstimationPointToPoint(False)
    rows = []
    for b in ((1, 100) if quick else (1, 100, 1000)):
        src, dst = _problems(b, 500)
        corr = o3d.utility.Vector2iVector(np.stack([np.arange(500)] * 2, 1))
        clouds = [(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s)),
                   o3d.geometry.PointCloud(o3d.utility.Vector3dVector(d))) for s, d in zip(src, dst)]
        ours = umeyama(src, dst)
        T0 = est.compute_transformation(clouds[0][0], clouds[0][1], corr)
        np.testing.assert_allclose(ours.R[0], T0[:3, :3], atol=1e-9)
        rows.append({
            "b": b, "n": 500,
            "seconds": timeit_many({
                "geo6d (verification.umeyama, batched)": lambda: umeyama(src, dst),
                "open3d loop": lambda: [est.compute_transformation(s, d, corr) for s, d in clouds],
                "numpy SVD loop": lambda: [numpy_kabsch(s, d) for s, d in zip(src, dst)],
            }, repeat=9),
        })
    from verification.umeyama import _umeyama_batch

    src, dst = _problems(1, 500)
    wn = np.empty((0, 0))  # uniform weights (not read)
    out = (np.empty((1, 3, 3)), np.empty((1, 3)), np.empty(1), np.empty(1), np.empty((1, 3)), np.empty(1, bool))
    corr = o3d.utility.Vector2iVector(np.stack([np.arange(500)] * 2, 1))
    pc = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src[0])),
          o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst[0])))
    one = timeit_many({  # the user's call on (N, 3) arrays, side by side with Open3D's on the same problem
        "umeyama, one problem": lambda: umeyama(src[0], dst[0]),
        "its kernel alone": lambda: _umeyama_batch.serial(src, dst, wn, True, False, *out),
        "open3d, one problem": lambda: est.compute_transformation(pc[0], pc[1], corr),
    }, repeat=15)
    solve = []
    for n in (1_024, 16_384) if quick else (1_024, 4_096, 16_384, 65_536):
        src, dst = _problems(1, n)
        x = dst[0]
        R = Rotation.random(random_state=1).as_matrix()
        t = x.mean(0)
        t0 = geo6d.reference_point(x)
        q = geo6d.object_targets(x, R, t, t0)
        solve.append({
            "n": n,
            "seconds": timeit_many({
                "solve_pose": lambda: geo6d.solve_pose(x, t0, q),
                "umeyama (same N)": lambda: umeyama(src[0], dst[0]),
            }),
        })
    return {"umeyama": rows, "umeyama_one": one, "solve_pose": solve}
