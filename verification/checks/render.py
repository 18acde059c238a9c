"""Check group ``render``: the renderer against the mesh (depth points lie on it), the library's
camera model (``geo6d.project`` of the hit points lands on the pixel) and a z-buffer of
per-object renders (mutual occlusion)."""
from __future__ import annotations

import numpy as np

from ..cases import CROP, Case
from ..report import Row

__all__ = ["check_render"]


def check_render(cases: list[Case]) -> list[Row]:
    """The ``render`` rows over ``cases``."""
    import open3d as o3d

    import geo6d
    from geo6d.data.render import render

    dist, proj, mism, n_px = 0.0, 0.0, 0, 0
    for c in cases:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(c.mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(c.mesh.faces.astype(np.uint32)))
        a = (c.points - c.t) @ c.R  # Rᵀ(x − t) of the back-projected depth
        d = scene.compute_distance(o3d.core.Tensor(a.astype(np.float32))).numpy()
        dist = max(dist, float(d.max()))
        uv = geo6d.project(c.object_points @ c.R.T + c.t, c.K)
        proj = max(proj, float(np.abs(uv - c.pixels).max()))
        # Occlusion: labels must equal the arg-min of per-object depths (a z-buffer).
        meshes, poses = c.scene
        solo = np.stack([render([m], [p], c.K, CROP, CROP).depth_clean for m, p in zip(meshes, poses)])
        solo[solo == 0] = np.inf
        zbuf = np.where(np.isfinite(solo.min(axis=0)), np.argmin(solo, axis=0), -1)
        mism += int(np.count_nonzero(zbuf != c.result.labels))
        n_px += zbuf.size
    return [
        Row("render", "depth points (GT pose) to mesh surface (Open3D compute_distance)", len(cases), dist * 1e3, 1e-3, "mm"),
        Row("render", "geo6d.project(hit points) vs pixel (u, v)", len(cases), proj, 1e-3, "px"),
        Row("render", "mutual occlusion = z-buffer of per-object renders: mismatched pixels", len(cases), mism, 0,
            "px", detail=f"{n_px} pixels compared"),
    ]

