"""Procedural objects, mesh loading and the ray-cast renderer, against analytic geometry."""
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("open3d")

import geo6d  # noqa: E402
from geo6d.sim.objects import PROCEDURAL_OBJECTS, Mesh, load_mesh, procedural_object  # noqa: E402
from geo6d.sim.render import crop_intrinsics, render  # noqa: E402

K = np.array([[500.0, 0, 63.5], [0, 510.0, 64.0], [0, 0, 1]])
DATA = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")


def _signed_volume(m):
    a, b, c = (m.vertices[m.faces[:, k]] for k in range(3))
    return np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0


def test_procedural_catalogue():
    objs = [procedural_object(n) for n in PROCEDURAL_OBJECTS]
    assert sum(not o.symmetric for o in objs) >= 3 and sum(o.symmetric for o in objs) >= 1
    for o in objs:
        assert 0.05 <= o.diameter <= 0.25, o.name
        assert _signed_volume(o) > 0, o.name  # closed with outward faces (divergence theorem)
        np.testing.assert_allclose(o.symmetries[0], np.eye(4))
        # each symmetry maps the vertex set onto itself (brute force)
        for S in o.symmetries:
            moved = o.vertices @ S[:3, :3].T + S[:3, 3]
            d = np.sqrt(((moved[:, None] - o.vertices[None]) ** 2).sum(-1)).min(axis=1)
            assert d.max() < 1e-12
    box = procedural_object("box")
    assert _signed_volume(box) == pytest.approx(0.12 * 0.08 * 0.05, rel=1e-12)
    assert box.surface_area == pytest.approx(2 * (0.12 * 0.08 + 0.12 * 0.05 + 0.08 * 0.05), rel=1e-12)
    assert procedural_object("cylinder").symmetries.shape == (64, 4, 4)
    with pytest.raises(ValueError, match="one of"):
        procedural_object("teapot")


def test_asymmetric_objects_have_no_rotation_symmetry():
    """No rotation among many candidates (incl. all 180° turns) maps the vertices onto themselves."""
    from scipy.spatial import cKDTree

    cands = np.concatenate([Rotation.random(3000, random_state=0).as_matrix(),
                            [np.diag(d) for d in ([1, -1, -1], [-1, 1, -1], [-1, -1, 1])]])
    for name in ("lblock", "wedge", "rock"):
        o = procedural_object(name)
        tree = cKDTree(o.vertices)
        worst = min(tree.query(o.vertices @ R.T)[0].max() for R in cands)
        assert worst > 2e-3, name


def test_sample_points_uniform_on_the_surface():
    box = procedural_object("box")
    pts, nrm = box.sample_points(20000, rng=0, return_normals=True)
    half = np.array([0.06, 0.04, 0.025])
    on_face = np.isclose(np.abs(pts), half, atol=1e-12)
    assert np.all(on_face.any(axis=1)) and np.all(np.abs(pts) <= half + 1e-12)
    frac_z = on_face[:, 2].mean()  # ±z faces: 2·12·8 of the area
    assert frac_z == pytest.approx(2 * 0.12 * 0.08 / box.surface_area, abs=0.02)
    np.testing.assert_allclose(np.abs(nrm[on_face[:, 2]]), [[0, 0, 1]] * int(on_face[:, 2].sum()), atol=1e-12)


def test_plane_depth_normals_and_object_points():
    # A 1 m square facing the camera at z = 0.8 (object frame z = 0, normal −z in camera frame).
    sq = Mesh(np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]]),
              np.array([[0, 2, 1], [0, 3, 2]]), "square")
    r = render([sq], [(np.eye(3), [0, 0, 0.8])], K, 128, 128)
    assert np.all(r.labels == 0)
    np.testing.assert_allclose(r.depth, 0.8, rtol=1e-6)
    np.testing.assert_allclose(r.normals.reshape(-1, 3), [[0, 0, -1]] * 128 * 128, atol=1e-12)
    pts, pix = geo6d.backproject(r.depth, K)
    np.testing.assert_allclose(r.object_points[pix[:, 1], pix[:, 0]], pts - [0, 0, 0.8], atol=1e-6)
    # shading: head-light cosine of a fronto-parallel plane is ω_z
    u, v = 0, 0
    w = np.array([(u - 63.5) / 500, (v - 64) / 510, 1.0])
    np.testing.assert_allclose(r.rgb[v, u], 0.7 * (0.3 + 0.7 * w[2] / np.linalg.norm(w)), rtol=1e-9)


@pytest.mark.parametrize("float64_hits", [False, True])
@pytest.mark.parametrize("name", PROCEDURAL_OBJECTS)
def test_hit_points_consistent_with_pose_and_camera(name, float64_hits):
    # Error model (verification.bounds): a ray-triangle hit is good to a few ε of |x| divided by the
    # incidence |cos θ| (float32 inside Open3D, float64 when re-intersected); 32 ε covers the dozen
    # rounding steps of the intersection and the barycentric interpolation.
    eps = np.finfo(np.float64 if float64_hits else np.float32).eps
    m = procedural_object(name)
    for seed in range(3):
        R = Rotation.random(random_state=len(name) + 10 * seed).as_matrix()
        t = np.array([0.01, -0.02, 0.6 + 0.2 * seed])
        r = render([m], [(R, t)], K, 128, 128, float64_hits=float64_hits)
        pts, pix = geo6d.backproject(r.depth, K, mask=r.mask(0))
        assert len(pts) > 300
        a = r.object_points[pix[:, 1], pix[:, 0]]
        n = r.normals[pix[:, 1], pix[:, 0]]
        cos = np.abs(np.einsum("ij,ij->i", n, pts / np.linalg.norm(pts, axis=1, keepdims=True)))
        bound = 32 * eps * np.linalg.norm(pts, axis=1) / cos
        err = np.linalg.norm(a @ R.T + t - pts, axis=1)
        assert np.all(err <= bound), float(np.max(err / bound))
        f = K[0, 0]
        px_bound = f * bound / pts[:, 2] * (1 + np.linalg.norm(pts[:, :2], axis=1) / pts[:, 2]) + 1e-9
        assert np.all(np.abs(geo6d.project(a @ R.T + t, K) - pix).max(axis=1) <= px_bound)
        # the normal faces the camera on visible surfaces
        assert np.all(np.einsum("ij,ij->i", n, pts) < 0)


def test_float64_hits_change_only_the_rounding():
    m = procedural_object("rock")
    R = Rotation.random(random_state=2).as_matrix()
    t = np.array([0.0, 0.01, 0.7])
    r32 = render([m], [(R, t)], K, 128, 128)
    r64 = render([m], [(R, t)], K, 128, 128, float64_hits=True)
    np.testing.assert_array_equal(r32.labels, r64.labels)
    hit = r32.labels >= 0
    np.testing.assert_allclose(r64.depth[hit], r32.depth[hit], rtol=64 * np.finfo(np.float32).eps / 0.05)
    assert np.abs(r64.depth[hit] - r32.depth[hit]).max() > 0  # and they do differ: not the same numbers


def test_box_front_face_depth_is_analytic():
    box = procedural_object("box")
    r = render([box], [(np.eye(3), [0, 0, 0.7])], K, 128, 128)
    # the −z face (z = −0.025) faces the camera
    assert np.allclose(r.depth[r.labels == 0], 0.7 - 0.025, atol=1e-6)
    # its silhouette: |x| ≤ 6 cm, |y| ≤ 4 cm at depth 0.675 → pixel extents
    u = np.nonzero(r.labels[64] == 0)[0]
    assert u.min() == int(np.ceil(63.5 - 500 * 0.06 / 0.675)) and u.max() == int(np.floor(63.5 + 500 * 0.06 / 0.675))


def test_mutual_occlusion_and_amodal():
    a, b = procedural_object("box"), procedural_object("rock")
    poses = [(np.eye(3), [0.0, 0, 0.8]), (np.eye(3), [0.03, 0, 0.6])]
    r = render([a, b], poses, K, 128, 128, amodal=True)
    both = r.amodal[0] & r.amodal[1]
    assert both.sum() > 100
    assert np.all(r.labels[both] == 1)  # the nearer object wins where both project
    solo = render([a], poses[:1], K, 128, 128)
    assert np.all(r.depth[r.labels == 0] == solo.depth[r.labels == 0])
    assert 0 < r.visib_fract[0] < 1 and r.visib_fract[1] == 1
    assert r.masks.shape == (2, 128, 128)


def test_noise_missing_pixels_and_reproducibility():
    m = procedural_object("box")
    pose = [(np.eye(3), [0, 0, 0.5])]
    r1 = render([m], pose, K, 128, 128, depth_noise=0.002, missing_fraction=0.2, rng=3)
    r2 = render([m], pose, K, 128, 128, depth_noise=0.002, missing_fraction=0.2, rng=3)
    np.testing.assert_array_equal(r1.depth, r2.depth)
    hit = r1.labels == 0
    kept = hit & (r1.depth > 0)
    assert 1 - kept.sum() / hit.sum() == pytest.approx(0.2, abs=0.03)
    assert np.std(r1.depth[kept] - r1.depth_clean[kept]) == pytest.approx(0.002, rel=0.05)
    assert np.all(r1.depth[~hit] == 0)
    graze = render([procedural_object("cylinder")], [(Rotation.from_euler("x", 90, degrees=True).as_matrix(),
                                                      [0, 0, 0.6])], K, 128, 128, min_incidence=0.5)
    assert np.all(graze.depth[(graze.labels == 0) & (graze.depth == 0)] == 0)
    assert ((graze.labels == 0) & (graze.depth == 0)).sum() > 0


def test_crop_intrinsics_renders_the_same_pixels():
    m = procedural_object("wedge")
    pose = [(Rotation.random(random_state=1).as_matrix(), [0.0, 0.0, 0.6])]
    full = render([m], pose, K, 128, 128)
    crop = render([m], pose, crop_intrinsics(K, 32, 40), 64, 48)
    np.testing.assert_allclose(crop.depth, full.depth[40:88, 32:96], atol=1e-6)


@pytest.mark.parametrize("ext", ["ply", "obj"])
def test_load_mesh_units_round_trip(tmp_path, ext):
    src = procedural_object("lblock")
    path = tmp_path / f"l.{ext}"
    mm = src.to_open3d()
    mm.vertices = __import__("open3d").utility.Vector3dVector(src.vertices * 1000.0)
    assert __import__("open3d").io.write_triangle_mesh(str(path), mm, write_ascii=True)
    sym = np.eye(4)
    sym[:3, :3] = np.diag([1.0, -1.0, -1.0])
    sym[:3, 3] = [10.0, 0, 0]  # mm
    got = load_mesh(path, unit="mm", symmetries=[sym.ravel().tolist()])
    np.testing.assert_allclose(np.sort(got.vertices, axis=0), np.sort(src.vertices, axis=0), atol=1e-6)
    assert got.name == "l" and got.symmetries.shape == (2, 4, 4)
    assert got.symmetries[1, 0, 3] == pytest.approx(0.01)
    in_m = load_mesh(path, unit="m")
    np.testing.assert_allclose(in_m.diameter, 1000 * got.diameter, rtol=1e-9)
    with pytest.raises(ValueError, match="unit"):
        load_mesh(path, unit="cm")
    with pytest.raises(FileNotFoundError, match="existing"):
        load_mesh(tmp_path / "missing.ply")


def test_load_real_lmo_model_diameter():
    path = os.path.join(DATA, "lmo", "models", "obj_000001.ply")
    if not os.path.exists(path):
        pytest.skip("shared LM-O data not present")
    m = load_mesh(path, "mm")
    assert m.vertex_colors is not None
    assert m.diameter == pytest.approx(0.102099, abs=2e-6)  # models_info.json: 102.099 mm


def test_render_validation():
    m = procedural_object("box")
    with pytest.raises(ValueError, match="one pose per mesh"):
        render([m], [], K, 10, 10)
    with pytest.raises(ValueError, match="proper rotation"):
        render([m], [(np.diag([1.0, 1, -1]), [0, 0, 1])], K, 10, 10)
    with pytest.raises(ValueError, match="pinhole"):
        render([m], [(np.eye(3), [0, 0, 1])], np.eye(3) * -1, 10, 10)
    with pytest.raises(ValueError, match="missing_fraction"):
        render([m], [(np.eye(3), [0, 0, 1])], K, 10, 10, missing_fraction=1.0)
    with pytest.raises(ValueError, match="depth_noise"):
        render([m], [(np.eye(3), [0, 0, 1])], K, 10, 10, depth_noise=-1)
    with pytest.raises(TypeError, match="Mesh"):
        render(["box"], [(np.eye(3), [0, 0, 1])], K, 10, 10)
    with pytest.raises(ValueError, match="faces"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 5]]))
