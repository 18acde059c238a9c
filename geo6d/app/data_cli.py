"""``geo6d features``: one frame's Geo6D samples from a BOP or YCB-Video folder, printed or saved.

Examples::

    geo6d features --bop-root lmo --scene 2 --image 3 --mask-dir mask_visib_derived --out f.npz
    geo6d features --ycbv-root ycbv_original --ycbv-frames 0000/000001

The ``.npz`` (written atomically: temporary file + ``os.replace``) holds, for
the K kept instances in order, ``points_k`` (N, 3) m, ``pixels_k`` (N, 2)
(u, v), ``inputs_k`` (N, C), ``targets_k`` (N, 3), ``rgb_k`` (N, 3) in [0, 1],
``t0_k``, ``translation_target_k``, ``R_k``, ``t_k`` (m), ``symmetries_k``
(S, 4, 4) m; and the per-frame arrays ``obj_id``, ``gt_index``, ``n_points``,
``diameter`` (m), ``symmetric`` (K,), ``K`` (3, 3), ``feature_names``,
``kind``, ``strategy``, ``frame`` and ``skipped`` (one line per skipped
instance: "gt_index obj_id reason: detail").
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from .reader_flags import add_reader_flags, reader_from_args

__all__ = ["register", "run_features", "write_npz_atomic"]


def register(subparsers) -> None:
    """Add the ``features`` sub-command to the ``geo6d`` CLI."""
    p = subparsers.add_parser(
        "features",
        description="Geo6D inputs and targets for every visible instance of one RGB-D frame.")
    add_reader_flags(p, required=True)
    p.add_argument("--min-points", type=int, default=32, help="skip instances with fewer valid depth pixels")
    p.add_argument("--strategy", default="mean", help="reference-point strategy (default: mean)")
    p.add_argument("--kind", default="geo6d", help="feature kind: geo6d, offset, absolute (default: geo6d)")
    p.add_argument("--exact", action="store_true", help="append the exact κ channel to the inputs")
    p.add_argument("--float32", action="store_true", help="compute in float32 (default float64)")
    p.add_argument("--out", metavar="F.npz", help="write the samples here (otherwise only a summary is printed)")
    p.set_defaults(func=run_features)


def write_npz_atomic(path: str, arrays: dict) -> None:
    """``np.savez`` of ``arrays`` to ``path``, atomically (:func:`geo6d._io.atomic_write_bytes`)."""
    import io

    from geo6d._io import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _collect(args):
    from ..readers.registry import open_reader, reader_class, selected_frames

    name, root, options = reader_from_args(args)
    common = dict(min_points=args.min_points, strategy=args.strategy, kind=args.kind, exact=args.exact,
                  dtype=np.float32 if args.float32 else np.float64)
    ds = open_reader(name, root, options, **common)
    choose = ", ".join(o.flag for o in reader_class(name).OPTIONS if o.many)
    try:
        frames = selected_frames(ds, options)
    except (OSError, ValueError) as exc:
        raise ValueError(f"expected one frame, chosen by {choose}, got: {exc}") from exc
    if len(frames) != 1:
        raise ValueError(f"expected one frame, chosen by {choose}, got {len(frames)}")
    return ds, ds.frame_instances(frames[0]), frames[0]


def run_features(args) -> int:
    """Entry point of ``geo6d features``; returns the exit code (0 ok, 2 bad input or data)."""
    from ..readers.images import DataFileError

    from geo6d._io import check_output_file

    try:
        if args.out:  # before the frame is read
            check_output_file(args.out, "--out")
        ds, insts, frame = _collect(args)
    except (DataFileError, ValueError, TypeError) as exc:
        print(f"geo6d features: error: {exc}", file=sys.stderr)
        return 2
    print(f"{frame}: {len(insts)} instance(s) kept, {len(ds.skipped)} skipped")
    print(f"{'gt':>3} {'obj':>4} {'points':>7} {'t0_z [m]':>9} {'t_z [m]':>8} {'sym':>4}")
    for i in insts:
        print(f"{i.gt_index:>3} {i.obj_id:>4} {i.sample.n_points:>7} {float(i.sample.t0[2]):>9.4f} "
              f"{float(i.t[2]):>8.4f} {len(i.symmetries):>4}")
    skipped = [f"{s.gt_index} {s.obj_id} {s.reason}: {s.detail}" for s in ds.skipped]
    for line in skipped:
        print(f"  skipped {line}")
    if args.out:
        arrays = dict(
            obj_id=np.array([i.obj_id for i in insts], dtype=np.int64),
            gt_index=np.array([i.gt_index for i in insts], dtype=np.int64),
            n_points=np.array([i.sample.n_points for i in insts], dtype=np.int64),
            diameter=np.array([i.diameter for i in insts], dtype=np.float64),
            symmetric=np.array([i.symmetric for i in insts], dtype=bool),
            K=insts[0].K if insts else np.full((3, 3), np.nan),
            feature_names=np.array(insts[0].sample.feature_names if insts else [], dtype=str),
            kind=np.array(args.kind), strategy=np.array(args.strategy), frame=np.array(frame),
            skipped=np.array(skipped, dtype=str),
        )
        for k, i in enumerate(insts):
            s = i.sample
            arrays.update({f"points_{k}": s.points, f"pixels_{k}": s.pixels, f"inputs_{k}": s.inputs,
                           f"targets_{k}": s.targets, f"t0_{k}": s.t0,
                           f"translation_target_{k}": s.translation_target, f"R_{k}": s.R, f"t_{k}": s.t,
                           f"symmetries_{k}": i.symmetries})
            if i.rgb is not None:
                arrays[f"rgb_{k}"] = i.rgb
        try:
            write_npz_atomic(args.out, arrays)
        except OSError as exc:
            print(f"geo6d features: error: cannot write {args.out}: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {args.out}")
    return 0


def main(argv=None) -> int:  # for ``python -m geo6d.app.data_cli`` while geo6d.cli is not there
    parser = argparse.ArgumentParser(prog="geo6d")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
