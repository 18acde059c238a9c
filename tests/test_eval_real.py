"""geo6d eval CKPT --bop-root / --ycbv-root: a tiny model trained on synthetic crops of the LM-O
models, evaluated on the real frames of /work/shared/data (a plumbing test: the numbers are
poor, the bookkeeping is checked independently — errors recomputed by brute force from the
stored poses and the model files read here, masks / depth counted from the PNGs here)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from geo6d import metrics  # noqa: E402
from geo6d.cli import main as geo6d_main  # noqa: E402
from geo6d.readers import BopDataset  # noqa: E402
from geo6d.readers.bop import read_ply_vertices  # noqa: E402
from geo6d.readers.ycbv import read_xyz  # noqa: E402
from geo6d.app import evaluate_real as er  # noqa: E402
from geo6d.nn.train import TrainConfig, model_from_checkpoint, train  # noqa: E402

torch.set_num_threads(1)
DATA_ROOT = Path("/work/shared/data")
LMO, YCBV = DATA_ROOT / "lmo", DATA_ROOT / "ycbv_original"
LMO_IDS = [1, 5, 6, 8, 9, 10, 11, 12]
pytestmark = pytest.mark.skipif(not (LMO / "test" / "000002" / "depth" / "000003.png").is_file(),
                                reason="real test data /work/shared/data absent")
N_POINTS = 64
BOP_ARGS = ["--bop-root", str(LMO), "--scene", "2", "--mask-dir", "mask_visib_derived", "--models-dir",
            "models_eval", "--threads", "1"]


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    d = tmp_path_factory.mktemp("evalreal")
    cfg = TrainConfig.from_dict(dict(
        model=dict(width=16, hidden=16),
        data=dict(models_dir=str(LMO / "models_eval"), n_train=48, n_test=0, n_gap=0, n_points=N_POINTS,
                  n_model_points=64, seed=1),
        cache_dir=str(d / "cache"), out_dir=str(d / "run"), epochs=2, batch_size=16, progress=False,
        plots=False, threads=1, eval_splits=()))
    train(cfg, verbose=False)
    return d / "run" / "checkpoint.pt"


def _png(path):
    from PIL import Image

    return np.asarray(Image.open(path))


def _brute_add(R, t, Rg, tg, pts):
    return float(np.linalg.norm((pts @ R.T + t) - (pts @ Rg.T + tg), axis=1).mean())


def _brute_adds_gt_to_pred(R, t, Rg, tg, pts):
    from scipy.spatial import cKDTree

    return float(cKDTree(pts @ R.T + t).query(pts @ Rg.T + tg)[0].mean())


def test_build_crop_matches_the_training_crops():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(10, 3))
    c = er.build_crop(pts, 16, np.random.default_rng(1), rgb=np.full((10, 3), 0.5), mask_box=(4, 7, 3, 2))
    assert c["mask"].sum() == 10 and not c["mask"][10:].any()
    # every point once, padding (1, 1, 1) / rgb 0 as geo6d.sim.synthetic pads its crops
    np.testing.assert_array_equal(np.sort(c["index"]), np.arange(10))
    np.testing.assert_allclose(c["points"][:10], pts[c["index"]].astype(np.float32))
    assert np.all(c["points"][10:] == 1.0) and np.all(c["rgb"][10:] == 0) and np.all(c["rgb"][:10] == 0.5)
    np.testing.assert_array_equal(c["roi"], [4, 7, 6, 8])  # max inclusive, like synthetic's uu.max()
    big = rng.normal(size=(500, 3))
    c = er.build_crop(big, 16, np.random.default_rng(2))
    assert c["mask"].all() and len(set(c["index"].tolist())) == 16
    np.testing.assert_allclose(c["points"], big[c["index"]].astype(np.float32))
    with pytest.raises(ValueError, match="n_points"):
        er.build_crop(big, 0, rng)
    with pytest.raises(ValueError, match="points"):
        er.build_crop(np.zeros((0, 3)), 4, rng)


def test_bop_eval_lmo(ckpt, tmp_path, capsys):
    out = tmp_path / "lmo.json"
    rc = geo6d_main(["eval", str(ckpt), *BOP_ARGS, "--image", "3", "8", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    rep = json.loads(out.read_text())
    names = dict(zip(LMO_IDS, ["ape", "can", "cat", "driller", "duck", "eggbox*", "glue*", "holepuncher"]))
    for o, n in names.items():
        assert f"{o} {n}" in text
    assert "Average" in text and "ADD(S)-0.1d" in text
    s = rep["summary"]
    # image 3 has depth (8 instances); image 8 has none: 8 skips, reported, not a crash
    assert s["evaluated"] == 8 and s["skipped"] == 8 and s["skipped_by_reason"] == {"no depth": 8}
    assert {(k["im_id"], k["reason"]) for k in rep["skipped"]} == {(8, "no depth")}
    assert s["objects"] == LMO_IDS and s["symmetric_objects"] == sorted(metrics.LMO_BOP_SYMMETRIC)
    assert s["n_points"] == N_POINTS
    scene = LMO / "test" / "000002"
    depth = _png(scene / "depth" / "000003.png")
    info = json.loads((LMO / "models_eval" / "models_info.json").read_text())
    hits = {}
    for r in rep["instances"]:
        o = r["obj_id"]
        # inputs built like the training crops: the mask pixels with depth, n_points of them
        mask = _png(scene / "mask_visib_derived" / f"000003_{r['gt_index']:06d}.png") > 0
        assert r["n_valid"] == int((mask & (depth > 0)).sum())
        assert r["n_used"] == min(N_POINTS, r["n_valid"])
        vs, us = np.nonzero(mask)
        assert r["roi"] == [us.min(), vs.min(), us.max(), vs.max()]
        # errors recomputed from the stored poses: geo6d.metrics and brute force on the PLY read here
        pts = read_ply_vertices(LMO / "models_eval" / f"obj_{o:06d}.ply")[0] * 1e-3
        R, t, Rg, tg = (np.array(r[k]) for k in ("R_pred", "t_pred", "R_gt", "t_gt"))
        sym = o in metrics.LMO_BOP_SYMMETRIC
        assert r["symmetric"] == sym
        assert r["add_s"] == pytest.approx(float(metrics.add_s(R, t, Rg, tg, pts, sym)), rel=1e-12)
        brute = _brute_adds_gt_to_pred(R, t, Rg, tg, pts) if sym else _brute_add(R, t, Rg, tg, pts)
        assert r["add_s"] == pytest.approx(brute, rel=1e-9)
        assert r["add"] == pytest.approx(_brute_add(R, t, Rg, tg, pts), rel=1e-9)
        assert r["adds"] <= r["add"] + 1e-12
        d = info[str(o)]["diameter"] * 1e-3
        assert r["diameter"] == pytest.approx(d)
        hits[o] = r["add_s"] < 0.1 * d
        assert r["correct_0.1d"] == hits[o]
        np.testing.assert_allclose(np.array(r["R_pred"]) @ np.array(r["R_pred"]).T, np.eye(3), atol=1e-12)
    # the table's numbers: per-object accuracy and the Average row (mean over objects)
    for o in LMO_IDS:
        assert s["accuracy_0.1d"][str(o)] == float(hits[o])
        row = next(line for line in text.splitlines() if line.startswith(f"{o} "))
        assert row.split()[-2:] == ["1", f"{100 * hits[o]:.2f}"]
    avg = next(line for line in text.splitlines() if line.startswith("Average")).split()
    assert avg[1:] == ["8", f"{100 * np.mean(list(hits.values())):.2f}"]

    # the stored pose is what the model gives on the documented crop (seed, scene, image, gt index)
    model, cfg = model_from_checkpoint(ckpt)
    ds = BopDataset(LMO, mask_dir="mask_visib_derived", models_dir="models_eval", min_points=48)
    inst = next(i for i in ds.instances(2, 3) if i.obj_id == 8)
    crop = er.build_crop(inst.sample.points, N_POINTS, np.random.default_rng([0, 2, 3, inst.gt_index]),
                         mask_box=inst.roi)
    T = lambda x: torch.as_tensor(np.asarray(x)[None], dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        o = model(T(crop["points"]), torch.as_tensor(crop["mask"][None]), T(crop["rgb"]), T(crop["roi"]),
                  T(inst.K))
    r8 = next(r for r in rep["instances"] if r["obj_id"] == 8)
    np.testing.assert_allclose(o.t[0].double().numpy(), r8["t_pred"], atol=1e-6)


def test_bop_object_subset_and_failures(ckpt):
    """A checkpoint trained on obj 1 and 5 only: the others are skipped and reported; with
    skipped_as_failures the no-depth frame's instances count as +inf failures."""
    model, cfg = model_from_checkpoint(ckpt)
    cfg.data = {**cfg.data, "obj_ids": [1, 5]}
    ds = BopDataset(LMO, mask_dir="mask_visib_derived", models_dir="models_eval", min_points=48,
                    with_rgb=False)
    rep = er.evaluate_frames(model, cfg, ds, ds.select_frames(scenes=[2], images=[3, 8]), skipped_as_failures=True)
    s = rep["summary"]
    assert sorted(r["obj_id"] for r in rep["instances"]) == [1, 5]
    # the 6 other objects of each image are reported, whether the image has depth or not
    assert s["skipped_by_reason"] == {er.SKIP_NOT_IN_CHECKPOINT: 12, "no depth": 2}
    assert {k["obj_id"] for k in rep["skipped"] if k["reason"] == er.SKIP_NOT_IN_CHECKPOINT} == set(LMO_IDS) - {1, 5}
    assert s["objects"] == [1, 5] and s["failures_counted"] == 2
    for o in (1, 5):  # one real estimate and one failure each
        hit = next(r for r in rep["instances"] if r["obj_id"] == o)["correct_0.1d"]
        assert s["accuracy_0.1d"][str(o)] == 0.5 * hit
    assert "2" in rep["table"].splitlines()[2].split()  # N = 2 per object


def test_ycbv_eval(ckpt, tmp_path, capsys):
    frames = ["--ycbv-root", str(YCBV), "--ycbv-frames", "data/0000/000001", "data_syn/000000", "--threads", "1"]
    out = tmp_path / "ycbv.json"
    # the LM-O checkpoint knows none of these objects (ids 8 and 6 exist but are other objects)
    assert geo6d_main(["eval", str(ckpt), *frames, "--out", str(out)]) == 1
    text = capsys.readouterr().out
    rep = json.loads(out.read_text())
    assert rep["summary"]["evaluated"] == 0 and "diameter" in text
    assert {k["reason"] for k in rep["skipped"]} == {er.SKIP_NOT_IN_CHECKPOINT}
    # every object: the YCB-V AUC table; class 4 in the synthetic frame has too few points
    assert geo6d_main(["eval", str(ckpt), *frames, "--all-objects", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rep = json.loads(out.read_text())
    assert "ADD-S AUC" in text and "ALL" in text and "061_foam_brick*" in text
    assert rep["summary"]["evaluated"] == 8 and rep["summary"]["skipped_by_reason"] == {"too few points": 1}
    classes = (YCBV / "image_sets" / "classes.txt").read_text().split()
    all_s, all_e = [], []
    for r in rep["instances"]:
        pts = read_xyz(YCBV / "models" / classes[r["obj_id"] - 1] / "points.xyz")
        R, t, Rg, tg = (np.array(r[k]) for k in ("R_pred", "t_pred", "R_gt", "t_gt"))
        sym = r["obj_id"] in metrics.YCBV_POSECNN_SYMMETRIC
        assert r["symmetric"] == sym
        assert r["adds"] == pytest.approx(_brute_adds_gt_to_pred(R, t, Rg, tg, pts), rel=1e-9)
        assert r["add_s"] == pytest.approx(r["adds"] if sym else _brute_add(R, t, Rg, tg, pts), rel=1e-9)
        all_s.append(r["adds"])
        all_e.append(r["add_s"])
    # the ALL row: exact AUC closed form mean(max(0, 0.1 − e)) / 0.1, and VOCap from the toolbox's steps
    exact = lambda e: float(np.mean(np.clip(0.1 - np.array(e), 0, None)) / 0.1 * 100)  # noqa: E731
    assert geo6d_main(["eval", str(ckpt), *frames, "--all-objects", "--auc", "exact", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("ALL")).split()
    assert row[2:4] == [f"{exact(all_s):.2f}", f"{exact(all_e):.2f}"]


def test_bad_flags(ckpt, capsys):
    assert geo6d_main(["eval", str(ckpt), *BOP_ARGS, "--image", "3", "--symmetry-table", "nope"]) == 2
    assert "symmetry_table" in capsys.readouterr().err
    assert geo6d_main(["eval", str(ckpt), *BOP_ARGS, "--image", "3", "--mask-dir", "absent"]) == 2
    assert "mask" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # one source at a time
        geo6d_main(["eval", str(ckpt), "--bop-root", str(LMO), "--ycbv-root", str(YCBV)])


def test_bop_eval_writes_bop_csv_and_worst_pictures(ckpt, tmp_path, capsys):
    """--bop-csv: the report's estimates, exactly, in the BOP19 CSV (t in mm on disk, m back);
    --viz 3: the three largest ADD(S)/diameter instances drawn next to the report; and the CSV
    feeds geo6d show."""
    from scipy import ndimage

    from geo6d.readers.bop import read_results
    from geo6d.app.show import silhouette

    out, csv = tmp_path / "rep" / "lmo.json", tmp_path / "est.csv"
    rc = geo6d_main(["eval", str(ckpt), *BOP_ARGS, "--image", "3", "8", "--out", str(out), "--bop-csv", str(csv),
                     "--viz", "3"])
    text = capsys.readouterr().out
    assert rc == 0, text
    rep = json.loads(out.read_text())
    rows = read_results(csv)
    finite = [r for r in rep["instances"] if r["finite_pose"]]
    assert len(rows) == len(finite) == 8 and f"wrote {csv} (8 estimate(s)" in text
    for row, r in zip(rows, finite):
        # the global host has no confidence (score 1); time: the image's measured seconds, one per image
        assert (row.scene_id, row.im_id, row.obj_id, row.score) == (2, r["im_id"], r["obj_id"], 1.0)
        assert row.time == r["image_seconds"] > 0 and row.time == rows[0].time
        np.testing.assert_array_equal(row.R, r["R_pred"])
        np.testing.assert_array_equal(row.t, r["t_pred"])
    mm = np.array(csv.read_text().splitlines()[1].split(",")[5].split(), float)
    np.testing.assert_allclose(mm, np.array(finite[0]["t_pred"]) * 1000, rtol=1e-15)

    worst = sorted(rep["instances"], key=lambda r: -r["add_s"] / r["diameter"])[:3]
    pics = [Path(p) for p in rep["summary"]["viz"]]
    assert [p.name for p in pics] == [f"lmo_worst{k + 1:02d}_000002_000003_g{r['gt_index']:02d}.png"
                                      for k, r in enumerate(worst)]
    assert all(p.parent == out.parent for p in pics)
    rgb = _png(LMO / "test" / "000002" / "rgb" / "000003.png").astype(int)
    ds = BopDataset(LMO, models_dir="models_eval")
    K, _ = ds.camera(2, 3)
    for p, r in zip(pics, worst):
        pic = _png(p)[:, :, :3].astype(int)
        assert pic.shape == (480, 640, 3)
        m, (u0, v0) = silhouette(ds.model(r["obj_id"]).points, np.array(r["R_gt"]), np.array(r["t_gt"]), K,
                                 (480, 640))
        edge = m & ~ndimage.binary_erosion(m)
        vs, us = np.nonzero(edge)
        vs, us = vs + v0, us + u0
        ok = (vs >= 0) & (vs < 480) & (us >= 0) & (us < 640)
        assert (np.abs(pic - rgb).sum(axis=2)[vs[ok], us[ok]] > 30).mean() > 0.6  # the GT outline is drawn
        assert np.median(np.abs(pic - rgb).sum(axis=2)) == 0  # over the frame itself

    pic = tmp_path / "show.png"
    assert geo6d_main(["show", "--bop-root", str(LMO), "--scene", "2", "--image", "3", "--results", str(csv),
                       "--models-dir", "models_eval", "--out", str(pic)]) == 0
    assert "8 estimate(s) for this frame, drawing 8" in capsys.readouterr().out
    assert _png(pic).shape[:2] == (480, 640)


def test_bop_csv_and_viz_need_bop_root(ckpt, tmp_path, capsys):
    ycbv = ["--ycbv-root", str(YCBV), "--ycbv-frames", "data/0000/000001", "--threads", "1"]
    assert geo6d_main(["eval", str(ckpt), *ycbv, "--viz", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: expected --bop-root with --bop-csv / --viz, got --ycbv-root"]
    assert geo6d_main(["eval", str(ckpt), "--bop-csv", str(tmp_path / "x.csv")]) == 2
    assert capsys.readouterr().err.strip() == \
        "error: expected --bop-root with --bop-csv / --viz, got the synthetic benchmark"
    assert geo6d_main(["eval", str(ckpt), *BOP_ARGS, "--image", "3", "--viz", "-1"]) == 2
    assert capsys.readouterr().err.strip() == "error: expected --viz N an integer ≥ 0, got -1"
    assert not (tmp_path / "x.csv").exists()


def test_worst_caption_says_where_the_error_is():
    from scipy.spatial.transform import Rotation

    from geo6d.app.evaluate_real import worst_caption

    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    r = {"add_s": 0.032, "diameter": 0.05, "finite_pose": True, "frame": "test/000002/000003", "gt_index": 4,
         "R_gt": R.tolist(), "R_pred": (Rotation.from_rotvec([0.0, 0.0, np.radians(10.0)]).as_matrix() @ R).tolist(),
         "t_gt": [0.1, 0.0, 0.9], "t_pred": [0.101, -0.002, 0.930]}
    cap = worst_caption(r, "duck", 1)
    assert cap.startswith("#1 worst: test/000002/000003 #4 duck, ADD(S) 32.0 mm = 0.64 d")
    assert "Δt = (+1, -2, +30) mm (x, y, depth), rotation 10.0°" in cap
    assert "Δt" not in worst_caption({**r, "finite_pose": False, "add_s": float("inf")}, "duck", 2)
