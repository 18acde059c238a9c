"""Scoring several instances of one object in one image (issue 23): BOP's greedy matching in
order of decreasing score, the ``inst_count`` most visible GT instances as targets, the per-target
assignment, on a BOP folder written here (a cube of diameter 100 mm, poses that differ by pure
translations, so every MSSD is the hand-worked distance between the translations)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from geo6d.readers import BopDataset
from geo6d.readers.bop import Result
from geo6d.app.scoring import Target, score_results

A = 100.0 / (2.0 * math.sqrt(3.0))  # half side (mm) of the cube whose diagonal, the diameter, is 100 mm
# GT of scene 1, image 5 (mm): three instances of object 1 (one barely visible) and one of object 2
GT = [(1, (0.0, 0.0, 1000.0), 0.5), (2, (100.0, 50.0, 900.0), 0.9), (1, (22.0, 0.0, 1000.0), 0.9),
      (1, (-200.0, 0.0, 1000.0), 0.05)]


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop")
    models = root / "models"
    models.mkdir()
    corners = [(sx * A, sy * A, sz * A) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    ply = "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    for oid in (1, 2):
        (models / f"obj_{oid:06d}.ply").write_text(ply + "".join(f"{x} {y} {z}\n" for x, y, z in corners))
    (models / "models_info.json").write_text(json.dumps({"1": {"diameter": 100.0}, "2": {"diameter": 100.0}}))
    (root / "camera.json").write_text(json.dumps({"width": 640, "height": 480, "depth_scale": 1.0}))
    scene = root / "test" / "000001"
    (scene / "depth").mkdir(parents=True)
    (scene / "depth" / "000005.png").write_bytes(b"")  # present, never read without VSD
    K = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
    (scene / "scene_camera.json").write_text(json.dumps({"5": {"cam_K": K, "depth_scale": 1.0}}))
    (scene / "scene_gt.json").write_text(json.dumps({"5": [
        {"obj_id": o, "cam_R_m2c": np.eye(3).ravel().tolist(), "cam_t_m2c": list(t)} for o, t, _ in GT]}))
    (scene / "scene_gt_info.json").write_text(json.dumps({"5": [{"visib_fract": v} for _, _, v in GT]}))
    return BopDataset(root)


def _est(x_mm, score, obj=1, base=(0.0, 0.0, 1000.0)):
    return Result(1, 5, obj, score, np.eye(3), (np.asarray(base) + [x_mm, 0.0, 0.0]) / 1000.0, -1.0)


EXACT_2 = _est(0.0, 1.0, obj=2, base=GT[1][1])
TARGETS = [Target(1, 5, 2, 1), Target(1, 5, 1, 2)]


def _by_gt(res):
    return {(t.obj_id, t.gt_index): t for t in res.targets}


def test_greedy_matching_follows_the_scores(ds):
    """Object 1's valid GT: instances 2 (x = 22 mm) and 0 (x = 0), the two most visible.  Estimate a at
    x = 9 mm (MSSD/d = 0.09 to GT 0, 0.13 to GT 2), b at x = −12 mm (0.12, 0.34).  Thresholds 0.05 … 0.5:

    a scored first: a takes GT 0 from θ = 0.1 on, b then has only GT 2 (0.34): 1 match at θ = 0.1 … 0.3,
    2 at 0.35 … 0.5: 13 of 2 × 10; b scored first: b takes GT 0 from θ = 0.15, a then GT 2 (0.13):
    1 at 0.1, 2 at 0.15 … 0.5: 17 of 20.  Object 2 (exact): 10 of 10.  The per-target errors do not
    depend on the scores: smallest error first, GT 0 ← a (9 mm), GT 2 ← b (34 mm)."""
    for scores, hits in (((0.9, 0.8), 13), ((0.8, 0.9), 17)):
        rows = [EXACT_2, _est(9.0, scores[0]), _est(-12.0, scores[1])]
        res = score_results(rows, ds, targets=TARGETS, vsd=False)
        assert res.per_object[1]["mssd"] == pytest.approx(hits / 20, abs=1e-12)
        assert res.per_object[2]["mssd"] == 1.0 and res.per_object[1]["targets"] == 2
        assert res.recall_mssd == pytest.approx((hits + 10) / 30, abs=1e-12)
        # targets in the order of the targets list, instances by decreasing visibility
        assert [(t.obj_id, t.gt_index) for t in res.targets] == [(2, 1), (1, 2), (1, 0)]
        by = _by_gt(res)
        assert by[(1, 0)].est_index == 1 and by[(1, 0)].mssd == pytest.approx(0.009, abs=1e-12)
        assert by[(1, 2)].est_index == 2 and by[(1, 2)].mssd == pytest.approx(0.034, abs=1e-12)
        assert by[(1, 0)].score == scores[0] and by[(1, 2)].score == scores[1]
        assert res.n_considered == 3


def test_the_targets_rule_without_a_targets_file(ds):
    # BOP's rule: every instance with visib_fract ≥ 0.1, counted per object: the same targets as above
    rows = [EXACT_2, _est(9.0, 0.9), _est(-12.0, 0.8)]
    a = score_results(rows, ds, vsd=False)
    b = score_results(rows, ds, targets=[TARGETS[1], TARGETS[0]], vsd=False)
    assert sorted(_by_gt(a)) == sorted(_by_gt(b)) == [(1, 0), (1, 2), (2, 1)]
    assert a.recall_mssd == b.recall_mssd == pytest.approx(23 / 30, abs=1e-12)


def test_only_the_inst_count_best_scored_estimates_are_kept(ds):
    """An estimate of the barely visible instance 3, scored highest, takes one of the two places: b
    (third) is not considered, the first matches nothing (MSSD/d ≥ 2), a matches GT 0 from θ = 0.1 on:
    9 of 20.  With inst_count 3 instance 3 is a valid target too, and all three estimates are kept."""
    rows = [EXACT_2, _est(-200.0, 0.95), _est(9.0, 0.9), _est(-12.0, 0.8)]
    res = score_results(rows, ds, targets=TARGETS, vsd=False)
    assert res.n_considered == 3 and res.per_object[1]["mssd"] == pytest.approx(9 / 20, abs=1e-12)
    by = _by_gt(res)
    assert by[(1, 0)].est_index == 2 and by[(1, 2)].est_index == 1
    assert by[(1, 2)].mssd == pytest.approx(0.222, abs=1e-12)
    res = score_results(rows, ds, targets=[TARGETS[0], Target(1, 5, 1, 3)], vsd=False)
    by = _by_gt(res)
    assert [(t.obj_id, t.gt_index) for t in res.targets] == [(2, 1), (1, 2), (1, 0), (1, 3)]
    assert res.n_considered == 4 and by[(1, 3)].est_index == 1 and by[(1, 3)].mssd == 0.0
    # est at −200 → GT 3 (all θ), a → GT 0 (θ ≥ 0.1), b then has GT 2 only at 0.34 (θ ≥ 0.35): 10 + 9 + 4
    assert res.per_object[1]["mssd"] == pytest.approx(23 / 30, abs=1e-12)


def test_a_target_without_enough_estimates_fails_by_infinity(ds):
    # two targets of object 1, one estimate: the other GT instance has error +inf and no estimate
    res = score_results([_est(9.0, 0.9)], ds, targets=TARGETS[1:], vsd=False)
    by = _by_gt(res)
    assert by[(1, 0)].est_index == 0 and by[(1, 2)].est_index == -1
    assert by[(1, 2)].mssd == math.inf and math.isnan(by[(1, 2)].score)
    assert res.recall_mssd == pytest.approx(9 / 20, abs=1e-12)
