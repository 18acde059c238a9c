"""Open3D baselines: ICP from a perturbed pose, closest model points, pose errors."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("open3d")

import geo6d  # noqa: E402
from geo6d.sim.objects import procedural_object  # noqa: E402
from geo6d.sim.render import render  # noqa: E402
from verification.icp import (  # noqa: E402
    estimate_normals, icp, nearest_model_points, o3d_point_to_point, pose_error)

K = np.array([[572.4114, 0, 80], [0, 573.57043, 80], [0, 0, 1.0]])


def _crop(name, seed, noise=0.0):
    m = procedural_object(name)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.01, -0.01, 0.65])
    r = render([m], [(R, t)], K, 160, 160, depth_noise=noise, rng=seed)
    pts, _ = geo6d.backproject(r.depth, K, mask=r.mask(0))
    return m, R, t, pts


def _perturbed(R, t, seed, deg=10.0, dist=0.02):
    rng = np.random.default_rng(seed)
    ax = rng.normal(size=3)
    dt = rng.normal(size=3)
    Rp = Rotation.from_rotvec(np.radians(deg) * ax / np.linalg.norm(ax)).as_matrix() @ R
    return Rp, t + dist * dt / np.linalg.norm(dt)


@pytest.mark.parametrize("name,seed", [("lblock", 1), ("rock", 2), ("wedge", 7)])
def test_point_to_plane_icp_converges_from_10deg_2cm(name, seed):
    m, R, t, pts = _crop(name, seed, noise=0.001)
    model, normals = m.sample_points(6000, rng=0, return_normals=True)
    R0, t0 = _perturbed(R, t, seed)
    assert pose_error(R0, t0, R, t)[0] > 9.9
    res = icp(model, pts[::2], R0, t0, method="point_to_plane", model_normals=normals)
    deg, dist = pose_error(res.R, res.t, R, t)
    assert deg < 1.5 and dist < 0.003
    assert res.fitness > 0.95 and res.inlier_rmse < 0.004
    assert res.correspondences.shape[1] == 2 and res.correspondences[:, 1].max() < len(pts[::2])


def test_point_to_point_icp_both_directions():
    m, R, t, pts = _crop("rock", 3)
    model = m.sample_points(8000, rng=1)
    R0, t0 = _perturbed(R, t, 3, deg=5.0, dist=0.01)
    for direction in ("observed_to_model", "model_to_observed"):
        res = icp(model, pts, R0, t0, method="point_to_point", direction=direction)
        deg, dist = pose_error(res.R, res.t, R, t)
        assert deg < 2.0 and dist < 0.003, direction
        assert abs(np.linalg.det(res.R) - 1) < 1e-9


def test_icp_validation():
    pts = np.random.default_rng(0).normal(size=(20, 3))
    with pytest.raises(ValueError, match="method"):
        icp(pts, pts, np.eye(3), np.zeros(3), method="plane")
    with pytest.raises(ValueError, match="direction"):
        icp(pts, pts, np.eye(3), np.zeros(3), direction="both")
    with pytest.raises(ValueError, match="distances"):
        icp(pts, pts, np.eye(3), np.zeros(3), distances=(0.01, -1))
    with pytest.raises(ValueError, match="shape"):
        icp(pts[:, :2], pts, np.eye(3), np.zeros(3))


def test_o3d_point_to_point_recovers_a_known_transform():
    rng = np.random.default_rng(4)
    R = Rotation.random(random_state=4).as_matrix()
    src = rng.normal(size=(30, 3))
    dst = 2.5 * src @ R.T + np.array([1.0, 2.0, 3.0])
    Ro, to, so = o3d_point_to_point(src, dst, with_scale=True)
    np.testing.assert_allclose(Ro, R, atol=1e-10)
    np.testing.assert_allclose(to, [1, 2, 3], atol=1e-10)
    assert abs(so - 2.5) < 1e-10


def test_nearest_model_points_on_the_mesh_and_point_set():
    m = procedural_object("box")
    R = Rotation.random(random_state=5).as_matrix()
    t = np.array([0.0, 0.0, 0.5])
    # Points on the surface map back to themselves.
    surf = m.sample_points(200, rng=0)
    got = nearest_model_points(surf @ R.T + t, R, t, m)
    np.testing.assert_allclose(got, surf, atol=1e-6)
    # Points 1 cm outside the +x face project onto it (analytic closest point).
    q = np.array([[0.07, 0.01, -0.005], [0.07, -0.02, 0.01]])
    got = nearest_model_points(q @ R.T + t, R, t, m)
    np.testing.assert_allclose(got, q * [0, 1, 1] + [0.06, 0, 0], atol=1e-6)
    # Point sets: brute-force nearest neighbour.
    cloud = np.random.default_rng(1).normal(0, 0.05, (300, 3))
    obs = np.random.default_rng(2).normal(0, 0.05, (40, 3)) @ R.T + t
    got = nearest_model_points(obs, R, t, cloud)
    local = (obs - t) @ R
    brute = cloud[np.argmin(((local[:, None] - cloud[None]) ** 2).sum(-1), axis=1)]
    np.testing.assert_array_equal(got, brute)


def test_pose_error_and_symmetries():
    R = Rotation.random(random_state=6).as_matrix()
    t = np.array([0.1, 0.0, 0.7])
    dR = Rotation.from_rotvec([0, 0, np.radians(3.0)]).as_matrix()
    deg, dist = pose_error(R @ dR, t + [0, 0.004, 0], R, t)
    assert abs(deg - 3.0) < 1e-9 and abs(dist - 0.004) < 1e-12
    box = procedural_object("box")
    flip = box.symmetries[3]  # 180° about z
    Rs, ts = R @ flip[:3, :3], R @ flip[:3, 3] + t
    assert pose_error(Rs, ts, R, t)[0] > 179.0
    assert pose_error(Rs, ts, R, t, box.symmetries) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_estimate_normals_on_a_plane_face_the_camera():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-0.1, 0.1, (500, 2)), np.full(500, 0.8)]
    n = estimate_normals(pts)
    np.testing.assert_allclose(n, np.tile([0, 0, -1.0], (500, 1)), atol=1e-9)
