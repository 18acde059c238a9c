"""``geo6d demo``: the README's main job, on embedded data only.

1. Render a procedural asymmetric object (the L-block) at a known pose with
   the CPU renderer, back-project its visible depth and compute the Geo6D
   inputs and targets for every reference strategy.
2. Check the corrected identity (and show the printed Eq. 3 failing), then
   recover the pose with the closed-form solver, exactly and with noise.
3. Run the verification report (``geo6d verify``).
4. Run a short quick study of the regressor (``geo6d study --quick`` in
   miniature) unless ``--no-study``.

Exit status is non-zero when any check fails.

It combines the core, the renderer (:mod:`geo6d.data`), :mod:`verification` and the torch
study (:mod:`geo6d.nn.study`), hence its place in the application layer :mod:`geo6d.app`;
the last two are imported only when their section runs.  ``geo6d.demo`` is its old name,
kept importable.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from geo6d.camera import LINEMOD_K

__all__ = ["register", "run_core_demo"]

_K = LINEMOD_K.copy()  # the LineMOD focal lengths, on a 128 × 128 crop centred at (64, 64)
_K[:2, 2] = 64.0


def _rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    from scipy.spatial.transform import Rotation

    return float(np.rad2deg(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec())))


def run_core_demo(seed: int = 0, out=print) -> bool:
    """Section 1–2 of the demo; returns True when every check passed."""
    from scipy.spatial.transform import Rotation

    import geo6d
    from geo6d.data.objects import procedural_object
    from geo6d.data.render import render

    mesh = procedural_object("lblock")
    R = Rotation.from_euler("xyz", [35.0, -20.0, 60.0], degrees=True).as_matrix()
    t = np.array([0.012, -0.008, 0.75])
    img = render([mesh], [(R, t)], _K, 128, 128, depth_noise=0.0)
    mask = img.labels == 0
    out(f"object: procedural '{mesh.name}' (asymmetric, diameter {mesh.diameter * 100:.1f} cm), "
        f"t = {np.round(t, 3).tolist()} m, 128x128 crop, LineMOD focal length")
    s = geo6d.sample(img.depth, _K, mask, R, t)
    out(f"valid points: {s.n_points}; input channels: {', '.join(s.feature_names)}")
    ok = True
    out("")
    out(f"{'strategy':<26}{'t0 (m)':<30}{'max |identity residual|':>24}{'printed Eq.3':>14}")
    u, v = s.pixels[:, 0], s.pixels[:, 1]
    roi = (u.min(), v.min(), u.max(), v.max())  # the mask's bounding box, both ends inclusive
    for strategy in geo6d.STRATEGIES:
        t0 = geo6d.reference_point(s.points, strategy, roi=roi, K=_K)
        q = geo6d.object_targets(s.points, R, t, t0)
        res = float(np.abs(geo6d.constraint_residual(s.points, t0, q, R, t)).max())
        printed = float(np.abs(geo6d.paper_eq3_residual(s.points, t0, q, R, t)).max())
        ok &= res < 1e-12 and printed > 1e-3
        out(f"{strategy:<26}{str(np.round(t0, 4).tolist()):<30}{res:>24.2e}{printed:>14.2f}")
    out("")
    out(f"{'solve_pose on ΔABC':<30}{'rot err (deg)':>16}{'trans err (mm)':>16}{'rms':>12}")
    # one noise direction, scaled: the error should grow linearly with the noise
    direction = np.random.default_rng(seed).standard_normal(s.targets.shape) * float(np.abs(s.targets).mean())
    for label, noise in (("exact", 0.0), ("noise 1% of |ΔABC|", 0.01), ("noise 5% of |ΔABC|", 0.05)):
        q = s.targets + noise * direction
        sol = geo6d.solve_pose(s.points, s.t0, q)
        re, te = _rot_err_deg(sol.R, R), float(np.linalg.norm(sol.t - t) * 1e3)
        if noise == 0.0:
            ok &= re < 1e-5 and te < 1e-6
        out(f"{label:<30}{re:>16.2e}{te:>16.3e}{sol.rms:>12.2e}")
    return bool(ok)


def _run(args: argparse.Namespace) -> int:
    if args.seed < 0:  # numpy's generators take seeds ≥ 0: fail before the demo starts, not halfway
        raise ValueError(f"expected a non-negative --seed, got {args.seed}")
    # the optional dependencies, before the first line of output (not half-way through the demo)
    import importlib.util

    for module in ("open3d", "sympy") + (() if args.no_study else ("torch",)):
        if importlib.util.find_spec(module) is None:
            raise ModuleNotFoundError(f"No module named {module!r}", name=module)
    t_start = time.perf_counter()
    print("== geo6d demo: Geo6D features, the corrected identity and its closed-form pose ==")
    ok = run_core_demo(args.seed)
    print("\n== verification report (geo6d verify) ==")
    from verification import run_all

    report = run_all()
    print(report.format())
    ok &= report.ok
    if not args.no_study:
        print("\n== quick study: does Geo6D help a small direct regressor? ==")
        from geo6d.nn.study import quick_study

        table = quick_study(seed=args.seed)
        print(table)
    print(f"\n{'all checks passed' if ok else 'SOME CHECKS FAILED'} ({time.perf_counter() - t_start:.0f} s)")
    return 0 if ok else 1


def register(subparsers) -> None:
    p = subparsers.add_parser("demo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-study", action="store_true", help="skip the quick training study")
    p.set_defaults(func=_run)
