"""Do a learning curve's verdicts depend on what changed since an earlier curve of the same design?

    python scripts/compare_curves.py NEW/results.json OLD/results.json --labels new old --out F.md

Both ``results.json`` from ``geo6d study --curve`` of one benchmark, seeds and scenario
(``geo6d.app.curves.compare_curves`` refuses others); ``--out`` is written atomically, and a test
checks that each committed comparison is the rendering of its two documents.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--labels", nargs=2, default=["a", "b"], metavar=("A", "B"))
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    from geo6d._io import atomic_write_text
    from geo6d.app.curves import compare_curves

    try:
        text = compare_curves(json.loads(args.a.read_text()), json.loads(args.b.read_text()), *args.labels)
    except (OSError, ValueError, KeyError) as exc:
        print(f"compare_curves: {exc}", file=sys.stderr)
        return 2
    if args.out:
        atomic_write_text(args.out, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
