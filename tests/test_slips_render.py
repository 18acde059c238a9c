"""geo6d.sim.render's float64 hits and per-pixel rules (issue 23), against a tilted plane whose
ray intersections are written here in closed form: depth = c / (n·ω̃) for the plane n·x = c and the
pixel ray ω̃ = ((u − cx)/fx, (v − cy)/fy, 1)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("open3d")

from geo6d.sim.objects import Mesh  # noqa: E402
from geo6d.sim.render import crop_intrinsics, render  # noqa: E402

K = np.array([[500.0, 0.0, 63.5], [0.0, 510.0, 64.0], [0.0, 0.0, 1.0]])
EPS64, EPS32 = np.finfo(np.float64).eps, np.finfo(np.float32).eps
# the object's plane z = 0 (a 1.2 m square: it fills the 128² image), colour from the vertices
SQUARE = Mesh(np.array([[-0.6, -0.6, 0.0], [0.6, -0.6, 0.0], [0.6, 0.6, 0.0], [-0.6, 0.6, 0.0]]),
              np.array([[0, 2, 1], [0, 3, 2]]), "square")


def _rays(W=128, H=128, Km=K):
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    return np.stack([(u - Km[0, 2]) / Km[0, 0], (v - Km[1, 2]) / Km[1, 1], np.ones_like(u)], -1)


def _plane(tilt_deg, seed):
    R = (Rotation.from_euler("x", tilt_deg, degrees=True)
         * Rotation.from_euler("z", 17 * seed, degrees=True)).as_matrix()
    t = np.array([0.01 * seed, -0.02, 0.7 + 0.1 * seed])
    n = R[:, 2]  # the object's z axis in the camera frame: the plane n·x = n·t
    return R, t, n, float(n @ t)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("tilt", [20.0, 55.0])
def test_float64_hits_are_the_closed_form_intersection(seed, tilt):
    """Error model (verification.bounds, C_HIT = 32): a float64 hit is good to 32 ε64·‖x‖/|cos θ|,
    θ the incidence; Open3D's float32 hit only to ε32 of that order (it must fail the float64 bound
    somewhere, or the float64 path was not taken)."""
    R, t, n, c = _plane(tilt, seed)
    w = _rays()
    depth = c / (w @ n)
    x = w * depth[..., None]
    cos = np.abs(w @ n) / np.linalg.norm(w, axis=-1)
    bound = 32 * EPS64 * np.linalg.norm(x, axis=-1) / cos
    r64 = render([SQUARE], [(R, t)], K, 128, 128, float64_hits=True)
    r32 = render([SQUARE], [(R, t)], K, 128, 128)
    hit = r64.labels == 0
    assert hit.all() and np.array_equal(r32.labels, r64.labels)
    assert np.all(np.abs(r64.depth - depth) <= bound / np.linalg.norm(w, axis=-1))
    # the object points are the hit through the inverse pose: (x − t) R, on the plane z = 0
    a = r64.object_points
    assert np.all(np.linalg.norm(a @ R.T + t - x, axis=-1) <= bound)
    assert np.abs(a[..., 2]).max() <= 32 * EPS64
    assert np.any(np.abs(r32.depth - depth) > bound / np.linalg.norm(w, axis=-1))
    # the normal: the plane's outward face normal (−z of the object for these faces) in the camera frame
    np.testing.assert_allclose(r64.normals, np.broadcast_to(SQUARE.face_normals[0] @ R.T, (128, 128, 3)),
                               atol=1e-12)


def test_min_incidence_keeps_exactly_the_pixels_at_or_above_it():
    # |n·ω| over the image of a 60° plane spans ≈ 0.41-0.55; 0.48 splits it; the cosine written here
    R, t, n, c = _plane(60.0, 0)
    w = _rays()
    cos = np.abs(w @ n) / np.linalg.norm(w, axis=-1)
    r = render([SQUARE], [(R, t)], K, 128, 128, min_incidence=0.48, float64_hits=True)
    margin = 1e-9  # the renderer's cosine from its own normal: agrees with this one to ~1e-15
    assert ((cos > 0.48 + margin) <= (r.depth > 0)).all() and ((cos < 0.48 - margin) <= (r.depth == 0)).all()
    assert 0.2 < (r.depth > 0).mean() < 0.8
    # labels, normals and object points stay the truth where the depth is dropped
    assert (r.labels == 0).all() and (r.depth_clean > 0).all()


def test_noise_never_puts_a_measurement_behind_the_camera():
    # σ = 1 m of noise on a plane at 0.7 m: about a quarter of the draws would be negative; they are
    # clamped to 1 µm in front of the camera, the rest is depth_clean + noise
    R, t, n, c = _plane(0.0, 0)
    r = render([SQUARE], [(R, t)], K, 64, 64, depth_noise=1.0, rng=4)
    assert r.depth.min() == pytest.approx(1e-6) and (r.depth == 1e-6).mean() > 0.15
    assert (r.depth > 0).all()


def test_a_crop_of_a_tilted_plane_is_the_closed_form_of_its_shifted_principal_point():
    # crop_intrinsics: cx − x0, cy − y0, then ×scale; the crop's depth is the closed form with that K
    R, t, n, c = _plane(40.0, 1)
    Kc = crop_intrinsics(K, 20, 30, scale=2.0)
    np.testing.assert_array_equal(Kc, [[1000.0, 0.0, 87.0], [0.0, 1020.0, 68.0], [0.0, 0.0, 1.0]])
    r = render([SQUARE], [(R, t)], Kc, 48, 40, float64_hits=True)
    w = _rays(48, 40, Kc)
    depth = c / (w @ n)
    np.testing.assert_allclose(r.depth, depth, rtol=1e-12, atol=0)


def test_one_mesh_and_one_bare_pose_pair_is_a_scene_of_one():
    # render(mesh, (R, t), ...) is render([mesh], [(R, t)], ...): the same pixels, bit for bit
    R, t, n, c = _plane(30.0, 2)
    a = render(SQUARE, (R, t), K, 32, 24, float64_hits=True)
    b = render([SQUARE], [(R, t)], K, 32, 24, float64_hits=True)
    assert a.n_objects == b.n_objects == 1
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.object_points, b.object_points)
    # with two meshes a bare pair is not a pose per mesh
    with pytest.raises(TypeError, match=r"expected 'poses\[0\]' as an \(R, t\) pair"):
        render([SQUARE, SQUARE], (R, t), K, 32, 24)
