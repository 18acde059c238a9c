"""The dense host: an ES6D-style per-pixel regressor over the resized RGB-D crop.

The official Geo6D code plugs into ES6D, which is *dense*: a CNN over the crop
resized to ``S × S`` predicts at every pixel a rotation, a translation vote and
a confidence, and (for Geo6D) the Geo head's ``ΔABC``.  This module holds that
host, small enough for a CPU:

* :class:`DenseBackbone`: ``(B, S·S, C)`` per-pixel inputs in row-major grid
  order (plus the validity mask as one more channel) → ``(B, (S/2)², F)``
  features at stride 2.  Conv 3×3 + BatchNorm + ReLU: a stride-2 encoder
  (S → S/2 → S/4), one skip-connected decoder step back to S/2, and the
  masked mean of the deepest features broadcast to every pixel (the global
  context ES6D gets from its point branch).
* :class:`DenseHead`: 1×1 heads (per-point linear layers) at stride 2 for the
  rotation (quaternion by default, as the paper's hosts; 6D optional), the
  translation output, the confidence logit and the Geo head, upsampled
  (nearest) to the S × S input grid so that every input pixel has its own
  prediction (ES6D too predicts at a stride and resamples).
* :func:`dense_loss`: the official ``mean_i(ADD_i·s_i − w·log s_i)`` over a
  subset of valid pixels of each crop (ADD-S for symmetric objects; ES6D takes
  every k-th valid pixel, as here), ``w = 0.01``.
* :func:`dense_pose`: the official inference rule — the rotation of the
  best-scoring valid pixel, the score-weighted mean of the translations of the
  ``k`` best-scoring valid pixels (``k = 32`` in the official code).

The translation vote (how :class:`geo6d.nn.head.Geo6D` uses the translation
output ``o_i``): offset mode ``t_i = t0 + (x_i − t0) + o_i`` (head output plus
the pixel's own offset input, as the official ``pred_t = tx + xyz``); absolute
mode ``t_i = o_i`` (the paper's "absolute t" row).
"""
from __future__ import annotations

import math

import torch
from torch import nn

from .functional import checks_enabled, nearest_model_points, pair_distances
from .rotation import rotation_dim

__all__ = ["DenseBackbone", "DenseHead", "dense_pose", "dense_loss", "grid_side", "loss_pixels", "pose_at",
           "pose_pixels", "weighted_vote"]


def grid_side(n: int) -> int:
    """``S`` with ``S·S = n`` (points are a row-major ``S × S`` grid); raises otherwise."""
    s = math.isqrt(int(n))
    if s * s != int(n) or s < 4:
        raise ValueError(f"expected the dense host's points as an S×S grid (N = S², S ≥ 4), got N = {n}")
    return s


def _block(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class DenseBackbone(nn.Module):
    """Small U-shaped CNN: per-pixel features with global context (see the module docstring)."""

    def __init__(self, in_channels: int, width: int = 32):
        super().__init__()
        if in_channels < 1 or width < 4:
            raise ValueError(f"expected 'in_channels' ≥ 1 and 'width' ≥ 4, got {in_channels} and {width}")
        w = int(width)
        self.enc1 = nn.Sequential(_block(in_channels + 1, w, 2), _block(w, w))          # S/2
        self.enc2 = nn.Sequential(_block(w, 2 * w, 2), _block(2 * w, 2 * w))            # S/4
        self.dec = _block(3 * w, 2 * w)                                                   # S/2
        self.out_dim = 4 * w  # local (2w) + global (2w)
        # NHWC convolution weights (and inputs, in forward): oneDNN's quicker CPU kernels (and
        # contiguous per-pixel features for the heads); the same function, the same state dict
        self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``(B, (S/2)², 4w)`` features: each pixel's local ``2w`` then the crop's global ``2w``."""
        local, g = self.forward_split(x, mask)
        return torch.cat([local, g[:, None, :].expand(-1, local.shape[1], -1)], dim=-1)

    def forward_split(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The features of :meth:`forward` as ``(local (B, (S/2)², 2w), global (B, 2w))``, the global
        part not repeated at every pixel (what :class:`DenseHead` takes: it applies the global part's
        weights once per crop)."""
        B, N, C = x.shape
        S = grid_side(N)
        m = mask.to(x.dtype).view(B, 1, S, S)
        # channels-last (NHWC), as the weights: oneDNN's quicker convolutions on the CPU
        img = torch.cat([x.transpose(1, 2).reshape(B, C, S, S), m], dim=1).contiguous(
            memory_format=torch.channels_last)
        e1 = self.enc1(img)
        e2 = self.enc2(e1)
        up = nn.functional.interpolate(e2, size=e1.shape[-2:], mode="nearest")
        d = self.dec(torch.cat([up, e1], dim=1))
        # masked mean of the deepest features: the crop's global context
        m2 = nn.functional.adaptive_max_pool2d(m, e2.shape[-2:])
        g = (e2 * m2).sum((2, 3)) / m2.sum((2, 3)).clamp_min(1.0)
        return d.flatten(2).transpose(1, 2), g


class DenseHead(nn.Module):
    """Per-pixel heads: ``forward(features, side, with_geo) -> (rot (B,N,R), trans (B,N,3),
    score_logit (B,N), geo (B,N,3) | None)`` with ``N = side²``: features on a coarser
    square grid (n = (side/2)²) are upsampled (nearest); outputs in standardised units.

    ``features`` is ``(B, n, F)``, or :meth:`DenseBackbone.forward_split`'s ``(local (B, n, L),
    global (B, F − L))``: the same function, cheaper.  The heads' first layers then run as one
    matrix product over the local part, with the global part's contribution ``W_g g + b``
    computed once per crop instead of at each pixel (half the first layers' flops, and no
    repeated copy of the global features), as ``W [d; g] = W_d d + W_g g``.

    The two halves of :meth:`forward` are public, for a caller that needs the pose outputs at
    a few pixels only (training: the loss's pixels and the pose rule's, see
    :meth:`geo6d.nn.head.Geo6D.forward`'s ``pixels``): :meth:`dense_outputs` (score and Geo head,
    every pixel) and :meth:`pose_outputs` (rotation and translation, at given pixels).  A pixel
    takes its cell's value, so evaluating a head only at the cells of the given pixels computes
    the same values as upsampling every cell and picking those pixels."""

    def __init__(self, feat_dim: int, hidden: int = 64, rotation: str = "quaternion", geo_head: bool = True):
        super().__init__()
        self.rotation = rotation

        def mlp(out):
            return nn.Sequential(nn.Linear(feat_dim, hidden), nn.ReLU(), nn.Linear(hidden, out))

        self.rot = mlp(rotation_dim(rotation))
        self.trans = mlp(3)
        self.score = mlp(1)
        self.geo = mlp(3) if geo_head else None
        with torch.no_grad():  # start every pixel's rotation near the identity
            last = self.rot[-1]
            last.weight.mul_(0.1)
            last.bias.copy_(torch.tensor([1.0, 0, 0, 0, 1, 0] if rotation == "6d" else [1.0, 0, 0, 0]))

    def forward(self, features, side: int, with_geo: bool = True):
        rot, trans = self.pose_outputs(features, side)
        score, geo = self.dense_outputs(features, side, with_geo)
        return rot, trans, score, geo

    def dense_outputs(self, features, side: int, with_geo: bool = True, score_pixels: torch.Tensor | None = None):
        """``(score_logit (B, N), geo (B, N, 3) | None)`` at every pixel of the ``side × side`` grid.

        ``score_pixels`` (B, P): the scores' gradient flows from these pixels only (a loss that
        reads them there: the other pixels' scores, the pose rule's choice, are evaluated
        without it — the same values, without their backward pass)."""
        cell = _pixel_cells(_feature_side(features), side, _local(features).device)
        geo = None
        if with_geo and self.geo is not None:
            geo = _heads_at([self.geo], features, None)[0].index_select(1, cell)
        if score_pixels is None:
            return _heads_at([self.score], features, None)[0].index_select(1, cell)[..., 0], geo
        with torch.no_grad():
            score = _heads_at([self.score], features, None)[0].index_select(1, cell)[..., 0]
        at = _heads_at([self.score], features, cell[score_pixels])[0][..., 0]
        return score.scatter(1, score_pixels, at), geo

    def pose_outputs(self, features, side: int, pixels: torch.Tensor | None = None):
        """``(rot (B, P, R), trans (B, P, 3))`` at ``pixels`` (B, P), indices into the
        ``side × side`` grid (row-major), or at every pixel (P = N) when None."""
        cell = _pixel_cells(_feature_side(features), side, _local(features).device)
        if pixels is None:
            rot, trans = _heads_at([self.rot, self.trans], features, None)
            return rot.index_select(1, cell), trans.index_select(1, cell)
        return tuple(_heads_at([self.rot, self.trans], features, cell[pixels]))


def _local(features) -> torch.Tensor:
    return features[0] if isinstance(features, tuple) else features


def _feature_side(features) -> int:
    n = _local(features).shape[1]
    h = math.isqrt(n)
    if h * h != n:
        raise ValueError(f"expected features on a square grid, got {n} pixels")
    return h


def _pixel_cells(h: int, side: int, device) -> torch.Tensor:
    """(side²,) the cell of the ``h × h`` feature grid whose value each pixel of the ``side × side``
    grid takes: nearest upsampling's own map (found by upsampling the cells' indices, exact in
    float64), so that indexing equals ``interpolate(mode="nearest")``."""
    cells = torch.arange(h * h, dtype=torch.float64, device=device).view(1, 1, h, h)
    if h == side:
        return cells.view(-1).long()
    return nn.functional.interpolate(cells, size=(side, side), mode="nearest").view(-1).long()


def _heads_at(heads, features, cells: torch.Tensor | None) -> list[torch.Tensor]:
    """Each head's output ``(B, n, out)`` at every feature cell, or ``(B, P, out)`` at ``cells``
    (B, P); the heads' first layers as one matrix product (see :class:`DenseHead`)."""
    local, glob = features if isinstance(features, tuple) else (features, None)
    if cells is not None:
        local = torch.gather(local, 1, cells[..., None].expand(-1, -1, local.shape[-1]))
    B, n, L = local.shape
    W = torch.cat([h[0].weight for h in heads])  # (heads·hidden, F): the first layers, stacked
    b = torch.cat([h[0].bias for h in heads])
    if glob is None:
        hid = torch.addmm(b, local.reshape(B * n, L), W.T).view(B, n, -1)
    else:  # the per-crop part added by broadcasting: no (B·n, hidden) copy of it
        hid = (local.reshape(B * n, L) @ W[:, :L].T).view(B, n, -1) + (glob @ W[:, L:].T + b)[:, None, :]
    hid = torch.relu_(hid)  # in place: the sum is a temporary no backward reads
    return [h[2](c) for h, c in zip(heads, hid.split([h[0].out_features for h in heads], dim=-1))]


def dense_pose(R_pix: torch.Tensor, t_pix: torch.Tensor, score: torch.Tensor, mask: torch.Tensor, k: int = 32):
    """The official inference rule.

    Parameters
    ----------
    R_pix : (B, N, 3, 3) per-pixel rotations; t_pix : (B, N, 3) per-pixel translations
    score : (B, N) confidences in (0, 1); mask : (B, N) bool valid pixels (≥ 1 per row)
    k : the number of best-scoring valid pixels whose translations are averaged

    Returns
    -------
    R (B, 3, 3) of the best-scoring valid pixel; t (B, 3) = Σ s_i t_i / Σ s_i over the
    ``min(k, n_valid)`` best-scoring valid pixels.
    """
    return pose_at(R_pix, t_pix, *pose_pixels(score, mask, k))


def pose_at(R_pix: torch.Tensor, t_pix: torch.Tensor, best: torch.Tensor, top: torch.Tensor, w: torch.Tensor):
    """:func:`dense_pose` from its pixels (:func:`pose_pixels`, positions in ``R_pix`` / ``t_pix``):
    ``(R_pix[best], Σ w t_pix[top] / Σ w)``."""
    R = R_pix[torch.arange(R_pix.shape[0], device=R_pix.device), best]
    return R, weighted_vote(torch.gather(t_pix, 1, top[..., None].expand(-1, -1, 3)), w)


def pose_pixels(score: torch.Tensor, mask: torch.Tensor, k: int = 32):
    """The pixels :func:`dense_pose` reads: ``(best (B,), top (B, K), w (B, K))`` — the
    best-scoring valid pixel, the ``K = min(k, N)`` best-scoring pixels and their weights
    (their scores; 0 for the invalid pixels among them)."""
    if int(k) < 1:
        raise ValueError(f"expected a positive 'k', got {k}")
    s = torch.where(mask, score, torch.full_like(score, -1.0))  # scores are > 0: invalid never wins
    top_s, top = s.topk(min(int(k), score.shape[1]), dim=1)
    return s.argmax(dim=1), top, top_s.clamp_min(0.0)  # invalid pixels (−1) beyond n_valid get weight 0


def weighted_vote(t_top: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``Σ w_i t_i / Σ w_i`` (B, 3) over the votes ``t_top`` (B, K, 3) of :func:`pose_pixels`."""
    return (w[..., None] * t_top).sum(1) / w.sum(1, keepdim=True).clamp_min(torch.finfo(w.dtype).tiny)


def loss_pixels(mask: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Every k-th valid pixel of each crop (k = ceil(n_valid / n)), at most ``n``: ``(index (B, n),
    valid (B, n))`` — ES6D's deterministic loss subsample."""
    rank = torch.cumsum(mask.to(torch.long), dim=1) - 1
    n_valid = mask.sum(1)
    stride = torch.clamp((n_valid + n - 1) // n, min=1)
    chosen = mask & (rank % stride[:, None] == 0)
    pri = torch.where(chosen, -rank.to(torch.float32), torch.full_like(rank, -1e9, dtype=torch.float32))
    top, idx = pri.topk(min(n, mask.shape[1]), dim=1)
    return idx, top > -1e8


def _pixel_adds(gt, pred, R_gt, t_gt, R, t, model_points) -> torch.Tensor:
    """(b, P) ADD-S of each pixel's pose ``(R (b, P, 3, 3), t (b, P, 3))``: ``gt`` (b, M, 3) the
    model posed by ``(R_gt, t_gt)``, ``pred`` (b, P, M, 3) posed by the pixels'; ground truth →
    estimate, as :func:`geo6d.nn.losses.adds`."""
    nearest = nearest_model_points(R_gt, t_gt, R, t, model_points)  # (b, P, M)
    return pair_distances(gt[:, None], torch.gather(pred, 2, nearest[..., None].expand(-1, -1, -1, 3))).mean(-1)


def dense_loss(R_pix, t_pix, score, mask, R_gt, t_gt, model_points, symmetric, *, pixels: int = 48,
               score_weight: float = 0.01, at: torch.Tensor | None = None):
    """``mean_b mean_i (ADD_i·s_i − w·log s_i)`` over up to ``pixels`` valid pixels per crop.

    ADD_i is the ADD of pixel i's pose (ADD-S, ground truth → estimate, for symmetric
    objects). Returns ``(loss, mean pixel ADD)``, both scalars.  ``R_pix`` and ``t_pix`` are
    given at every pixel, or (``at``, (B, P)) at the loss's own pixels only
    (``loss_pixels(mask, pixels)[0]``, what :meth:`geo6d.nn.head.Geo6D.forward` evaluates
    with ``pixels=``).
    """
    idx, ok = loss_pixels(mask, pixels)
    B, P = idx.shape
    if at is None:
        R = torch.gather(R_pix, 1, idx[..., None, None].expand(-1, -1, 3, 3))
        t = torch.gather(t_pix, 1, idx[..., None].expand(-1, -1, 3))
    else:
        if checks_enabled() and not torch.equal(at, idx):
            raise ValueError(f"expected the per-pixel poses at the loss's own {P} pixels per crop "
                             "(loss_pixels(mask, pixels)), got them at other pixels")
        R, t = R_pix, t_pix
    s = torch.gather(score, 1, idx)
    pred = torch.einsum("bpij,bmj->bpmi", R, model_points) + t[:, :, None, :]
    gt = torch.einsum("bij,bmj->bmi", R_gt, model_points) + t_gt[:, None, :]
    diff = pred - gt[:, None]
    add = torch.sqrt((diff * diff).sum(-1) + 1e-20).mean(-1)  # (B, P); sqrt(·+tiny): finite gradient at 0
    sym = torch.as_tensor(symmetric, dtype=torch.bool, device=add.device)
    if checks_enabled():  # eager: search the symmetric crops only (often none)
        if bool(sym.any()):
            add = add.clone()
            add[sym] = _pixel_adds(gt[sym], pred[sym], R_gt[sym], t_gt[sym], R[sym], t[sym], model_points[sym])
    else:  # traced: no data-dependent shapes, so every crop is searched and the ADD-S rows selected
        add = torch.where(sym[:, None], _pixel_adds(gt, pred, R_gt, t_gt, R, t, model_points), add)
    okf = ok.to(add.dtype)
    per = (add * s - score_weight * torch.log(s.clamp_min(1e-12))) * okf
    n = okf.sum(1).clamp_min(1.0)
    loss = (per.sum(1) / n).mean()
    return loss, ((add * okf).sum(1) / n).mean()
