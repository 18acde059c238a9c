"""Plots of a training run (``geo6d train`` / ``geo6d eval``): the train loop draws nothing itself.

:func:`draw_run` draws what :func:`geo6d.nn.train.train` returned (its history and final
evaluation) into the run's folder; the study's own figures are in :mod:`geo6d.app.study`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .._io import save_figure
from ..nn.train import THRESHOLDS

__all__ = ["plot_loss_balance", "plot_accuracy_curves", "draw_run"]


def draw_run(result: dict) -> list[Path]:
    """``loss_balance.png`` and ``accuracy_threshold.png`` in ``result["out_dir"]`` from a finished
    :func:`geo6d.nn.train.train` result (the main rank's: it holds the final evaluation); returns
    the files written (none for an unfinished run)."""
    out = Path(result["out_dir"])
    written = []
    if not result.get("finished") or not result.get("history"):
        return written
    plot_loss_balance(result["history"], out / "loss_balance.png")
    written.append(out / "loss_balance.png")
    curves = {s: np.asarray(r["curve"]) for s, r in result.get("eval", {}).items() if isinstance(r, dict)}
    if curves:
        plot_accuracy_curves(curves, out / "accuracy_threshold.png")
        written.append(out / "accuracy_threshold.png")
    return written


def plot_loss_balance(history: list[dict], path) -> None:
    """The ADD loss's rotation and translation parts (Eq. 7) and the Geo loss per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for key, label in (("train_rot_part", "rotation part mean‖(R̂−R)p‖²"),
                       ("train_trans_part", "translation part ‖t̂−t‖²"), ("train_geo", "Geo loss (L2)")):
        if key in history[0]:
            ax[0].plot(ep, [h[key] for h in history], label=label)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("epoch")
    ax[0].set_title("loss balance (training)")
    ax[0].legend(fontsize=8)
    if "train_rot_part" in history[0]:
        share = [h["train_rot_part"] / max(h["train_rot_part"] + h["train_trans_part"], 1e-30) for h in history]
        ax[1].plot(ep, share, label="rotation share of the ADD² loss")
    for key in history[0]:
        if key.endswith("_acc"):
            ax[1].plot(ep, [h.get(key, float("nan")) for h in history], label=key.replace("_acc", " ADD(S)-0.1d"))
    ax[1].set_ylim(0, 1)
    ax[1].set_xlabel("epoch")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_accuracy_curves(curves: dict[str, np.ndarray], path, thresholds=THRESHOLDS) -> None:
    """Accuracy vs ADD(S) threshold (fraction of the diameter), one line per split/run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.8))
    for name, c in curves.items():
        ax.plot(thresholds, c, label=name)
    ax.axvline(0.1, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("ADD(S) threshold / object diameter")
    ax.set_ylabel("accuracy")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
