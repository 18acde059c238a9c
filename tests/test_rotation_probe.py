"""scripts/rotation_probe.py (issue 22, item 2): its variants combine one factor each, and the
committed summaries of docs/rotation-probe-4000 and -400 are the rendering of its JSON (never edited by hand)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _probe():
    spec = importlib.util.spec_from_file_location("rotation_probe", ROOT / "scripts" / "rotation_probe.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_variants_combine_and_misspellings_fail():
    rp = _probe()
    assert rp._overrides("base") == ({}, {})
    assert rp._overrides("full-data+6d") == ({"rotation": "6d"}, {"train_fraction": 1.0})
    with pytest.raises(SystemExit, match="expected variants among .* joined by '\\+', got 'full\\+6d'"):
        rp._overrides("full+6d")


@pytest.mark.parametrize("folder", ["rotation-probe-4000", "rotation-probe-400"])
def test_committed_summary_is_the_rendering_of_its_json(folder):
    rp = _probe()
    folder = ROOT / "docs" / folder
    assert rp._summary(folder) + "\n" == (folder / "summary.md").read_text()


def test_summary_averages_seeds_and_gives_their_range(tmp_path):
    rp = _probe()
    for seed, acc in ((0, 0.30), (1, 0.40)):
        d = tmp_path / "base" / f"seed{seed}"
        d.mkdir(parents=True)
        d.joinpath("probe.json").write_text(json.dumps(
            {"variant": "base", "seed": seed, "steps": 10, "acc": acc, "median_rotation_deg": 60.0 + seed,
             "median_translation_mm": 8.0, "train_rot_part": 4.0, "train_trans_part": 2.0}))
    row = rp._summary(tmp_path).splitlines()[2]
    assert row == "| base | 10 | 0,1 | 35.0 [30.0, 40.0] | 60.5 [60.0, 61.0] | 8.0 [8.0, 8.0] | 2.0 [2.0, 2.0] | – | – |"


def test_head_errors_are_measured_in_eval_mode():
    # the probe's medians are those evaluate() scores with: BatchNorm on its running statistics
    import types

    import numpy as np
    import torch

    class Stub(torch.nn.Module):
        def forward(self, points, mask, rgb, roi, K):
            angle = 0.5 if self.training else 0.1  # a different answer in train mode
            c, s = np.cos(angle), np.sin(angle)
            R = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).expand(len(points), 3, 3)
            return types.SimpleNamespace(R_head=R, t_head=torch.full((len(points), 3), 0.001))

    class Src:
        def batch(self, idx):
            n = len(idx)
            return {"points": torch.zeros(n, 4, 3), "mask": None, "rgb": None, "roi": None, "K": None,
                    "R": torch.eye(3).expand(n, 3, 3), "t": torch.zeros(n, 3)}

    model = Stub().train()
    rot, trans = _probe()._head_errors(model, Src(), torch.arange(2))
    assert not model.training
    np.testing.assert_allclose(rot, np.degrees(0.1), rtol=1e-6)
    np.testing.assert_allclose(trans, 1e3 * np.sqrt(3) * 0.001, rtol=1e-6)
