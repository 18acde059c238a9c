"""Training and evaluation of a Geo6D regressor on the synthetic benchmark.

:func:`train` is seeded and deterministic (``torch.use_deterministic_algorithms``;
the sample order of epoch ``e`` comes from a generator seeded by
``(seed, e)``), writes per-epoch metrics to ``metrics.csv`` and
``metrics.json``, and an atomic checkpoint ``checkpoint.pt`` (tmp file +
``os.replace``) after every epoch.  ``resume=True`` continues from it after a
kill and gives the same weights as an uninterrupted run.  Checkpoints are
read with ``torch.load(weights_only=True)`` (no arbitrary pickle: the
configs travel as JSON strings).

Under ``torchrun`` it trains with DistributedDataParallel (:mod:`geo6d.nn.ddp`);
rank 0 evaluates and writes files.

Outputs in ``out_dir``: ``config.json``, ``metrics.csv``, ``metrics.json``,
``checkpoint.pt``, ``eval.json`` (final ADD(S) per sample and split),
``loss_balance.png`` (the ADD loss's rotation / translation parts and the Geo
loss per epoch — the paper's Fig. 3) and ``accuracy_threshold.png``.
"""
from __future__ import annotations

import csv
import errno
import io
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from . import ddp
from .head import Geo6D, ModelConfig
from .options import host_spec
from .losses import Geo6DLoss
from .batches import make_source
from .regressor import build_regressor
from .._config import DictConfig
from .._io import atomic_write_bytes, atomic_write_text, input_file_problem, remove_stale_temporaries
from .._progress import progress_bar

__all__ = ["TrainConfig", "train", "evaluate", "load_checkpoint", "load_data", "accuracy_curve",
           "CHECKPOINT"]

CHECKPOINT = "checkpoint.pt"
THRESHOLDS = np.linspace(0.005, 0.2, 40)  # fractions of the object diameter


@dataclass
class TrainConfig(DictConfig):
    """Everything a run depends on (saved as ``config.json``).

    ``benchmark`` names the data (:data:`geo6d.sim.synthetic.BENCHMARKS`): ``"points"``
    (the point-subset benchmark of :mod:`geo6d.sim.synthetic`) or ``"lmo_like"`` (the
    image-grid benchmark of :mod:`geo6d.sim.lmo_like`, which the dense host needs);
    ``data`` is its config as a dict (rendered once and cached in ``cache_dir``), or
    ``data_path`` an ``.npz`` written by :func:`geo6d.sim.synthetic.save`.
    ``train_fraction`` < 1 trains on a fixed random subset (the paper's 10 % setting)
    drawn from ``subset_seed`` (default: the data's seed), so every row and every
    training seed sees the same subset.  ``eval_splits`` None = every split but train.
    ``plots``: whether ``geo6d train`` draws the run's plots after it (:func:`geo6d.app.plots.draw_run`);
    the loop itself draws nothing.
    """

    model: dict = field(default_factory=dict)
    benchmark: str = "points"
    data: dict = field(default_factory=dict)
    data_path: str | None = None
    cache_dir: str | None = None
    out_dir: str = "runs/geo6d"
    epochs: int = 20
    batch_size: int = 32
    lr: float = 1e-3
    lr_min: float = 1e-5
    weight_decay: float = 0.0
    seed: int = 0
    train_fraction: float = 1.0
    subset_seed: int | None = None
    eval_splits: tuple | None = None
    eval_every: int = 1
    device: str = "cpu"
    threads: int | None = None
    workers: int = 0
    progress: bool = True
    plots: bool = True

    @classmethod
    def migrate(cls, d: dict) -> dict:
        """``d`` in today's names, its nested ``model`` and ``data`` configs too (a saved run's config)."""
        d = super().migrate(d)
        return {**d, "model": ModelConfig.migrate(d.get("model") or {}),
                "data": _migrate_data(d.get("benchmark", "points"), d.get("data") or {})}

    def __post_init__(self):
        self.model = ModelConfig.migrate(self.model)
        self.data = _migrate_data(self.benchmark, self.data)
        mc = ModelConfig.from_dict(self.model)  # validates
        from geo6d.sim.synthetic import BENCHMARKS

        from geo6d.readers.registry import READERS

        from .data import RealDataConfig

        if self.benchmark not in (*BENCHMARKS, *READERS):  # a reader's name: its frames, streamed
            raise ValueError(f"expected 'benchmark' in {(*BENCHMARKS, *READERS)}, got {self.benchmark!r}")
        if self.benchmark in READERS:
            if self.data_path is not None:
                raise ValueError(f"expected no 'data_path' with the real benchmark {self.benchmark!r}, got "
                                 f"{self.data_path!r}")
            self.data = RealDataConfig.from_dict({**self.data, "reader": self.benchmark}).to_dict()  # validates
        elif host_spec(mc.host).layout == "grid" and self.benchmark != "lmo_like" and self.data_path is None:
            raise ValueError(f"expected benchmark 'lmo_like' (image grids) for the dense host, got {self.benchmark!r}")
        n_train = self.data.get("n_train", 1) if self.benchmark in BENCHMARKS and self.data_path is None else 1
        if isinstance(n_train, (int, np.integer)) and n_train < 1:
            raise ValueError(f"expected a positive data 'n_train' (--n-train) to train on, got {n_train}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise ValueError(f"expected 'workers' as an integer ≥ 0, got {self.workers!r}")
        if not 0 < float(self.train_fraction) <= 1:
            raise ValueError(f"expected 'train_fraction' in (0, 1], got {self.train_fraction}")
        for name in ("epochs", "batch_size", "eval_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"expected a positive '{name}', got {getattr(self, name)}")
        if not float(self.lr) > 0:
            raise ValueError(f"expected a positive 'lr', got {self.lr}")
        if self.eval_splits is not None:
            self.eval_splits = tuple(self.eval_splits)

    @property
    def model_config(self) -> ModelConfig:
        return ModelConfig.from_dict(self.model)


    @classmethod
    def from_json(cls, path) -> "TrainConfig":
        return cls.from_dict(json.loads(Path(path).read_text()))


def _migrate_data(benchmark: str, data: dict) -> dict:
    """``data`` in today's names; a reader's data migrate knowing the reader (its old top-level
    options move into ``options``)."""
    from geo6d.readers.registry import READERS

    cls = _data_config_class(benchmark)
    return cls.migrate({**data, "reader": benchmark} if benchmark in READERS else data)


def _data_config_class(benchmark: str):
    """The config class of a benchmark's ``data`` dict (unknown benchmarks: TrainConfig says so)."""
    from geo6d.sim.lmo_config import LmoLikeConfig
    from geo6d.sim.synthetic import SyntheticConfig

    from .data import RealDataConfig

    return {"points": SyntheticConfig, "lmo_like": LmoLikeConfig}.get(benchmark, RealDataConfig)


# ----------------------------------------------------------------------------- io
def _save_checkpoint(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path, map_location="cpu") -> dict:
    """A checkpoint dict, read with ``weights_only=True`` (tensors and plain containers only).

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for one that is not a
    ``torch.save`` file (torch's unpickler fails on foreign bytes with assorted exceptions)."""
    path = Path(path)
    problem = input_file_problem(path)
    if problem is not None:
        raise FileNotFoundError(errno.ENOENT, f"expected a checkpoint file, got {problem}", str(path))
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as exc:  # noqa: BLE001 - UnpicklingError, RuntimeError, IndexError, EOFError, ...
        # torch's own message runs to several lines of advice: its first sentence says what failed
        first = next((line.strip() for line in str(exc).splitlines() if line.strip()), "").split(". ")[0][:120]
        raise ValueError(f"expected a checkpoint written by geo6d train (torch.save), got {path}, which "
                         f"torch.load cannot read ({type(exc).__name__}: {first})") from exc


def _write_metrics(out: Path, history: list[dict]) -> None:
    atomic_write_text(out / "metrics.json", json.dumps(history, indent=1))
    keys: list[str] = []
    for row in history:
        keys += [k for k in row if k not in keys]
    s = io.StringIO()
    w = csv.DictWriter(s, fieldnames=keys)
    w.writeheader()
    w.writerows(history)
    atomic_write_text(out / "metrics.csv", s.getvalue())


# ----------------------------------------------------------------------------- data
def load_data(cfg: TrainConfig):
    """The splits of ``cfg`` (:class:`~geo6d.sim.synthetic.PoseData` or
    :class:`~geo6d.sim.grid.GridData`, memory-mapped)."""
    from geo6d.sim import synthetic

    from geo6d.readers.registry import READERS

    from .data import PoseDataset, RealDataConfig

    if cfg.benchmark in READERS:  # streamed from the frames: the index only, nothing decoded yet
        mc = cfg.model_config
        return {"train": PoseDataset(RealDataConfig.from_dict(cfg.data), mc.host, with_rgb=bool(mc.rgb))}
    if cfg.data_path is not None:
        return synthetic.load(cfg.data_path)
    return synthetic.load_benchmark(cfg.benchmark, cfg.data, cfg.cache_dir)


def _train_indices(n: int, cfg: TrainConfig) -> torch.Tensor:
    """The fixed training subset (all of it unless ``train_fraction`` < 1), drawn from
    ``subset_seed`` or the data's seed — never from the training seed."""
    if cfg.train_fraction >= 1:
        return torch.arange(n)
    seed = cfg.subset_seed if cfg.subset_seed is not None else int(cfg.data.get("seed", 0))
    g = torch.Generator().manual_seed(int(seed) * 7919 + 17)
    k = max(1, int(round(cfg.train_fraction * n)))
    return torch.sort(torch.randperm(n, generator=g)[:k]).values


def _epoch_order(idx: torch.Tensor, seed: int, epoch: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))
    return idx[torch.randperm(idx.numel(), generator=g)]


# ----------------------------------------------------------------------------- evaluation
def _accuracy(errors: np.ndarray, diameters: np.ndarray, fraction: float) -> float:
    from geo6d.metrics import accuracy

    return float(accuracy(errors, diameters, fraction))


def accuracy_curve(errors: np.ndarray, diameters: np.ndarray, thresholds=THRESHOLDS) -> np.ndarray:
    """Fraction of samples with ``error < k·diameter`` for each ``k`` (strict, as LineMOD)."""
    return np.array([_accuracy(errors, diameters, float(k)) for k in thresholds])


@torch.no_grad()
def evaluate(model: Geo6D, source, *, pose_source: str | None = None, batch_size: int = 256) -> dict:
    """ADD(S) of every sample (metres) and the accuracy at 0.1·diameter.

    ``source``: a :func:`geo6d.nn.batches.make_source` (or a split, wrapped here).
    Errors are :func:`geo6d.metrics.add_s` (ADD-S, ``gt_to_pred``, for the symmetric
    objects, ADD otherwise) in float64 on the benchmark's model points; ``acc`` is
    :func:`geo6d.metrics.accuracy` (ADD(S) < 0.1 d).  Also ``adds_mean``, ``errors`` (S,),
    ``diameters`` (S,), ``correct`` (S,) bool and ``rot_part`` / ``trans_part``, the means of
    :func:`geo6d.metrics.add_loss_decomposition` (m²).
    """
    from geo6d import metrics, orthonormalize

    from .batches import make_source

    if not hasattr(source, "batch"):
        source = make_source(source, next(model.parameters()).device)
    was = model.training
    model.eval()
    n = len(source)
    Rs, ts = [], []
    for s in range(0, n, batch_size):
        b = source.batch(torch.arange(s, min(n, s + batch_size)))
        out = model(b["points"], b["mask"], b["rgb"], b["roi"], b["K"], pose_source=pose_source)
        Rs.append(out.R.double().cpu())
        ts.append(out.t.double().cpu())
    model.train(was)
    # The network's rotations are float32 (orthonormal to ~1e-6); the metrics check
    # float64 rotations to 1e-6, so project them onto SO(3) in float64 first.
    R, t = orthonormalize(torch.cat(Rs).numpy()), torch.cat(ts).numpy()
    Rg, tg, obj = orthonormalize(source.R), source.t, source.obj
    errors, rot, trans = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in np.unique(obj):
        sel = np.nonzero(obj == k)[0]
        pts = source.model_points[k]
        errors[sel] = metrics.add_s(R[sel], t[sel], Rg[sel], tg[sel], pts, bool(source.symmetric[k]))
        parts = metrics.add_loss_decomposition(R[sel], t[sel], Rg[sel], tg[sel], pts)
        rot[sel], trans[sel] = parts.rotation, parts.translation
    diam = source.diameter[obj]
    return {
        "acc": _accuracy(errors, diam, 0.1),
        "correct": errors < 0.1 * diam,  # the strict rule of geo6d.metrics.accuracy, per sample
        "adds_mean": float(errors.mean()),
        "rot_part": float(rot.mean()),
        "trans_part": float(trans.mean()),
        "errors": errors,
        "diameters": diam,
    }


# ----------------------------------------------------------------------------- training
def _set_determinism(cfg: TrainConfig) -> None:
    if cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    if str(cfg.device).startswith("cuda"):
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)


def config_differences(cfg: TrainConfig, saved: dict) -> list[str]:
    """The fields of ``cfg`` that a run saved with config ``saved`` cannot be resumed across
    (everything but ``epochs``, ``progress``, ``threads`` and ``plots``)."""
    mine, saved = _resolve_paths(cfg.to_dict()), _resolve_paths(TrainConfig.migrate(saved))
    same = lambda a, b: json.dumps(a, default=list, sort_keys=True) == json.dumps(b, default=list, sort_keys=True)  # noqa: E731
    return sorted(k for k in mine if k not in ("epochs", "progress", "threads", "plots") and not same(mine[k], saved.get(k)))


def _resolve_paths(d: dict) -> dict:
    """``d`` with its folder / file fields as resolved absolute paths (``r/``, ``r`` and
    ``/abs/r`` name one folder), those of its ``data`` dict and its reader's path options too."""
    from geo6d.readers.registry import READERS, reader_class

    def norm(v):
        return str(Path(v).expanduser().resolve()) if isinstance(v, (str, os.PathLike)) and str(v) else v

    out = {k: norm(v) if k in ("out_dir", "cache_dir", "data_path") else v for k, v in d.items()}
    if isinstance(out.get("data"), dict):
        out["data"] = {k: norm(v) if k in ("root", "models_dir", "targets") else v for k, v in out["data"].items()}
        reader, options = out["data"].get("reader"), out["data"].get("options")
        if isinstance(options, dict) and reader in READERS:
            paths = {o.name for o in reader_class(reader).OPTIONS if o.path}
            out["data"]["options"] = {k: norm(v) if k in paths else v for k, v in options.items()}
    return out


def train_step(net, model: Geo6D, loss_fn: Geo6DLoss, opt: torch.optim.Optimizer, b: dict) -> dict:
    """One optimisation step on batch ``b`` (a dict of tensors, see :mod:`geo6d.nn.batches`); returns the loss parts.

    ``net`` is ``model`` or its DistributedDataParallel wrapper; the Geo head's
    target is added to ``b`` when the model has the head.
    """
    with_geo = model.config.geo_head
    # the dense host's per-pixel poses only where the loss reads them: the same loss, with the rotation and
    # translation heads at the loss's and the pose rule's pixels (57 of 256 cells at the study's sizes)
    pixels = loss_fn.pixel_index(b["mask"]) if host_spec(model.config.host).per_pixel else None
    o = net(b["points"], b["mask"], b["rgb"], b["roi"], b["K"], with_geo=with_geo, pose_source="head", pixels=pixels)
    if with_geo:
        b["geo_target"] = model.geo_target(b["points"], b["mask"], b["R"], b["t"], o.t0)
    loss, logs = loss_fn(o, b)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return logs


def _fitted_model(cfg: TrainConfig, tr, train_idx, device) -> Geo6D:
    """The seeded model with its input and target statistics from (at most) 2000 crops of the
    training subset (bounded memory)."""
    torch.manual_seed(cfg.seed)
    model = build_regressor(cfg.model_config).to(device)
    n_fit = min(len(train_idx), getattr(tr, "fit_items", 2000))
    fit_idx = train_idx[torch.linspace(0, len(train_idx) - 1, n_fit).round().long()]
    sub = tr.batch(fit_idx)
    if sub is None:
        raise ValueError("expected training instances the reader can decode, got none among the first "
                         f"{n_fit} (check min_points, the masks and the depth files)")
    model.fit_normalizer(sub["points"], sub["mask"], sub["R"], sub["t"], sub["rgb"], sub["roi"], sub["K"])
    return model


def _resume(cfg: TrainConfig, ck_path: Path, model, opt, device):
    """Load the checkpoint into ``model`` and ``opt``; (scheduler, history, epochs done)."""
    ck = load_checkpoint(ck_path, map_location=device)
    diff = config_differences(cfg, json.loads(ck["config"]))
    if diff:
        raise ValueError(f"expected the checkpoint's config for --resume, got different {diff} in {ck_path}")
    model.load_state_dict(ck["model"])
    opt.load_state_dict(ck["optimizer"])
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr_min)
    sched.load_state_dict(ck["scheduler"])
    sched.T_max = cfg.epochs  # epochs may have grown
    return sched, json.loads(ck["history"]), int(ck["epoch"])


def _run_epoch(cfg: TrainConfig, net, model, loss_fn, opt, sched, tr, train_idx, epoch: int, info, device) -> dict:
    """One epoch of steps (this rank's shard of every batch); the epoch's row of the history."""
    net.train()
    order = _epoch_order(train_idx, cfg.seed, epoch)
    nb = max(1, len(order) // cfg.batch_size)  # drop the ragged last batch: equal steps on every rank
    sums: dict[str, float] = {}
    t0 = time.perf_counter()
    bar = tr.batches([ddp.shard(order[i * cfg.batch_size : (i + 1) * cfg.batch_size], info)
                      for i in range(nb)], epoch)
    if cfg.progress and info.is_main:
        bar = progress_bar(bar, total=nb, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="batch", leave=False)
    steps = 0
    for b in bar:
        logs = train_step(net, model, loss_fn, opt, b)
        steps += 1
        for k, v in logs.items():
            sums[k] = sums.get(k, 0.0) + v
    sched.step()
    sums = ddp.all_reduce_sums({**sums, "_n": float(max(steps, 1))}, info, device)
    n_all = sums.pop("_n")
    return {"epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], **{f"train_{k}": v / n_all for k, v in sums.items()},
            "epoch_seconds": time.perf_counter() - t0,
            "samples_per_second": nb * cfg.batch_size / max(time.perf_counter() - t0, 1e-9)}


def _final_eval(model, evals: dict) -> dict:
    """Per split: accuracy, mean ADD(S), every error and diameter, the accuracy-threshold curve."""
    final = {}
    for s, d in evals.items():
        r = evaluate(model, d)
        final[s] = {"acc": r["acc"], "adds_mean": r["adds_mean"], "errors": r["errors"].tolist(),
                    "diameters": r["diameters"].tolist(),
                    "curve": accuracy_curve(r["errors"], r["diameters"]).tolist(),
                    "rot_part": r["rot_part"], "trans_part": r["trans_part"]}
    final["thresholds"] = THRESHOLDS.tolist()
    return final


def train(cfg: TrainConfig, *, resume: bool = False, stop_after: int | None = None, data=None,
          verbose: bool = True, save_rank_weights: bool = False) -> dict:
    """Train (or resume) a run; returns ``{"history", "eval", "model", "out_dir", "seconds"}``.

    Parameters
    ----------
    cfg : TrainConfig
    resume : continue from ``out_dir/checkpoint.pt`` (same config required, paths compared
        resolved, ``epochs`` may grow); a missing checkpoint is an error
    stop_after : stop after this many epochs *of this call* (as if killed after the checkpoint)
    data : pre-loaded splits (dict of PoseData) to skip :func:`load_data`
    save_rank_weights : every rank writes its final weights to ``weights_rank<r>.pt``
        (to check that DDP ranks end equal)
    """
    ddp.check_device(cfg.device)
    _set_determinism(cfg)
    info = ddp.init(cfg.device)
    device = torch.device(f"cuda:{info.local_rank}" if str(cfg.device).startswith("cuda") and info.distributed
                          else cfg.device)
    out = Path(cfg.out_dir)
    if info.is_main:
        out.mkdir(parents=True, exist_ok=True)
    mcfg = cfg.model_config
    splits = load_data(cfg) if data is None else data
    tr = make_source(splits["train"], device, workers=cfg.workers)
    names = cfg.eval_splits if cfg.eval_splits is not None else [s for s in splits if s != "train"]
    evals = {s: make_source(splits[s], device) for s in names if s in splits and len(splits[s])}
    if len(tr) == 0:
        raise ValueError("expected training samples, got an empty train split (n_train = 0?)")
    train_idx = _train_indices(len(tr), cfg)

    model = _fitted_model(cfg, tr, train_idx, device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr_min)
    loss_fn = Geo6DLoss.from_config(mcfg)
    history: list[dict] = []
    start = 0
    ck_path = out / CHECKPOINT
    if resume and not ck_path.is_file():
        raise ValueError(f"expected a checkpoint to resume at {ck_path}, got none (leave out --resume to start afresh)")
    if info.is_main:
        remove_stale_temporaries(out)  # the half-written files of an earlier run killed while writing them
    if resume:
        sched, history, start = _resume(cfg, ck_path, model, opt, device)
    net = model
    if info.distributed:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    if info.is_main:
        atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=1, default=list))

    # the fusion's prior: the head's errors on the validation split (none: the fusion stays uncalibrated)
    calibration = evals.get("val") if mcfg.geo_head and mcfg.geo_target == "geo6d" else None
    t_start = time.perf_counter()
    epochs_run = 0
    for epoch in range(start, cfg.epochs):
        if stop_after is not None and epochs_run >= stop_after:
            break
        row = _run_epoch(cfg, net, model, loss_fn, opt, sched, tr, train_idx, epoch, info, device)
        if info.is_main and epoch + 1 == cfg.epochs and calibration is not None:
            row["fusion_var"] = list(model.calibrate_fusion(calibration))  # saved with the last checkpoint
        if info.is_main and ((epoch + 1) % cfg.eval_every == 0 or epoch + 1 == cfg.epochs):
            for s, d in evals.items():
                r = evaluate(model, d)
                row.update({f"{s}_acc": r["acc"], f"{s}_adds_mean": r["adds_mean"],
                            f"{s}_rot_part": r["rot_part"], f"{s}_trans_part": r["trans_part"]})
        history.append(row)
        if info.is_main:
            _write_metrics(out, history)
            _save_checkpoint(ck_path, {
                "model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                "epoch": epoch + 1, "config": json.dumps(cfg.to_dict(), default=list),
                "history": json.dumps(history),
            })
            if verbose:
                accs = "  ".join(f"{k}={v:.3f}" for k, v in row.items() if k.endswith("_acc"))
                print(f"[train] epoch {epoch + 1}/{cfg.epochs} loss={row.get('train_loss', float('nan')):.4g} "
                      f"{accs} ({row['epoch_seconds']:.1f} s)", flush=True)
        ddp.barrier(info)
        epochs_run += 1

    result = {"history": history, "model": model, "out_dir": str(out), "eval": {},
              "seconds": time.perf_counter() - t_start, "rank": info.rank, "finished": len(history) >= cfg.epochs}
    if info.is_main and result["finished"]:
        result["eval"] = _final_eval(model, evals)
        atomic_write_text(out / "eval.json", json.dumps(result["eval"]))
    if save_rank_weights:
        _save_checkpoint(out / f"weights_rank{info.rank}.pt", model.state_dict())
    ddp.shutdown(info)
    return result


def model_from_checkpoint(path, map_location="cpu") -> tuple[Geo6D, TrainConfig]:
    """Rebuild the trained model (eval mode) and its config from a checkpoint."""
    ck = load_checkpoint(path, map_location)
    if not isinstance(ck, dict) or not {"model", "config"} <= set(ck):
        raise ValueError(f"expected a checkpoint of geo6d train (with 'model' and 'config'), got {path} with "
                         f"{sorted(ck) if isinstance(ck, dict) else type(ck).__name__}")
    cfg = TrainConfig.from_dict(json.loads(ck["config"]))
    model = build_regressor(cfg.model_config)
    model.load_state_dict(ck["model"])
    return model.to(map_location).eval(), cfg
