"""Render benchmarks/README.md (tables + target verdicts) and scaling.png from results."""
from __future__ import annotations

from pathlib import Path

from .harness import write_text_atomic


def _us(s: float) -> str:
    return f"{s * 1e6:,.0f} µs" if s < 0.1 else f"{s * 1e3:,.1f} ms"


def _verdict(ok: bool) -> str:
    return "met" if ok else "**missed**"


PAR = "geo6d, threads=2"
BATCH = ("sample_batch, 1 thread", "sample_batch, 2 threads",
         "sample_batch + Workspace, 1 thread", "sample_batch + Workspace, 2 threads")
FRESH_FLOOR = "floor (fresh copy of the batch's bytes)"


def _batch_speedups(bt: dict) -> tuple[float, float]:
    """(fresh memory, reused Workspace) speed-ups of sample_batch on 2 threads over 1."""
    s = bt["seconds"]
    return s[BATCH[0]] / s[BATCH[1]], s[BATCH[2]] / s[BATCH[3]]


def _features(r: dict, lines: list[str], targets: list[str]) -> None:
    impls = list(r["rows"][0]["seconds"])
    lines += ["## Feature extraction, one crop (float32)", "",
              "Back-projection + reference point (mean) + 7 Geo6D input channels + ΔABC targets. "
              "`geo6d` is the default call (serial); "
              f"`{PAR}` splits crops of ≥ 8192 mask pixels over both cores.", "",
              "| N | " + " | ".join(impls) + " | numpy / geo6d | numpy / threads=2 | torch / geo6d | geo6d / floor "
              "| threads=2 / floor |",
              "|---:|" + "---:|" * (len(impls) + 5)]
    for row in r["rows"]:
        s = row["seconds"]
        lines.append(f"| {row['n']:,} | " + " | ".join(_us(s[k]) for k in impls)
                     + f" | {s['numpy'] / s['geo6d']:.1f}× | {s['numpy'] / s[PAR]:.1f}× "
                     f"| {s['torch'] / s['geo6d']:.1f}× | {s['geo6d'] / s['floor']:.1f}× | {s[PAR] / s['floor']:.1f}× |")
    at = {row["n"]: row["seconds"] for row in r["rows"]}.get(16_384)
    if at:
        a, b, c = at["numpy"] / at["geo6d"], at["torch"] / at["geo6d"], at["geo6d"] / at["floor"]
        a2, c2 = at["numpy"] / at[PAR], at[PAR] / at["floor"]
        targets.append(f"| features N=16k vs numpy | ≥ 8× | {a:.1f}× (threads=2: {a2:.1f}×) | {_verdict(a >= 8)} |")
        targets.append(f"| features N=16k vs torch CPU | ≥ 2× | {b:.1f}× | {_verdict(b >= 2)} |")
        targets.append(f"| features N=16k vs memory floor | ≤ 2.5× | threads=2: {c2:.1f}× (default, serial: {c:.1f}×) "
                       f"| {_verdict(c2 <= 2.5)} (threads=2) |")
    k1 = {row["n"]: row["seconds"] for row in r["rows"]}.get(1_024)
    if "fixed" in r:
        fx = r["fixed"]["seconds"]
        lines += ["", f"Fixed cost per call ({r['fixed']['n']}-point crop): {_us(fx['with pose'])} with a pose, "
                  f"{_us(fx['no pose'])} without (validation, allocation, dispatch, the result object).", ""]
        targets.append(f"| fixed cost of `sample` ({r['fixed']['n']} points, with a pose) | ≤ 15 µs | "
                       f"{_us(fx['with pose'])} | {_verdict(fx['with pose'] <= 15e-6)} |")
    if k1:
        targets.append(f"| `sample` at 1k points | ≤ 30 µs | {_us(k1['geo6d'])} | {_verdict(k1['geo6d'] <= 30e-6)} |")
    bt = r["batch"]
    fresh, reused = _batch_speedups(bt)
    lines += ["", f"### Batch driver: {bt['crops']} crops of {bt['n']:,} points "
              f"({bt['bytes_out'] / 1e6:.0f} MB of outputs per call)", "",
              "| implementation | time per call | per crop |", "|---|---:|---:|"]
    for k, v in bt["seconds"].items():
        lines.append(f"| {k} | {_us(v)} | {_us(v / bt['crops'])} |")
    at_floor = bt["seconds"][BATCH[1]] / bt["seconds"][FRESH_FLOOR]
    lines += ["", f"Speed-up of `sample_batch` on 2 threads over 1: {reused:.2f}× writing into a reused "
              f"`Workspace` (a data loader's loop), {fresh:.2f}× into fresh memory, where 2 threads take "
              f"{at_floor:.2f}× the time of merely copying the outputs' bytes into fresh memory"
              + (": the kernel zeroing new pages on first touch, not the extraction, sets that pace."
                 if 0.8 <= at_floor <= 1.3 else "."), ""]
    if "contention" in r:
        c = r["contention"]
        lines += [f"Under contention (another process keeping one core busy), one crop of {c['n']:,} points: "
                  f"{_us(c['seconds'][PAR])} with threads=2, {_us(c['seconds']['geo6d'])} serial. A crop split "
                  "over threads waits for its slowest thread, and on a shared core that is a scheduler time "
                  "slice: this is why `sample` is serial by default.", ""]
    targets.append(f"| batch driver, 2 threads vs 1 (reused Workspace) | > 1.2× (uses both cores) | {reused:.2f}× "
                   f"(fresh memory: {fresh:.2f}×, {at_floor:.2f}× its floor) | {_verdict(reused > 1.2)} |")


def _adds(r: dict, lines: list[str], targets: list[str]) -> None:
    impls = list(r["rows"][0]["seconds"])
    lines += ["## ADD-S over B poses × m model points", "",
              "| B | m | " + " | ".join(impls) + " | cKDTree-per-pose / geo6d | torch cdist / geo6d |",
              "|---:|---:|" + "---:|" * (len(impls) + 2)]
    for row in r["rows"]:
        s = row["seconds"]
        k = s["scipy cKDTree per pose"] / s["geo6d"]
        c = s["torch cdist"] / s["geo6d"]
        lines.append(f"| {row['b']} | {row['m']} | " + " | ".join(_us(s[k_]) for k_ in impls) + f" | {k:.1f}× | {c:.1f}× |")
        if row["b"] == 1000:
            targets.append(f"| ADD-S B=1000 m={row['m']} vs cKDTree per pose | ≥ 10× | {k:.1f}× | {_verdict(k >= 10)} |")
            targets.append(f"| ADD-S B=1000 m={row['m']} vs torch cdist | > 1× | {c:.1f}× | {_verdict(c > 1)} |")
    lines.append("")
    if r.get("real"):
        lines += ["### Real models, warm (the index built in the warm-up)", "",
                  "| model | m | B | geo6d | scipy cKDTree per pose | cKDTree-per-pose / geo6d |",
                  "|---|---:|---:|---:|---:|---:|"]
        for row in r["real"]:
            s = row["seconds"]
            lines.append(f"| {row['set']} ({row['model']}) | {row['m']:,} | {row['b']} | {_us(s['geo6d'])} | "
                         f"{_us(s['scipy cKDTree per pose'])} | {s['scipy cKDTree per pose'] / s['geo6d']:.1f}× |")
        lines.append("")
    if r.get("cold"):
        _adds_cold(r["cold"], r.get("started"), lines, targets)


def _adds_cold(c: dict, started: str | None, lines: list[str], targets: list[str]) -> None:
    """The cold-start table of the ADD-S benchmark (fresh processes)."""
    def sec(v):
        return "–" if v is None else f"{v:.2f} s"

    lines += [f"### Real models, cold: the first call in a fresh process (B = {c['b']})", "",
              "Each cell is the median over fresh processes (`subprocess`; the implementations' processes "
              f"alternate, {c['repeat']} each, {c['empty_cache_repeat']} with an empty numba cache)"
              + (f", run on {started} by `python -m benchmarks.bench_adds`" if started else "") + ". "
              "*import + first calls* is `import geo6d` (or `from scipy.spatial import cKDTree`) plus the "
              "first ADD-S call on each model in turn; geo6d's first call loads its kernels from the numba "
              "cache (or compiles them: *empty numba cache*) and builds the model's index. *later calls*: "
              "the same calls again in that process.", "",
              "| models | implementation | import | first calls | import + first calls | later calls | "
              "cKDTree / this (import + first) |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for name, st in c["sets"].items():
        ms = st["models"]
        desc = f"{name} ({len(ms)} models, {sum(ms.values()):,} points)" if len(ms) > 1 else \
            f"{name} ({next(iter(ms.values())):,} points)"
        base = st["seconds"]["scipy cKDTree per pose"]["import_and_first_s"]
        for impl, v in st["seconds"].items():
            if not v["processes"]:
                continue
            lines.append(f"| {desc} | {impl} | {sec(v['import_s'])} | {sec(v['first_calls_s'])} | "
                         f"{sec(v['import_and_first_s'])} | {sec(v['later_calls_s'])} | "
                         f"{base / v['import_and_first_s']:.2f}× |")
        ratio = base / st["seconds"]["geo6d"]["import_and_first_s"]
        targets.append(f"| ADD-S cold process, {name}, B={c['b']}: import + first call vs cKDTree per pose "
                       f"| > 1× | {ratio:.2f}× | {_verdict(ratio > 1)} |")
    lines.append("")


def _pose(r: dict, lines: list[str], targets: list[str]) -> None:
    rows = r["umeyama"]
    impls = list(rows[0]["seconds"])
    lines += ["## Umeyama / Kabsch over B problems (N = 500)", "",
              "| B | " + " | ".join(impls) + " |", "|---:|" + "---:|" * len(impls)]
    for row in rows:
        lines.append(f"| {row['b']} | " + " | ".join(_us(row["seconds"][k]) for k in impls) + " |")
    last = rows[-1]["seconds"]
    ours = last[impls[0]]
    for other in impls[1:]:
        targets.append(f"| Umeyama B={rows[-1]['b']} vs {other} | > 1× | {last[other] / ours:.1f}× | {_verdict(last[other] > ours)} |")
    one = next((row["seconds"] for row in rows if row["b"] == 1), None)
    if one is not None:
        ratio = one["open3d loop"] / one[impls[0]]
        targets.append(f"| Umeyama B=1 vs Open3D (issue 20) | ≥ 1× | {ratio:.2f}× | {_verdict(ratio >= 1)} |")
    lines += ["", "## solve_pose for one crop vs Umeyama on the same N", "",
              "| N | solve_pose | umeyama | ratio |", "|---:|---:|---:|---:|"]
    worst = 0.0
    for row in r["solve_pose"]:
        s = row["seconds"]
        ratio = s["solve_pose"] / s["umeyama (same N)"]
        worst = max(worst, ratio, 1 / ratio)
        lines.append(f"| {row['n']:,} | {_us(s['solve_pose'])} | {_us(s['umeyama (same N)'])} | {ratio:.2f} |")
    targets.append(f"| solve_pose vs Umeyama, same N | same order (within 10×) | worst {worst:.1f}× | {_verdict(worst <= 10)} |")
    lines.append("")


def _training(r: dict, lines: list[str], targets: list[str]) -> None:
    lines += ["## Training throughput: Geo6D inputs vs absolute XYD", ""]
    lines += ["| input kind | steps/s | samples/s |", "|---|---:|---:|"]
    for kind, row in r["kinds"].items():
        lines.append(f"| {kind} | {row['steps_per_s']:.2f} | {row['samples_per_s']:.1f} |")
    over = r["overhead"]
    lines += ["", f"Overhead of Geo6D inputs over absolute inputs: {over * 100:+.1f} % "
              f"({r['description']}).", ""]
    targets.append(f"| training step, geo6d vs absolute inputs | ≤ +5 % | {over * 100:+.1f} % | {_verdict(over <= 0.05)} |")


def _compile(r: dict, lines: list[str], targets: list[str]) -> None:
    lines += ["## Training step: eager vs torch.compile", ""]
    lines += ["| host | setup | eager ms/step | compiled ms/step | speed-up | first compiled step |",
              "|---|---|---:|---:|---:|---:|"]
    for host, row in r["hosts"].items():
        s = row["seconds_per_step"]
        lines.append(f"| {host} | {row['setup']} | {s['eager'] * 1e3:.1f} | {s['compiled'] * 1e3:.1f} | "
                     f"{row['speedup']:.2f}× | {row['first_compiled_step_s']:.0f} s |")
    when = f" (measured {r['started']})" if "started" in r else ""
    lines += ["", f"{r['description']}; the first compiled step includes the compilation{when}.", ""]


def _cold(r: dict, lines: list[str], targets: list[str]) -> None:
    def cell(v):
        return f"{v['median']:.2f} s ({v['min']:.2f}–{v['max']:.2f})" if v["median"] >= 0.01 else \
            f"{v['median'] * 1e6:,.0f} µs ({v['min'] * 1e6:,.0f}–{v['max'] * 1e6:,.0f})"

    lines += ["## Cold start: the README's core snippet in a fresh process", "",
              f"Median (range) over {r['processes']} fresh processes each; *empty cache*: a new "
              "`NUMBA_CACHE_DIR` per process (what a first user meets: the kernels compile), *warm*: one "
              "filled before (`python -m benchmarks.bench_cold`).", "",
              "| numba cache | import geo6d | first sample | first solve_pose | later sample | later solve_pose |",
              "|---|---:|---:|---:|---:|---:|"]
    for label, key in (("empty", "empty_cache"), ("warm", "warm_cache")):
        v = r[key]
        lines.append(f"| {label} | " + " | ".join(cell(v[k]) for k in ("import_s", "first_sample_s", "first_solve_s",
                                                                        "later_sample_s", "later_solve_s")) + " |")
    lines.append("")
    if "kernels" in r:
        k = r["kernels"]
        par = sorted(n for n in k if n.endswith("[parallel]"))
        lines += [f"The snippet compiles {len(k)} kernels, {sum(k.values())} specialisations in all "
                  f"({', '.join(f'`{n.rsplit(chr(46), 1)[-1]}`' for n in sorted(k))}); "
                  f"{len(par)} parallel variants.", ""]
    imp = r["empty_cache"]["import_s"]["max"]
    first = r["empty_cache"]["first_sample_s"]["max"]
    targets.append(f"| `import geo6d`, empty numba cache (worst process) | ≤ 0.5 s | {imp:.2f} s | {_verdict(imp <= 0.5)} |")
    targets.append(f"| first `geo6d.sample`, empty numba cache (worst process) | ≤ 3 s | {first:.2f} s "
                   f"| {_verdict(first <= 3.0)} |")


def _loader(r: dict, lines: list[str], targets: list[str]) -> None:
    if "skipped" in r:
        lines += ["## Loading real frames", "", f"Skipped: {r['skipped']}.", ""]
        return
    dec = r["frame_decode_s"]
    lines += ["## Loading real frames (LM-O scene 2, image 3, 8 instances, dense host)", "",
              f"Items per second, median (range) over {r['epochs']} epochs; each epoch decodes the frame again "
              f"(one frame's depth + RGB decode: {dec * 1e3:.1f} ms). The plain loader reads the depth and the "
              "mask with PIL, crops the mask's box and calls `geo6d.sample` (no RGB, no unit checks); the "
              "worker rows include the workers' start-up, which 8 items do not amortise "
              "(`python -m benchmarks --only loader`).", "",
              "| loader | items/s | ms per item | per item / frame decode |", "|---|---:|---:|---:|"]
    for k, (med, lo, hi) in r["items_per_s"].items():
        lines.append(f"| {k} | {med:,.0f} ({lo:,.0f}–{hi:,.0f}) | {1e3 / med:.1f} | {1 / med / dec:.2f}× |")
    ff = r.get("full_frame_vs_crop")
    if ff:
        ratio_ff = ff["full_s"] / ff["crop_s"]
        lines += ["", f"`geo6d.sample` on each instance's full-frame 640×480 mask: {_us(ff['full_s'] / ff['instances'])} "
                  f"per instance, against {_us(ff['crop_s'] / ff['instances'])} on its bounding-box crop "
                  f"({ratio_ff:.2f}×, {ff['instances']} instances; the scan follows the mask's box)."]
        targets.append(f"| sample on a full-frame mask vs its crop (LM-O) | ≤ 1.3× | {ratio_ff:.2f}× "
                       f"| {_verdict(ratio_ff <= 1.3)} |")
    lines.append("")
    med = r["items_per_s"]["PoseDataset, 0 workers"][0]
    ratio = 1 / med / dec
    targets.append(f"| PoseDataset item on LM-O vs one frame's decode | ≤ 0.5× | {ratio:.2f}× | {_verdict(ratio <= 0.5)} |")


def _why_missed(results: dict) -> list[str]:
    """Explanations for the targets this machine misses (numbers from the same run)."""
    notes: list[str] = []
    if "features" in results:
        f = {row["n"]: row["seconds"] for row in results["features"]["rows"]}
        r = lambda n, a, b: f[n][a] / f[n][b] if n in f else float("nan")  # noqa: E731
        if 16_384 in f and r(16_384, "numpy", "geo6d") < 8:
            notes.append(
                f"* **Feature extraction vs numpy at N = 16k: {r(16_384, 'numpy', 'geo6d'):.1f}× "
                f"({r(16_384, 'numpy', PAR):.1f}× with threads=2; wanted 8×).** Besides its two passes "
                "(back-projection summing the mean on the way, then features and targets with one division per point) a "
                f"16k-point crop pays {_us(results['features'].get('fixed', {}).get('seconds', {}).get('with pose', 20e-6))} "
                "of fixed per-call costs (validation, allocation, dispatch, the result "
                f"object): at 1k points that is most of the call. The ratio grows with N: "
                f"{r(65_536, 'numpy', 'geo6d'):.1f}× at 64k, {r(262_144, 'numpy', 'geo6d'):.1f}× at 256k.")
        if 16_384 in f and r(16_384, "geo6d", "floor") > 2.5:
            notes.append(
                f"* **Feature extraction vs the memory floor at 16k: {r(16_384, PAR, 'floor'):.1f}× with threads=2, "
                f"{r(16_384, 'geo6d', 'floor'):.1f}× for the default serial call (wanted ≤ 2.5×).** At this size the floor "
                "(a copy of the output bytes into recycled memory) runs from cache, while the kernel does "
                "about 30 flops, one division and 15 scalar stores per point into row-major (N, C) outputs, "
                "which LLVM does not vectorise (no fastmath, by policy). Out of cache the gap closes: "
                f"{r(65_536, PAR, 'floor'):.1f}× at 64k, {r(262_144, PAR, 'floor'):.1f}× at 256k."
                + ("" if r(16_384, "geo6d", PAR) > 1 else
                   f" In this run the thread split did not pay at 16k (serial / threads=2: "
                   f"{r(16_384, 'geo6d', PAR):.2f}×; {r(65_536, 'geo6d', PAR):.2f}× at 64k, "
                   f"{r(262_144, 'geo6d', PAR):.2f}× at 256k): a split crop finishes when its slower "
                   "thread does, and on a shared virtual machine the second thread may start late, "
                   "the effect measured under contention below.")
                + " The default stays serial for the contention measured below: a data loader calls it "
                "from many workers at once.")
        bt = results["features"]["batch"]
        fresh, reused = _batch_speedups(bt)
        if reused <= 1.2:
            notes.append(
                f"* **Batch driver, 2 threads vs 1: {reused:.2f}× with a reused Workspace.** Each call writes "
                f"{bt['bytes_out'] / 1e6:.0f} MB, far more than the 2 MB L2 caches, so both threads share one "
                "memory bus. On this shared virtual machine the ratio varies from run to run.")
    if "pose" in results:
        rows = results["pose"]["umeyama"]
        slower = [(row["b"], row["seconds"]) for row in rows if row["seconds"]["open3d loop"] <= next(iter(row["seconds"].values()))]
        if slower:
            cells = ", ".join(f"B = {b}: {_us(next(iter(s.values())))} against {_us(s['open3d loop'])}" for b, s in slower)
            one = results["pose"].get("umeyama_one")
            split = "" if one is None else (
                f" Timed side by side, one problem's call took {_us(one['umeyama, one problem'])} and its "
                f"compiled kernel alone {_us(one['its kernel alone'])}: the rest is the call's validation "
                "and result building in Python.")
            notes.append(
                f"* **Umeyama vs a loop of Open3D is slower for small batches ({cells}).** Open3D's C++ "
                "(Eigen, vectorised) estimate of one problem costs about as much as our kernel's float64 moments, "
                f"3×3 Jacobi SVD and residual pass, which LLVM does not vectorise (no fastmath, by policy).{split} From B = {min(r['b'] for r in rows if r['b'] not in dict(slower))} "
                "on the batch is one call, over both cores, and wins.")
    if notes:
        notes = ["## Where a target is missed, and why", ""] + notes + [""]
    return notes


def _plot(results: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    if "features" in results:
        rows = results["features"]["rows"]
        ns = [r["n"] for r in rows]
        for impl in rows[0]["seconds"]:
            axes[0].loglog(ns, [r["seconds"][impl] for r in rows], "o-", label=impl)
        axes[0].set(xlabel="valid points N", ylabel="seconds per crop", title="feature extraction (float32)")
        axes[0].legend()
        axes[0].grid(True, which="both", alpha=0.3)
    if "adds" in results:
        rows = results["adds"]["rows"]
        for m in sorted({r["m"] for r in rows}):
            sub = [r for r in rows if r["m"] == m]
            for impl in sub[0]["seconds"]:
                axes[1].loglog([r["b"] for r in sub], [r["seconds"][impl] for r in sub], "o-", label=f"{impl}, m={m}")
        axes[1].set(xlabel="poses B", ylabel="seconds", title="ADD-S")
        axes[1].legend(fontsize=7)
        axes[1].grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    tmp = out / "scaling.tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out / "scaling.png")


def render_readme(results: dict, out: Path) -> None:
    m = results["machine"]
    lines = ["# geo6d benchmarks", "",
             "Generated by `make bench` (`python -m benchmarks`" + (" --quick" if results.get("quick") else "") + f") on {results['started']}.",
             "Medians of repeats, JIT warmed up outside the timed region; ratios are between "
             "implementations measured in the same run on the same machine.", "",
             "Machine: " + ", ".join(f"{k} {v}" for k, v in m.items() if k != "blas") + ".", "",
             "![scaling](scaling.png)", ""]
    targets = ["## Targets (issues 7, 19, 20)", "", "| target | wanted | measured | verdict |", "|---|---|---|---|"]
    body: list[str] = []
    for name, fn in (("cold", _cold), ("loader", _loader), ("features", _features), ("adds", _adds), ("pose", _pose),
                     ("training", _training), ("compile", _compile)):
        if name in results:
            fn(results[name], body, targets)
    text = "\n".join(lines + targets + [""] + _why_missed(results) + body) + "\n"
    write_text_atomic(out / "README.md", text)
    _plot(results, out)
