"""6D-pose metrics that agree with the field's reference toolboxes.

All lengths are in **metres** (convert BOP's millimetres first).  Poses map
model points into the camera: ``x = R p + t``.  Every pose function accepts a
single pose (``R`` (3, 3), ``t`` (3,)) and returns a float, or a batch
(``R`` (B, 3, 3), ``t`` (B, 3); an unbatched argument is shared by the whole
batch) and returns a (B,) array in the inputs' float dtype.

Pose errors
-----------
* :func:`add` — ADD (Hinterstoisser et al., ACCV 2012):
  ``mean_i ||(R̂ p_i + t̂) − (R̄ p_i + t̄)||``.
* :func:`adds` — ADD-S, a mean of nearest-neighbour distances.  The field uses
  **two directions, which give different numbers**:

  - ``"gt_to_pred"`` (default): for each ground-truth-posed model point the
    nearest estimated-posed point, ``mean_i min_j ||(R̄ p_i + t̄) − (R̂ p_j + t̂)||``.
    This is the PoseCNN paper, the YCB-Video toolbox, bop_toolkit
    ``pose_error.adi`` and the PVN3D/FFB6D ports;
  - ``"pred_to_gt"``: for each estimated point the nearest ground-truth point,
    ``mean_i min_j ||(R̂ p_i + t̂) − (R̄ p_j + t̄)||`` — the Geo6D paper's
    printed formula and the DenseFusion (LineMOD) / ES6D / Geo6D evaluators.

  One exact spatial index of the model (:class:`ModelIndex`, cached per model
  by :func:`model_index`) serves every pose: the other posed copy is mapped
  into the object frame of the pose whose points are searched.
* :func:`add_s` — ADD(S): ADD-S for symmetric objects, ADD otherwise; which
  objects are symmetric depends on the source: see the tables below.
* :func:`rotation_error_deg`, :func:`translation_error`,
  :func:`add_loss_decomposition` (the paper's Eq. 7).

Scores
------
* :func:`accuracy` — LineMOD / LM-O: fraction with error < ``fraction`` ×
  diameter (strict); :func:`diameter` — exact largest pairwise distance.
* :func:`auc_vocap` — the YCB-Video toolbox's AUC (VOCap), in percent;
  :func:`auc_exact` — the true area under the accuracy–threshold curve;
  :func:`fraction_below` — the "< 2 cm" column.
* With ``labels=`` each returns a :class:`Summary`: per object, the pooled
  value over all samples (``pooled``: YCB-Video's "ALL", what papers report)
  and the mean over objects (``class_mean``: LineMOD's "Average").
* :func:`report` — the paper's table formats as a string.

BOP19 (:mod:`geo6d.metrics.bop19`)
----------------------------------
* :func:`mssd`, :func:`mspd` — maximum symmetry-aware surface / projection distance (over
  the object's discretised symmetries); :func:`vsd` — visible surface discrepancy on
  rendered depth maps (the rendering is :mod:`geo6d.app.scoring`'s, so this package never
  imports Open3D); :func:`bop_recall`, :func:`average_recall` — BOP's recalls and AR with
  the BOP19 threshold sets (:func:`mssd_thresholds`, :func:`mspd_thresholds`, :data:`VSD_TAUS`,
  :data:`VSD_THRESHOLDS`).
"""
from __future__ import annotations

from geo6d.metrics import _kernels  # noqa: F401  (geo6d.metrics._kernels stays importable)
from geo6d.metrics._index import ModelIndex, model_index
from geo6d.metrics.errors import (
    DIRECTIONS,
    AddLossParts,
    add,
    add_loss_decomposition,
    add_s,
    adds,
    rotation_error_deg,
    translation_error,
)
from geo6d.metrics import bop19
from geo6d.metrics.bop19 import *  # noqa: F401,F403  (its __all__: mssd, mspd, vsd, bop_recall, ...)
from geo6d.metrics.reporting import report
from geo6d.metrics.scores import (
    Summary,
    accuracy,
    auc_exact,
    auc_vocap,
    diameter,
    fraction_below,
)
from geo6d.metrics.symmetry import (
    LINEMOD_SYMMETRIC,
    LM_BOP_SYMMETRIC,
    LMO_BOP_SYMMETRIC,
    SYMMETRY_TABLES,
    YCBV_BOP_SYMMETRIC,
    YCBV_POSECNN_SYMMETRIC,
    SymmetryTable,
)

__all__ = [
    "ModelIndex",
    "model_index",
    "add",
    "adds",
    "add_s",
    "DIRECTIONS",
    "SymmetryTable",
    "LINEMOD_SYMMETRIC",
    "LM_BOP_SYMMETRIC",
    "LMO_BOP_SYMMETRIC",
    "YCBV_POSECNN_SYMMETRIC",
    "YCBV_BOP_SYMMETRIC",
    "SYMMETRY_TABLES",
    "diameter",
    "Summary",
    "accuracy",
    "auc_vocap",
    "auc_exact",
    "fraction_below",
    "rotation_error_deg",
    "translation_error",
    "AddLossParts",
    "add_loss_decomposition",
    "report",
    *bop19.__all__,
]
