"""The ablation study: does Geo6D make a direct RGB-D regressor more accurate, with
little data and under a translation gap (the paper's Tables 5–6)?

What it runs, and why each choice (one factor at a time):

* **Rows** — :data:`geo6d.nn.regressor.ABLATIONS`, the paper's ladder exactly, one
  switch per row (RGB on but in row (5)).  "mean of points" *is* row (4) and
  "pose from solver" / "pose fused" are row (4)'s weights with another inference
  rule, so they reuse row (4)'s runs instead of retraining.
* **Host** — the dense ES6D-style CNN (:mod:`geo6d.nn.dense`) by default, the kind of
  host the official code plugs into (:data:`STUDY_MODEL`: standardised inputs, measured to learn
  faster here, and its quaternion rotation; every row the same host).
* **Data** — the LM-O-like image-grid benchmark (:mod:`geo6d.sim.lmo_like`): the
  real LM-O meshes, LineMOD-like training poses; test splits ``test`` (the training
  distribution), ``lmo_poses`` (the real LM-O scene-2 GT poses rendered with their
  mutual occlusion and the real RGB: semi-real), ``real`` (the one real LM-O RGB-D
  frame, tiny), and two stress tests reported separately: ``gap_lateral`` (lateral
  position out of range, depth in range — the LM-O-like shift) and ``gap_depth``.
* **Scenarios** — ``low_data`` (one fixed 10 % subset drawn from the data seed and
  shared by every row and seed: the paper's Table 5 setting) and ``full``; every run
  takes the same number of optimisation steps (``steps``).
* **Tuning** — the learning rate and λ_geo are chosen on the ``val`` split (never on a
  test split) from small grids, on the baseline ``(1) offset XYD`` and the full
  ``(4)``; the chosen values apply to every row (λ only where a row has a Geo head).
* **Statistics** — per row mean ± std over seeds, and the paired difference to
  ``(1) offset XYD`` with a 95 % bootstrap interval over seeds *and* test instances
  (:func:`geo6d.app.stats.paired_bootstrap`); a difference is called real only when
  its interval excludes 0.  The paper's claims are checked the same way (:data:`CLAIMS`).

Runs are resumable (a finished run is read back, not retrained) and run in
``workers`` processes (``spawn``; one torch thread each by default).  Outputs in
``out_dir``: ``results.json`` (everything, incl. per-instance correctness),
``results.md`` (:func:`render_markdown`), ``loss_balance.png`` (the paper's Fig. 3)
and ``accuracy_threshold.png`` (one panel per split).  :func:`render_readme`
writes the README's study section from ``results.json`` between markers.
"""
from __future__ import annotations

import json
import os
import platform
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .._io import save_figure
from .. import _provenance
from .._provenance import run_sources, trained_by
from .._progress import progress_bar
from ..nn.regressor import ABLATIONS, INFERENCE_ONLY, SAME_AS, TABLE5

__all__ = ["StudyConfig", "StudyResult", "run_study", "quick_study", "render_markdown", "render_readme",
           "find_lmo_root", "PAPER_LMO", "BASELINE", "CLAIMS", "SPLIT_LABELS", "README_MARKERS", "STUDY_MODEL",
           "compare_markdown"]

#: The host of every study row: the dense host with standardised inputs, not the official raw ones
#: (they learn faster at this budget: docs/study/quick-raw) and its quaternion rotation.  The 6D
#: rotation scores higher with all the data at 4000 steps (docs/rotation-probe-4000) but lower at the
#: study's budgets, with 10 % or all of the data (docs/study/quick-6d, docs/rotation-probe-400).
STUDY_MODEL = dict(host="dense", width=32, hidden=64, input_scaling="standardised")

#: The paper's LM-O ADD(S)-0.1d (%) for its rows (Tables 5 and 6): Uni6Dv2 host, real
#: LM-O data, 10 % of the training data — printed for reference, not comparable.
PAPER_LMO = {"(1) absolute XYD": 8.5, "(1) offset XYD": 70.7, "(2) + Geo head a": 70.8,
             "(2) + Geo head a−a0": 71.1, "(2) + Geo head ΔABC": 72.8, "(3) vanilla XYD + D·d0": 73.1,
             "(3) proposed ΔXYD + D·d0": 73.7, "(4) + t0/(D·d0)": 74.2, "(5) − RGB": 73.7,
             "ROI centre + nearest depth": 66.7, "ROI centre + mean depth": 72.7, "mean of points": 74.2}
BASELINE = "(1) offset XYD"
SCENARIOS = {"low_data": 0.1, "full": 1.0}
SCENARIO_LABELS = {"low_data": "10 % of the training data (the paper's Table 5 setting)",
                   "full": "all the training data"}
SPLIT_LABELS = {"test": "in-distribution", "lmo_poses": "LM-O poses (semi-real)", "real": "real LM-O frame",
                "gap_lateral": "stress: lateral gap", "gap_depth": "stress: depth gap"}
#: The paper's claims as (text, row A, row B): "A is more accurate than B".
CLAIMS = (
    ("offset inputs beat absolute inputs (Table 5, row 1)", "(1) offset XYD", "(1) absolute XYD"),
    ("the Geo head (ΔABC) helps the offset host (row 2)", "(2) + Geo head ΔABC", "(1) offset XYD"),
    ("ΔABC is a better Geo target than a (row 2)", "(2) + Geo head ΔABC", "(2) + Geo head a"),
    ("ΔABC is a better Geo target than a − a0 (row 2)", "(2) + Geo head ΔABC", "(2) + Geo head a−a0"),
    ("D·d0 helps (row 3 vanilla vs row 2)", "(3) vanilla XYD + D·d0", "(2) + Geo head ΔABC"),
    ("with D·d0, Δx, Δy, Δd beat x − t0 (row 3)", "(3) proposed ΔXYD + D·d0", "(3) vanilla XYD + D·d0"),
    ("t0/(D·d0) helps (row 4 vs row 3)", "(4) + t0/(D·d0)", "(3) proposed ΔXYD + D·d0"),
    ("full Geo6D beats the offset baseline (row 4 vs row 1)", "(4) + t0/(D·d0)", "(1) offset XYD"),
    ("RGB helps (row 4 vs row 5)", "(4) + t0/(D·d0)", "(5) − RGB"),
    ("mean reference beats ROI centre + nearest depth (Table 6)", "(4) + t0/(D·d0)", "ROI centre + nearest depth"),
    ("mean reference beats ROI centre + mean depth (Table 6)", "(4) + t0/(D·d0)", "ROI centre + mean depth"),
)
README_MARKERS = ("<!-- study:begin (generated by `geo6d study --render-readme`; do not edit) -->",
                  "<!-- study:end -->")


def find_lmo_root() -> str | None:
    """The shared LM-O folder: ``$GEO6D_DATA/lmo`` or ``<repo>/../shared/data/lmo``; None when absent."""
    for base in (os.environ.get("GEO6D_DATA"), Path(__file__).resolve().parents[3] / "shared" / "data"):
        if base and (Path(base) / "lmo" / "models" / "models_info.json").is_file():
            return str(Path(base) / "lmo")
    return None


@dataclass
class StudyConfig:
    """What the study trains (see the module docstring for why).

    Attributes
    ----------
    rows : ablation row names; seeds : training seeds (the data seed is ``data["seed"]``)
    scenarios : subset of ``("low_data", "full")``
    benchmark, data : the benchmark name and its config fields (``lmo_root`` absent: found
        with :func:`find_lmo_root`; None → the procedural objects, no LM-O splits)
    model : :class:`geo6d.nn.head.ModelConfig` fields applied to every row (host, width ...)
    steps : optimisation steps of every run (must be a whole number of epochs in each scenario)
    batch_size
    lr, lambda_geo : fixed values, or None to tune them on ``val`` over ``tune_lr`` × ``tune_lambda``
        with the rows ``tune_rows`` (seed ``seeds[0]``, the first scenario)
    splits : test splits reported (those the benchmark has)
    workers, threads : processes, and torch threads per process
    n_boot : bootstrap replicates of the paired intervals
    """

    rows: tuple = tuple(ABLATIONS)
    seeds: tuple = (0, 1, 2, 3, 4)
    scenarios: tuple = ("low_data", "full")
    benchmark: str = "lmo_like"
    data: dict = field(default_factory=lambda: dict(n_train=4000, n_val=400, n_test=400, n_gap=400, grid_side=32))
    model: dict = field(default_factory=lambda: dict(STUDY_MODEL))
    steps: int = 400
    batch_size: int = 40
    lr: float | None = None
    lambda_geo: float | None = None
    tune_lr: tuple = (1e-3, 3e-3, 1e-2)
    tune_lambda: tuple = (0.1, 1.0)
    tune_rows: tuple = (BASELINE, "(4) + t0/(D·d0)")
    splits: tuple = ("test", "lmo_poses", "real", "gap_lateral", "gap_depth")
    workers: int = 2
    threads: int = 1
    cache_dir: str | None = None
    out_dir: str = "runs/study"
    device: str = "cpu"
    n_boot: int = 10000

    @classmethod
    def quick(cls, **over) -> "StudyConfig":
        """The Table 5 ladder, dense host, LM-O-like data, 3 seeds, 10 % data (≤ 15 min on 2 CPU cores)."""
        return cls(**{**dict(rows=tuple(TABLE5), seeds=(0, 1, 2), scenarios=("low_data",), steps=200,
                             tune_lr=(1e-3, 3e-3), tune_lambda=(0.1, 1.0), out_dir="runs/study-quick"), **over})

    def __post_init__(self):
        self.rows, self.seeds, self.scenarios = tuple(self.rows), tuple(self.seeds), tuple(self.scenarios)
        self.tune_lr, self.tune_lambda, self.tune_rows = tuple(self.tune_lr), tuple(self.tune_lambda), tuple(self.tune_rows)
        self.splits = tuple(self.splits)
        bad = [r for r in self.rows + self.tune_rows if r not in ABLATIONS]
        if bad:
            raise ValueError(f"expected rows from {list(ABLATIONS)}, got unknown {bad}")
        bad = [s for s in self.scenarios if s not in SCENARIOS]
        if bad or not self.scenarios:
            raise ValueError(f"expected scenarios from {list(SCENARIOS)}, got {list(self.scenarios)}")
        if not self.seeds:
            raise ValueError("expected at least one seed, got none")
        bad = [s for s in self.splits if s not in SPLIT_LABELS]
        if bad:
            raise ValueError(f"expected report splits from {list(SPLIT_LABELS)}, got unknown {bad}")
        for name in ("steps", "batch_size", "workers", "threads", "n_boot"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"expected a positive '{name}', got {getattr(self, name)}")
        if self.lr is None and not self.tune_lr:
            raise ValueError("expected 'lr' or a non-empty 'tune_lr', got neither")
        if self.lambda_geo is None and not self.tune_lambda:
            raise ValueError("expected 'lambda_geo' or a non-empty 'tune_lambda', got neither")


class StudyResult(dict):
    """``{"results", "markdown", "seconds", "out_dir", ...}``; ``str()`` gives the tables and the wall time."""

    def __str__(self) -> str:
        return f"{self['markdown']}\n(wall time {self['seconds']:.0f} s; files in {self['out_dir']})"


# ----------------------------------------------------------------------------- runs
def slug(name: str) -> str:
    s = name.replace("·", "x").replace("Δ", "d").replace("κ", "kappa").replace("+", "plus").replace("−", "minus")
    return re.sub(r"[^A-Za-z0-9]+", "-", s).strip("-").lower()


def _epochs(cfg: StudyConfig, n_train: int, fraction: float) -> int:
    n = n_train if fraction >= 1 else max(1, int(round(fraction * n_train)))
    per_epoch = n // cfg.batch_size
    if per_epoch < 1 or cfg.steps % per_epoch:
        raise ValueError(f"expected 'steps' ({cfg.steps}) to be a whole number of epochs of {per_epoch} batches "
                         f"({n} crops, batch {cfg.batch_size}); choose steps, batch_size or n_train to fit")
    return cfg.steps // per_epoch


def _model(cfg: StudyConfig, row: str, lr_lambda: float | None) -> dict:
    m = {**cfg.model, **ABLATIONS[row]}
    if m.get("geo_head", True) and lr_lambda is not None:
        m["lambda_geo"] = float(lr_lambda)
    return m


def train_config(cfg: StudyConfig, row: str, scenario: str, seed: int, lr: float, lam, run_dir: Path,
                  n_train: int, eval_splits) -> dict:
    from ..nn.train import TrainConfig

    frac = SCENARIOS[scenario]
    tc = TrainConfig(model=_model(cfg, row, lam), benchmark=cfg.benchmark, data=cfg.data, cache_dir=cfg.cache_dir,
                     out_dir=str(run_dir), epochs=_epochs(cfg, n_train, frac), batch_size=cfg.batch_size, lr=lr,
                     seed=seed, train_fraction=frac, eval_splits=tuple(eval_splits),
                     eval_every=_epochs(cfg, n_train, frac), threads=cfg.threads, progress=False, plots=False,
                     device=cfg.device)
    return tc.to_dict()


def _curve(errors, diameters) -> list:
    from ..nn.train import accuracy_curve

    return accuracy_curve(np.asarray(errors), np.asarray(diameters)).tolist()


def run_job(spec: dict) -> dict:
    """Train (or read back) one run and evaluate it on its splits for each pose source.

    ``spec``: ``train`` (a TrainConfig dict), ``splits``, ``pose_sources``; returns
    ``{pose_source: {split: {"acc", "correct", "curve", "n"}}, "history", "seconds"}``
    and writes it to ``<out_dir>/study_eval.json`` (atomic), which a later call reuses.
    """
    import torch

    from geo6d._io import atomic_write_text
    from geo6d.sim.synthetic import load_benchmark

    from ..nn.batches import make_source
    from ..nn.train import CHECKPOINT, TrainConfig, evaluate, train

    tc = TrainConfig.from_dict(spec["train"])
    run_dir = Path(tc.out_dir)
    done = run_dir / "study_eval.json"
    key = json.dumps({"train": tc.to_dict(), "splits": list(spec["splits"]), "sources": list(spec["pose_sources"])},
                     sort_keys=True, default=list)
    if done.is_file():
        try:
            saved = json.loads(done.read_text())
            if saved.get("key") == key:
                return saved
        except (OSError, ValueError):
            pass  # a damaged record: train / evaluate again
    torch.set_num_threads(int(tc.threads or 1))
    t0 = time.perf_counter()
    data = load_benchmark(tc.benchmark, tc.data, tc.cache_dir)
    res = train(tc, resume=(run_dir / CHECKPOINT).is_file(), data=data, verbose=False)  # a killed run goes on
    model = res["model"]
    out = {"key": key, "history": res["history"]}
    for source in spec["pose_sources"]:
        per = {}
        for split in spec["splits"]:
            if split not in data or not len(data[split]):
                continue
            r = evaluate(model, make_source(data[split], tc.device), pose_source=source)
            correct = r["correct"]
            per[split] = {"acc": float(correct.mean()), "correct": "".join("1" if c else "0" for c in correct),
                          "curve": _curve(r["errors"], r["diameters"]), "n": int(correct.size),
                          "rot_part": r["rot_part"], "trans_part": r["trans_part"]}
        out[source] = per
    out["seconds"] = time.perf_counter() - t0
    out["source"] = _provenance.source()  # the code that trained and evaluated this run
    atomic_write_text(done, json.dumps(out))
    return out


def _check_run_dirs(jobs: list[dict]) -> None:
    """Refuse, before anything trains, a run folder that holds a run of another configuration
    (it would neither be reused nor overwritten: nothing saved is lost)."""
    from ..nn.train import TrainConfig, config_differences

    for j in jobs:
        tc = TrainConfig.from_dict(j["train"])
        saved = Path(tc.out_dir) / "config.json"
        if saved.is_file():
            diff = config_differences(tc, json.loads(saved.read_text()))
            if diff:
                raise ValueError(f"expected {saved.parent} to hold a run of this study's configuration, got one "
                                 f"that differs in {diff}: choose another --out (or remove that folder)")


def map_jobs(jobs: list[dict], workers: int, bar, fn=None) -> list[dict]:
    """``fn`` (default :func:`run_job`) over ``jobs``, in order: inline for one worker, else a spawn
    pool (fork-safe, one thread each).  Run folders holding another configuration are refused first."""
    fn = run_job if fn is None else fn
    if not jobs:
        return []
    _check_run_dirs(jobs)
    if workers <= 1 or len(jobs) == 1:
        out = []
        for j in jobs:
            out.append(fn(j))
            if bar is not None:
                bar.update(1)
        return out
    import multiprocessing as mp

    results: list = [None] * len(jobs)
    with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        for i, r in pool.imap_unordered(_indexed, [(i, fn, j) for i, j in enumerate(jobs)]):
            results[i] = r
            if bar is not None:
                bar.update(1)
    return results


def _indexed(item):
    i, fn, job = item
    return i, fn(job)


# ----------------------------------------------------------------------------- the study
def resolved_data(cfg: StudyConfig) -> dict:
    data = dict(cfg.data)
    if cfg.benchmark == "lmo_like" and "lmo_root" not in data:  # an explicit None means: no LM-O data
        data["lmo_root"] = find_lmo_root()
    return data


def _tune(cfg: StudyConfig, n_train: int, out: Path, bar) -> dict:
    """Grid over the learning rate (and λ for rows with a Geo head) on ``val``; the choice and the grid."""
    scenario, seed = cfg.scenarios[0], cfg.seeds[0]
    if cfg.lr is not None and cfg.lambda_geo is not None:
        return {"lr": float(cfg.lr), "lambda_geo": float(cfg.lambda_geo), "grid": [], "scenario": scenario,
                "seed": seed, "split": "val", "rule": "fixed by the configuration (not tuned)"}
    lrs = (cfg.lr,) if cfg.lr is not None else cfg.tune_lr
    lams = (cfg.lambda_geo,) if cfg.lambda_geo is not None else cfg.tune_lambda
    jobs, keys = [], []
    for row in cfg.tune_rows:
        geo = _model(cfg, row, None).get("geo_head", True)
        for lr in lrs:
            for lam in (lams if geo else (None,)):
                d = out / "tune" / slug(row) / f"lr{lr:g}_lambda{lam if lam is not None else 'none'}"
                jobs.append({"train": train_config(cfg, row, scenario, seed, lr, lam, d, n_train, ("val",)),
                             "splits": ("val",), "pose_sources": ("head",)})
                keys.append((row, lr, lam))
    res = map_jobs(jobs, cfg.workers, bar)
    grid = [{"row": r, "lr": lr, "lambda_geo": lam, "val_acc": x["head"]["val"]["acc"]}
            for (r, lr, lam), x in zip(keys, res)]

    def best(row, lr):  # a row's best val accuracy at this lr (over λ)
        return max(g["val_acc"] for g in grid if g["row"] == row and g["lr"] == lr)

    lr_best = max(lrs, key=lambda lr: (np.mean([best(r, lr) for r in cfg.tune_rows]), -lr))
    geo_rows = [r for r in cfg.tune_rows if _model(cfg, r, None).get("geo_head", True)]
    lam_best = None
    if geo_rows:
        lam_best = max(lams, key=lambda lam: (np.mean([g["val_acc"] for g in grid if g["row"] in geo_rows
                                                       and g["lr"] == lr_best and g["lambda_geo"] == lam]), -lam))
    return {"lr": float(lr_best), "lambda_geo": None if lam_best is None else float(lam_best), "grid": grid,
            "scenario": scenario, "seed": seed, "split": "val",
            "rule": "lr maximises the mean val accuracy of the tuning rows (each at its best λ); λ then "
                    "maximises the val accuracy of the Geo-head tuning rows at that lr; ties go to the smaller value"}


def trained_row(row: str) -> str:
    return SAME_AS.get(row) or INFERENCE_ONLY.get(row) or row


def pose_source(row: str) -> str:
    return ABLATIONS[row].get("pose_source", "head")


def run_study(cfg: StudyConfig | None = None, *, progress: bool = True, verbose: bool = True) -> StudyResult:
    """Tune, train every (row, scenario, seed), evaluate, compare; write the outputs (module docstring)."""
    from geo6d._io import atomic_write_text
    from geo6d.sim.synthetic import load_benchmark

    cfg = cfg or StudyConfig()
    t_start = time.perf_counter()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = StudyConfig(**{**asdict(cfg), "data": resolved_data(cfg)})
    splits = load_benchmark(cfg.benchmark, cfg.data, cfg.cache_dir, progress=progress, verbose=verbose,
                            workers=cfg.workers if cfg.benchmark == "lmo_like" else 1)
    t_data = time.perf_counter() - t_start
    n_train = len(splits["train"])
    report_splits = [s for s in cfg.splits if s in splits and len(splits[s])]
    for sc in cfg.scenarios:
        _epochs(cfg, n_train, SCENARIOS[sc])  # fail early on a step budget that does not fit
    trained = sorted({trained_row(r) for r in cfg.rows}, key=list(ABLATIONS).index)
    sources = {r: sorted({pose_source(x) for x in cfg.rows if trained_row(x) == r} | {"head"}) for r in trained}
    bar = progress_bar(None, total=0, desc="study runs", unit="run", progress=progress)

    def grow(n):
        if bar is not None:
            bar.total += n
            bar.refresh()

    n_tune = 0 if cfg.lr is not None and cfg.lambda_geo is not None else sum(
        len((cfg.lr,) if cfg.lr is not None else cfg.tune_lr)
                 * (len((cfg.lambda_geo,) if cfg.lambda_geo is not None else cfg.tune_lambda)
                    if _model(cfg, r, None).get("geo_head", True) else 1) for r in cfg.tune_rows)
    grow(n_tune)
    t1 = time.perf_counter()
    tuning = _tune(cfg, n_train, out, bar)
    t_tune = time.perf_counter() - t1
    jobs, keys = [], []
    for sc in cfg.scenarios:
        for row in trained:
            for seed in cfg.seeds:
                d = out / "runs" / sc / slug(row) / f"seed{seed}"
                jobs.append({"train": train_config(cfg, row, sc, seed, tuning["lr"], tuning["lambda_geo"], d,
                                                    n_train, ("val",)),
                             "splits": tuple(report_splits), "pose_sources": tuple(sources[row])})
                keys.append((row, sc, seed))
    grow(len(jobs))
    t2 = time.perf_counter()
    runs = dict(zip(keys, map_jobs(jobs, cfg.workers, bar)))
    t_runs = time.perf_counter() - t2
    if bar is not None:
        bar.close()
    results = _collect(cfg, runs, report_splits)
    _compare(cfg, results, report_splits)
    seconds = time.perf_counter() - t_start
    doc = {
        "config": asdict(cfg), "tuning": tuning, "results": results, "splits": report_splits,
        "n": {s: len(splits[s]) for s in splits},
        "claims": _claims(cfg, results, report_splits),
        "timing": {"seconds": seconds, "data_seconds": t_data, "tune_seconds": t_tune, "runs_seconds": t_runs,
                   "runs": len(jobs), "tune_runs": n_tune,
                   "run_seconds_mean": float(np.mean([r["seconds"] for r in runs.values()])) if runs else 0.0},
        "machine": _machine(cfg),
        "source": {"tables": _provenance.source(), "runs": run_sources(runs.values())},
    }
    md = render_markdown(doc)
    atomic_write_text(out / "results.json", json.dumps(doc, indent=1, default=list))
    atomic_write_text(out / "results.md", md + "\n")
    histories = {row: runs[(row, cfg.scenarios[0], cfg.seeds[0])]["history"] for row in trained
                 if (row, cfg.scenarios[0], cfg.seeds[0]) in runs}
    if histories:
        _plot_loss_balance(histories, out / "loss_balance.png")
        _plot_accuracy(results, cfg, report_splits, out / "accuracy_threshold.png")
    return StudyResult(results=results, markdown=md, seconds=seconds, out_dir=str(out), tuning=tuning,
                       claims=doc["claims"])


def _machine(cfg: StudyConfig) -> dict:
    import torch

    info = {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "cpu_count": os.cpu_count(), "device": cfg.device, "workers": cfg.workers, "threads": cfg.threads}
    if str(cfg.device).startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def _collect(cfg: StudyConfig, runs: dict, report_splits) -> dict:
    """``results[row][scenario][split] = {"acc": [per seed], "correct": [per seed], "curve": mean curve}``."""
    results: dict = {}
    for row in cfg.rows:
        src_row, source = trained_row(row), pose_source(row)
        for sc in cfg.scenarios:
            per = {}
            for split in report_splits:
                recs = [runs[(src_row, sc, s)][source][split] for s in cfg.seeds]
                per[split] = {"acc": [r["acc"] for r in recs], "correct": [r["correct"] for r in recs],
                              "n": recs[0]["n"], "curve": np.mean([r["curve"] for r in recs], axis=0).tolist()}
            per["seconds"] = [runs[(src_row, sc, s)]["seconds"] for s in cfg.seeds]
            results.setdefault(row, {})[sc] = per
    return results


def correct_bits(strings) -> np.ndarray:
    return np.array([[c == "1" for c in s] for s in strings], dtype=np.float64)


def paired_cells(a: dict, b: dict, n_boot: int) -> dict:
    """The paired bootstrap (seed 0) of two result cells' per-seed correctness strings, as a dict: the
    one rule the study, the curves and :func:`compare_markdown` pair runs by."""
    from .stats import paired_bootstrap

    return paired_bootstrap(correct_bits(a["correct"]), correct_bits(b["correct"]), n_boot=n_boot, seed=0).to_dict()


def _paired(cfg: StudyConfig, results: dict, a: str, b: str, sc: str, split: str) -> dict:
    return paired_cells(results[a][sc][split], results[b][sc][split], cfg.n_boot)


def _compare(cfg: StudyConfig, results: dict, report_splits) -> None:
    if BASELINE not in results:
        return
    for row in cfg.rows:
        for sc in cfg.scenarios:
            for split in report_splits:
                cell = results[row][sc][split]
                cell["vs_baseline"] = None if row == BASELINE else _paired(cfg, results, row, BASELINE, sc, split)


def _claims(cfg: StudyConfig, results: dict, report_splits) -> list[dict]:
    out = []
    for text, a, b in CLAIMS:
        if a not in results or b not in results:
            continue
        for sc in cfg.scenarios:
            per = {split: _paired(cfg, results, a, b, sc, split) for split in report_splits}
            out.append({"claim": text, "a": a, "b": b, "scenario": sc, "splits": per})
    return out


# ----------------------------------------------------------------------------- rendering
def _pct(values) -> str:
    v = np.asarray(values, dtype=float) * 100
    if v.size == 0:
        return "–"
    return f"{v[0]:.1f}" if v.size == 1 else f"{v.mean():.1f} ± {v.std(ddof=1):.1f}"


def interval_text(d: dict | None) -> str:
    if d is None:
        return "(baseline)"
    s = f"{d['mean'] * 100:+.1f} [{d['lo'] * 100:+.1f}, {d['hi'] * 100:+.1f}]"
    return f"**{s}**" if d["verdict"] != "unresolved" else s


_VERDICT = {"better": "supported", "worse": "contradicted", "unresolved": "not resolved"}


def verdict_text(d: dict | None) -> str:
    """The words of a paired comparison's verdict ("supported" only where its interval excludes 0)."""
    return "(baseline)" if d is None else _VERDICT[d["verdict"]]


def render_markdown(doc: dict) -> str:
    """The study's tables from its ``results.json`` document (accuracy, paired differences, claims)."""
    cfg, results, splits, n = doc["config"], doc["results"], doc["splits"], doc["n"]
    rows = [r for r in cfg["rows"] if r in results]
    cols = [f"{SPLIT_LABELS[s]} (N={n[s]})" for s in splits]
    t = doc["timing"]
    tune = doc["tuning"]
    lam = "–" if tune["lambda_geo"] is None else f"{tune['lambda_geo']:g}"
    from ..nn.head import ModelConfig

    mc = ModelConfig.from_dict({k: v for k, v in cfg["model"].items()})
    tuned = (f"lr {tune['lr']:g} and λ_geo {lam} tuned on the val split (grid: lr {list(cfg['tune_lr'])}, "
             f"λ {list(cfg['tune_lambda'])}, rows {list(cfg['tune_rows'])})" if tune["grid"]
             else f"lr {tune['lr']:g} and λ_geo {lam} fixed (not tuned)")
    lines = [
        f"ADD(S)-0.1d accuracy (%) on the {cfg['benchmark']} benchmark, {mc.host} host ({mc.scaling} inputs, "
        f"{mc.rotation_repr} rotation), mean ± std over seeds "
        f"{list(cfg['seeds'])}; {cfg['steps']} optimisation steps of batch {cfg['batch_size']} per run; "
        f"{tuned}. {t['runs']} runs + {t['tune_runs']} tuning "
        f"runs in {t['seconds']:.0f} s wall ({t['data_seconds']:.0f} s of it loading or rendering the data; "
        f"{t['run_seconds_mean']:.0f} s per run; device {doc['machine']['device']}"
        f"{', ' + doc['machine']['gpu'] if doc['machine'].get('gpu') else ''}, {doc['machine']['workers']} workers × "
        f"{doc['machine']['threads']} threads){trained_by(doc.get('source'), '; ')}. The paper column is the "
        "paper's LM-O result (Uni6Dv2 host, real data): printed for reference, not comparable.", ""]
    # one table per quantity, a "data" column for the scenario: no row is printed twice
    data = {"low_data": "10 %", "full": "all"}
    lines += [f"Data: {'; '.join(f'{data[sc]} = {SCENARIO_LABELS[sc]}' for sc in cfg['scenarios'])}.", "",
              "| row | data | " + " | ".join(cols) + " | paper (LM-O, Uni6Dv2) |", "|" + "---|" * (len(cols) + 3)]
    for r in rows:
        for sc in cfg["scenarios"]:
            cells = [_pct(results[r][sc][s]["acc"]) for s in splits]
            paper = PAPER_LMO.get(r) if sc == cfg["scenarios"][0] else None
            same = f" (= {SAME_AS[r]})" if r in SAME_AS else ""
            lines.append(f"| {r}{same} | {data[sc]} | " + " | ".join(cells)
                         + f" | {'' if paper is None else f'{paper:.1f}'} |")
    if BASELINE in results:
        lines += ["", f"Paired difference to `{BASELINE}` (points; 95 % bootstrap interval over seeds and test "
                      "instances; **bold** where it excludes 0):", "",
                  "| row | data | " + " | ".join(SPLIT_LABELS[s] for s in splits) + " |",
                  "|" + "---|" * (len(splits) + 2)]
        for r in rows:
            if r == BASELINE:
                continue
            for sc in cfg["scenarios"]:
                lines.append(f"| {r} | {data[sc]} | "
                             + " | ".join(interval_text(results[r][sc][s].get("vs_baseline")) for s in splits) + " |")
    lines.append("")
    if doc["claims"]:
        lines += ["The paper's claims, each as a paired comparison of two rows (points, 95 % interval; "
                  "verdict on the LM-O-like test splits, stress tests beside):", "",
                  "| claim | data | " + " | ".join(SPLIT_LABELS[s] for s in splits) + " |",
                  "|" + "---|" * (len(splits) + 2)]
        for c in doc["claims"]:
            cells = [f"{_VERDICT[c['splits'][s]['verdict']]} {interval_text(c['splits'][s])}" for s in splits]
            lines.append(f"| {c['claim']} | {data[c['scenario']]} | "
                         + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines).rstrip()


#: What two studies must share for :func:`compare_markdown` to pair their runs instance by instance.
_PAIRED_KEYS = ("benchmark", "data", "seeds", "scenarios", "steps", "batch_size")


def _resolved_model(model: dict) -> dict:
    """A study's model fields with the host's defaults for the rotation and the input scaling filled in."""
    from ..nn.head import ModelConfig

    mc = ModelConfig(**model)
    return {**model, "rotation": mc.rotation_repr, "input_scaling": mc.scaling}


def _data_key(cfg: dict) -> str:
    """The benchmark configuration's cache key (every field, defaults and renamed keys resolved): the
    data two studies must share to be paired, whatever version saved them."""
    from ..sim import lmo_like, synthetic

    kind = lmo_like.LmoLikeConfig if cfg.get("benchmark") == "lmo_like" else synthetic.SyntheticConfig
    return kind.from_dict(dict(cfg.get("data") or {})).key()


def claim_agreement(doc_a: dict, doc_b: dict, label_a: str = "a", label_b: str = "b") -> str:
    """One line: how many of the paper's claims (per claim, data scenario and split both studies hold)
    get the same verdict in ``doc_a`` and ``doc_b``, and how many the opposite (supported ↔
    contradicted).  Any two studies, of any budget (the quick study against the full one)."""
    other = {(c["claim"], c["scenario"]): c["splits"] for c in doc_b["claims"]}
    same = opposite = total = 0
    for c in doc_a["claims"]:
        splits = other.get((c["claim"], c["scenario"]), {})
        for split, d in c["splits"].items():
            if split in splits:
                total += 1
                pair = {d["verdict"], splits[split]["verdict"]}
                same += len(pair) == 1
                opposite += pair == {"better", "worse"}
    return (f"Claim verdicts of {label_a} against {label_b}: {same} of {total} the same, {opposite} opposite "
            f"(supported ↔ contradicted), {total - same - opposite} between resolved and not.")


def compare_markdown(doc_a: dict, doc_b: dict, label_a: str, label_b: str, *, n_boot: int = 10000) -> str:
    """The paired difference ``a − b`` of every row two studies share, split by split: two
    ``results.json`` documents of one benchmark, data, seeds, scenarios and budget that differ in
    one setting (e.g. the host's rotation).  Each row's runs see the same data and seeds in both,
    so the bootstrap pairs them by seed and test instance; **bold** where the interval excludes 0."""
    ca, cb = doc_a["config"], doc_b["config"]
    diff = [k for k in _PAIRED_KEYS if (_data_key(ca) != _data_key(cb) if k == "data" else ca.get(k) != cb.get(k))]
    if diff or doc_a["splits"] != doc_b["splits"] or doc_a["n"] != doc_b["n"]:
        raise ValueError(f"expected two studies of the same data, seeds and budget (paired), got differences in "
                         f"{diff or ['splits']}")
    ma, mb = _resolved_model(ca["model"]), _resolved_model(cb["model"])
    changed = sorted(k for k in set(ma) | set(mb) if ma.get(k) != mb.get(k))
    splits = doc_a["splits"]
    data = {"low_data": "10 %", "full": "all"}
    rows = [r for r in ca["rows"] if r in doc_a["results"] and r in doc_b["results"]]
    lines = [f"Paired difference {label_a} − {label_b} in ADD(S)-0.1d (points; 95 % bootstrap interval over seeds "
             f"{ca['seeds']} and test instances; **bold** where it excludes 0). {ca['steps']} steps of batch "
             f"{ca['batch_size']}; the model settings that differ: "
             + (", ".join(f"{k} {mb.get(k)} → {ma.get(k)}" for k in changed) or "none")
             + f"; tuned lr {doc_b['tuning']['lr']:g} → {doc_a['tuning']['lr']:g}, λ_geo "
             f"{doc_b['tuning']['lambda_geo']} → {doc_a['tuning']['lambda_geo']}.", "",
             "| row | data | " + " | ".join(SPLIT_LABELS[s] for s in splits) + " |", "|" + "---|" * (len(splits) + 2)]
    for r in rows:
        for sc in ca["scenarios"]:
            cells = [interval_text(paired_cells(doc_a["results"][r][sc][split], doc_b["results"][r][sc][split], n_boot))
                     for split in splits]
            lines.append(f"| {r} | {data[sc]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def render_readme(results_json: str | os.PathLike, readme: str | os.PathLike, *, check: bool = False) -> bool:
    """Write the study section of ``readme`` (between :data:`README_MARKERS`) from ``results_json``.

    With ``check=True`` nothing is written; returns whether the section already matches.
    """
    from geo6d._io import write_section

    doc = json.loads(Path(results_json).read_text())
    return write_section(readme, README_MARKERS, render_markdown(doc), check=check)


# ----------------------------------------------------------------------------- plots
def _plot_loss_balance(histories: dict[str, list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for i, (name, h) in enumerate(histories.items()):
        ep = [r["epoch"] for r in h]
        c = f"C{i % 10}"
        ax[0].plot(ep, [r["train_rot_part"] for r in h], color=c, label=f"{name}: rotation")
        ax[0].plot(ep, [r["train_trans_part"] for r in h], color=c, ls="--")
        ax[1].plot(ep, [r["train_trans_part"] / max(r["train_rot_part"] + r["train_trans_part"], 1e-30) for r in h],
                   color=c, label=name)
    ax[0].set_yscale("log")
    ax[0].set_title("ADD² loss parts (Eq. 7), training, m²\nsolid: rotation, dashed: translation", fontsize=9)
    ax[0].set_xlabel("epoch")
    ax[0].legend(fontsize=6)
    ax[1].set_title("translation share of the ADD² loss", fontsize=9)
    ax[1].set_xlabel("epoch")
    ax[1].set_ylim(0, 1)
    ax[1].legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _plot_accuracy(results: dict, cfg: StudyConfig, splits, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..nn.train import THRESHOLDS

    sc = cfg.scenarios[0]
    fig, axes = plt.subplots(1, len(splits), figsize=(3.6 * len(splits), 3.6), squeeze=False)
    for ax, split in zip(axes[0], splits):
        for i, row in enumerate(cfg.rows):
            ax.plot(THRESHOLDS, results[row][sc][split]["curve"], color=f"C{i % 10}",
                    ls="-" if i < 10 else "--", label=row)
        ax.axvline(0.1, color="grey", lw=0.8, ls=":")
        ax.set_title(f"{SPLIT_LABELS[split]} ({sc})", fontsize=9)
        ax.set_xlabel("ADD(S) threshold / diameter")
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("accuracy (mean over seeds)")
    axes[0][-1].legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def quick_study(out_dir: str = "runs/demo-study", *, seed: int = 0, cache_dir: str | None = None,
                progress: bool = True, workers: int = 2) -> StudyResult:
    """The ~1-minute study for ``geo6d demo``: (1) absolute, (1) offset and (4) on a small
    LM-O-like benchmark (procedural objects when the LM-O data is absent), one seed, 10 %
    data, fixed lr and λ (not tuned: too few runs for a verdict; run ``geo6d study --quick``)."""
    cfg = StudyConfig(rows=("(1) absolute XYD", BASELINE, "(4) + t0/(D·d0)"), seeds=(int(seed),),
                      scenarios=("low_data",), data=dict(n_train=800, n_val=40, n_test=100, n_gap=100, grid_side=32),
                      steps=100, batch_size=20, lr=3e-3, lambda_geo=1.0, out_dir=out_dir, cache_dir=cache_dir,
                      workers=workers, n_boot=2000)
    return run_study(cfg, progress=progress)
