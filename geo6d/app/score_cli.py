"""``geo6d score``: score a BOP19 results CSV against a BOP dataset (ADD(S), MSSD, MSPD, VSD, AR).

Example::

    geo6d score results.csv --bop-root lmo --out report.json

The definitions and the estimate selection are those of :mod:`geo6d.app.scoring`.
Defaults follow the BOP evaluation: the targets of ``ROOT/test_targets_bop19.json`` when
the file exists (else every GT instance with ``visib_fract ≥ 0.1``) and the models of
``ROOT/models_eval`` when the folder exists (else ``ROOT/models``).  The report JSON is
written atomically (:func:`geo6d._io.atomic_write_text`).
"""
from __future__ import annotations

import json
import os

__all__ = ["register", "run_score"]

TARGETS_FILE = "test_targets_bop19.json"


def register(subparsers) -> None:
    """Add the ``score`` sub-command to the ``geo6d`` CLI."""
    p = subparsers.add_parser(
        "score",
        description="Score any method's BOP19 results CSV against the ground truth of a BOP dataset, "
                    "as the BOP 2019 evaluation does (best-scored estimates per target, missing ones fail).")
    p.add_argument("results", metavar="RESULTS.csv", help="BOP19 results file (scene_id,im_id,obj_id,score,R,t,time)")
    p.add_argument("--bop-root", metavar="DIR", required=True, help="BOP dataset folder")
    p.add_argument("--bop-split", default="test", help="BOP split folder (default: test)")
    p.add_argument("--targets", metavar="FILE", help=f"targets JSON (default: ROOT/{TARGETS_FILE} if present, "
                   "else every GT instance with visib_fract >= 0.1)")
    p.add_argument("--models-dir", default=None, help="models folder (default: models_eval if present, else models)")
    p.add_argument("--mask-dir", default="mask_visib", help="visible-mask folder of the dataset (default: mask_visib)")
    p.add_argument("--no-vsd", action="store_true",
                   help="skip VSD (no rendering, no depth needed); AR is then not given")
    p.add_argument("--orthonormalize", action="store_true",
                   help="score the nearest rotations of the GT and the estimates (default: as stored, as the "
                        "official BOP evaluation does; a different number)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", metavar="report.json", help="write the full report (per-target errors) here")
    p.set_defaults(func=run_score)


def _unused(rows, ds, res) -> list[str]:
    """Why estimates were not used, by reason: a scene or image the dataset does not have, an
    object that is not a target of its image, or beyond the best-scored ones of a target."""
    unused = res.n_results - res.n_considered
    if not unused:
        return []
    scenes = set(ds.scene_ids())
    images = {s: set(ds.image_ids(s)) for s in {r.scene_id for r in rows} & scenes}
    targets = {(t.scene_id, t.im_id, t.obj_id) for t in res.targets} | {s[:3] for s in res.skipped}
    no_scene = sorted({r.scene_id for r in rows if r.scene_id not in scenes})
    no_image = sum(r.scene_id in scenes and r.im_id not in images[r.scene_id] for r in rows)
    not_target = sum(r.scene_id in scenes and r.im_id in images[r.scene_id]
                     and (r.scene_id, r.im_id, r.obj_id) not in targets for r in rows)
    out = []
    if no_scene:
        n = sum(r.scene_id in no_scene for r in rows)
        out.append(f"{n} estimate(s) not used: scene id(s) {', '.join(map(str, no_scene[:5]))} not in the dataset's "
                   f"{ds.split} split")
    if no_image:
        out.append(f"{no_image} estimate(s) not used: image id not in its scene")
    if not_target:
        out.append(f"{not_target} estimate(s) not used: the object is not a target of its image")
    rest = unused - sum(r.scene_id in no_scene for r in rows) - no_image - not_target
    if rest > 0:
        out.append(f"{rest} estimate(s) not used: not among the best-scored of a target (or of a skipped one)")
    return out


def run_score(args) -> int:
    """Entry point of ``geo6d score``; bad input raises (the main CLI prints one ``error:`` line, exit 2)."""
    from geo6d._io import atomic_write_text

    from ..readers.bop import BopDataset
    from ..readers.bop_results import read_results
    from ..readers.images import DataFileError
    from .scoring import score_results

    root = args.bop_root
    if not os.path.isdir(root):
        raise DataFileError(root, "expected a BOP dataset folder, got no such folder")
    if args.out:  # before the scoring, not after it
        from geo6d._io import check_output_file

        check_output_file(args.out, "--out")
    models_dir = args.models_dir
    if models_dir is None:
        models_dir = "models_eval" if os.path.isdir(os.path.join(root, "models_eval")) else "models"
    targets = args.targets
    if targets is None and os.path.isfile(os.path.join(root, TARGETS_FILE)):
        targets = os.path.join(root, TARGETS_FILE)
    rows = read_results(args.results)
    ds = BopDataset(root, args.bop_split, mask_dir=args.mask_dir, models_dir=models_dir, with_rgb=False)
    print(f"[score] {args.results}: {len(rows)} estimate(s); models: {models_dir}; targets: "
          f"{targets if targets is not None else 'GT instances with visib_fract >= 0.1'}")
    progress = not args.no_progress
    res = score_results(rows, ds, targets=targets, vsd=not args.no_vsd, orthonormalize=args.orthonormalize,
                        progress=progress)
    print(res.table())
    for line in _unused(rows, ds, res):
        print(f"[score] {line}")
    if args.out:
        atomic_write_text(args.out, json.dumps(res.to_dict(), indent=1) + "\n")
        print(f"[score] wrote {args.out}")
    return 0
