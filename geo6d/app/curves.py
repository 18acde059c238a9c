"""Learning curves: the study's key rows against the step budget (``geo6d study --curve``; issue 22).

Does a verdict of the study change once the host has learnt?  One run per (row, seed) trains with
the schedule of the largest budget (cosine over ``max(budgets)`` steps, the same for every row:
the same data, batch, lr and λ), and is checkpointed at every budget; the point at ``b`` steps is
that run after ``b`` steps, evaluated on every split and written to ``<run>/curve_<b>.json``
(atomically).  A killed run goes on from its last checkpoint and budgets already evaluated are read
back, so the whole curve is resumable and can run in the background.  (A point at ``b`` steps is a
run of ``max(budgets)`` steps stopped early, not a run annealed over ``b`` steps: what a longer
budget buys under one schedule.)

At each budget every row is compared with ``(1) offset XYD`` by the study's paired bootstrap over
test items and seeds (:func:`geo6d.app.stats.paired_bootstrap`); ``results.json`` holds the
accuracies, ``results.md`` the tables (mean accuracy per budget, the paired difference with its
95 % interval, and the verdict by budget), ``curves.png`` the curves (mean, band: min–max over seeds).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .. import _provenance
from .._provenance import run_sources, trained_by
from .study import (BASELINE, SCENARIOS, SPLIT_LABELS, StudyConfig, interval_text, map_jobs, paired_cells,
                    resolved_data, slug, train_config, verdict_text)

__all__ = ["CURVE_ROWS", "BUDGETS", "curve_config", "run_curves", "curve_job", "render_curves", "compare_curves"]

#: The rows issue 22 follows: the baseline, the Geo head, the full method, and both allocentric rows.
CURVE_ROWS = ("(1) offset XYD", "(2) + Geo head ΔABC", "(4) + t0/(D·d0)", "allocentric offset XYD + Geo ΔABC",
              "allocentric (4)")
#: Step budgets at which every run is evaluated.
BUDGETS = (200, 400, 1000, 2000, 4000)
#: lr and λ_geo of every curve run: what the committed quick study (docs/study/quick) tuned on val
#: (a test ties them), so that the curves share the studies' schedule rather than one of their own.
CURVE_LR, CURVE_LAMBDA = 3e-3, 1.0


def curve_config(budgets=BUDGETS, **over) -> StudyConfig:
    """The study configuration of a curve: :data:`CURVE_ROWS`, 3 seeds, 10 % data, ``steps =
    max(budgets)``, lr and λ fixed to the quick study's tuned values (:data:`CURVE_LR`,
    :data:`CURVE_LAMBDA`): one schedule for every row."""
    budgets = _budgets(budgets)
    base = dict(rows=CURVE_ROWS, seeds=(0, 1, 2), scenarios=("low_data",), steps=budgets[-1], lr=CURVE_LR,
                lambda_geo=CURVE_LAMBDA, out_dir="runs/curves")
    cfg = StudyConfig(**{**base, **over})
    if cfg.steps != budgets[-1]:
        raise ValueError(f"expected 'steps' = the largest budget ({budgets[-1]}), got {cfg.steps}")
    if cfg.lr is None or cfg.lambda_geo is None:
        raise ValueError("expected a fixed 'lr' and 'lambda_geo' for a curve (one schedule for every row), got None")
    return cfg


def _budgets(budgets) -> tuple:
    try:
        b = tuple(sorted({int(x) for x in budgets}))
    except (TypeError, ValueError):
        raise ValueError(f"expected step budgets as positive integers, got {budgets!r}") from None
    if not b or b[0] < 1:
        raise ValueError(f"expected positive step budgets, got {list(budgets)}")
    return b


def curve_job(spec: dict) -> dict:
    """One (row, seed) run of a curve: train to each budget in turn (resuming), evaluate, record.

    ``spec``: ``train`` (TrainConfig dict of the largest budget), ``budgets`` ``[(steps, epochs)]``,
    ``splits``, ``source`` (pose source).  Returns ``{steps: {split: {"acc", "correct", "n"}}}``.
    Budgets go in increasing order, across calls too (:func:`run_curves` passes one at a time).
    """
    from geo6d._io import atomic_write_text
    from geo6d.sim.synthetic import load_benchmark

    from ..nn.batches import make_source
    from ..nn.train import CHECKPOINT, TrainConfig, evaluate, load_checkpoint, train

    tc = TrainConfig.from_dict(spec["train"])
    run_dir = Path(tc.out_dir)
    data = None
    out = {}
    for steps, epochs in spec["budgets"]:
        path = run_dir / f"curve_{steps}.json"
        key = json.dumps({"train": tc.to_dict(), "steps": steps, "splits": list(spec["splits"]),
                          "source": spec["source"]}, sort_keys=True, default=list)
        if path.is_file():
            try:
                saved = json.loads(path.read_text())
                if saved.get("key") == key:
                    out[steps] = saved["splits"]
                    continue
            except (OSError, ValueError):
                pass  # a damaged record: evaluate again
        if data is None:
            data = load_benchmark(tc.benchmark, tc.data, tc.cache_dir)
        ck = run_dir / CHECKPOINT
        done = int(load_checkpoint(ck, map_location="cpu")["epoch"]) if ck.is_file() else 0
        if done > epochs:
            raise ValueError(f"expected {run_dir} to be at most at epoch {epochs} before the {steps}-step point, "
                             f"got epoch {done} with that point not recorded: remove the folder to start afresh")
        t0 = time.perf_counter()
        res = train(tc, resume=ck.is_file(), stop_after=epochs - done, data=data, verbose=False)
        per = {}
        for split in spec["splits"]:
            if split not in data or not len(data[split]):
                continue
            r = evaluate(res["model"], make_source(data[split], tc.device), pose_source=spec["source"])
            correct = r["correct"]
            per[split] = {"acc": float(correct.mean()), "correct": "".join("1" if c else "0" for c in correct),
                          "n": int(correct.size), "rot_part": r["rot_part"], "trans_part": r["trans_part"]}
        epoch = len(res["history"])  # the resumed history included: the epoch this point was evaluated at
        atomic_write_text(path, json.dumps({"key": key, "splits": per, "epoch": epoch,
                                            "seconds": time.perf_counter() - t0,
                                            "source": _provenance.source()}))  # the code of this leg
        out[steps] = per
    return out


def run_curves(cfg: StudyConfig, budgets=BUDGETS, *, progress: bool = True, verbose: bool = True) -> dict:
    """Train and evaluate every (row, seed) of ``cfg`` at each budget; write results.json/.md and
    curves.png to ``cfg.out_dir``; return the results document."""
    from geo6d._io import atomic_write_text
    from geo6d._progress import progress_bar
    from geo6d.sim.synthetic import load_benchmark

    from .study import pose_source, trained_row

    budgets = _budgets(budgets)
    if cfg.steps != budgets[-1]:
        raise ValueError(f"expected 'steps' = the largest budget ({budgets[-1]}), got {cfg.steps}")
    if len(cfg.scenarios) != 1:
        raise ValueError(f"expected one scenario for a curve, got {list(cfg.scenarios)}")
    t_start = time.perf_counter()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = replace(cfg, data=resolved_data(cfg))
    splits = load_benchmark(cfg.benchmark, cfg.data, cfg.cache_dir, progress=progress, verbose=verbose,
                            workers=cfg.workers if cfg.benchmark == "lmo_like" else 1)
    n_train = len(splits["train"])
    report = [s for s in cfg.splits if s in splits and len(splits[s])]
    sc = cfg.scenarios[0]
    per_epoch = max(1, int(round(SCENARIOS[sc] * n_train))) // cfg.batch_size
    bad = [b for b in budgets if b % per_epoch]
    if bad:
        raise ValueError(f"expected budgets that are whole epochs of {per_epoch} steps, got {bad}")
    jobs, keys = [], []
    for row in dict.fromkeys(trained_row(r) for r in cfg.rows):
        for seed in cfg.seeds:
            d = out / "runs" / slug(row) / f"seed{seed}"
            jobs.append({"train": train_config(cfg, row, sc, seed, cfg.lr, cfg.lambda_geo, d, n_train, ("val",)),
                         "splits": tuple(report), "source": pose_source(row)})
            keys.append((row, seed))
    # every run advances budget by budget, so the comparisons at the small budgets are complete
    # first; the documents are rewritten after each budget (an interrupted curve leaves them)
    bar = progress_bar(None, total=len(jobs) * len(budgets), desc="curve points", unit="run", progress=progress)
    runs: dict = {k: {} for k in keys}
    doc: dict = {}
    for i, b in enumerate(budgets):
        stage = [{**j, "budgets": [(b, b // per_epoch)]} for j in jobs]
        for k, r in zip(keys, map_jobs(stage, cfg.workers, bar, curve_job)):
            runs[k].update(r)
        done = budgets[: i + 1]
        doc = {"config": asdict(cfg), "budgets": list(budgets), "evaluated": list(done), "splits": report,
               "n": {s: len(splits[s]) for s in splits},
               "results": _collect(cfg, {(row, s): runs[(trained_row(row), s)] for row in cfg.rows for s in cfg.seeds},
                                   done, report),
               "seconds": time.perf_counter() - t_start,
               "source": {"tables": _provenance.source(),
                          "runs": _run_sources([j["train"]["out_dir"] for j in jobs], done)}}
        atomic_write_text(out / "results.json", json.dumps(doc, indent=1, default=list))
        atomic_write_text(out / "results.md", render_curves(doc) + "\n")
        _plot(doc, out / "curves.png")
    if bar is not None:
        bar.close()
    return doc


def _run_sources(run_dirs, budgets) -> list[str]:
    """Which code trained the evaluated points: their records' ``source`` (geo6d._provenance)."""
    records = []
    for d in run_dirs:
        for b in budgets:
            try:
                records.append(json.loads((Path(d) / f"curve_{b}.json").read_text()))
            except (OSError, ValueError):
                records.append({})  # missing or unreadable: counted as not recorded
    return run_sources(records)


def _collect(cfg: StudyConfig, runs: dict, budgets, report) -> dict:
    """``results[steps][row][split] = {"acc": [per seed], "correct": [...], "vs_baseline": paired}``."""
    res: dict = {}
    for b in budgets:
        for row in cfg.rows:
            for split in report:
                recs = [runs[(row, s)][b][split] for s in cfg.seeds]
                res.setdefault(str(b), {}).setdefault(row, {})[split] = {
                    "acc": [r["acc"] for r in recs], "correct": [r["correct"] for r in recs],
                    "rot_part": [r["rot_part"] for r in recs], "trans_part": [r["trans_part"] for r in recs]}
        if BASELINE in cfg.rows:
            for row in cfg.rows:
                for split in report:
                    cell = res[str(b)][row][split]
                    cell["vs_baseline"] = None if row == BASELINE else paired_cells(
                        cell, res[str(b)][BASELINE][split], cfg.n_boot)
    return res


def render_curves(doc: dict) -> str:
    """The curve's tables: mean accuracy by budget, the paired difference to the baseline, and the
    verdict by budget (supported / contradicted only where the 95 % interval excludes 0)."""
    cfg, res, splits = doc["config"], doc["results"], doc["splits"]
    budgets = doc.get("evaluated", doc["budgets"])
    rows = list(cfg["rows"])
    lines = [f"Learning curves: ADD(S)-0.1d accuracy (%) after each step budget, {cfg['model']['host']} host, "
             f"{SCENARIOS[cfg['scenarios'][0]]:.0%} data, seeds {list(cfg['seeds'])}, batch {cfg['batch_size']}, "
             f"lr {cfg['lr']:g} (cosine over {doc['budgets'][-1]} steps), λ_geo {cfg['lambda_geo']:g}; each point is "
             f"the run of {doc['budgets'][-1]} steps stopped there"
             + ("" if budgets == doc["budgets"] else f" (evaluated so far: {budgets} of {doc['budgets']})")
             + trained_by(doc.get("source"), "; ") + ".", ""]
    for split in splits:
        lines += [f"**{SPLIT_LABELS[split]}** (N={doc['n'][split]}): mean accuracy (%) ± sd over seeds; "
                  f"Δ to {BASELINE}, paired 95 % interval", "",
                  "| row | " + " | ".join(f"{b} steps" for b in budgets) + " |", "|---|" + "---|" * len(budgets)]
        for row in rows:
            cells = []
            for b in budgets:
                c = res[str(b)][row][split]
                acc = np.asarray(c["acc"]) * 100
                sd = f" ± {acc.std(ddof=1):.1f}" if acc.size > 1 else ""
                cells.append(f"{acc.mean():.1f}{sd}" + ("" if c.get("vs_baseline") is None
                                                        else f"<br>{interval_text(c['vs_baseline'])}"))
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["**Verdict by budget** (vs " + BASELINE + "; a verdict needs its interval to exclude 0)", "",
              "| row | split | " + " | ".join(f"{b}" for b in budgets) + " | changes |",
              "|---|---|" + "---|" * len(budgets) + "---|"]
    for row in rows:
        if row == BASELINE:
            continue
        for split in splits:
            v = [verdict_text(res[str(b)][row][split]["vs_baseline"]) for b in budgets]
            flips = sum(1 for a, b in zip(v, v[1:]) if a != b)
            lines.append(f"| {row} | {SPLIT_LABELS[split]} | " + " | ".join(v) + f" | {flips} |")
    return "\n".join(lines)


def compare_curves(a: dict, b: dict, label_a: str = "a", label_b: str = "b") -> str:
    """Markdown: how the verdicts (vs the baseline) of curve ``a`` differ from curve ``b``'s, at every
    budget, row and split both evaluated: a count of the same, the opposite (supported ↔ contradicted)
    and the others, and a table of each verdict that differs with both intervals.  Two curves of one
    benchmark, seeds and scenario (refused otherwise; the rows, splits and budgets both have are
    compared), trained by other code or with another lr or λ: the question is whether a verdict
    depends on what changed between them; their accuracies are not paired run by run here."""
    ca, cb = a["config"], b["config"]
    for key in ("benchmark", "seeds", "scenarios"):
        if list(ca[key]) != list(cb[key]):
            raise ValueError(f"expected two curves of the same {key}, got {ca[key]} and {cb[key]}")
    budgets = [x for x in a.get("evaluated", a["budgets"]) if x in b.get("evaluated", b["budgets"])]
    rows = [r for r in ca["rows"] if r != BASELINE and r in cb["rows"]]
    splits = [s for s in a["splits"] if s in b["splits"]]
    same = opposite = 0
    differ = []
    for x in budgets:
        for row in rows:
            for split in splits:
                da = a["results"][str(x)][row][split]["vs_baseline"]
                db = b["results"][str(x)][row][split]["vs_baseline"]
                if da["verdict"] == db["verdict"]:
                    same += 1
                    continue
                opposite += {da["verdict"], db["verdict"]} == {"better", "worse"}
                differ.append(f"| {x} | {row} | {SPLIT_LABELS[split]} | {verdict_text(db)} {interval_text(db)} | "
                              f"{verdict_text(da)} {interval_text(da)} |")
    total = len(budgets) * len(rows) * len(splits)

    def setting(c):
        return f"lr {c['lr']:g}, λ_geo {c['lambda_geo']:g}"

    lines = [f"Verdicts vs {BASELINE} of the learning curve {label_a} ({setting(ca)}{trained_by(a.get('source'), ', ')}) "
             f"against {label_b} ({setting(cb)}{trained_by(b.get('source'), ', ')}), at budgets {budgets}: "
             f"**{same} of {total} the same, {opposite} opposite** (supported ↔ contradicted), "
             f"{total - same - opposite} between resolved and not.", ""]
    if differ:
        lines += [f"| steps | row | split | {label_b} | {label_a} |", "|---|---|---|---|---|", *differ]
    return "\n".join(lines)


def _plot(doc: dict, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig = _figure(doc)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _figure(doc: dict):
    """The curves' figure: per split, each row's mean accuracy (%) over seeds at each budget, with the
    seeds' range as a band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    budgets, res, splits = doc.get("evaluated", doc["budgets"]), doc["results"], doc["splits"]
    fig, axes = plt.subplots(1, len(splits), figsize=(4.2 * len(splits), 3.6), squeeze=False)
    for ax, split in zip(axes[0], splits):
        for i, row in enumerate(doc["config"]["rows"]):
            acc = np.array([res[str(b)][row][split]["acc"] for b in budgets]) * 100  # (budgets, seeds)
            ax.plot(budgets, acc.mean(1), "o-", color=f"C{i}", label=row, lw=1.5, ms=3)
            ax.fill_between(budgets, acc.min(1), acc.max(1), color=f"C{i}", alpha=0.15)
        ax.set(xscale="log", xlabel="optimisation steps", ylabel="ADD(S)-0.1d accuracy (%)",
               title=SPLIT_LABELS[split], ylim=(0, None))
        ax.set_xticks(budgets, [str(b) for b in budgets])
        ax.minorticks_off()
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return fig
