"""geo6d show / geo6d.app.show: projection, silhouettes on the real LM-O frame, the PNG, the CLI."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from conftest import LINEMOD_K  # noqa: E402
from geo6d.cli import main as geo6d_main  # noqa: E402
from geo6d.readers import BopDataset, read_mask, read_rgb  # noqa: E402
from geo6d.readers.bop import Result, write_results  # noqa: E402
from geo6d.app.show import (EST_COLOR, GT_COLOR, PoseDrawing, draw_poses,  # noqa: E402
                             project_points, silhouette)


@pytest.fixture(scope="module")
def lmo(data_dir):
    root = data_dir / "lmo"
    if not (root / "test" / "000002" / "mask_derived").is_dir():
        pytest.skip("LM-O scene 2 with derived masks not in the shared data")
    return root


def _paste(mask, origin, shape):
    out = np.zeros(shape, bool)
    ys, xs = np.nonzero(mask)
    ys, xs = ys + origin[1], xs + origin[0]
    ok = (ys >= 0) & (ys < shape[0]) & (xs >= 0) & (xs < shape[1])
    out[ys[ok], xs[ok]] = True
    return out


def _outline(mask):
    from scipy import ndimage

    return mask & ~ndimage.binary_erosion(mask)


def _hex(c):
    return np.array([int(c[i:i + 2], 16) for i in (1, 3, 5)])


def test_project_points_hand_worked():
    a = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z: x → y
    uv, z = project_points(a, R, [0.1, 0.2, 1.0], LINEMOD_K)
    fx, fy, cx, cy = LINEMOD_K[0, 0], LINEMOD_K[1, 1], LINEMOD_K[0, 2], LINEMOD_K[1, 2]
    np.testing.assert_allclose(uv, [[fx * 0.1 + cx, fy * 0.2 + cy], [fx * 0.1 + cx, fy * 0.21 + cy]], rtol=1e-14)
    np.testing.assert_allclose(z, [1.0, 1.0])
    with pytest.raises(ValueError, match=r"expected 'R' of shape \(3, 3\), got \(2, 2\)"):
        project_points(a, np.eye(2), [0, 0, 1], LINEMOD_K)
    with pytest.raises(ValueError, match=r"expected finite values in 't'"):
        project_points(a, R, [0, np.nan, 1], LINEMOD_K)


def test_silhouette_of_a_sphere_is_its_disc():
    # a dense sphere of radius 5 cm at 1 m: the projected disc has radius fx · r / sqrt(d² − r²)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(20000, 3))
    p = 0.05 * p / np.linalg.norm(p, axis=1, keepdims=True)
    mask, origin = silhouette(p, np.eye(3), [0.0, 0.0, 1.0], LINEMOD_K, (480, 640))
    full = _paste(mask, origin, (480, 640))
    rad = LINEMOD_K[0, 0] * 0.05 / np.sqrt(1 - 0.05 ** 2)
    assert np.sqrt(full.sum() / np.pi) == pytest.approx(rad, abs=1.0)
    vs, us = np.nonzero(full)
    assert us.mean() == pytest.approx(LINEMOD_K[0, 2], abs=0.5) and vs.mean() == pytest.approx(LINEMOD_K[1, 2], abs=0.5)
    # behind the camera or far outside the picture: nothing, no huge array
    assert silhouette(p, np.eye(3), [0.0, 0.0, -1.0], LINEMOD_K, (480, 640))[0].size == 0
    assert silhouette(p, np.eye(3), [100.0, 0.0, 1.0], LINEMOD_K, (480, 640))[0].size == 0


@pytest.mark.parametrize("models_dir", ["models", "models_eval"])
def test_gt_outline_lies_on_the_object_mask(lmo, models_dir):
    """The GT silhouettes of image 3 against the curator's z-buffer masks (mask_derived: the full
    rendered silhouette; mask_visib_derived: its visible part) — the check that the projection is right."""
    from scipy import ndimage

    ds = BopDataset(lmo, models_dir=models_dir)
    K, _ = ds.camera(2, 3)
    scene = lmo / "test" / "000002"
    for g in ds.gt(2, 3):
        pts = ds.model(g.obj_id).points
        ours = _paste(*silhouette(pts, g.R, g.t, K, (480, 640)), (480, 640))
        full = read_mask(scene / "mask_derived" / f"000003_{g.gt_index:06d}.png")
        visib = read_mask(scene / "mask_visib_derived" / f"000003_{g.gt_index:06d}.png")
        assert (ours & full).sum() / (ours | full).sum() > 0.9, g.obj_id
        assert (ours & visib).sum() >= 0.995 * visib.sum(), g.obj_id
        # every outline pixel is within 2 px of the mask's own outline
        dist = ndimage.distance_transform_edt(~_outline(full))[_outline(ours)]
        assert np.median(dist) <= 1.0 and np.percentile(dist, 98) <= 2.0, (g.obj_id, np.percentile(dist, 98))
        # negative control: 1 cm to the side and the outline is off the mask
        off = _paste(*silhouette(pts, g.R, g.t + [0.01, 0, 0], K, (480, 640)), (480, 640))
        assert np.median(ndimage.distance_transform_edt(~_outline(full))[_outline(off)]) > 2.0


def test_object_names(lmo, tmp_path):
    ds = BopDataset(lmo)
    assert ds.display_names == {1: "1 ape", 5: "5 can", 6: "6 cat", 8: "8 driller", 9: "9 duck", 10: "10 eggbox",
                                11: "11 glue", 12: "12 holepuncher"}
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "models_info.json").write_text(json.dumps(
        {"3": {"diameter": 100.0, "name": "mug"}, "4": {"diameter": 100.0}}))
    assert BopDataset(tmp_path).display_names == {3: "3 mug", 4: "obj 4"}


def test_draw_poses_validation(tmp_path):
    img = np.zeros((20, 30, 3), np.uint8)
    item = PoseDrawing("gt", "x", np.zeros((4, 3)), np.eye(3), [0, 0, 1])
    with pytest.raises(ValueError, match=r"expected an \(H, W, 3\) image for 'rgb', got shape \(20, 30, 2\)"):
        draw_poses(np.zeros((20, 30, 2)), LINEMOD_K, [item], tmp_path / "a.png")
    with pytest.raises(TypeError, match="expected 'items' of PoseDrawing, got tuple at index 0"):
        draw_poses(img, LINEMOD_K, [("gt", "x")], tmp_path / "a.png")
    with pytest.raises(ValueError, match=r"expected 'kind' one of \('gt', 'est'\) in items\[0\], got 'pred'"):
        draw_poses(img, LINEMOD_K, [PoseDrawing("pred", "x", np.zeros((4, 3)), np.eye(3), [0, 0, 1])],
                   tmp_path / "a.png")
    assert not (tmp_path / "a.png").exists()
    out = draw_poses(img, LINEMOD_K, [], tmp_path / "sub" / "b.png")
    assert read_rgb(out).shape == (20, 30, 3)


def _perturbed(ds, scene, im, obj_id, dt):
    g = next(g for g in ds.gt(scene, im) if g.obj_id == obj_id)
    return Result(scene, im, obj_id, 0.9, g.R, g.t + np.asarray(dt), -1), g


def test_cli_show_draws_gt_and_estimate(lmo, tmp_path, capsys):
    """Image 8 has no depth: show needs none. The PNG is the RGB image, changed along the GT outline
    (green) and the estimate's (magenta), unchanged far from every outline."""
    from scipy import ndimage

    ds = BopDataset(lmo, models_dir="models_eval")
    est, g = _perturbed(ds, 2, 8, 8, [0.03, 0.0, 0.0])  # the driller, 3 cm to the right
    other = Result(2, 8, 8, 0.1, g.R, g.t + [-0.05, 0, 0], -1)  # lower score: not drawn (one GT driller)
    foreign = Result(2, 3, 8, 0.9, g.R, g.t, -1)  # another image: ignored
    csv = write_results(tmp_path / "est.csv", [other, est, foreign])
    out = tmp_path / "pic.png"
    rc = geo6d_main(["show", "--bop-root", str(lmo), "--scene", "2", "--image", "8", "--results", csv,
                     "--models-dir", "models_eval", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "2 estimate(s) for this frame, drawing 1" in text
    pic = read_rgb(out).astype(int)
    rgb = read_rgb(lmo / "test" / "000002" / "rgb" / "000008.png").astype(int)
    assert pic.shape == rgb.shape == (480, 640, 3)
    K, _ = ds.camera(2, 8)
    pts = ds.model(8).points

    def outline(t):
        return _outline(_paste(*silhouette(pts, g.R, t, K, (480, 640)), (480, 640)))

    def near(color, where):  # pixels within 1 px of the outline that carry the colour
        ring = ndimage.binary_dilation(where, iterations=1)
        d = np.abs(pic - _hex(color)).sum(axis=2)
        return (d[ring] < 120).mean(), (np.abs(pic - rgb).sum(axis=2)[where] > 30).mean()

    green_frac, changed = near(GT_COLOR, outline(g.t))
    assert green_frac > 0.2 and changed > 0.7, (green_frac, changed)
    magenta_frac, changed = near(EST_COLOR, outline(est.t))
    assert magenta_frac > 0.1 and changed > 0.5, (magenta_frac, changed)
    assert (np.abs(pic - _hex(EST_COLOR)).sum(axis=2)[outline(other.t)] < 60).mean() < 0.02  # not drawn
    # the image itself is the frame, aligned: most pixels unchanged
    assert np.median(np.abs(pic - rgb).sum(axis=2)) == 0


def test_cli_show_without_results_and_default_out(lmo, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert geo6d_main(["show", "--bop-root", str(lmo), "--scene", "2", "--image", "3"]) == 0
    assert "8 GT outline(s), 0 estimate(s)" in capsys.readouterr().out
    assert read_rgb(tmp_path / "show_000002_000003.png").shape == (480, 640, 3)


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.parametrize("extra, match", [
    (["--scene", "99", "--image", "3"], r"000099: expected a scene folder, got no such folder"),
    (["--scene", "2", "--image", "4"], r"scene_gt\.json: expected an annotated image id, got 4"),
    (["--scene", "2", "--image", "3", "--bop-split", "train"], r"train/000002: expected a scene folder"),
])
def test_cli_show_bad_frame(lmo, tmp_path, capsys, extra, match):
    rc = geo6d_main(["show", "--bop-root", str(lmo), *extra, "--out", str(tmp_path / "x.png")])
    assert rc == 2
    import re

    assert re.search(match, _one_error_line(capsys))
    assert not (tmp_path / "x.png").exists()


def test_cli_show_bad_results_and_missing_rgb(lmo, tmp_path, capsys):
    base = ["show", "--bop-root", str(lmo), "--scene", "2", "--image", "8", "--out", str(tmp_path / "x.png")]
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,8,1,0.5,1 0 0,0 0 500,-1\n")
    assert geo6d_main([*base, "--results", str(bad)]) == 2
    assert "bad.csv: line 2: expected 9 space-separated numbers for R, got 3" in _one_error_line(capsys)
    assert geo6d_main([*base, "--results", str(tmp_path / "none.csv")]) == 2
    assert "none.csv: expected a BOP19 results CSV, got no such file" in _one_error_line(capsys)
    unknown = write_results(tmp_path / "u.csv", [Result(2, 8, 77, 0.5, np.eye(3), [0, 0, 0.5])])
    assert geo6d_main([*base, "--results", unknown]) == 2
    assert "expected an entry for obj_id 77" in _one_error_line(capsys)
    # a scene without its rgb folder (JSON files linked from the shared data)
    root = tmp_path / "bop"
    (root / "test" / "000002").mkdir(parents=True)
    os.symlink(lmo / "models", root / "models")
    for f in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        os.symlink(lmo / "test" / "000002" / f, root / "test" / "000002" / f)
    assert geo6d_main(["show", "--bop-root", str(root), "--scene", "2", "--image", "8"]) == 2
    assert "rgb: expected an RGB image 000008.png/.jpg, got no such file" in _one_error_line(capsys)
    assert not (tmp_path / "x.png").exists()


def test_labels_never_cover_each_other():
    from geo6d.app.show import _overlaps, _place_label

    # twelve labels that all want the same spot (two objects whose outlines start at one pixel),
    # some near the image's edges
    placed = []
    for k in range(12):
        u, top = (300.0, 100.0) if k < 8 else (630.0, 2.0)
        placed.append(_place_label(u, top, 90.0, 14.0, -1 if k % 2 else 1, placed, 640, 480))
    for i, a in enumerate(placed):
        assert 2 <= a[0] and a[2] <= 638 and 2 <= a[1] and a[3] <= 478, a
        assert not any(_overlaps(a, b) for b in placed[:i]), (i, a)
    # the first one takes the spot it asked for
    assert placed[0] == (300.0, 100.0, 390.0, 114.0)
