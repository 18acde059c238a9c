"""Training losses: ADD / ADD-S on model points plus ``λ·`` the Geo head's L2 loss.

Definitions (docs/design.md §6), per sample, over ``M`` model points ``p``:

* ADD   = mean_p ‖(R̂p + t̂) − (R̄p + t̄)‖
* ADD-S = mean_p min_q ‖(R̄p + t̄) − (R̂q + t̂)‖ — for each *ground-truth*-posed
  point the nearest *estimated*-posed point, the default direction of
  :func:`geo6d.metrics.adds` (PoseCNN / bop_toolkit ``adi``).
* ADD(S): ADD-S for symmetric objects, ADD otherwise.
* the ADD-loss decomposition of the paper's Eq. (7)–(8) (as
  :func:`geo6d.metrics.add_loss_decomposition`)::

      mean‖(R̂ − R̄)p + (t̂ − t̄)‖² = mean‖(R̂ − R̄)p‖²  +  ‖t̂ − t̄‖²  +  2 (t̂ − t̄)ᵀ mean((R̂ − R̄)p)
                                    (rotation)         (translation)   (cross)

* Geo loss = mean over the valid points of ‖ΔABĈ_i − ΔABC_i‖ (an L2 norm per
  point, in the target's units); for the dense host the official masked squared
  error :func:`geo_squared_loss` (summed over the 3 channels, averaged over the
  valid pixels of the batch).

The training loss is ``mean_batch ADD(S) + λ · mean_batch Geo`` (global host) or
the dense host's ``mean(ADD_i·s_i − w·log s_i) + λ · Geo`` (:func:`geo6d.nn.dense.dense_loss`).  These are
torch twins of the numpy metrics; ``tests/test_nn_model.py`` checks them
against :mod:`geo6d.metrics`.
"""
from __future__ import annotations

import torch

from ..metrics.errors import DIRECTIONS
from .functional import checks_enabled, nearest_model_points, pair_distances

__all__ = ["add", "adds", "add_s", "add_or_adds", "add_loss_decomposition", "geo_loss", "geo_squared_loss",
           "Geo6DLoss"]


def _check(R_est, t_est, R_gt, t_gt, model_points):
    for name, x, shape in (("R_est", R_est, (3, 3)), ("R_gt", R_gt, (3, 3)), ("t_est", t_est, (3,)),
                           ("t_gt", t_gt, (3,))):
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"expected a torch.Tensor for '{name}', got {type(x).__name__}")
        if x.ndim != 1 + len(shape) or tuple(x.shape[1:]) != shape:
            raise ValueError(f"expected '{name}' of shape (B, {', '.join(map(str, shape))}), got {tuple(x.shape)}")
    B = R_est.shape[0]
    if (not isinstance(model_points, torch.Tensor) or model_points.ndim != 3 or model_points.shape[0] != B
            or model_points.shape[-1] != 3):
        raise ValueError(f"expected 'model_points' of shape ({B}, M, 3), "
                         f"got {tuple(getattr(model_points, 'shape', ()))}")
    for name, x in (("R_gt", R_gt), ("t_est", t_est), ("t_gt", t_gt)):
        if x.shape[0] != B:
            raise ValueError(f"expected '{name}' with batch size {B}, got {x.shape[0]}")


def _check_direction(direction: str) -> None:
    if direction not in DIRECTIONS:
        raise ValueError(f"expected 'direction' in {DIRECTIONS}, got {direction!r}")


def _posed(R, t, p):
    return torch.einsum("bij,bmj->bmi", R, p) + t[:, None, :]


def add(R_est, t_est, R_gt, t_gt, model_points) -> torch.Tensor:
    """(B,) ADD ``mean_i ‖(R̂ p_i + t̂) − (R̄ p_i + t̄)‖`` in the units of ``model_points``
    (B, M, 3) (metres); the twin of :func:`geo6d.metrics.add`."""
    _check(R_est, t_est, R_gt, t_gt, model_points)
    return (_posed(R_est, t_est, model_points) - _posed(R_gt, t_gt, model_points)).norm(dim=-1).mean(-1)


def adds(R_est, t_est, R_gt, t_gt, model_points, direction: str = "gt_to_pred") -> torch.Tensor:
    """(B,) ADD-S, the twin of :func:`geo6d.metrics.adds`.

    ``"gt_to_pred"`` (default): ``mean_i min_j ‖(R̄ p_i + t̄) − (R̂ p_j + t̂)‖`` (for each
    ground-truth-posed point the nearest estimated-posed point); ``"pred_to_gt"``:
    ``mean_i min_j ‖(R̂ p_i + t̂) − (R̄ p_j + t̄)‖``.
    """
    _check(R_est, t_est, R_gt, t_gt, model_points)
    _check_direction(direction)
    poses = ((R_gt, t_gt), (R_est, t_est))
    (Rq, tq), (Rs, ts) = poses if direction == "gt_to_pred" else poses[::-1]
    nearest = nearest_model_points(Rq, tq, Rs[:, None], ts[:, None], model_points)[:, 0]
    searched = torch.gather(model_points, 1, nearest[..., None].expand(-1, -1, 3))
    return pair_distances(_posed(Rq, tq, model_points), _posed(Rs, ts, searched)).mean(-1)


def add_s(R_est, t_est, R_gt, t_gt, model_points, symmetric, direction: str = "gt_to_pred") -> torch.Tensor:
    """(B,) ADD(S): :func:`adds` where ``symmetric`` is True, else :func:`add` (the twin of
    :func:`geo6d.metrics.add_s`); ``symmetric`` is a bool for the whole batch or a (B,) bool
    per sample."""
    a = add(R_est, t_est, R_gt, t_gt, model_points)
    _check_direction(direction)
    symmetric = torch.as_tensor(symmetric, dtype=torch.bool, device=a.device)
    if symmetric.ndim == 0:
        symmetric = symmetric.expand(a.shape)
    if symmetric.shape != a.shape:
        raise ValueError(f"expected 'symmetric' of shape {tuple(a.shape)}, got {tuple(symmetric.shape)}")
    if checks_enabled() and not bool(symmetric.any()):  # eager: skip the nearest-neighbour search
        return a
    s = adds(R_est, t_est, R_gt, t_gt, model_points, direction)
    return torch.where(symmetric, s, a)


#: The former name of :func:`add_s` (kept working).
add_or_adds = add_s


def add_loss_decomposition(R_est, t_est, R_gt, t_gt, points) -> dict[str, torch.Tensor]:
    """Eq. (7)–(8) parts, each (B,): ``rotation``, ``translation``, ``cross``, ``total``
    with ``total = rotation + translation + cross = mean‖(R̂−R̄)p + (t̂−t̄)‖²`` (the twin of
    :func:`geo6d.metrics.add_loss_decomposition`, ``points`` (B, M, 3))."""
    _check(R_est, t_est, R_gt, t_gt, points)
    dRp = torch.einsum("bij,bmj->bmi", R_est - R_gt, points)
    dt = t_est - t_gt
    rot = (dRp * dRp).sum(-1).mean(-1)
    trans = (dt * dt).sum(-1)
    cross = 2.0 * (dt * dRp.mean(1)).sum(-1)
    total = ((dRp + dt[:, None, :]) ** 2).sum(-1).mean(-1)
    return {"rotation": rot, "translation": trans, "cross": cross, "total": total}


def geo_loss(pred, target, mask=None) -> torch.Tensor:
    """(B,) mean over valid points of ``‖pred_i − target_i‖`` (per-point L2 norm)."""
    if not isinstance(pred, torch.Tensor) or not isinstance(target, torch.Tensor) or pred.shape != target.shape:
        raise ValueError(
            f"expected 'pred' and 'target' tensors of the same shape (B, N, 3), got "
            f"{tuple(getattr(pred, 'shape', ()))} and {tuple(getattr(target, 'shape', ()))}"
        )
    # sqrt(x + tiny) keeps the gradient finite at a zero residual (padded points)
    dist = torch.sqrt(((pred - target) ** 2).sum(-1) + torch.finfo(pred.dtype).tiny)
    if mask is None:
        return dist.mean(-1)
    w = mask.to(dist.dtype)
    return (dist * w).sum(-1) / w.sum(-1).clamp_min(1.0)


def geo_squared_loss(pred, target, mask) -> torch.Tensor:
    """Scalar: ``Σ_valid ‖pred_i − target_i‖² / n_valid`` over the whole batch (the official
    Geo6D loss: squared error summed over the 3 channels, averaged over valid pixels)."""
    if not isinstance(pred, torch.Tensor) or not isinstance(target, torch.Tensor) or pred.shape != target.shape:
        raise ValueError(
            f"expected 'pred' and 'target' tensors of the same shape (B, N, 3), got "
            f"{tuple(getattr(pred, 'shape', ()))} and {tuple(getattr(target, 'shape', ()))}"
        )
    w = mask.to(pred.dtype)[..., None]
    return (((pred - target) ** 2) * w).sum() / w.sum().clamp_min(1.0)


class Geo6DLoss(torch.nn.Module):
    """``mean ADD(S) + λ · mean Geo L2`` with the ADD-loss decomposition logged.

    Parameters
    ----------
    lambda_geo : float
        Weight λ of the Geo loss (ignored when the model has no Geo head).

    ``forward(out, batch)`` takes a :class:`geo6d.nn.head.Geo6DOutput` and a
    batch dict with ``R`` (B,3,3), ``t`` (B,3), ``model_points`` (B,M,3),
    ``symmetric`` (B,) and, for the Geo head, ``geo_target`` (B,N,3) and
    ``mask`` (B,N); returns ``(loss, logs)`` where ``logs`` holds floats:
    ``loss``, ``add_s``, ``geo``, ``rot_part``, ``trans_part``, ``cross_part``
    (detached 0-d tensors under ``torch.compile``, which compiles it with
    ``fullgraph=True``: see :func:`geo6d.nn.functional.checks_enabled`).
    """

    def __init__(self, lambda_geo: float = 1.0, *, score_weight: float = 0.01, pixels: int = 48,
                 model_points: int | None = None):
        super().__init__()
        if not float(lambda_geo) >= 0:
            raise ValueError(f"expected a non-negative 'lambda_geo', got {lambda_geo}")
        self.lambda_geo = float(lambda_geo)
        self.score_weight, self.pixels = float(score_weight), int(pixels)
        self.model_points = None if model_points is None else int(model_points)

    @classmethod
    def from_config(cls, config) -> "Geo6DLoss":
        """The loss a :class:`geo6d.nn.head.ModelConfig` trains with."""
        return cls(config.geo_weight, score_weight=config.score_weight, pixels=config.loss_pixels,
                   model_points=config.loss_model_points)

    def pixel_index(self, mask: torch.Tensor) -> torch.Tensor:
        """(B, P) the pixels the dense host's loss reads (:func:`geo6d.nn.dense.loss_pixels`): pass
        them to the model's forward (``pixels=``) to evaluate its per-pixel poses there only."""
        from .dense import loss_pixels

        return loss_pixels(mask, self.pixels)[0]

    def forward(self, out, batch):
        if out.dabc is not None and "geo_target" not in batch:
            raise ValueError("expected batch['geo_target'] for a model with a Geo head (see "
                             "Geo6D.geo_target), got none: the Geo loss would be silently dropped")
        if out.score is not None:  # dense host
            from .dense import dense_loss

            pts = batch["model_points"]
            if self.model_points is not None:
                pts = pts[:, : self.model_points]  # surface samples in random order: a random subset
            loss, pix_add = dense_loss(out.R_pix, out.t_pix, out.score, batch["mask"], batch["R"], batch["t"], pts,
                                       batch["symmetric"], pixels=self.pixels, score_weight=self.score_weight,
                                       at=out.pixels)
            logs = {"add_s": pix_add}
            if out.dabc is not None:
                g = geo_squared_loss(out.dabc, batch["geo_target"], batch["mask"])
                loss = loss + self.lambda_geo * g
                logs["geo"] = g
        else:
            pose = add_s(out.R, out.t, batch["R"], batch["t"], batch["model_points"], batch["symmetric"])
            loss = pose.mean()
            logs = {"add_s": pose.mean()}
            if out.dabc is not None:
                g = geo_loss(out.dabc, batch["geo_target"], batch["mask"]).mean()
                loss = loss + self.lambda_geo * g
                logs["geo"] = g
        with torch.no_grad():
            parts = add_loss_decomposition(out.R, out.t, batch["R"], batch["t"], batch["model_points"])
        logs.update(rot_part=parts["rotation"].mean(), trans_part=parts["translation"].mean(),
                    cross_part=parts["cross"].mean(), loss=loss)
        # floats in eager mode; detached 0-d tensors while compiled (a float is a host sync: a graph break)
        as_log = float if checks_enabled() else (lambda x: x)
        return loss, {k: as_log(v.detach()) for k, v in logs.items()}
