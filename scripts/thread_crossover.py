"""Where ``sample(..., threads=2)`` starts to pay: serial against the split at 8k–64k points.

    python scripts/thread_crossover.py [--repeat 21]

The split is forced for every size (``PARALLEL_MIN_PIXELS`` set to 0 in this process only), so the
rows below the calibrated threshold show what it would cost there; the crops are
``benchmarks.bench_features.make_crop`` (float32, with a pose), timed interleaved by
``benchmarks.harness.timeit_many``.  The source of the figures that set ``geo6d.PARALLEL_MIN_PIXELS``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import geo6d  # noqa: E402
from benchmarks.bench_features import K, make_crop  # noqa: E402
from benchmarks.harness import timeit_many  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=21)
    args = ap.parse_args(argv)
    sample_module = importlib.import_module("geo6d.sample")
    sample_module.PARALLEL_MIN_PIXELS = 0
    print(f"calibrated PARALLEL_MIN_PIXELS = {geo6d.PARALLEL_MIN_PIXELS}; split forced here")
    for n in (8_192, 16_384, 32_768, 49_152, 65_536):
        depth, mask, R, t = make_crop(n)
        s = timeit_many({"serial": lambda: geo6d.sample(depth, K, mask, R, t),
                         "threads=2": lambda: geo6d.sample(depth, K, mask, R, t, threads=2)},
                        repeat=args.repeat, min_time=0.05)
        print(f"{n:>6} points: serial {s['serial'] * 1e6:6.0f} µs, threads=2 {s['threads=2'] * 1e6:6.0f} µs, "
              f"speed-up {s['serial'] / s['threads=2']:.2f}×")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
