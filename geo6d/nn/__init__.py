"""geo6d.nn — the torch plug-in: Geo6D inputs, targets and heads for any backbone.

* :mod:`geo6d.nn.functional` — batched (B, N, ·), masked, differentiable twins of
  the numpy core (reference points, camera features, object targets,
  translation target/recovery, the identity's residual, the closed-form pose).
* :mod:`geo6d.nn.rotation` — the continuous 6D rotation representation (and
  quaternions), SO(3) projection.
* :mod:`geo6d.nn.head` — :class:`Geo6D` (wraps your backbone), :class:`Geo6DHead`,
  :class:`ModelConfig` (every ablation switch).
* :mod:`geo6d.nn.regressor` — a PointNet-style reference regressor and the
  paper's ablation rows (:data:`ABLATIONS`).
* :mod:`geo6d.nn.losses` — ADD / ADD-S + λ·Geo L2, the ADD-loss decomposition.
* :mod:`geo6d.nn.data` — :class:`PoseDataset` (any reader's instances → Geo6D samples),
  :mod:`geo6d.nn.batches` — batch sources;
* :mod:`geo6d.nn.train` — the train loop (seeded, resumable, DDP under torchrun,
  :mod:`geo6d.nn.ddp`) and evaluation.

The study, the command lines and the plots built on these live in :mod:`geo6d.app`.

Minimal use with your own network::

    from geo6d.nn import Geo6D, ModelConfig, Geo6DLoss
    cfg = ModelConfig()                               # full Geo6D inputs + Geo head
    model = Geo6D(my_backbone(cfg.in_channels), feat_dim=128, config=cfg)
    model.fit_normalizer(points, mask, R, t)          # training statistics
    out = model(points, mask)                         # out.R, out.t, out.dabc
    batch["geo_target"] = model.geo_target(points, mask, R, t, out.t0)
    loss, logs = Geo6DLoss.from_config(cfg)(out, batch)
"""
from __future__ import annotations

import importlib
from typing import Any

# Names resolved on first use (PEP 562): ``import geo6d.app.train_cli`` (the command line's parser,
# ``geo6d train --help``) must not import torch; ``from geo6d.nn import Geo6D`` does.
_LAZY = {
    "functional": (".functional", None),
    **{n: (".head", n) for n in ("Geo6D", "Geo6DHead", "Geo6DOutput", "ModelConfig")},
    **{n: (".options", n) for n in ("GEO_TARGETS", "POSE_SOURCES", "HOSTS", "HOST_SPECS")},
    **{n: (".losses", n) for n in ("Geo6DLoss", "add", "add_loss_decomposition", "add_or_adds", "add_s", "adds",
                                   "geo_loss")},
    **{n: (".regressor", n) for n in ("ABLATIONS", "TABLE5", "TABLE6", "PointNetBackbone", "ablation_config",
                                      "build_regressor")},
    **{n: (".rotation", n) for n in ("matrix_to_rotation_6d", "project_to_so3", "quaternion_to_matrix",
                                     "rotation_6d_to_matrix")},
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'geo6d.nn' has no attribute {name!r}")
    module, attr = _LAZY[name]
    mod = importlib.import_module(module, __name__)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value  # resolved once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "functional",
    "Geo6D",
    "Geo6DHead",
    "Geo6DOutput",
    "ModelConfig",
    "GEO_TARGETS",
    "POSE_SOURCES",
    "HOSTS",
    "HOST_SPECS",
    "Geo6DLoss",
    "add",
    "adds",
    "add_s",
    "add_or_adds",
    "add_loss_decomposition",
    "geo_loss",
    "PointNetBackbone",
    "build_regressor",
    "ablation_config",
    "ABLATIONS",
    "TABLE5",
    "TABLE6",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "quaternion_to_matrix",
    "project_to_so3",
]

