"""Pose-level scoring (geo6d.app.scoring) and ``geo6d score``, on hand-worked cases and the real LM-O frame.

The LM-O checks read ``/work/shared/data/lmo`` (scene 2, image 3: the one frame with depth;
skipped when absent) and use three objects (ape, duck, eggbox — the last symmetric) to stay
fast: each object's ADD-S index is built once per process.  Oracles: the estimate's error
from the pose metrics directly, a VSD recomputed here over the whole image (full-frame
renders, the distance image from ``K⁻¹ (u, v, 1)``, the BOP19 visibility written out), and
hand-counted recalls.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geo6d.cli import main
from geo6d.readers.images import DataFileError
from geo6d.app.scoring import _assign, _matches, score_results
from geo6d.readers.targets import Target, read_targets
from geo6d.metrics import bop19

LMO = Path("/work/shared/data/lmo")
needs_lmo = pytest.mark.skipif(not (LMO / "test" / "000002" / "depth" / "000003.png").is_file(),
                               reason="real LM-O data (../shared/data/lmo) not present")
OBJS = (1, 9, 10)  # ape, duck, eggbox (symmetric)
TARGETS = [Target(2, 3, o, 1) for o in OBJS]


# --------------------------------------------------------------------------- targets and matching


def test_read_targets(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps([{"im_id": 3, "inst_count": 1, "obj_id": 5, "scene_id": 2},
                             {"scene_id": 2, "im_id": 8, "obj_id": 1, "inst_count": 2}]))
    assert read_targets(p) == [Target(2, 3, 5, 1), Target(2, 8, 1, 2)]
    p.write_text(json.dumps([{"scene_id": 0, "im_id": 0, "obj_id": 0, "inst_count": 1}]))  # ids may be 0
    assert read_targets(p) == [Target(0, 0, 0, 1)]
    p.write_text(json.dumps({"scene_id": 2}))
    with pytest.raises(DataFileError, match="expected a JSON list of targets"):
        read_targets(p)
    p.write_text(json.dumps([{"scene_id": 2, "im_id": 3, "obj_id": 5}]))
    with pytest.raises(DataFileError, match=r"key '\[0\]'\): expected a key 'inst_count'"):
        read_targets(p)
    p.write_text(json.dumps([{"scene_id": 2, "im_id": 3, "obj_id": 5, "inst_count": 0}]))
    with pytest.raises(DataFileError, match="expected an integer ≥ 1 for 'inst_count', got 0"):
        read_targets(p)
    p.write_text(json.dumps([{"scene_id": 2, "im_id": 3, "obj_id": 5, "inst_count": 1}] * 2))
    with pytest.raises(DataFileError, match=r"one entry per \(scene_id, im_id, obj_id\)"):
        read_targets(p)
    with pytest.raises(DataFileError, match="no such file"):
        read_targets(tmp_path / "missing.json")


def test_greedy_matching_hand_worked():
    # rows: estimates by decreasing score; columns: GT instances
    err = np.array([[0.3, 0.1],
                    [0.2, 0.4],
                    [0.05, 0.06]])
    # θ = 0.15: est 0 takes GT 1 (0.1), est 1 nothing below, est 2 takes GT 0 (0.05) → 2
    assert _matches(err, 0.15) == 2
    # θ = 0.25: est 0 → GT 1, est 1 → GT 0 (0.2) → 2; θ = 0.1 strict: only est 2 → GT 0
    assert _matches(err, 0.25) == 2 and _matches(err, 0.1) == 1
    assert _matches(np.zeros((0, 2)), 1.0) == 0
    # smallest error first: (est 2, GT 0) = 0.05, then est 2 is used; (est 0, GT 1) = 0.1
    np.testing.assert_array_equal(_assign(err), [2, 0])
    np.testing.assert_array_equal(_assign(np.array([[math.inf, math.inf]])), [0, -1])
    np.testing.assert_array_equal(_assign(np.array([[0.2], [0.2]])), [0])  # a tie: the better-scored
    np.testing.assert_array_equal(_assign(np.zeros((0, 3))), [-1, -1, -1])


# --------------------------------------------------------------------------- LM-O


@pytest.fixture(scope="module")
def lmo():
    from geo6d.readers import BopDataset

    ds = BopDataset(LMO, models_dir="models_eval", mask_dir="mask_visib_derived")
    gts = {g.obj_id: g for g in ds.gt(2, 3)}
    return ds, gts


def _rows(gts, shift=None, objs=OBJS, score=1.0):
    from geo6d.readers.bop import Result

    out = []
    for o in objs:
        g = gts[o]
        t = g.t if shift is None else g.t + np.asarray(shift)
        out.append(Result(2, 3, o, score, g.R_stored, t, -1.0))  # the GT as stored: what BOP scores against
    return out


@needs_lmo
def test_gt_as_estimate_scores_ar_one(lmo):
    ds, gts = lmo
    res = score_results(_rows(gts), ds, targets=TARGETS)
    assert res.ar == 1.0 and res.recall_vsd == res.recall_mssd == res.recall_mspd == 1.0
    assert res.add_s_accuracy.class_mean == 1.0 and res.adds_auc.pooled == pytest.approx(100.0)
    assert [t.obj_id for t in res.targets] == list(OBJS) and not res.skipped
    for t in res.targets:
        assert t.mssd < 1e-12 and t.mspd == 0.0 and t.add_s < 1e-12 and max(t.vsd) == 0.0
        assert t.est_index == OBJS.index(t.obj_id) and t.score == 1.0
    assert set(res.per_object) == set(OBJS) and all(po["ar"] == 1.0 for po in res.per_object.values())
    text = res.table()
    assert "10 eggbox" in text and "100.0" in text
    # one target per object: its VOCap AUC is 100 by the right-end rule, and the table says so
    assert "100.0*" in text and "* fewer than 10 targets: VOCap" in text
    d = json.loads(json.dumps(res.to_dict()))  # JSON-ready
    assert d["ar"] == 1.0 and len(d["targets"]) == 3


@needs_lmo
def test_perturbed_estimate_scores_lower_and_matches_the_metrics(lmo):
    ds, gts = lmo
    shift = np.array([0.012, -0.004, 0.02])
    res = score_results(_rows(gts, shift), ds, targets=TARGETS)
    assert res.ar < 1.0
    K, _ = ds.camera(2, 3)
    for t in res.targets:
        g, m = gts[t.obj_id], ds.model(t.obj_id)
        # a pure translation moves every point by |shift|
        assert t.mssd == pytest.approx(np.linalg.norm(shift), rel=1e-9)
        assert t.mspd == pytest.approx(bop19.mspd(g.R_stored, g.t + shift, g.R_stored, g.t, m.points,
                                                             m.symmetries, K, rotation_tol=0.1), rel=1e-12)
    # recalls counted by hand from the per-target errors (one instance per object)
    want = np.mean([[t.mssd < f * ds.model(t.obj_id).diameter for f in bop19.MSSD_FRACTIONS]
                    for t in res.targets])
    assert res.recall_mssd == pytest.approx(want)
    want = np.mean([[t.mspd < p for p in bop19.MSPD_PIXELS] for t in res.targets])  # 640 px wide
    assert res.recall_mspd == pytest.approx(want)
    want = np.mean([[[v < th for th in bop19.VSD_THRESHOLDS] for v in t.vsd] for t in res.targets])
    assert res.recall_vsd == pytest.approx(want)
    assert res.ar == pytest.approx((res.recall_vsd + res.recall_mssd + res.recall_mspd) / 3)


@needs_lmo
def test_vsd_against_a_full_frame_recomputation(lmo):
    from geo6d.readers.images import read_depth
    from geo6d.sim.objects import load_mesh
    from geo6d.sim.render import render

    ds, gts = lmo
    oid = 9
    g, m = gts[oid], ds.model(oid)
    R = Rotation.from_rotvec([0.0, 0.08, 0.0]).as_matrix() @ g.R_stored
    t = g.t + [0.004, 0.0, 0.0]
    from geo6d.readers.bop import Result

    res = score_results([Result(2, 3, oid, 1.0, R, t)], ds, targets=[Target(2, 3, oid, 1)])
    K, scale = ds.camera(2, 3)
    test = read_depth(LMO / "test" / "000002" / "depth" / "000003.png", scale * 1e-3)
    mesh = load_mesh(m.path, "mm")
    H, W = test.shape
    de = render([mesh], [(R, t)], K, W, H, rotation_tol=0.1).depth
    dg = render([mesh], [(g.R_stored, g.t)], K, W, H, rotation_tol=0.1).depth  # as stored, as BOP renders it
    v, u = np.mgrid[0:H, 0:W]
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    s = np.linalg.norm(rays, axis=0).reshape(H, W)
    De, Dg, Dt = de * s, dg * s, test * s
    vg = (Dg > 0) & ((Dg - Dt <= 0.015) | (Dt == 0))
    ve = ((De > 0) & ((De - Dt <= 0.015) | (Dt == 0))) | (vg & (De > 0))
    inter, union = ve & vg, ve | vg
    dist = np.abs(De - Dg)[inter] / m.diameter
    want = [(np.sum(dist >= tau) + union.sum() - inter.sum()) / union.sum() for tau in bop19.VSD_TAUS]
    # equal here; the tolerance allows a few pixels of the cropped float32 rays falling the other way
    np.testing.assert_allclose(res.targets[0].vsd, want, atol=2e-3)
    assert 0.05 < res.targets[0].vsd[0] < 1.0


@needs_lmo
def test_symmetric_pose_missing_estimate_and_score_order(lmo):
    ds, gts = lmo
    from geo6d.readers.bop import Result

    g = gts[10]
    S = ds.model(10).symmetries[1]
    flip = Result(2, 3, 10, 0.9, g.R_stored @ S[:3, :3], g.R_stored @ S[:3, 3] + g.t)  # the eggbox seen through its symmetry
    bad = Result(2, 3, 1, 0.5, gts[1].R_stored, gts[1].t + [0.0, 0.0, 0.2])   # far off, but the best-scored ape
    good = Result(2, 3, 1, 0.4, gts[1].R_stored, gts[1].t)                   # exact, lower score: not used
    res = score_results([flip, bad, good], ds, targets=TARGETS)        # no duck estimate: a failure
    by = {t.obj_id: t for t in res.targets}
    assert by[10].mssd < 1e-9 and by[10].mspd < 0.5
    assert by[1].est_index == 1 and by[1].mssd == pytest.approx(0.2)
    assert by[9].est_index == -1 and by[9].mssd == math.inf and by[9].vsd == (math.inf,) * 10
    assert res.recall_mssd == pytest.approx(1 / 3)  # eggbox only
    assert res.per_object[9]["ar"] == 0.0 and res.per_object[10]["mssd"] == 1.0
    assert res.n_results == 3 and res.n_considered == 2
    # inst_count 2: both ape estimates are kept (one GT instance, so one target), the exact one matches
    two = [Target(2, 3, 1, 2)]
    res = score_results([bad, good], ds, targets=two)
    assert res.n_considered == 2 and len(res.targets) == 1 and res.recall_mssd == 1.0
    assert res.targets[0].est_index == 1 and res.targets[0].mssd < 1e-12
    # without VSD: no rendering, no AR
    res = score_results([flip], ds, targets=TARGETS, vsd=False)
    assert res.ar is None and res.recall_vsd is None and res.targets[0].vsd is None


@needs_lmo
def test_score_results_validation(lmo):
    ds, gts = lmo
    from geo6d.readers.bop import Result

    with pytest.raises(ValueError, match=r"expected results\[0\].R a rotation matrix"):
        score_results([Result(2, 3, 1, 1.0, 2 * np.eye(3), gts[1].t)], ds, targets=TARGETS)
    with pytest.raises(TypeError, match=r"expected results\[0\] with scene_id"):
        score_results([object()], ds, targets=TARGETS)
    with pytest.raises(TypeError, match="expected a bool for 'vsd'"):
        score_results([], ds, targets=TARGETS, vsd=1)
    with pytest.raises(ValueError, match="expected finite positive 'taus'"):
        score_results([], ds, targets=TARGETS, taus=[0.1, 0.0])
    with pytest.raises(ValueError, match="expected a finite positive 'delta'"):
        score_results([], ds, targets=TARGETS, delta=-1)
    # images without a depth file are not scored, with VSD or without: the same target set, said so
    for vsd in (True, False):
        res = score_results([], ds, targets=[Target(2, 8, 1, 1)] + TARGETS[:1], vsd=vsd)
        assert res.skipped == ((2, 8, 1, "no depth file"),) and len(res.targets) == 1
        assert res.recall_mssd == 0.0 and res.ar == (0.0 if vsd else None)
    with pytest.raises(TypeError, match="expected a bool for 'orthonormalize'"):
        score_results([], ds, targets=TARGETS, orthonormalize="yes")


# --------------------------------------------------------------------------- as the official evaluation


def test_thresholds_as_bop_forms_them_hand_worked():
    # a VSD error of exactly 0.3 (3 of 10 pixels) fails at θ = 0.3 (bop_toolkit: e < 0.3): it passes
    # θ = 0.35 … 0.5 only, 4 of the 10 thresholds.  With θ formed as 0.05·6 = 0.30000000000000004 it
    # passed 5 of 10.
    e = np.full((1, 10), 3 / 10)
    assert bop19.bop_recall(e, bop19.VSD_THRESHOLDS) == pytest.approx(0.4, abs=0)
    assert _matches(np.array([[0.3]]), bop19.VSD_THRESHOLDS[5]) == 0
    assert _matches(np.array([[0.3]]), bop19.VSD_THRESHOLDS[6]) == 1
    # the official values are the decimals 0.05 … 0.5 and 5 … 50 to within one rounding of a sum
    np.testing.assert_allclose(bop19.MSSD_FRACTIONS, [k / 20 for k in range(1, 11)], rtol=2 ** -51, atol=0)
    np.testing.assert_array_equal(bop19.MSPD_PIXELS, [5.0 * k for k in range(1, 11)])
    assert bop19.VSD_THRESHOLDS[5] == 0.3 and bop19.VSD_TAUS[5] == 0.3 and bop19.MSSD_FRACTIONS[5] == 0.3


def _stored_rotation(obj_id):
    """cam_R_m2c of scene 2, image 3 read straight from the file (an oracle independent of the reader)."""
    gt = json.loads((LMO / "test" / "000002" / "scene_gt.json").read_text())["3"]
    return np.array(next(g["cam_R_m2c"] for g in gt if g["obj_id"] == obj_id), dtype=np.float64).reshape(3, 3)


@needs_lmo
def test_gt_is_scored_as_stored_by_default(lmo):
    """BOP scores against cam_R_m2c as stored.  An estimate that is the *nearest rotation* of the
    stored GT therefore has a small non-zero MSSD: max_i ‖(R_o − R_s) p_i‖ over the model points,
    computed here by hand from the file.  With orthonormalize=True it is exactly 0."""
    from geo6d import orthonormalize
    from geo6d.readers import BopDataset
    from geo6d.readers.bop import Result

    ds = BopDataset(LMO, models_dir="models_eval", mask_dir="mask_visib_derived")
    objs = (1, 8, 9)  # ape, driller (stored R off SO(3) by ~2e-3), duck: asymmetric
    gts = {g.obj_id: g for g in ds.gt(2, 3)}
    rows = [Result(2, 3, o, 1.0, orthonormalize(_stored_rotation(o)), gts[o].t) for o in objs]
    targets = [Target(2, 3, o, 1) for o in objs]
    res = score_results(rows, ds, targets=targets, vsd=False)
    alt = score_results(rows, ds, targets=targets, vsd=False, orthonormalize=True)
    assert res.settings["rotations"].startswith("as stored") and alt.settings["rotations"] == "orthonormalised"
    for t, u in zip(res.targets, alt.targets):
        Rs = _stored_rotation(t.obj_id)
        np.testing.assert_array_equal(gts[t.obj_id].R_stored, Rs)
        pts = ds.model(t.obj_id).points
        want = np.linalg.norm(pts @ (orthonormalize(Rs) - Rs).T, axis=1).max()
        assert t.mssd == pytest.approx(want, rel=1e-9) and want > 0
        assert u.mssd < 1e-12
        assert t.add_s == u.add_s  # ADD(S) (geo6d's, not BOP's) always compares rotations
    driller = next(t for t in res.targets if t.obj_id == 8)
    assert driller.mssd > 1e-4  # 0.1 mm and more: the stored matrix is that far off a rotation


@needs_lmo
def test_tied_scores_keep_the_file_order(lmo):
    """bop_toolkit keeps the inst_count best-scored estimates with Python's stable sort: among equal
    scores the row that comes first in the file is used.  One ape target, two rows of score 0.7."""
    ds, gts = lmo
    from geo6d.readers.bop import Result

    g = gts[1]
    exact = Result(2, 3, 1, 0.7, g.R_stored, g.t)
    far = Result(2, 3, 1, 0.7, g.R_stored, g.t + [0.0, 0.0, 0.2])
    lower = Result(2, 3, 1, 0.2, g.R_stored, g.t)
    target = [Target(2, 3, 1, 1)]
    for rows, used, mssd in (([exact, far], 0, 0.0), ([far, exact], 0, 0.2), ([lower, far, exact], 1, 0.2)):
        res = score_results(rows, ds, targets=target, vsd=False)
        assert res.targets[0].est_index == used and res.targets[0].mssd == pytest.approx(mssd, abs=1e-12)
        assert res.recall_mssd == (1.0 if mssd == 0.0 else 0.0) and res.n_considered == 1


# --------------------------------------------------------------------------- CLI


@needs_lmo
def test_cli_end_to_end(lmo, tmp_path, capsys):
    from geo6d.readers.bop import write_results

    ds, gts = lmo
    csv = tmp_path / "gt.csv"
    write_results(csv, _rows(gts))
    tj = tmp_path / "targets.json"
    tj.write_text(json.dumps([{"scene_id": 2, "im_id": 3, "obj_id": o, "inst_count": 1} for o in OBJS]))
    out = tmp_path / "report.json"
    rc = main(["score", str(csv), "--bop-root", str(LMO), "--targets", str(tj), "--no-progress", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "models: models_eval" in text and "All (BOP)" in text and "9 duck" in text
    rep = json.loads(out.read_text())
    assert rep["ar"] == 1.0 and rep["settings"]["models_dir"] == "models_eval" and rep["n_targets"] == 3
    assert rep["settings"]["vsd_delta_m"] == 0.015


@needs_lmo
def test_cli_names_estimates_of_a_scene_the_dataset_lacks(lmo, tmp_path, capsys):
    from geo6d.readers.bop import Result, write_results

    ds, gts = lmo
    csv = tmp_path / "r.csv"
    g = gts[1]
    write_results(csv, _rows(gts, objs=(1,)) + [Result(99, 3, 1, 1.0, g.R_stored, g.t, -1.0),
                                                Result(2, 3, 5, 1.0, g.R_stored, g.t, -1.0)])
    tj = tmp_path / "targets.json"
    tj.write_text(json.dumps([{"scene_id": 2, "im_id": 3, "obj_id": 1, "inst_count": 1}]))
    assert main(["score", str(csv), "--bop-root", str(LMO), "--targets", str(tj), "--no-vsd", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "1 estimate(s) not used: scene id(s) 99 not in the dataset's test split" in text
    assert "1 estimate(s) not used: the object is not a target of its image" in text
    assert "best-scored" not in text


@needs_lmo
@pytest.mark.parametrize("bad", ["no_csv", "bad_root", "bad_targets"])
def test_cli_bad_input_is_one_line_and_exit_2(bad, tmp_path, capsys):
    csv = tmp_path / "r.csv"
    csv.write_text("scene_id,im_id,obj_id,score,R,t,time\n")
    tj = tmp_path / "t.json"
    tj.write_text("[{\"scene_id\": 2}]")
    args = {"no_csv": [str(tmp_path / "nope.csv"), "--bop-root", str(LMO)],
            "bad_root": [str(csv), "--bop-root", str(tmp_path / "nowhere")],
            "bad_targets": [str(csv), "--bop-root", str(LMO), "--targets", str(tj)]}[bad]
    assert main(["score", *args, "--no-vsd"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")


def test_vsd_window_of_a_pose_beside_the_image_is_empty():
    """_window's boxes are end-exclusive: projections left of the image, u ∈ [-10, -2.5] px, give
    x0 = max(0, ⌊-10⌋ - 1) = 0 and x1 = ⌈-2.5⌉ + 2 = 0: no pixel, so no window (VSD error 1)."""
    from geo6d.app.scoring import _window

    K = np.array([[100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 1.0]])
    z = 1.0
    pts = np.array([[-0.1, 0.1, z], [-0.025, 0.2, z]])
    assert _window(pts, [(np.eye(3), np.zeros(3))], K, 64, 64) is None
    assert _window(pts[:, [1, 0, 2]], [(np.eye(3), np.zeros(3))], K, 64, 64) is None  # above it, alike
    # one pixel to the right (u ∈ [-9, -1.5]): x1 = ⌈-1.5⌉ + 2 = 1, one column; v ∈ [10, 20]: rows 9 … 21
    assert _window(pts + [0.01, 0.0, 0.0], [(np.eye(3), np.zeros(3))], K, 64, 64) == (0, 9, 1, 22)
