"""Issue 21: one vocabulary.  The configs, the command line and the docs use one name per concept
(CONTRIBUTING, "One vocabulary"); configs saved under the old names are read through
DictConfig.migrate, and only there."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from geo6d.sim.lmo_config import LmoLikeConfig
from geo6d.sim.synthetic import SyntheticConfig

torch = pytest.importorskip("torch")

from geo6d.nn.data import RealDataConfig  # noqa: E402
from geo6d.nn.head import ModelConfig  # noqa: E402
from geo6d.nn.train import TrainConfig, config_differences  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: old name → today's, per concept (the table in CONTRIBUTING)
OLD = {"object_ids": "obj_ids", "min_visible": "min_points", "min_pixels": "min_points", "size": "grid_side",
       "visib_fract_min": "min_visib_fract", "model_points": "n_model_points", "inputs": "kind"}


def _fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def test_configs_use_one_name_per_concept():
    every = set().union(*(_fields(c) for c in (LmoLikeConfig, SyntheticConfig, RealDataConfig, ModelConfig)))
    assert not every & set(OLD), every & set(OLD)
    assert {"obj_ids", "min_points"} <= _fields(LmoLikeConfig) & _fields(SyntheticConfig)
    assert {"grid_side", "n_model_points", "min_visib_fract"} <= _fields(LmoLikeConfig) & _fields(RealDataConfig)
    assert "kind" in _fields(ModelConfig) and "reader" in _fields(RealDataConfig)


def test_saved_configs_with_the_old_names_are_migrated():
    old = {"inputs": "offset", "geo_target": "relative", "geo_head": True}
    assert ModelConfig.from_dict(old) == ModelConfig(kind="offset", geo_target="geo6d", geo_head=True)
    assert LmoLikeConfig.from_dict({"size": 16, "min_pixels": 8, "object_ids": [1, 5]}) == \
        LmoLikeConfig(grid_side=16, min_points=8, obj_ids=(1, 5))
    assert SyntheticConfig.from_dict({"min_visible": 40}) == SyntheticConfig(min_points=40)
    r = RealDataConfig.from_dict({"kind": "bop", "root": "x", "model_points": 64, "visib_fract_min": 0.2})
    assert (r.reader, r.n_model_points, r.min_visib_fract) == ("bop", 64, 0.2)
    with pytest.raises(ValueError, match=r"expected one of LmoLikeConfig keys 'size' \(the old name\) and 'grid_side'"):
        LmoLikeConfig.from_dict({"size": 16, "grid_side": 16})
    with pytest.raises(TypeError):  # only from_dict knows the old names
        LmoLikeConfig(size=16)


def test_a_run_saved_under_the_old_names_resumes():
    new = TrainConfig(benchmark="lmo_like", model={"host": "dense", "kind": "offset", "geo_target": "geo6d"},
                      data={"grid_side": 16, "min_points": 8, "n_model_points": 64})
    saved = new.to_dict()
    saved["model"] = {"host": "dense", "inputs": "offset", "geo_target": "relative"}
    saved["data"] = {"size": 16, "min_pixels": 8, "n_model_points": 64}
    assert config_differences(new, saved) == []
    saved["data"]["size"] = 8
    assert config_differences(new, saved) == ["data"]


def test_contributing_has_the_vocabulary_table():
    text = (ROOT / "CONTRIBUTING.md").read_text()
    table = text[text.index("## One vocabulary"):]
    for old, new in OLD.items():
        assert re.search(rf"`{new}`.*`{old}`", table), (old, new)
