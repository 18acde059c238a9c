"""geo6d — Geo6D geometric constraints for direct RGB-D 6D pose regression.

The numpy core (this package) needs only numpy, scipy and numba; the torch
plug-in lives in :mod:`geo6d.nn`, data readers and the renderer in
:mod:`geo6d.readers`.  Conventions: metres, ``x_cam = R a_obj + t``, points
``(N, 3)`` with columns ``x, y, d``; float32 and float64 kept.

The library implements the *corrected* identity of the paper's Eq. (3)
(see :mod:`geo6d.constraints` for the erratum).
"""
from __future__ import annotations

from . import metrics
from .camera import Intrinsics, backproject, project
from .constraints import (
    KINDS,
    DegenerateConfiguration,
    PoseSolution,
    camera_features,
    constraint_residual,
    feature_names,
    object_targets,
    paper_eq3_residual,
    recover_translation,
    solve_pose,
    translation_target,
)
from .reference import STRATEGIES, reference_point
from .robust import RobustPoseSolution, kappa_variance, solve_pose_debiased, solve_pose_robust
from .rotation import orthonormalize
from .sample import PARALLEL_MIN_PIXELS, Sample, Workspace, sample, sample_batch

__version__ = "0.1.0"

__all__ = [
    "metrics",
    "Intrinsics",
    "backproject",
    "project",
    "STRATEGIES",
    "reference_point",
    "KINDS",
    "feature_names",
    "camera_features",
    "object_targets",
    "translation_target",
    "recover_translation",
    "constraint_residual",
    "paper_eq3_residual",
    "PoseSolution",
    "DegenerateConfiguration",
    "solve_pose",
    "solve_pose_robust",
    "solve_pose_debiased",
    "RobustPoseSolution",
    "kappa_variance",
    "orthonormalize",
    "Sample",
    "sample",
    "sample_batch",
    "Workspace",
    "PARALLEL_MIN_PIXELS",
]
