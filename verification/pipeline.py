"""The verification runner: :func:`run_all` runs the check groups into a :class:`Report`.

Each group lives in its own module of :mod:`verification.checks` and returns
its :class:`~verification.report.Row` s (see ``python -m verification`` for
the table):

* ``umeyama`` (:mod:`verification.checks.umeyama`) -- the closed form against
  exact answers, scipy's ``Rotation.align_vectors``, Open3D's point-to-point
  estimation; reflections, coplanar and degenerate inputs; batch = loop.
* ``identity`` (:mod:`verification.checks.identity`) -- the sympy proof of
  docs/design.md §3 and the erratum, and the library's residuals on rendered crops.
* ``render`` (:mod:`verification.checks.render`) -- the renderer against the
  mesh, the camera model and a z-buffer of per-object renders.
* ``pipeline`` (:mod:`verification.checks.pipeline`) -- (a) ``object_targets``
  = ΔABC from the renderer's hit points; (b) Umeyama; (c) ``solve_pose``;
  clean and with 1 mm depth noise.
* ``solver`` (:mod:`verification.checks.solver`) -- ``solve_pose`` and
  ``solve_pose_robust`` never answer confidently and wrongly (planes, near-planes, curved crops).
* ``icp`` (:mod:`verification.checks.icp`) -- Open3D ICP from the GT
  perturbed by 10° and 2 cm, and (d) ``solve_pose`` on ICP's correspondences.
* ``real`` (:mod:`verification.checks.real`, with ``data_dir``) -- the frames
  the readers find in ``data_dir`` (:mod:`verification.real_frames`): exactness,
  ICP convergence / annotation agreement, (e) and (e') robust solves.

The synthetic groups run on :func:`verification.cases.synthetic_cases` (drawn from the seed alone);
every group draws its other random choices from its own stream ``default_rng([seed, k])``, k its
index in :data:`CHECKS`, so ``--only G`` runs exactly the cases of the full run.
:mod:`verification.formulas` holds the checks' own ΔABC; :mod:`verification.bounds` the error
models every tolerance comes from.
Every public name of these modules that callers used from here is re-exported.
"""
from __future__ import annotations

import os
import time
from typing import Callable

import numpy as np

from geo6d._progress import progress_bar

from .cases import FAULTS, SYNTHETIC_NOISE, Case, synthetic_cases
from .checks.icp import check_icp
from .checks.identity import check_identity
from .checks.pipeline import check_pipeline
from .checks.real import check_real
from .checks.render import check_render
from .checks.solver import check_solver
from .checks.umeyama import check_umeyama
from .real_frames import RealItem
from .report import Report, Row

__all__ = ["run_all", "Case", "synthetic_cases", "FAULTS", "SYNTHETIC_NOISE", "CHECKS", "RealItem",
           "check_umeyama", "check_identity", "check_render", "check_pipeline", "check_solver", "check_icp",
           "check_real", "group_rng", "FAST_CHECKS"]

#: The check groups, in the order they run.
CHECKS: tuple[str, ...] = ("umeyama", "identity", "render", "pipeline", "solver", "icp", "real")
#: The groups without Open3D ICP or real data: a few seconds a seed (what CI sweeps over seeds).
FAST_CHECKS: tuple[str, ...] = ("umeyama", "identity", "render", "pipeline", "solver")
#: The groups that run on the synthetic crops.
_CASE_GROUPS = ("identity", "render", "pipeline", "solver", "icp")


def group_rng(seed: int, group: str) -> np.random.Generator:
    """The random stream of one check group: the same whichever groups run with it."""
    return np.random.default_rng([seed, CHECKS.index(group)])


def _guard(group: str, fn: Callable[[], list[Row]]) -> list[Row]:
    try:
        return fn()
    except Exception as exc:  # a crashing check is a failed row, not a crashed report
        return [Row(group, f"{group} checks raised", 0, float("nan"), 0, detail=f"{type(exc).__name__}: {exc}")]


def run_all(data_dir: str | os.PathLike | None = None, *, seed: int = 0, fault: str | None = None,
            checks: tuple[str, ...] | None = None, progress: bool | str = False) -> Report:
    """Run every check (``data_dir``: add the real-data checks) and return the :class:`Report`.

    Parameters
    ----------
    data_dir : the ``shared/data`` folder (LM-O + YCB-Video), optional
    seed : seed of every random choice (poses, noise, perturbations)
    fault : one of :data:`FAULTS` to corrupt the synthetic crops on purpose
        (the report must then fail); None for a real run
    checks : subset of :data:`CHECKS` (default: all; "real" needs ``data_dir``)
    progress : a bar over the check groups (:func:`geo6d._progress.progress_bar`)
    """
    t_start = time.perf_counter()
    selected = CHECKS if checks is None else tuple(checks)
    unknown = [c for c in selected if c not in CHECKS]
    if unknown:
        raise ValueError(f"expected 'checks' from {CHECKS}, got {unknown}")
    if fault is not None and fault not in FAULTS:
        raise ValueError(f"expected 'fault' in {FAULTS} or None, got {fault!r}")
    rows: list[Row] = []
    clean = noisy = []
    if any(c in selected for c in _CASE_GROUPS):
        clean = synthetic_cases(seed, fault=fault)
        noisy = synthetic_cases(seed, depth_noise=SYNTHETIC_NOISE, missing_fraction=0.05, fault=fault)
    groups = {
        "umeyama": lambda: check_umeyama(group_rng(seed, "umeyama")),
        "identity": lambda: check_identity(clean),
        "render": lambda: check_render(clean),
        "pipeline": lambda: check_pipeline(clean, noisy),
        "solver": lambda: check_solver(clean + noisy, group_rng(seed, "solver")),
        "icp": lambda: check_icp(clean, noisy, group_rng(seed, "icp")),
    }
    if data_dir is not None:
        data_dir = os.fspath(data_dir)
        groups["real"] = ((lambda: check_real(data_dir, group_rng(seed, "real"))) if os.path.isdir(data_dir) else
                          (lambda: [Row("real", "real data", 0, float("nan"), 0,
                                        detail=f"--data {data_dir!r} is not a folder")]))
    todo = [g for g in groups if g in selected]
    for g in progress_bar(todo, total=len(todo), desc="verify", unit="group", progress=progress):
        rows += _guard(g, groups[g])
    meta = {"seed": seed, "data_dir": None if data_dir is None else str(data_dir), "fault": fault,
            "synthetic_crops": len(clean), "synthetic_noise_m": SYNTHETIC_NOISE}
    return Report(rows, time.perf_counter() - t_start, meta)
