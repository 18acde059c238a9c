"""Two studies, or two learning curves, of one design that differ in one setting.

    python scripts/compare_studies.py A/results.json B/results.json --labels 6D quaternion --out F.md

Two ``geo6d study`` results (one benchmark, data, seeds and budget; ``geo6d.app.study.compare_markdown``
refuses others): their paired difference row by row (issue 22: the host's rotation).  Two
``geo6d study --curve`` results (one benchmark, seeds and scenario; ``geo6d.app.curves.compare_curves``):
how the verdicts at each budget differ (issue 22: does a verdict depend on the code, lr or λ).
``--out`` is written atomically, and a test checks that each committed comparison is the rendering
of its two documents.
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
    ap.add_argument("--claims", action="store_true", help="two studies of any budget: count the paper's claims "
                    "whose verdicts agree (geo6d.app.study.claim_agreement)")
    args = ap.parse_args(argv)
    from geo6d._io import atomic_write_text
    from geo6d.app.curves import compare_curves
    from geo6d.app.study import claim_agreement, compare_markdown

    try:
        a, b = json.loads(args.a.read_text()), json.loads(args.b.read_text())
        curves = ["budgets" in d for d in (a, b)]
        if curves[0] != curves[1]:
            raise ValueError("expected two studies or two learning curves, got one of each")
        if args.claims and curves[0]:
            raise ValueError("expected two studies with --claims, got two learning curves")
        text = (claim_agreement if args.claims else compare_curves if curves[0] else compare_markdown)(a, b, *args.labels)
    except (OSError, ValueError, KeyError) as exc:
        print(f"compare_studies: {exc}", file=sys.stderr)
        return 2
    if args.out:
        atomic_write_text(args.out, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
