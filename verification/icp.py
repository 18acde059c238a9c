"""Independent baselines from Open3D: point-to-point estimation and ICP, plus pose errors.

* :func:`o3d_point_to_point` -- Open3D's ``TransformationEstimationPointToPoint``
  on *given* correspondences (the same problem :func:`verification.umeyama`
  solves in closed form).
* :func:`icp` -- ``open3d.pipelines.registration.registration_icp``
  registering the object model (object frame) with the observed crop
  points (camera frame), point-to-point or point-to-plane, from an initial
  pose, over a coarse-to-fine schedule of correspondence distances.  By
  default the observed points are Open3D's source (each seeks its partner
  on the model: robust for partial views); the result is always the pose
  ``x_cam = R a + t``, with fitness and inlier RMSE.
* :func:`nearest_model_points` -- for observed points and a pose, the closest
  model points in object coordinates: the exact closest point on the mesh
  surface (Open3D ``RaycastingScene.compute_closest_points``) for a
  :class:`~geo6d.sim.objects.Mesh`, the nearest point (scipy ``cKDTree``)
  for a point set.
* :func:`pose_error` -- rotation angle (degrees) and translation distance
  (metres) between two poses, minimised over an object's symmetries.

Open3D is imported inside the functions.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from geo6d.metrics import rotation_error_deg

__all__ = [
    "o3d_point_to_point",
    "icp",
    "IcpResult",
    "nearest_model_points",
    "pose_error",
    "estimate_normals",
]

_METHODS = ("point_to_point", "point_to_plane")
_DIRECTIONS = ("observed_to_model", "model_to_observed")


def _pts(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise ValueError(f"expected '{name}' of shape (N, 3), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"expected finite values in '{name}'")
    return np.ascontiguousarray(a)


def _cloud(points: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(normals)
    return pc


def _pose_matrix(R: Any, t: Any) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def o3d_point_to_point(src: Any, dst: Any, *, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Open3D's closed-form estimate mapping ``src[i]`` onto ``dst[i]`` (given correspondences).

    Returns ``(R, t, scale)`` with ``dst ≈ scale · R src + t`` (float64).
    """
    import open3d as o3d

    s, d = _pts(src, "src"), _pts(dst, "dst")
    if s.shape != d.shape:
        raise ValueError(f"expected 'src' and 'dst' of the same shape, got {s.shape} and {d.shape}")
    corres = o3d.utility.Vector2iVector(np.repeat(np.arange(len(s), dtype=np.int32)[:, None], 2, axis=1))
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint(with_scaling=bool(with_scale))
    T = np.asarray(est.compute_transformation(_cloud(s), _cloud(d), corres))
    A = T[:3, :3]
    scale = float(np.cbrt(np.linalg.det(A))) if with_scale else 1.0
    return A / scale, T[:3, 3].copy(), scale


def estimate_normals(points: Any, *, k: int = 20) -> np.ndarray:
    """Unit normals of an observed (camera-frame) cloud from its ``k`` nearest
    neighbours (Open3D PCA), oriented towards the camera at the origin."""
    import open3d as o3d

    pc = _cloud(_pts(points, "points"))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(k)))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    return np.asarray(pc.normals).copy()


@dataclass(frozen=True)
class IcpResult:
    """Result of :func:`icp`.

    Attributes
    ----------
    R, t : the estimated pose, object → camera (float64, metres).
    fitness : fraction of source points (observed points by default) with a
        partner within the final correspondence distance (Open3D's ``fitness``).
    inlier_rmse : RMS distance of those correspondences, metres.
    correspondences : (M, 2) int, (model index, observed index) pairs.
    method : "point_to_point" or "point_to_plane".
    direction : "observed_to_model" or "model_to_observed" (see :func:`icp`).
    """

    R: np.ndarray
    t: np.ndarray
    fitness: float
    inlier_rmse: float
    correspondences: np.ndarray
    method: str
    direction: str


def icp(
    model: Any,
    observed: Any,
    R_init: Any,
    t_init: Any,
    *,
    method: str = "point_to_point",
    direction: str = "observed_to_model",
    distances: Sequence[float] = (0.03, 0.015, 0.008, 0.004),
    max_iterations: int = 30,
    model_normals: Any = None,
    observed_normals: Any = None,
) -> IcpResult:
    """Register the model (object frame) with the observed crop points (camera frame).

    Parameters
    ----------
    model : (M, 3) object-frame model points, metres (e.g. ``Mesh.sample_points``)
    observed : (N, 3) camera-frame observed points, metres
    R_init, t_init : initial pose (object → camera)
    method : "point_to_point" or "point_to_plane"
    direction : which cloud is Open3D's *source* (the one whose every point
        seeks a partner).  ``"observed_to_model"`` (default): each observed
        point is matched to the model (every observed point has a true
        partner on the model, so a partial view biases nothing); ICP
        estimates the inverse pose, which is inverted back.
        ``"model_to_observed"``: the model is moved onto the observation;
        the unseen back of the model then also finds partners near the
        silhouette (biased, and point-to-plane can diverge from 10°/2 cm).
    distances : decreasing maximum correspondence distances (metres); ICP runs
        once per entry, each from the previous result (coarse to fine)
    max_iterations : per stage
    model_normals, observed_normals : (M, 3) / (N, 3) normals of the target
        cloud for point-to-plane (estimated with :func:`estimate_normals` when None)

    Returns
    -------
    IcpResult
        The pose ``x_cam = R a + t`` whichever the direction; ``fitness`` is
        the fraction of *source* points matched within the last distance.
    """
    import open3d as o3d

    if method not in _METHODS:
        raise ValueError(f"expected 'method' in {_METHODS}, got {method!r}")
    if direction not in _DIRECTIONS:
        raise ValueError(f"expected 'direction' in {_DIRECTIONS}, got {direction!r}")
    dist = [float(x) for x in distances]
    if not dist or any(not (np.isfinite(x) and x > 0) for x in dist):
        raise ValueError(f"expected positive finite 'distances', got {distances!r}")
    mdl = _pts(model, "model")
    obs = _pts(observed, "observed")
    forward = direction == "model_to_observed"
    src_pts, tgt_pts = (mdl, obs) if forward else (obs, mdl)
    tgt_normals = observed_normals if forward else model_normals
    reg = o3d.pipelines.registration
    if method == "point_to_plane":
        normals = estimate_normals(tgt_pts) if tgt_normals is None else _pts(tgt_normals, "normals")
        if normals.shape != tgt_pts.shape:
            raise ValueError(f"expected normals of shape {tgt_pts.shape}, got {normals.shape}")
        tgt = _cloud(tgt_pts, normals)
        est = reg.TransformationEstimationPointToPlane()
    else:
        tgt = _cloud(tgt_pts)
        est = reg.TransformationEstimationPointToPoint()
    src = _cloud(src_pts)
    T = _pose_matrix(R_init, t_init)
    if not forward:
        T = np.linalg.inv(T)
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=int(max_iterations))
    res = None
    for d in dist:
        res = reg.registration_icp(src, tgt, d, T, est, crit)
        T = np.asarray(res.transformation)
    corr = np.asarray(res.correspondence_set, dtype=np.int64).reshape(-1, 2)
    if not forward:
        T = np.linalg.inv(T)
        corr = corr[:, ::-1].copy()
    return IcpResult(
        R=T[:3, :3].copy(),
        t=T[:3, 3].copy(),
        fitness=float(res.fitness),
        inlier_rmse=float(res.inlier_rmse),
        correspondences=corr,
        method=method,
        direction=direction,
    )


def nearest_model_points(observed: Any, R: Any, t: Any, model: Any) -> np.ndarray:
    """Closest model points, in object coordinates, to ``Rᵀ(x_i − t)``.

    ``model`` is a :class:`~geo6d.sim.objects.Mesh` (closest point on its
    triangles, float32 inside Open3D) or an (M, 3) point set (nearest point).
    Returns (N, 3) float64.
    """
    x = _pts(observed, "observed")
    Rm = np.asarray(R, dtype=np.float64)
    q = (x - np.asarray(t, dtype=np.float64).reshape(3)) @ Rm  # Rᵀ(x − t), row-wise
    from geo6d.sim.objects import Mesh

    if isinstance(model, Mesh):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(model.vertices.astype(np.float32)), o3d.core.Tensor(model.faces.astype(np.uint32))
        )
        out = scene.compute_closest_points(o3d.core.Tensor(q.astype(np.float32)))
        # Rebuild the point in float64 from the triangle and barycentric coordinates.
        f = model.faces[out["primitive_ids"].numpy().astype(np.int64)]
        uv = out["primitive_uvs"].numpy().astype(np.float64)
        bary = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        return np.einsum("nk,nki->ni", bary, model.vertices[f])
    from scipy.spatial import cKDTree

    m = _pts(model, "model")
    _, idx = cKDTree(m).query(q)
    return m[idx]


def pose_error(R: Any, t: Any, R_ref: Any, t_ref: Any, symmetries: Any = None) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) of ``(R, t)`` against ``(R_ref, t_ref)``.

    With ``symmetries`` (S, 4, 4) object-frame transforms ``(R_s, t_s)``, the
    reference is replaced by the equivalent pose ``(R_ref R_s, R_ref t_s + t_ref)``
    with the smallest rotation error.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    Rr = np.asarray(R_ref, dtype=np.float64)
    tr = np.asarray(t_ref, dtype=np.float64).reshape(3)
    sym = np.eye(4)[None] if symmetries is None else np.asarray(symmetries, dtype=np.float64).reshape(-1, 4, 4)
    Rs = np.einsum("ij,sjk->sik", Rr, sym[:, :3, :3])
    ts = sym[:, :3, 3] @ Rr.T + tr
    ang = np.atleast_1d(rotation_error_deg(np.broadcast_to(R, Rs.shape), Rs))
    k = int(np.argmin(ang))
    return float(ang[k]), float(np.linalg.norm(t - ts[k]))
