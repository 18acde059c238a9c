"""CPU ray-cast renderer for synthetic RGB-D crops (Open3D ``RaycastingScene``).

Stable API (used by the synthetic benchmark and by ``verification``):

``render(meshes, poses, K, width, height, *, depth_noise=0.0, missing_fraction=0.0,
min_incidence=0.0, amodal=False, rng=None) -> RenderResult``

* ``meshes``: a sequence of :class:`geo6d.sim.objects.Mesh` (metres).
* ``poses``: one ``(R, t)`` per mesh, object → camera: ``x_cam = R a + t``
  (metres).
* ``K``: (3, 3) pinhole matrix (or anything with a ``.matrix``), image
  ``width`` × ``height`` pixels.  Pixel ``(u, v)`` (integer column, row) is
  sampled by the ray through ``((u − cx)/fx, (v − cy)/fy, 1)`` -- exactly the
  inverse of ``geo6d.backproject``, so back-projecting the depth gives the
  hit points.  Render a crop by shifting the principal point
  (:func:`crop_intrinsics`).

:class:`RenderResult` fields (H = height, W = width):

=================  ==============  ===================================================
``depth``          (H, W) float64  metres along the optical axis (z); 0 = no measurement
``depth_clean``    (H, W) float64  the noise-free depth of every hit pixel (0 = background)
``labels``         (H, W) int64    index into ``meshes`` of the visible surface, −1 background
``normals``        (H, W, 3)       camera-frame unit outward face normals (0 on background)
``rgb``            (H, W, 3)       shaded colour in [0, 1]: albedo · (0.3 + 0.7 |n·ω|), ω the
                                   unit viewing ray (a head-light), background 0
``object_points``  (H, W, 3)       object-frame coordinates of the hit point (metres), from
                                   the hit triangle and its barycentric coordinates, *not*
                                   from the pose; 0 on background
``amodal``         (M, H, W) bool  full silhouettes ignoring occlusion (``amodal=True``), else None
``K``              (3, 3)          the intrinsics used
=================  ==============  ===================================================

and ``masks`` (M, H, W) (visible masks, ``labels == i``), ``mask(i)``,
``valid`` (``depth > 0``), ``visib_fract`` (M,) (needs ``amodal=True``).

Mutual occlusion is exact (one scene, first hit).  Sensor effects, applied
to ``depth`` only (labels, normals and object points stay the truth):

* ``depth_noise``: std (metres) of additive Gaussian noise on hit pixels;
* ``min_incidence``: drop pixels whose ``|n·ω|`` is below it (grazing angles,
  where real sensors return nothing);
* ``missing_fraction``: drop that fraction of the remaining hit pixels at random.

Ray casting is float32 inside Open3D: its depths and object points agree
with the pose to a few ε32 relative, divided by ``|cos θ|`` of the incidence
angle (the hit's position along a grazing ray is ill-conditioned).  With
``float64_hits=True`` each hit is re-intersected with its triangle in float64
(Möller–Trumbore on the float64 camera-frame vertices): Open3D then only
chooses the triangle, and depth, object points and pose agree to float64
rounding on every machine (docs/design.md §10).  A crop is one scene build and one cast, cheap
enough to render training sets on a CPU.  Open3D is imported lazily, here only.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from geo6d.sim.objects import Mesh

__all__ = ["render", "RenderResult", "crop_intrinsics"]


@dataclass
class RenderResult:
    """What :func:`render` returns; see the module docstring for the fields."""

    depth: np.ndarray
    depth_clean: np.ndarray
    labels: np.ndarray
    normals: np.ndarray
    rgb: np.ndarray
    object_points: np.ndarray
    K: np.ndarray
    n_objects: int
    amodal: np.ndarray | None = None

    @property
    def masks(self) -> np.ndarray:
        """(M, H, W) bool visible masks (``labels == i``)."""
        return self.labels[None] == np.arange(self.n_objects)[:, None, None]

    def mask(self, i: int) -> np.ndarray:
        """(H, W) bool visible mask of object ``i``."""
        if not 0 <= int(i) < self.n_objects:
            raise ValueError(f"expected an object index in [0, {self.n_objects}), got {i}")
        return self.labels == int(i)

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool pixels with a depth measurement."""
        return self.depth > 0

    @property
    def visib_fract(self) -> np.ndarray:
        """(M,) visible pixels / full-silhouette pixels (0 where not in view)."""
        if self.amodal is None:
            raise ValueError("expected a render with amodal=True for 'visib_fract', got amodal=None")
        full = self.amodal.sum(axis=(1, 2))
        vis = self.masks.sum(axis=(1, 2))
        return np.divide(vis, full, out=np.zeros(self.n_objects), where=full > 0)


def crop_intrinsics(K: Any, x0: float, y0: float, scale: float = 1.0) -> np.ndarray:
    """Intrinsics of the crop whose top-left pixel is ``(x0, y0)``, resized by ``scale``.

    ``K' = [[s fx, 0, s (cx − x0)], [0, s fy, s (cy − y0)], [0, 0, 1]]``.
    """
    Km = _intrinsics(K).copy()
    Km[0, 2] -= x0
    Km[1, 2] -= y0
    Km[:2] *= float(scale)
    return Km


def _intrinsics(K: Any) -> np.ndarray:
    Km = np.asarray(getattr(K, "matrix", K), dtype=np.float64)
    if Km.shape != (3, 3) or not np.all(np.isfinite(Km)):
        raise ValueError(f"expected 'K' as a finite (3, 3) matrix, got shape {Km.shape}")
    if Km[0, 0] <= 0 or Km[1, 1] <= 0 or Km[0, 1] != 0 or np.any(Km[2] != (0, 0, 1)) or Km[1, 0] != 0:
        raise ValueError(f"expected a pinhole 'K' [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0, got {Km.tolist()}")
    return Km


def _check_poses(poses: Sequence[Any], n: int, rotation_tol: float) -> list[tuple[np.ndarray, np.ndarray]]:
    if len(poses) != n:
        raise ValueError(f"expected one pose per mesh ({n}), got {len(poses)}")
    out = []
    for i, pose in enumerate(poses):
        try:
            R, t = pose
        except (TypeError, ValueError) as exc:
            raise TypeError(f"expected 'poses[{i}]' as an (R, t) pair, got {type(pose).__name__}") from exc
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError(f"expected 'poses[{i}]' as finite R (3, 3) and t (3,), got {R.shape} and {t.shape}")
        dev = np.abs(R.T @ R - np.eye(3)).max()
        if not dev <= rotation_tol or np.linalg.det(R) < 0:
            raise ValueError(
                f"expected 'poses[{i}]' R to be a proper rotation, got max |RᵀR − I| = {dev:.3g}, "
                f"det {np.linalg.det(R):.3f} (re-orthonormalise with geo6d.orthonormalize)"
            )
        out.append((R, t))
    return out


def _cast(meshes_cam: list[tuple[np.ndarray, np.ndarray]], rays: np.ndarray):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    ids = []
    for verts, faces in meshes_cam:
        ids.append(
            scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(verts, dtype=np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
            )
        )
    out = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = out["t_hit"].numpy()
    gid = out["geometry_ids"].numpy().astype(np.int64)
    label = np.full(gid.shape, -1, dtype=np.int64)
    for k, g in enumerate(ids):
        label[gid == g] = k
    label[~np.isfinite(t_hit)] = -1
    return t_hit, label, out["primitive_ids"].numpy().astype(np.int64), out["primitive_uvs"].numpy()


def _refine_hits(cam, labels, prim, dirs, t_hit, uvs):
    """Float64 ray parameter and barycentrics of each hit on the triangle Open3D chose (Möller–Trumbore,
    ray origin at the camera centre).  A ray parallel to its triangle (determinant 0) keeps Open3D's values."""
    t64 = t_hit.astype(np.float64)
    b64 = uvs.astype(np.float64)
    for k, (verts, faces) in enumerate(cam):
        sel = labels == k
        if not np.any(sel):
            continue
        v = verts[faces[prim[sel]]]  # (n, 3, 3) float64
        e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
        d = dirs[sel]
        h = np.cross(d, e2)
        det = np.einsum("ni,ni->n", e1, h)
        ok = det != 0
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        s = -v[:, 0]
        b1 = inv * np.einsum("ni,ni->n", s, h)
        qv = np.cross(s, e1)
        b2 = inv * np.einsum("ni,ni->n", d, qv)
        tt = inv * np.einsum("ni,ni->n", e2, qv)
        idx = np.flatnonzero(sel.ravel())[ok]
        t64.reshape(-1)[idx] = tt[ok]
        b64.reshape(-1, 2)[idx, 0] = b1[ok]
        b64.reshape(-1, 2)[idx, 1] = b2[ok]
    return t64, b64


def render(
    meshes: Sequence[Mesh],
    poses: Sequence[Any],
    K: Any,
    width: int,
    height: int,
    *,
    depth_noise: float = 0.0,
    missing_fraction: float = 0.0,
    min_incidence: float = 0.0,
    amodal: bool = False,
    rng: Any = None,
    float64_hits: bool = False,
    rotation_tol: float = 1e-6,
) -> RenderResult:
    """Render depth, labels, normals, shaded RGB and object coordinates (see module docstring).

    Parameters
    ----------
    meshes : sequence of Mesh
    poses : sequence of (R (3, 3), t (3,)), object → camera, metres
    K : (3, 3) intrinsics
    width, height : int, image size in pixels
    depth_noise : float, metres (Gaussian std), ≥ 0
    missing_fraction : float in [0, 1), random fraction of hit pixels dropped
    min_incidence : float in [0, 1), drop pixels with ``|n·ω| <`` this
    amodal : bool, also render each object alone (full silhouettes)
    rng : seed or ``np.random.Generator`` for the noise
    float64_hits : bool, re-intersect every hit with its triangle in float64 (module docstring)
    rotation_tol : float, the largest max |RᵀR − I| accepted of a pose's R; the vertices are
        mapped by R as given (BOP's evaluation renders annotations as stored)

    Returns
    -------
    RenderResult
    """
    meshes = list(meshes) if not isinstance(meshes, Mesh) else [meshes]
    if not meshes or not all(isinstance(m, Mesh) for m in meshes):
        raise TypeError("expected 'meshes' as a non-empty sequence of geo6d.sim.objects.Mesh")
    if isinstance(poses, tuple) and len(poses) == 2 and np.shape(poses[0]) == (3, 3) and len(meshes) == 1:
        poses = [poses]
    poses = _check_poses(list(poses), len(meshes), rotation_tol)
    Km = _intrinsics(K)
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise ValueError(f"expected a positive image size, got width={width}, height={height}")
    depth_noise = float(depth_noise)
    if not (np.isfinite(depth_noise) and depth_noise >= 0):
        raise ValueError(f"expected a finite 'depth_noise' >= 0 (metres), got {depth_noise}")
    for name, val in (("missing_fraction", missing_fraction), ("min_incidence", min_incidence)):
        if not (0.0 <= float(val) < 1.0):
            raise ValueError(f"expected '{name}' in [0, 1), got {val}")
    rng = np.random.default_rng(rng)

    fx, fy, cx, cy = Km[0, 0], Km[1, 1], Km[0, 2], Km[1, 2]
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    dirs = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)  # z = 1: t_hit is depth
    rays = np.concatenate([np.zeros_like(dirs), dirs], axis=-1).astype(np.float32)

    cam = [(m.vertices @ R.T + t, m.faces) for m, (R, t) in zip(meshes, poses)]
    t_hit, labels, prim, uvs = _cast(cam, rays)
    if float64_hits:
        t_hit, uvs = _refine_hits(cam, labels, prim, dirs, t_hit, uvs)
    hit = labels >= 0
    depth_clean = np.where(hit, t_hit, 0.0).astype(np.float64)

    H, W = height, width
    normals = np.zeros((H, W, 3))
    obj_pts = np.zeros((H, W, 3))
    albedo = np.zeros((H, W, 3))
    for k, (m, (R, _)) in enumerate(zip(meshes, poses)):
        sel = labels == k
        if not np.any(sel):
            continue
        f = m.faces[prim[sel]]
        b1, b2 = uvs[sel][:, 0].astype(np.float64), uvs[sel][:, 1].astype(np.float64)
        b0 = 1.0 - b1 - b2
        bary = np.stack([b0, b1, b2], axis=1)
        # Object coordinates from the triangle itself (independent of the pose).
        obj_pts[sel] = np.einsum("nk,nki->ni", bary, m.vertices[f])
        normals[sel] = m.face_normals[prim[sel]] @ R.T
        if m.vertex_colors is not None:
            albedo[sel] = np.einsum("nk,nki->ni", bary, m.vertex_colors[f])
        else:
            albedo[sel] = m.color
    omega = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    cos = np.abs(np.einsum("hwi,hwi->hw", normals, omega))
    rgb = np.clip(albedo * (0.3 + 0.7 * cos)[..., None], 0.0, 1.0) * hit[..., None]

    depth = depth_clean.copy()
    if depth_noise > 0:
        noisy = depth[hit] + rng.normal(0.0, depth_noise, size=int(hit.sum()))
        depth[hit] = np.maximum(noisy, 1e-6)  # a measurement never goes behind the camera
    keep = hit.copy()
    if min_incidence > 0:
        keep &= cos >= min_incidence
    if missing_fraction > 0:
        keep &= rng.random(keep.shape) >= missing_fraction
    depth[~keep] = 0.0

    full = None
    if amodal:
        full = np.zeros((len(meshes), H, W), dtype=bool)
        for k in range(len(meshes)):
            full[k] = _cast([cam[k]], rays)[1] == 0
    return RenderResult(depth, depth_clean, labels, normals, rgb, obj_pts, Km, len(meshes), full)
