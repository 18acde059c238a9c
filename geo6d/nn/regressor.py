"""A small PointNet-style reference regressor and the ablation rows of the paper.

:class:`PointNetBackbone` maps per-point inputs (B,N,C) to per-point features
(B,N,W): a shared MLP ``C → W → W``, a masked max-pool to a global feature,
and a second shared MLP on ``[local, global]`` (2W → W).  Wrapped by
:class:`geo6d.nn.head.Geo6D` it is a direct regressor in the ES6D/Uni6D
spirit, small enough to train on a CPU in seconds.

:data:`ABLATIONS` names a :class:`ModelConfig` for every row of the paper's
Tables 5–6, as the paper defines them, one switch per step (Table 5: LM-O
ADD(S)-0.1d, 10 % training data, Uni6Dv2 host, RGB + XYD inputs)::

    (1) absolute XYD 8.5     absolute x inputs, absolute t
    (1) offset XYD 70.7      x − t0 inputs, Δt target
    (2) + Geo head a / a−a0 / ΔABC 70.8 / 71.1 / 72.8
                             offset inputs plus the Geo head with that target
    (3) vanilla XYD + D·d0 73.1 / proposed ΔXYD + D·d0 73.7
                             (x − t0 or Δx, Δy, Δd) plus d·d0, Geo head ΔABC
    (4) + t0/(D·d0) 74.2     the full Geo6D input, Geo head ΔABC
    (5) − RGB 73.7           (4) without RGB

RGB is on in every row but (5), as in the paper.  Table 6 (reference strategies on
(4)): ROI centre + nearest depth 66.7, ROI centre + mean depth 72.7, mean 74.2.
Beyond the paper (:data:`EXTRA`): the closed-form pose from the Geo head (solver /
fused), the exact κ channel, and two allocentric rows (:class:`ModelConfig` ``frame``).
"""
from __future__ import annotations

from dataclasses import replace

import torch
from torch import nn

from .head import Geo6D, ModelConfig

__all__ = ["PointNetBackbone", "build_regressor", "ABLATIONS", "TABLE5", "TABLE6", "EXTRA", "SAME_AS", "INFERENCE_ONLY",
           "ablation_config"]


class PointNetBackbone(nn.Module):
    """Per-point MLP + masked global max-pool + per-point MLP on ``[local, global]``."""

    def __init__(self, in_channels: int, width: int = 128):
        super().__init__()
        if in_channels < 1 or width < 1:
            raise ValueError(f"expected positive 'in_channels' and 'width', got {in_channels} and {width}")
        self.local = nn.Sequential(nn.Linear(in_channels, width // 2), nn.ReLU(), nn.Linear(width // 2, width), nn.ReLU())
        self.fuse = nn.Sequential(nn.Linear(2 * width, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.out_dim = width

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.local(x)
        neg = torch.finfo(h.dtype).min
        g = torch.where(mask[..., None], h, torch.full_like(h, neg)).max(dim=1, keepdim=True).values
        return self.fuse(torch.cat([h, g.expand_as(h)], dim=-1))


def _global_backbone(config: ModelConfig):
    return PointNetBackbone(config.in_channels, config.width), config.width


def _dense_backbone(config: ModelConfig):
    from .dense import DenseBackbone

    bb = DenseBackbone(config.in_channels, config.width)
    return bb, bb.out_dim


#: The backbone (and its feature width) of every host of :data:`geo6d.nn.options.HOST_SPECS`:
#: a new host registers its builder here (tests check both tables name the same hosts).
BACKBONES = {"global": _global_backbone, "dense": _dense_backbone}


def build_regressor(config: ModelConfig | None = None) -> Geo6D:
    """The reference regressor inside :class:`Geo6D`, on the backbone :data:`BACKBONES` builds for
    ``config.host``: :class:`PointNetBackbone` for ``"global"``, :class:`geo6d.nn.dense.DenseBackbone`
    for ``"dense"``."""
    config = config or ModelConfig()
    backbone, feat_dim = BACKBONES[config.host](config)
    return Geo6D(backbone, feat_dim, config)


def _row(kind, *, geo_head, geo_target="geo6d", dd0=False, t0=False, rgb=True, translation="offset",
         **extra) -> dict:
    # every switch spelled out: a row is its definition, not "the defaults plus something"
    return dict(kind=kind, geo_head=geo_head, geo_target=geo_target, dd0=dd0, t0_over_dd0=t0, rgb=rgb,
                translation=translation, **extra)


_FULL = _row("geo6d", geo_head=True, dd0=True, t0=True)

#: The paper's Table 5 ladder (LM-O, 10 % data, Uni6Dv2 host, RGB + XYD), one switch per step.
TABLE5: dict[str, dict] = {
    "(1) absolute XYD": _row("absolute", geo_head=False, translation="absolute"),
    "(1) offset XYD": _row("offset", geo_head=False),
    "(2) + Geo head a": _row("offset", geo_head=True, geo_target="absolute"),
    "(2) + Geo head a−a0": _row("offset", geo_head=True, geo_target="offset"),
    "(2) + Geo head ΔABC": _row("offset", geo_head=True, geo_target="geo6d"),
    "(3) vanilla XYD + D·d0": _row("offset", geo_head=True, dd0=True),
    "(3) proposed ΔXYD + D·d0": _row("geo6d", geo_head=True, dd0=True),
    "(4) + t0/(D·d0)": _FULL,
    "(5) − RGB": {**_FULL, "rgb": False},
}
#: Table 6: reference strategies on row (4).
TABLE6: dict[str, dict] = {
    "ROI centre + nearest depth": {**_FULL, "strategy": "roi_center_nearest_depth"},
    "ROI centre + mean depth": {**_FULL, "strategy": "roi_center_mean_depth"},
    "mean of points": {**_FULL, "strategy": "mean"},
}
#: Beyond the paper.  "pose from solver" / "pose fused" are row (4) evaluated with the closed-form
#: pose from its Geo head (the same trained weights: an inference switch).  The allocentric rows
#: express the crop in the frame whose optical axis is the ray through t0 (ModelConfig.frame).
EXTRA: dict[str, dict] = {
    "pose from solver": {**_FULL, "pose_source": "solver"},
    "pose fused": {**_FULL, "pose_source": "fused"},
    "+ exact κ": {**_FULL, "exact_kappa": True},
    "allocentric offset XYD + Geo ΔABC": _row("offset", geo_head=True, frame="allocentric"),
    "allocentric (4)": {**_FULL, "frame": "allocentric"},
}
ABLATIONS: dict[str, dict] = {**TABLE5, **TABLE6, **EXTRA}
#: The paper's row (4) is Table 6's "mean of points": the same configuration.
SAME_AS = {"mean of points": "(4) + t0/(D·d0)"}
#: Rows that differ from another row only in an inference switch (no training of their own).
INFERENCE_ONLY = {"pose from solver": "(4) + t0/(D·d0)", "pose fused": "(4) + t0/(D·d0)"}


def ablation_config(name: str, base: ModelConfig | None = None, **overrides) -> ModelConfig:
    """The :class:`ModelConfig` of ablation row ``name`` (on top of ``base``)."""
    if name not in ABLATIONS:
        raise ValueError(f"expected an ablation row in {list(ABLATIONS)}, got {name!r}")
    return replace(base or ModelConfig(), **{**ABLATIONS[name], **overrides})
