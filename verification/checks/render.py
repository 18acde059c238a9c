"""Check group ``render``: the renderer against the mesh (depth points lie on it), the library's
camera model (``geo6d.project`` of the hit points lands on the pixel) and a z-buffer of
per-object renders (mutual occlusion)."""
from __future__ import annotations

import numpy as np

from ..bounds import Bound, mesh_distance_bound, position_error, projection_bound, sliver_ratio
from ..cases import CROP, Case
from ..report import Row
from .rows import bounded_row

__all__ = ["check_render"]


def check_render(cases: list[Case]) -> list[Row]:
    """The ``render`` rows over ``cases``."""
    import open3d as o3d

    import geo6d
    from geo6d.sim.render import render

    dist, proj, mism, n_px = [], [], 0, 0
    for c in cases:
        delta = position_error(c.points, c.cos)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(c.mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(c.mesh.faces.astype(np.uint32)))
        a = (c.points - c.t) @ c.R  # Rᵀ(x − t) of the back-projected depth
        d = scene.compute_distance(o3d.core.Tensor(a.astype(np.float32))).numpy()
        b = mesh_distance_bound(c.object_points, delta, sliver_ratio(c.mesh.vertices, c.mesh.faces))
        dist.append((float(d.max()) * 1e3, Bound(b.value * 1e3, b.formula)))
        uv = geo6d.project(c.object_points @ c.R.T + c.t, c.K)
        proj.append((float(np.abs(uv - c.pixels).max()), projection_bound(c.points, c.K, delta)))
        # Occlusion: labels must equal the arg-min of per-object depths (a z-buffer).
        meshes, poses = c.scene
        solo = np.stack([render([m], [p], c.K, CROP, CROP).depth_clean for m, p in zip(meshes, poses)])
        solo[solo == 0] = np.inf
        zbuf = np.where(np.isfinite(solo.min(axis=0)), np.argmin(solo, axis=0), -1)
        mism += int(np.count_nonzero(zbuf != c.result.labels))
        n_px += zbuf.size
    return [
        bounded_row("render", "depth points (GT pose) to mesh surface (Open3D compute_distance)", dist, "mm"),
        bounded_row("render", "geo6d.project(hit points) vs pixel (u, v)", proj, "px"),
        Row("render", "mutual occlusion = z-buffer of per-object renders: mismatched pixels", len(cases), mism, 0,
            "px", detail=f"{n_px} pixels compared"),
    ]
