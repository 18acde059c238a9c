"""``geo6d train``, ``geo6d eval`` and ``geo6d study``.

Registered into the main CLI by :func:`register`; also runnable on its own
(``python -m geo6d.app.train_cli train ...``), which is how ``torchrun`` starts it::

    python -m torch.distributed.run --standalone --nproc_per_node 2 -m geo6d.app.train_cli train --out runs/ddp

Configuration precedence: defaults < ``--config`` JSON (a
:class:`~geo6d.nn.train.TrainConfig` dict) < ``--row`` (an ablation row) < flags.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from geo6d import KINDS, STRATEGIES
from geo6d.nn.options import FRAMES, GEO_TARGETS, HOST_SPECS, HOSTS, POSE_SOURCES, REPRESENTATIONS, SCALINGS, TRANSLATIONS
from geo6d.readers.registry import READERS, reader_class
from geo6d.sim.synthetic import BENCHMARKS

from .reader_flags import add_reader_flags, reader_from_args

#: The study's scenarios (geo6d.app.study.SCENARIOS, whose module imports torch; a test checks they agree).
_SCENARIOS = ("low_data", "full")

__all__ = ["register", "main", "config_from_args"]

_MODEL_FLAGS = {  # flag dest -> ModelConfig field
    "kind": "kind", "strategy": "strategy", "translation": "translation", "geo_target": "geo_target",
    "lambda_geo": "lambda_geo", "rotation": "rotation", "width": "width", "hidden": "hidden",
    "pose_source": "pose_source", "host": "host", "frame": "frame", "input_scaling": "input_scaling",
}
_DATA_FLAGS = {"n_train": "n_train", "n_test": "n_test", "n_gap": "n_gap", "n_points": "n_points",
               "models_dir": "models_dir", "rotation_range": "rotation_range", "data_seed": "seed"}
_TRAIN_FLAGS = ("epochs", "batch_size", "lr", "seed", "device", "threads", "train_fraction", "cache_dir", "benchmark",
                "workers")


def _add_model_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model (ablation switches; default: full Geo6D)")
    g.add_argument("--row", help="start from this ablation row of Tables 5-6 (geo6d.nn.regressor.ABLATIONS)")
    g.add_argument("--kind", choices=KINDS, help="feature kind of the inputs (geo6d.KINDS)")
    g.add_argument("--dd0", dest="dd0", action="store_true", default=None, help="add the d·d0 channel (any inputs)")
    g.add_argument("--no-dd0", dest="dd0", action="store_false", default=None, help="drop the d·d0 channel")
    g.add_argument("--t0-over-dd0", dest="t0_over_dd0", action="store_true", default=None,
                   help="add the t0/(d·d0) channels (any inputs)")
    g.add_argument("--no-t0-over-dd0", dest="t0_over_dd0", action="store_false", default=None,
                   help="drop the t0/(d·d0) channels")
    g.add_argument("--exact-kappa", action="store_true", default=None, help="add the exact κ channel")
    g.add_argument("--rgb", action="store_true", default=None, help="add per-point RGB")
    g.add_argument("--strategy", choices=STRATEGIES, help="reference-point strategy (geo6d.STRATEGIES)")
    g.add_argument("--translation", choices=TRANSLATIONS)
    g.add_argument("--no-geo-head", dest="geo_head", action="store_false", default=None)
    g.add_argument("--geo-target", choices=GEO_TARGETS)
    g.add_argument("--lambda-geo", type=float)
    g.add_argument("--rotation", choices=REPRESENTATIONS)
    g.add_argument("--width", type=int)
    g.add_argument("--hidden", type=int)
    g.add_argument("--pose-source", choices=POSE_SOURCES)
    g.add_argument("--host", choices=HOSTS, help="; ".join(f"{k}: {v.summary}" for k, v in HOST_SPECS.items()))
    g.add_argument("--frame", choices=FRAMES, help="the crop's input frame")
    g.add_argument("--input-scaling", choices=SCALINGS)


def _add_data_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("data (synthetic benchmark, rendered once and cached)")
    g.add_argument("--data", dest="data_path", help="an .npz written by geo6d.sim.synthetic.save")
    g.add_argument("--benchmark", choices=BENCHMARKS,
                   help="the point-subset benchmark or the LM-O-like image-grid one (dense host)")
    g.add_argument("--cache-dir", help="render cache folder (default $GEO6D_CACHE or ~/.cache/geo6d)")
    g.add_argument("--n-train", type=int)
    g.add_argument("--n-test", type=int)
    g.add_argument("--n-gap", type=int)
    g.add_argument("--n-points", type=int)
    g.add_argument("--rotation-range", type=float, help="max rotation angle (deg) from the canonical pose")
    g.add_argument("--data-seed", type=int)


def _add_real_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("real frames (streamed from the files, instead of a synthetic benchmark)")
    add_reader_flags(g, also={"--models-dir": "without a reader folder, a BOP models folder instead of the "
                                                "procedural objects"})
    g.add_argument("--targets", help="a test_targets_bop19.json: keep only its (scene, image, object)s")
    g.add_argument("--min-visib-fract", type=float, help="least visible fraction of an instance (default 0.1)")
    g.add_argument("--obj-id", type=int, nargs="+", help="objects to train on (default: all)")
    g.add_argument("--grid-side", type=int, help="dense host: side of the resized crop (default 32)")
    g.add_argument("--min-points", type=int, help="fewest valid depth pixels an instance needs (default 32)")
    g.add_argument("--workers", type=int, help="DataLoader worker processes decoding the frames (default 0)")


#: real-frame flag dest -> RealDataConfig field, besides the reader's own options
_REAL_FLAGS = {"targets": "targets", "min_visib_fract": "min_visib_fract", "obj_id": "obj_ids",
               "grid_side": "grid_side", "min_points": "min_points", "n_points": "n_points", "data_seed": "seed"}


def _real_data(args, base: dict) -> tuple[str, dict] | None:
    """``(benchmark, data)`` of a reader's root flag (None without one)."""
    real = reader_from_args(args, free=("--models-dir",))
    if real is None:
        for dest in ("targets", "min_visib_fract", "obj_id", "grid_side", "min_points"):
            if getattr(args, dest, None) is not None:
                roots = " or ".join(reader_class(n).root_flag for n in READERS)
                raise ValueError(f"expected {roots} with --{dest.replace('_', '-')}, got neither")
        return None
    name, root, options = real
    for dest, flag in (("n_train", "--n-train"), ("n_test", "--n-test"), ("n_gap", "--n-gap"),
                       ("rotation_range", "--rotation-range"), ("data_path", "--data"), ("benchmark", "--benchmark")):
        if getattr(args, dest, None) is not None:
            raise ValueError(f"expected no synthetic-data flag with {reader_class(name).root_flag}, got {flag}")
    data = {**(base.get("data", {}) if base.get("benchmark") == name else {}), "root": root}
    if options:
        data["options"] = {**data.get("options", {}), **options}
    for dest, key in _REAL_FLAGS.items():
        if getattr(args, dest, None) is not None:
            data[key] = getattr(args, dest)
    return name, data


def config_from_args(args):
    """The :class:`TrainConfig` the flags describe (see the precedence in the module docstring)."""
    from ..nn.regressor import ABLATIONS
    from ..nn.train import TrainConfig

    base = json.loads(Path(args.config).read_text()) if getattr(args, "config", None) else {}
    model = dict(base.get("model", {}))
    if getattr(args, "row", None):
        if args.row not in ABLATIONS:
            raise ValueError(f"expected --row from {list(ABLATIONS)}, got {args.row!r}")
        model.update(ABLATIONS[args.row])
    for flag in ("dd0", "t0_over_dd0", "exact_kappa", "rgb", "geo_head"):
        if getattr(args, flag, None) is not None:
            model[flag] = getattr(args, flag)
    for dest, key in _MODEL_FLAGS.items():
        if getattr(args, dest, None) is not None:
            model[key] = getattr(args, dest)
    data = dict(base.get("data", {}))
    for dest, key in _DATA_FLAGS.items():
        if getattr(args, dest, None) is not None:
            data[key] = getattr(args, dest)
    d = {**base, "model": model, "data": data}
    real = _real_data(args, base)
    if real is not None:
        d["benchmark"], d["data"] = real
    for k in _TRAIN_FLAGS:
        if getattr(args, k, None) is not None:
            d[k] = getattr(args, k)
    if getattr(args, "data_path", None):
        d["data_path"] = args.data_path
    if getattr(args, "out", None):
        d["out_dir"] = args.out
    if getattr(args, "no_progress", False):
        d["progress"] = False
    if getattr(args, "no_plots", False):
        d["plots"] = False
    return TrainConfig.from_dict(d)


def _cmd_train(args) -> int:
    from ..nn.train import train

    cfg = config_from_args(args)
    res = train(cfg, resume=args.resume, stop_after=args.stop_after, save_rank_weights=args.save_rank_weights)
    if res["rank"] == 0 and cfg.plots:
        from .plots import draw_run

        draw_run(res)
    if res["rank"] == 0 and res["eval"]:
        for s, r in res["eval"].items():
            if isinstance(r, dict):
                print(f"[train] final {s}: ADD(S)-0.1d accuracy {r['acc']:.3f}, mean ADD(S) {r['adds_mean'] * 1000:.1f} mm")
        print(f"[train] wrote {res['out_dir']} in {res['seconds']:.1f} s")
    return 0


def _cmd_eval(args) -> int:
    from geo6d._io import check_output_file

    for flag, value in (("--out", args.out), ("--bop-csv", getattr(args, "bop_csv", None))):
        if value:  # before the model is loaded and the frames evaluated
            check_output_file(value, flag)
    import torch

    from geo6d import metrics

    from ..nn.batches import make_source
    from .._io import atomic_write_text
    from ..nn.ddp import check_device
    from ..nn.train import accuracy_curve, evaluate, load_data, model_from_checkpoint
    from .plots import plot_accuracy_curves

    check_device(args.device)
    if reader_from_args(args) is not None:
        from .evaluate_real import main_from_args

        return main_from_args(args)
    if getattr(args, "bop_csv", None) or getattr(args, "viz", 0):
        print("error: expected --bop-root with --bop-csv / --viz, got the synthetic benchmark", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    model, cfg = model_from_checkpoint(args.checkpoint, args.device)
    if args.data_path:
        cfg.data_path = args.data_path
    if args.cache_dir:
        cfg.cache_dir = args.cache_dir
    splits = load_data(cfg)
    report, curves = {}, {}
    for s in args.split or [name for name in splits if name != "train"]:
        if s not in splits:
            print(f"error: expected a split in {sorted(splits)}, got {s!r}", file=sys.stderr)
            return 2
        r = evaluate(model, make_source(splits[s], args.device), pose_source=args.pose_source)
        curves[s] = accuracy_curve(r["errors"], r["diameters"])
        report[s] = {"acc": r["acc"], "adds_mean": r["adds_mean"], "rot_part": r["rot_part"],
                     "trans_part": r["trans_part"], "n": int(len(r["errors"])),
                     "auc_vocap_0.1m": float(metrics.auc_vocap(r["errors"], check_units=False)),  # metres
                     "auc_exact_0.1m": float(metrics.auc_exact(r["errors"]))}
        print(f"[eval] {s}: ADD(S)-0.1d {r['acc']:.3f}  mean ADD(S) {r['adds_mean'] * 1000:.1f} mm  (n={len(r['errors'])})")
    out = Path(args.out) if args.out else Path(args.checkpoint).with_name(f"eval_{args.pose_source or 'config'}.json")
    atomic_write_text(out, json.dumps(report, indent=1))
    plot_accuracy_curves(curves, out.with_suffix(".png"))
    print(f"[eval] wrote {out} and {out.with_suffix('.png')}")
    return 0


def _cmd_study(args) -> int:
    from .study import StudyConfig, find_lmo_root, render_readme, run_study

    if args.device is not None:
        from ..nn.ddp import check_device

        check_device(args.device)
    if args.render_readme:
        src = Path(args.results or Path(args.out or "docs/study") / "results.json")
        if not src.is_file():
            raise SystemExit(f"error: expected a study results.json at {src}, got no such file")
        same = render_readme(src, args.render_readme, check=args.check)
        if args.check and not same:
            print(f"error: the study section of {args.render_readme} is not the rendering of {src}", file=sys.stderr)
            return 1
        print(f"[study] {'checked' if args.check else 'rendered'} {args.render_readme} from {src}")
        return 0
    over = {k: getattr(args, k) for k in ("steps", "workers", "threads", "cache_dir", "device", "lr", "lambda_geo",
                                          "batch_size") if getattr(args, k, None) is not None}
    if args.curve is not None and (args.quick or args.steps is not None or len(args.scenarios or ()) > 1):
        raise ValueError("expected --curve without --quick or --steps, and with at most one of --scenarios (its "
                         "budgets set the steps; it runs the 10 % data scenario unless --scenarios full)")
    if args.seeds:
        over["seeds"] = tuple(args.seeds)
    if args.rows:
        over["rows"] = tuple(args.rows)
    if args.scenarios:
        over["scenarios"] = tuple(args.scenarios)
    if args.out:
        over["out_dir"] = args.out
    # the host's settings that a side study changes (one at a time: docs/study/quick-6d, quick-raw)
    model = {k: v for k, v in (("host", args.host), ("rotation", args.rotation),
                               ("input_scaling", args.input_scaling)) if v is not None}
    if model:
        over["model"] = {**StudyConfig().model, **model}
    if args.curve is not None:
        from .curves import BUDGETS, curve_config

        budgets = tuple(args.curve) or BUDGETS
        cfg = curve_config(budgets, **over)
    else:
        cfg = StudyConfig.quick(**over) if args.quick else StudyConfig(**over)
    data = dict(cfg.data)
    if args.n_train is not None:
        data["n_train"] = args.n_train
    if args.lmo_root is not None:
        data["lmo_root"] = args.lmo_root or None
    elif "lmo_root" not in data:
        data["lmo_root"] = find_lmo_root()
    cfg.data = data
    if args.curve is not None:
        from .curves import render_curves, run_curves

        doc = run_curves(cfg, budgets, progress=not args.no_progress)
        print(render_curves(doc))
        print(f"[study] wrote {cfg.out_dir} ({doc['seconds']:.0f} s wall)")
        return 0
    res = run_study(cfg, progress=not args.no_progress)
    print(res["markdown"])
    print(f"[study] wrote {res['out_dir']} ({res['seconds']:.0f} s wall)")
    return 0


def register(subparsers) -> None:
    """Add ``train``, ``eval`` and ``study`` to the main CLI's subparsers."""
    p = subparsers.add_parser("train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", help="TrainConfig JSON file")
    p.add_argument("--out", help="output folder (metrics, checkpoint, plots)")
    p.add_argument("--epochs", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--seed", type=int)
    p.add_argument("--device", help="cpu, cuda, cuda:0 ...")
    p.add_argument("--threads", type=int, help="torch.set_num_threads")
    p.add_argument("--train-fraction", type=float, help="train on this fraction (0.1 = the paper's 10%% setting)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--stop-after", type=int, help="stop after this many epochs of this call")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--save-rank-weights", action="store_true", help="each DDP rank writes its final weights")
    _add_model_flags(p)
    _add_data_flags(p)
    _add_real_flags(p)
    p.set_defaults(func=_cmd_train)

    e = subparsers.add_parser("eval")
    e.add_argument("checkpoint")
    e.add_argument("--split", nargs="+", help="splits to evaluate (default: every split but train)")
    e.add_argument("--pose-source", choices=POSE_SOURCES, help="default: the model's config")
    e.add_argument("--out", help="report JSON (default next to the checkpoint); a PNG curve beside it")
    e.add_argument("--device", default="cpu")
    e.add_argument("--threads", type=int)
    e.add_argument("--no-progress", action="store_true", help="no progress bar (also off when stderr is not a terminal)")
    e.add_argument("--data", dest="data_path")
    e.add_argument("--cache-dir")
    r = e.add_argument_group(
        "real frames (geo6d.app.evaluate_real): inputs built as the training crops; the paper's table")
    add_reader_flags(r)
    r.add_argument("--min-points", type=int, help="fewest valid points an instance needs (default: the "
                   "training crops' min_points)")
    r.add_argument("--symmetry-table", help="score symmetric objects from this geo6d.metrics.SYMMETRY_TABLES "
                   "table (default: the dataset's models_info / the YCB-V reader's classic list)")
    r.add_argument("--adds-direction", choices=("gt_to_pred", "pred_to_gt"), default="gt_to_pred")
    r.add_argument("--all-objects", action="store_true",
                   help="evaluate instances of objects the checkpoint was not trained on too")
    r.add_argument("--skipped-as-failures", action="store_true",
                   help="count the reader's skips (no depth, too few points, ...) as failed estimates")
    r.add_argument("--auc", choices=("vocap", "exact"), default="vocap",
                   help="YCB-V AUC: the toolbox's VOCap (default) or the exact area")
    r.add_argument("--seed", type=int, default=0, help="seed of the per-crop point subsampling")
    r.add_argument("--batch-size", type=int, default=64)
    r.add_argument("--bop-csv", metavar="OUT.csv", help="also write the estimates as a BOP19 results CSV "
                   "(with --bop-root; score 1, time -1; failed poses left out)")
    r.add_argument("--viz", type=int, default=0, metavar="N", help="draw the N worst instances (by ADD(S) / "
                   "diameter) as PNGs next to the report (with --bop-root)")
    e.set_defaults(func=_cmd_eval)

    s = subparsers.add_parser("study")
    s.add_argument("--quick", action="store_true", help="the Table 5 ladder, 3 seeds, 10 %% data (≤ 15 min, 2 CPUs)")
    s.add_argument("--curve", type=int, nargs="*", metavar="STEPS",
                   help="learning curves instead: the key rows evaluated after each of these step budgets "
                        "(default 200 400 1000 2000 4000; geo6d.app.curves), resumable")
    s.add_argument("--out", help="output folder (default runs/study or runs/study-quick)")
    s.add_argument("--seeds", type=int, nargs="+")
    s.add_argument("--rows", nargs="+", help="ablation row names (geo6d.nn.regressor.ABLATIONS)")
    s.add_argument("--scenarios", nargs="+", choices=_SCENARIOS)
    s.add_argument("--steps", type=int, help="optimisation steps per run")
    s.add_argument("--batch-size", type=int)
    s.add_argument("--lr", type=float, help="fix the learning rate (default: tuned on val)")
    s.add_argument("--lambda-geo", type=float, help="fix λ_geo (default: tuned on val)")
    s.add_argument("--host", choices=HOSTS, help="default dense")
    s.add_argument("--rotation", choices=REPRESENTATIONS, help="the host's rotation (default: the host's own, "
                   "quaternion for dense)")
    s.add_argument("--input-scaling", choices=SCALINGS, help="the host's input scaling (default standardised)")
    s.add_argument("--n-train", type=int)
    s.add_argument("--lmo-root", help="the LM-O folder (default: $GEO6D_DATA/lmo or ../shared/data/lmo; '' = none)")
    s.add_argument("--workers", type=int, help="training processes (default 2)")
    s.add_argument("--threads", type=int, help="torch threads per process (default 1)")
    s.add_argument("--device", help="cpu (default), cuda, ...")
    s.add_argument("--cache-dir")
    s.add_argument("--no-progress", action="store_true")
    s.add_argument("--render-readme", metavar="README", help="only write README's study section from --results")
    s.add_argument("--results", help="results.json for --render-readme (default docs/study/results.json)")
    s.add_argument("--check", action="store_true", help="with --render-readme: fail if the section differs")
    s.set_defaults(func=_cmd_study)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="geo6d-nn")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
