"""The synthetic crops every synthetic check group runs on (:func:`synthetic_cases`).

A :class:`Case` is one rendered 160×160 crop (LineMOD focal length) of a
procedural object with an occluder in front of it: the observed points
(back-projected depth of the visible mask), their pixels, the renderer's hit
points in the object frame and the GT pose.  :data:`FAULTS` are the deliberate
corruptions of the report's failure path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Case", "synthetic_cases", "crop_K", "CROP", "FAULTS", "SYNTHETIC_NOISE"]

#: Depth noise (metres, Gaussian std) of the noisy synthetic crops.
SYNTHETIC_NOISE = 0.001
#: Deliberate corruptions for the report's failure path (``run_all(fault=...)``):
#: "pose_offset" shifts the recorded GT translation of every synthetic crop by 1 cm
#: after rendering (a wrong annotation); "mirror_x" mirrors the observed
#: points in x (a wrong camera model).
FAULTS = ("pose_offset", "mirror_x")
#: Side of the square crops (pixels).
CROP = 160


@dataclass
class Case:
    """One rendered crop of a target object (index 0 of the scene) with an occluder."""

    mesh: Any
    R: np.ndarray
    t: np.ndarray
    K: np.ndarray
    result: Any
    points: np.ndarray  # (N, 3) observed, camera frame (back-projected depth of the visible mask)
    clean_points: np.ndarray  # (N, 3) the same pixels' noise-free depth, back-projected (= points without noise)
    pixels: np.ndarray  # (N, 2) (u, v)
    object_points: np.ndarray  # (N, 3) renderer hit points, object frame (float64 intersections)
    cos: np.ndarray  # (N,) |cos θ| of each pixel's viewing ray against the surface normal
    depth_noise: float
    scene: tuple  # (meshes, poses)


def crop_K() -> np.ndarray:
    """(3, 3) intrinsics of the crops: LineMOD's focal lengths, principal point at the crop's centre."""
    from geo6d.camera import LINEMOD_K

    fx, fy = float(LINEMOD_K[0, 0]), float(LINEMOD_K[1, 1])
    return np.array([[fx, 0.0, CROP / 2], [0.0, fy, CROP / 2], [0.0, 0.0, 1.0]])


def synthetic_cases(
    seed: int = 0,
    poses_per_object: int = 2,
    depth_noise: float = 0.0,
    missing_fraction: float = 0.0,
    objects: tuple[str, ...] | None = None,
    fault: str | None = None,
) -> list[Case]:
    """Rendered 160×160 crops (LineMOD focal length) of each procedural object, partly occluded.

    Every hit is intersected in float64 (``render(float64_hits=True)``), so points and object
    points agree to float64 rounding on any machine (verification.bounds).

    Poses: uniform random rotation, ``t = (N(0, 2 cm), N(0, 2 cm), U(0.55, 0.8) m)``;
    the occluder (the next procedural object) sits 15 cm nearer, 6 cm to a
    random side.  The same ``seed`` gives the same poses for any noise level.
    """
    from scipy.spatial.transform import Rotation

    import geo6d
    from geo6d.sim.objects import PROCEDURAL_OBJECTS, procedural_object
    from geo6d.sim.render import render

    if fault is not None and fault not in FAULTS:
        raise ValueError(f"expected 'fault' in {FAULTS} or None, got {fault!r}")
    names = PROCEDURAL_OBJECTS if objects is None else tuple(objects)
    meshes = {n: procedural_object(n) for n in PROCEDURAL_OBJECTS}
    K = crop_K()
    rng = np.random.default_rng(seed)
    cases = []
    for name in names:
        occ_name = PROCEDURAL_OBJECTS[(PROCEDURAL_OBJECTS.index(name) + 1) % len(PROCEDURAL_OBJECTS)]
        for _ in range(poses_per_object):
            for _attempt in range(20):
                R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
                t = np.array([rng.normal(0, 0.02), rng.normal(0, 0.02), rng.uniform(0.55, 0.8)])
                Ro = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
                ang = rng.uniform(0, 2 * math.pi)
                to = t + np.array([0.06 * math.cos(ang), 0.06 * math.sin(ang), -0.15])
                noise_seed = int(rng.integers(2**31))
                scene = ([meshes[name], meshes[occ_name]], [(R, t), (Ro, to)])
                res = render(*scene, K, CROP, CROP, depth_noise=depth_noise,
                             missing_fraction=missing_fraction, rng=noise_seed, float64_hits=True)
                mask = res.mask(0) & res.valid
                if mask.sum() >= 300:
                    break
            pts, pix = geo6d.backproject(res.depth, K, mask=mask)
            clean_pts = geo6d.backproject(res.depth_clean, K, mask=mask)[0]
            obj = res.object_points[pix[:, 1], pix[:, 0]]
            n = res.normals[pix[:, 1], pix[:, 0]]
            ray = pts / np.linalg.norm(pts, axis=1, keepdims=True)
            cos = np.abs(np.einsum("ni,ni->n", ray, n))
            t_rec = t.copy()
            if fault == "pose_offset":
                t_rec = t + np.array([0.01, 0.0, 0.0])
            elif fault == "mirror_x":
                pts = pts * np.array([-1.0, 1.0, 1.0])
                clean_pts = clean_pts * np.array([-1.0, 1.0, 1.0])
            cases.append(Case(meshes[name], R, t_rec, K, res, pts, clean_pts, pix, obj, cos, depth_noise, scene))
    return cases
