"""``geo6d verify`` / ``python -m verification``: run every check, print the table.

Exit status 0 when every row passes, 1 when any fails, 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import sys

__all__ = ["register", "add_arguments", "run", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .pipeline import CHECKS, FAULTS

    parser.add_argument("--data", metavar="DIR", default=None,
                        help="shared data folder (lmo/, ycbv_original/): adds the real-data checks")
    parser.add_argument("--json", metavar="PATH", default=None, help="also write the report as JSON (atomically)")
    parser.add_argument("--seed", type=int, default=0, help="seed of poses, noise and perturbations (default 0)")
    parser.add_argument("--only", metavar="GROUP", action="append", choices=CHECKS, default=None,
                        help=f"run only this group (repeatable): {', '.join(CHECKS)}")
    parser.add_argument("--details", action="store_true", help="print every row's detail line (fitness, RMSE, ...)")
    parser.add_argument("--no-color", action="store_true", help="plain table without ANSI colours")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar over the check groups (also off when stderr is not a terminal)")
    parser.add_argument("--inject-fault", choices=FAULTS, default=None,
                        help="self-test: corrupt the synthetic crops on purpose (the run must fail)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .pipeline import run_all

    if args.data is not None and not Path(args.data).is_dir():  # before the synthetic checks run
        raise ValueError(f"expected --data as the shared data folder (with lmo/, ycbv_original/), got {args.data}, "
                         "which is not a folder")
    if args.seed < 0:
        raise ValueError(f"expected a non-negative --seed, got {args.seed}")
    if args.json:  # before the run, not after it
        from geo6d._io import check_output_file

        check_output_file(args.json, "--json")
    report = run_all(args.data, seed=args.seed, fault=args.inject_fault,
                     checks=None if not args.only else tuple(args.only), progress=not args.no_progress)
    print(report.format(color=False if args.no_color else None))
    if args.details:
        print(report.details())
    if args.json:
        report.write_json(args.json)
        print(f"report written to {args.json}")
    return 0 if report.ok else 1


def register(subparsers) -> None:
    """Add the ``verify`` subcommand to the ``geo6d`` CLI."""
    p = subparsers.add_parser("verify", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m verification", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except ValueError as exc:  # bad input, one line (as geo6d verify)
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
