"""Batched, masked, differentiable torch versions of the Geo6D core.

Every function here mirrors a numpy function of :mod:`geo6d` (same name, same
parameters in the same order plus a keyword-only ``mask``, same formula, same
channel order; see ``docs/design.md`` §3–§5; ``tests/test_twins.py`` compares the
signatures) but works on a *batch* of padded object crops:

* ``points``: (B, N, 3) camera-frame points (x, y, d) in metres,
* ``mask``: (B, N) bool, True where a point is a real measurement; padded
  entries may hold anything finite (they are never read into a result),
  ``None`` means "all valid".

Outputs live on the device and have the float dtype of ``points`` (float32 or
float64).  Entries at masked-out points are exactly 0, and no NaN/inf is ever
produced there, so gradients through padded rows stay finite.  The numpy core
is the reference: ``tests/test_nn_functional.py`` checks agreement to 1e-10
(float64) and 1e-5 (float32) and runs ``torch.autograd.gradcheck``.

Inputs are validated in eager mode; under ``torch.compile`` / ``torch.export`` the
checks that read tensor values are skipped (:func:`checks_enabled`), so the model's
forward and loss compile with ``fullgraph=True`` and export (``tests/test_compile.py``).

The identity (with the paper's Eq. (3) erratum, docs/design.md §3)::

    [Δx_i, Δy_i, 0]ᵀ = R·ΔABC_i − κ_i·t,   κ_i = Δd_i / (d_i d_0)

    Δx_i = x_i/d_i − x_0/d_0, Δy_i = y_i/d_i − y_0/d_0, Δd_i = d_i − d_0,
    ΔABC_i = a_i/d_i − a_0/d_0, a_i = Rᵀ(x_i − t), a_0 = Rᵀ(t_0 − t).
"""
from __future__ import annotations

from typing import NamedTuple

import torch

from ..constraints import (ROUNDING_ULPS, KINDS, MIN_RELIABILITY, RANK_RTOL, ROTATION_TOL, TRANSLATION_RTOL,
                           Z_SE, DegenerateConfiguration, feature_names)
from ..reference import STRATEGIES, check_strategy

__all__ = [
    "STRATEGIES",
    "KINDS",
    "TARGET_KINDS",
    "checks_enabled",
    "nearest_model_points",
    "pair_distances",
    "pad_points",
    "reference_point",
    "camera_features",
    "feature_count",
    "object_targets",
    "translation_target",
    "recover_translation",
    "constraint_residual",
    "kappa",
    "solve_pose",
    "TorchPoseSolution",
]

#: The kinds :func:`object_targets` takes: those of :func:`camera_features` (as in the numpy core).
TARGET_KINDS = KINDS

# ----------------------------------------------------------------------------- validation
def checks_enabled() -> bool:
    """Whether the value checks run: True in eager mode, False while ``torch.compile`` or
    ``torch.export`` traces.

    The checks that read the data (finite values, positive depths, at least 3 valid
    points per row, a non-degenerate solve, …) need the tensors' values on the host: a
    graph break under compilation and a device sync on a GPU.  Traced code skips them
    (shapes, dtypes and options are still checked, at trace time); run the eager model
    on a batch first to have them checked.  Eager results are the same either way.
    """
    return not torch.compiler.is_compiling()


def _float_tensor(x, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"expected a torch.Tensor for '{name}', got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"expected a float32 or float64 tensor for '{name}', got dtype {x.dtype}")
    return x


def _points(points) -> torch.Tensor:
    points = _float_tensor(points, "points")
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"expected 'points' of shape (B, N, 3), got shape {tuple(points.shape)}")
    return points


def _mask(mask, points: torch.Tensor, *, min_valid: int = 3) -> torch.Tensor:
    B, N = points.shape[:2]
    if mask is None:
        mask = torch.ones(B, N, dtype=torch.bool, device=points.device)
    else:
        if not isinstance(mask, torch.Tensor):
            raise TypeError(f"expected a torch.Tensor for 'mask', got {type(mask).__name__}")
        if mask.dtype != torch.bool:
            raise TypeError(f"expected a bool tensor for 'mask', got dtype {mask.dtype}")
        if tuple(mask.shape) != (B, N):
            raise ValueError(f"expected 'mask' of shape {(B, N)}, got shape {tuple(mask.shape)}")
        if mask.device != points.device:
            raise ValueError(f"expected 'mask' on {points.device}, got {mask.device}")
    if not checks_enabled():
        return mask
    counts = mask.sum(dim=1)
    if B and int(counts.min()) < min_valid:
        row = int(torch.argmin(counts))
        raise ValueError(
            f"expected at least {min_valid} valid point(s) per row of 'mask', got {int(counts[row])} in row {row}"
        )
    valid = points[mask]
    if valid.numel():
        if not bool(torch.isfinite(valid).all()):
            raise ValueError("expected finite values in 'points' where mask is True, got non-finite entries")
        if not bool((valid[:, 2] > 0).all()):
            raise ValueError(
                "expected positive depth (points[..., 2] > 0) where mask is True, "
                f"got minimum {float(valid[:, 2].min()):.3g}"
            )
    return mask


def _batch_vec(x, name: str, like: torch.Tensor) -> torch.Tensor:
    x = _float_tensor(x, name)
    B = like.shape[0]
    if tuple(x.shape) != (B, 3):
        raise ValueError(f"expected '{name}' of shape {(B, 3)}, got shape {tuple(x.shape)}")
    if x.dtype != like.dtype or x.device != like.device:
        raise TypeError(
            f"expected '{name}' with dtype {like.dtype} on {like.device}, got {x.dtype} on {x.device}"
        )
    if checks_enabled() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"expected finite values in '{name}', got non-finite entries")
    return x


def _batch_rot(R, like: torch.Tensor) -> torch.Tensor:
    R = _float_tensor(R, "R")
    B = like.shape[0]
    if tuple(R.shape) != (B, 3, 3):
        raise ValueError(f"expected 'R' of shape {(B, 3, 3)}, got shape {tuple(R.shape)}")
    if R.dtype != like.dtype or R.device != like.device:
        raise TypeError(f"expected 'R' with dtype {like.dtype} on {like.device}, got {R.dtype} on {R.device}")
    if checks_enabled() and not bool(torch.isfinite(R).all()):
        raise ValueError("expected finite values in 'R', got non-finite entries")
    return R


def _positive_reference_depth(t0: torch.Tensor) -> None:
    if checks_enabled() and not bool((t0[:, 2] > 0).all()):
        raise ValueError(f"expected a positive reference depth t0[:, 2], got minimum {float(t0[:, 2].min()):.3g}")


def _per_point(x, name: str, like: torch.Tensor) -> torch.Tensor:
    x = _float_tensor(x, name)
    if tuple(x.shape) != tuple(like.shape):
        raise ValueError(f"expected '{name}' of shape {tuple(like.shape)}, got shape {tuple(x.shape)}")
    if x.dtype != like.dtype or x.device != like.device:
        raise TypeError(
            f"expected '{name}' with dtype {like.dtype} on {like.device}, got {x.dtype} on {x.device}"
        )
    return x


def _safe_depth(points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, N) depth with padded entries replaced by 1 (keeps divisions finite)."""
    return torch.where(mask, points[..., 2], torch.ones_like(points[..., 2]))


def _zero_invalid(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return torch.where(mask[..., None], x, torch.zeros_like(x))


# ----------------------------------------------------------------------------- helpers
def pad_points(arrays, *, n: int | None = None, dtype=torch.float64, device=None):
    """Pad a list of (N_i, C) arrays/tensors into a (B, n, C) tensor and a (B, n) mask.

    Parameters
    ----------
    arrays : sequence of array-like (N_i, C)
    n : int, optional
        Padded length (default: the largest N_i); must be ≥ every N_i.

    Returns
    -------
    padded : (B, n, C) tensor (padding filled with 1.0, so depths stay positive)
    mask : (B, n) bool tensor, True for the real entries.
    """
    tensors = [torch.as_tensor(a, dtype=dtype, device=device) for a in arrays]
    if not tensors:
        raise ValueError("expected at least one array in 'arrays', got none")
    C = tensors[0].shape[-1]
    for i, a in enumerate(tensors):
        if a.ndim != 2 or a.shape[1] != C:
            raise ValueError(f"expected arrays[{i}] of shape (N, {C}), got shape {tuple(a.shape)}")
    longest = max(a.shape[0] for a in tensors)
    n = longest if n is None else int(n)
    if n < longest:
        raise ValueError(f"expected 'n' ≥ the longest array ({longest}), got {n}")
    out = torch.ones(len(tensors), n, C, dtype=dtype, device=device)
    mask = torch.zeros(len(tensors), n, dtype=torch.bool, device=device)
    for i, a in enumerate(tensors):
        out[i, : a.shape[0]] = a
        mask[i, : a.shape[0]] = True
    return out, mask


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, N, C), (B, N) -> (B, C) mean over the valid entries."""
    w = mask.to(x.dtype)[..., None]
    return (torch.where(mask[..., None], x, torch.zeros_like(x)) * w).sum(1) / w.sum(1)


def _masked_sorted(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, N, C) sorted along N with padded entries pushed to the end (+inf)."""
    filled = torch.where(mask[..., None], x, torch.full_like(x, float("inf")))
    return torch.sort(filled, dim=1).values


def _masked_median(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-channel median over the valid entries; the mean of the two middle
    values for even counts (numpy's ``np.median`` convention)."""
    s = _masked_sorted(x, mask)
    n = mask.sum(1)  # (B,)
    lo = ((n - 1) // 2)[:, None, None].expand(-1, 1, x.shape[-1])
    hi = (n // 2)[:, None, None].expand(-1, 1, x.shape[-1])
    return 0.5 * (torch.gather(s, 1, lo) + torch.gather(s, 1, hi))[:, 0]


def _masked_trimmed_mean(x: torch.Tensor, mask: torch.Tensor, proportion: float) -> torch.Tensor:
    """Per-channel mean after cutting ``floor(proportion·n)`` values from each
    end (``scipy.stats.trim_mean`` convention)."""
    s = _masked_sorted(x, mask)
    n = mask.sum(1)
    k = torch.floor(n.to(torch.float64) * proportion).to(torch.long)  # cut per side
    idx = torch.arange(x.shape[1], device=x.device)[None, :]
    keep = (idx >= k[:, None]) & (idx < (n - k)[:, None])  # (B, N)
    return _masked_mean(torch.where(keep[..., None], s, torch.zeros_like(s)), keep)


def _intrinsics(K, like: torch.Tensor) -> torch.Tensor:
    K = _float_tensor(K, "K")
    B = like.shape[0]
    if K.shape == (3, 3):
        K = K.expand(B, 3, 3)
    if tuple(K.shape) != (B, 3, 3):
        raise ValueError(f"expected 'K' of shape (3, 3) or {(B, 3, 3)}, got shape {tuple(K.shape)}")
    return K.to(dtype=like.dtype, device=like.device)


# ----------------------------------------------------------------------------- reference point
#: The torch functions of the per-coordinate strategies of :data:`geo6d.reference.STRATEGY_SPECS`
#: ((B, N, 3) points, mask, trim) → (B, 3); tests check the two tables name the same strategies.
_TORCH = {
    "mean": lambda points, mask, trim: _masked_mean(points, mask),
    "median": lambda points, mask, trim: _masked_median(points, mask),
    "trimmed_mean": lambda points, mask, trim: _masked_trimmed_mean(points, mask, trim),
}


def reference_point(points, strategy: str = "mean", *, mask=None, roi=None, K=None,
                    trim: float = 0.1) -> torch.Tensor:
    """Reference point ``t0 = (x0, y0, d0)`` of each crop (docs/design.md §4 table).

    Parameters
    ----------
    points : (B, N, 3) tensor, metres
    strategy : one of :data:`STRATEGIES`
        ``mean`` (x̄, ȳ, d̄); ``roi_center_mean_depth`` / ``roi_center_nearest_depth``:
        ``d0`` = mean / smallest valid depth, ``(x0, y0)`` the back-projection of the
        ROI centre ``(u_c, v_c)`` at ``d0``: ``x0 = (u_c − cx)·d0/fx``, ``y0 = (v_c − cy)·d0/fy``;
        ``median`` (per coordinate); ``trimmed_mean`` (per coordinate, ``trim`` cut per side).
    mask : (B, N) bool tensor or None (keyword-only; None = every point valid)
    roi : (B, 4) tensor ``(u_min, v_min, u_max, v_max)`` in pixels, for the ROI strategies;
        the centre is ``((u_min + u_max)/2, (v_min + v_max)/2)``.
    K : (3, 3) or (B, 3, 3) intrinsics, for the ROI strategies.

    Returns
    -------
    t0 : (B, 3) tensor, metres.
    """
    points = _points(points)
    mask = _mask(mask, points)
    spec = check_strategy(strategy)
    if strategy == "trimmed_mean" and not 0.0 <= float(trim) < 0.5:
        raise ValueError(f"expected 'trim' in [0, 0.5), got {trim}")
    if not spec.needs_roi:
        return _TORCH[strategy](points, mask, float(trim))
    # ROI strategies
    if roi is None or K is None:
        raise ValueError(f"expected 'roi' and 'K' for strategy {strategy!r}, got roi={roi is not None}, K={K is not None}")
    roi = _float_tensor(roi, "roi")
    if tuple(roi.shape) != (points.shape[0], 4):
        raise ValueError(f"expected 'roi' of shape {(points.shape[0], 4)}, got shape {tuple(roi.shape)}")
    roi = roi.to(dtype=points.dtype, device=points.device)
    K = _intrinsics(K, points)
    depth = points[..., 2]
    if spec.depth == "mean":
        d0 = _masked_mean(points[..., 2:], mask)[:, 0]
    else:
        d0 = torch.where(mask, depth, torch.full_like(depth, float("inf"))).min(dim=1).values
    uc = 0.5 * (roi[:, 0] + roi[:, 2])
    vc = 0.5 * (roi[:, 1] + roi[:, 3])
    x0 = (uc - K[:, 0, 2]) * d0 / K[:, 0, 0]
    y0 = (vc - K[:, 1, 2]) * d0 / K[:, 1, 1]
    return torch.stack([x0, y0, d0], dim=-1)


# ----------------------------------------------------------------------------- features
def feature_count(kind: str = "geo6d", exact: bool = False) -> int:
    """Number of channels :func:`camera_features` returns (7/8, 3, 3): the core's
    :func:`geo6d.constraints.feature_names`, which validates ``kind`` and ``exact``."""
    return len(feature_names(kind, exact))


def _geo6d_channels(points, t0, mask, exact):
    _positive_reference_depth(t0)
    d = _safe_depth(points, mask)[..., None]  # (B, N, 1)
    d0 = t0[:, None, 2:3]  # (B, 1, 1)
    dx = points[..., 0:1] / d - t0[:, None, 0:1] / d0
    dy = points[..., 1:2] / d - t0[:, None, 1:2] / d0
    dd = d - d0
    dd0 = d * d0
    chans = [dx, dy, dd, dd0, t0[:, None, :] / dd0]
    if exact:
        chans.append(dd / dd0)
    return torch.cat(chans, dim=-1)


def _geo6d_targets(a, a0, points, t0, mask):
    _positive_reference_depth(t0)
    d = _safe_depth(points, mask)[..., None]
    return a / d - a0 / t0[:, None, 2:3]


#: The torch twins of :data:`geo6d.constraints.KIND_SPECS`: per kind, (features(points, t0, mask,
#: exact), targets(a, a0, points, t0, mask)) with ``a = Rᵀ(x − t)``, ``a0 = Rᵀ(t0 − t)``.
_TORCH_KINDS = {
    "geo6d": (_geo6d_channels, _geo6d_targets),
    "offset": (lambda points, t0, mask, exact: points - t0[:, None, :], lambda a, a0, points, t0, mask: a - a0),
    "absolute": (lambda points, t0, mask, exact: points, lambda a, a0, points, t0, mask: a),
}


def nearest_model_points(R_q, t_q, R_s, t_s, points) -> torch.Tensor:
    """(B, P, M) long, no gradient: for each point ``R_q p_i + t_q`` of the model posed by
    ``(R_q (B, 3, 3), t_q (B, 3))``, the index ``j`` of the nearest point ``R_s p_j + t_s`` of the
    model posed by each of ``(R_s (B, P, 3, 3), t_s (B, P, 3))``; ``points`` (B, M, 3) the model
    points ``p`` in the object frame.

    The search runs in each searched pose's object frame, where the candidates are the model's
    own points (the same for the P poses: one matrix product per sample) and the queries are
    ``R_sᵀ(R_q p_i + t_q − t_s)``; it ranks by ``|p_j|² − 2 q·p_j`` in float64 (float32 on MPS,
    which has no float64), resolving squared distances to about 2⁻⁵² of the model's squared
    extent — its points lie near their origin.  In the camera frame the same expansion, which is
    ``cdist``'s default, cancels catastrophically: in float32, 0.8 m from the camera, a 1 mm
    distance can come out as 0."""
    with torch.no_grad():
        dt = torch.float32 if points.device.type == "mps" else torch.float64
        Rq, tq, Rs, ts, p = (x.detach().to(dt) for x in (R_q, t_q, R_s, t_s, points))
        B, P, M = Rs.shape[0], Rs.shape[1], p.shape[1]
        A = Rs.mT @ Rq[:, None]  # (B, P, 3, 3): the queries' model points into each searched frame
        c = torch.einsum("bpji,bpj->bpi", Rs, tq[:, None] - ts)
        q = (torch.einsum("bpij,bmj->bpmi", A, p) + c[:, :, None]).reshape(B, P * M, 3)
        # [q, 1] · [−2p, |p|²] = |p|² − 2 q·p: one product per sample
        q = torch.cat([q, torch.ones_like(q[..., :1])], -1)
        k = torch.cat([-2.0 * p, (p * p).sum(-1, keepdim=True)], -1).mT
        # in chunks of samples whose products fit a core's cache (~1 MB) before argmin reads them
        step = max(1, (1 << 20) // max(1, P * M * M * q.element_size()))
        out = torch.empty(B, P * M, dtype=torch.long, device=q.device)
        for i in range(0, B, step):
            torch.argmin(torch.bmm(q[i:i + step], k[i:i + step]), -1, out=out[i:i + step])
        return out.view(B, P, M)


def pair_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``‖a − b‖`` over the last axis as ``√(Σ(a − b)² + tiny)``: the gradient finite (and 0) where
    the distance is 0."""
    return torch.sqrt(((a - b) ** 2).sum(-1) + torch.finfo(a.dtype).tiny)


def camera_features(points, t0, kind: str = "geo6d", *, mask=None, exact: bool = False) -> torch.Tensor:
    """Camera-frame input channels (the paper's Eq. 4, docs/design.md §4).

    ``kind="geo6d"``: ``[Δx, Δy, Δd, d·d0, t0/(d·d0) (3), κ (if exact)]`` with
    ``Δx = x/d − x0/d0``, ``Δy = y/d − y0/d0``, ``Δd = d − d0``, ``κ = Δd/(d·d0)``;
    ``"offset"``: ``x − t0``; ``"absolute"``: ``x``.

    Parameters
    ----------
    points : (B, N, 3); t0 : (B, 3); kind : one of :data:`KINDS`
    mask : (B, N) bool or None (keyword-only)

    Returns
    -------
    (B, N, C) tensor, C = :func:`feature_count` (kind, exact); 0 at masked points.
    """
    points = _points(points)
    mask = _mask(mask, points)
    t0 = _batch_vec(t0, "t0", points)
    feature_count(kind, exact)  # validates kind / exact
    return _zero_invalid(_TORCH_KINDS[kind][0](points, t0, mask, exact), mask)


def kappa(points, t0, *, mask=None) -> torch.Tensor:
    """(B, N) ``κ_i = Δd_i / (d_i d_0)``, the exact coefficient of ``t``; 0 at masked points."""
    points = _points(points)
    mask = _mask(mask, points)
    t0 = _batch_vec(t0, "t0", points)
    d = _safe_depth(points, mask)
    d0 = t0[:, None, 2]
    return torch.where(mask, (d - d0) / (d * d0), torch.zeros_like(d))


def object_targets(points, R, t, t0, kind: str = "geo6d", *, mask=None) -> torch.Tensor:
    """Object-frame Geo-head targets (docs/design.md §4).

    With ``a_i = Rᵀ(x_i − t)`` and ``a_0 = Rᵀ(t0 − t)``: ``"geo6d"`` →
    ``ΔABC_i = a_i/d_i − a_0/d_0``; ``"offset"`` → ``a_i − a_0``; ``"absolute"`` → ``a_i``.

    Parameters
    ----------
    points : (B, N, 3); R : (B, 3, 3); t, t0 : (B, 3); kind : one of :data:`TARGET_KINDS`
    mask : (B, N) bool or None (keyword-only)

    Returns
    -------
    (B, N, 3) tensor; 0 at masked points.
    """
    points = _points(points)
    mask = _mask(mask, points)
    R = _batch_rot(R, points)
    t = _batch_vec(t, "t", points)
    t0 = _batch_vec(t0, "t0", points)
    if kind not in TARGET_KINDS:
        raise ValueError(f"expected 'kind' in {TARGET_KINDS}, got {kind!r}")
    # row-vector form: aᵀ = (x − t)ᵀ R
    a = torch.einsum("bnj,bjk->bnk", points - t[:, None, :], R)
    a0 = torch.einsum("bj,bjk->bk", t0 - t, R)[:, None, :]
    return _zero_invalid(_TORCH_KINDS[kind][1](a, a0, points, t0, mask), mask)


def translation_target(t, t0) -> torch.Tensor:
    """``Δt = t − t0`` for (B, 3) tensors."""
    t = _float_tensor(t, "t")
    t0 = _float_tensor(t0, "t0")
    if t.shape != t0.shape or t.shape[-1:] != (3,):
        raise ValueError(f"expected 't' and 't0' of the same shape (..., 3), got {tuple(t.shape)} and {tuple(t0.shape)}")
    return t - t0


def recover_translation(dt, t0) -> torch.Tensor:
    """``t = Δt + t0`` for (B, 3) tensors (inverse of :func:`translation_target`)."""
    dt = _float_tensor(dt, "dt")
    t0 = _float_tensor(t0, "t0")
    if dt.shape != t0.shape or dt.shape[-1:] != (3,):
        raise ValueError(f"expected 'dt' and 't0' of the same shape (..., 3), got {tuple(dt.shape)} and {tuple(t0.shape)}")
    return dt + t0


def _uv(points: torch.Tensor, t0: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) ``u_i = [Δx_i, Δy_i, 0]`` (padded entries 0)."""
    d = _safe_depth(points, mask)
    d0 = t0[:, None, 2]
    dx = points[..., 0] / d - t0[:, None, 0] / d0
    dy = points[..., 1] / d - t0[:, None, 1] / d0
    return _zero_invalid(torch.stack([dx, dy, torch.zeros_like(dx)], dim=-1), mask)


def constraint_residual(points, t0, dabc, R, t, *, mask=None) -> torch.Tensor:
    """Per-point residual of the identity, ``r_i = [Δx_i, Δy_i, 0] − (R·ΔABC_i − κ_i·t)``
    (the sign of :func:`geo6d.constraint_residual`).

    Zero (to rounding) for exact data; 0 at masked points.

    Parameters
    ----------
    points : (B, N, 3); t0 : (B, 3); dabc : (B, N, 3); R : (B, 3, 3); t : (B, 3)
    mask : (B, N) bool or None (keyword-only)

    Returns
    -------
    (B, N, 3) tensor.
    """
    points = _points(points)
    mask = _mask(mask, points)
    t0 = _batch_vec(t0, "t0", points)
    dabc = _per_point(dabc, "dabc", points)
    R = _batch_rot(R, points)
    t = _batch_vec(t, "t", points)
    k = kappa(points, t0, mask=mask)
    Rq = torch.einsum("bij,bnj->bni", R, dabc)
    r = _uv(points, t0, mask) - (Rq - k[..., None] * t[:, None, :])
    return _zero_invalid(r, mask)


# ----------------------------------------------------------------------------- solver
class TorchPoseSolution(NamedTuple):
    """Batched closed-form pose.

    R : (B, 3, 3); t : (B, 3), NaN in rows where ``observable`` is False;
    rms : (B,) weighted RMS of the residual ``sqrt(Σ w‖r‖² / Σ w)`` at the fitted t (rotation-only
    residual where the depth spread is below ``1e3·eps``); observable : (B,) bool, per row the
    rule of :func:`geo6d.solve_pose`: depth spread ``sqrt(S/Σw)·d0`` above ``1e3·eps`` and the
    stated error bounds within ``TRANSLATION_RTOL·‖t‖`` and ``ROTATION_TOL``; depth_spread : (B,).
    The uncertainty, float64 and without gradient (a diagnostic), as the numpy twin's:
    covariance (B, 6, 6) of (θ, t), rotation_se, rotation_bias (radians), translation_se,
    translation_bias (metres), sigma: each (B,).
    """

    R: torch.Tensor
    t: torch.Tensor
    rms: torch.Tensor
    observable: torch.Tensor
    depth_spread: torch.Tensor
    covariance: torch.Tensor
    rotation_se: torch.Tensor
    rotation_bias: torch.Tensor
    translation_se: torch.Tensor
    translation_bias: torch.Tensor
    sigma: torch.Tensor


def _skew(p):
    z = torch.zeros_like(p[..., 0])
    return torch.stack([torch.stack([z, -p[..., 2], p[..., 1]], -1), torch.stack([p[..., 2], z, -p[..., 0]], -1),
                        torch.stack([-p[..., 1], p[..., 0], z], -1)], -2)


@torch.no_grad()
def _uncertainty(Rq, k, r, w, t_fit, has_t, eps, var_sum):
    """Batched twin of ``geo6d.constraints._uncertainty`` (same formulas, float64, no gradient):
    the sandwich covariance of (θ, t), its standard errors and the bias bounds.  Rows whose depth
    spread is negligible get the rotation block alone (their t entries NaN)."""
    p, k, r, w, t_fit = (x.detach().double() for x in (Rq, k, r, w, t_fit))
    n_pos = (w > 0).sum(1).double()
    dof = 3 * n_pos - 6
    e64 = ROUNDING_ULPS * torch.finfo(torch.float64).eps
    Wsum = w.sum(1)
    wrr = (w * (r * r).sum(-1)).sum(1)
    wpp = (w * (p * p).sum(-1)).sum(1)
    sq = wrr + Wsum * (e64 * (1 + torch.sqrt(wpp / Wsum))) ** 2
    P = torch.einsum("bn,bni,bnj->bij", w, p, p)
    eye3 = torch.eye(3, dtype=p.dtype).expand_as(P)
    Hrr = P.diagonal(dim1=-2, dim2=-1).sum(-1)[:, None, None] * eye3 - P
    g = torch.cat([torch.linalg.cross(p, r, dim=-1), -k[..., None] * r], -1)  # J_iᵀ r_i
    gw = g * w[..., None]
    Bm = gw.mT @ gw
    px = _skew(((w * k)[..., None] * p).sum(1))
    S = (w * k * k).sum(1)
    H = torch.zeros(p.shape[0], 6, 6, dtype=p.dtype, device=p.device)
    H[:, :3, :3], H[:, :3, 3:], H[:, 3:, :3] = Hrr, -px, px
    H[:, 3:, 3:] = S[:, None, None] * eye3
    # rows without t: the rotation block alone (an identity placeholder for t, masked below)
    Hnt = torch.zeros_like(H)
    Hnt[:, :3, :3], Hnt[:, 3:, 3:] = Hrr, eye3
    Bnt = torch.zeros_like(Bm)
    Bnt[:, :3, :3] = Bm[:, :3, :3]
    H = torch.where(has_t[:, None, None], H, Hnt)
    Bm = torch.where(has_t[:, None, None], Bm, Bnt)
    lam = torch.linalg.eigvalsh(H)
    ok = (lam[:, 0] > 0) & (dof > 0)
    Hi = torch.linalg.inv(torch.where(ok[:, None, None], H, torch.eye(6, dtype=p.dtype, device=p.device).expand_as(H)))
    floor = sq - wrr
    dof_s = dof.clamp_min(1)
    cov = (Hi @ Bm @ Hi) * (3 * n_pos / dof_s)[:, None, None] + (floor / dof_s)[:, None, None] * Hi
    cov = torch.where(ok[:, None, None], cov, torch.full_like(cov, float("inf")))
    nan = torch.full_like(cov, float("nan"))
    tmask = torch.zeros(6, 6, dtype=torch.bool, device=p.device)
    tmask[3:, :] = tmask[:, 3:] = True
    cov = torch.where(~has_t[:, None, None] & tmask, nan, cov)

    def se(block):
        v = torch.linalg.eigvalsh(torch.nan_to_num(0.5 * (block + block.mT), posinf=1e300))[:, -1]
        return torch.sqrt(v.clamp_min(0))

    rot_se = torch.where(ok, se(cov[:, :3, :3]), torch.full_like(S, float("inf")))
    t_se = torch.where(ok & has_t, se(torch.nan_to_num(cov[:, 3:, 3:])), torch.full_like(S, float("inf")))
    tn = torch.linalg.vector_norm(torch.nan_to_num(t_fit), dim=-1)
    Dg = torch.cat([torch.ones_like(t_fit), tn[:, None].expand(-1, 3)], -1)
    lam_rel = torch.linalg.eigvalsh(torch.where(has_t[:, None, None], H * Dg[:, :, None] * Dg[:, None, :], H))
    lam_rr = torch.linalg.eigvalsh(Hrr)
    lam_min = torch.where(has_t, lam_rel[:, 0], lam_rr[:, 0])
    lam_max = torch.where(has_t, lam_rel[:, -1], lam_rr[:, -1])
    good = ok & (lam_min > 0)
    inf = torch.full_like(S, float("inf"))
    eiv = torch.where(good, sq / lam_min.clamp_min(1e-300), inf)
    rnd = torch.where(good, ROUNDING_ULPS * eps * lam_max / lam_min.clamp_min(1e-300), inf)
    rr_min = lam_rr[:, 0].clamp_min(1e-300)
    rel = eiv + rnd + torch.where(good, var_sum.detach().double() * tn * tn / lam_min.clamp_min(1e-300), inf)
    rot_bias = torch.where(has_t, rel, torch.where(lam_rr[:, 0] > 0, (sq + e64 * lam_rr[:, -1]) / rr_min, inf))
    t_bias = torch.where(has_t, rel * tn, torch.full_like(S, float("nan")))
    t_se = torch.where(has_t, t_se, torch.full_like(S, float("nan")))
    sigma = torch.sqrt(sq / dof_s)
    confident = (has_t & good & (Z_SE * t_se + t_bias <= TRANSLATION_RTOL * tn)
                 & (Z_SE * rot_se + rot_bias <= ROTATION_TOL))
    return cov, rot_se, rot_bias, t_se, t_bias, sigma, confident


def solve_pose(points, t0, dabc, weights=None, *, mask=None, tol=None, kappa_variance=None,
               gate=True) -> TorchPoseSolution:
    """Closed-form least-squares pose from the identity (docs/design.md §5), batched.

    Minimises ``Σ_i w_i ‖R q_i − κ_i t − u_i‖²`` with ``q_i = ΔABC_i``,
    ``u_i = [Δx_i, Δy_i, 0]``::

        S = Σ w κ²,  q̄ = Σ w κ q,  ū = Σ w κ u,  M = Σ w q uᵀ − q̄ ūᵀ / S
        M = U Σ Vᵀ  →  R = V diag(1, 1, det(V Uᵀ)) Uᵀ,  t = Σ w κ (R q − u) / S

    Differentiable (batched SVD; the gradient needs distinct singular values).

    Parameters
    ----------
    points : (B, N, 3); t0 : (B, 3); dabc : (B, N, 3)
    weights : (B, N) non-negative or None (all 1); mask : (B, N) bool or None (keyword-only)
    tol : observability threshold on the depth spread, as :func:`geo6d.solve_pose` (default
        ``1e3·eps`` of the points' dtype)
    kappa_variance : (B, N) non-negative per-point variances of κ, as :func:`geo6d.solve_pose`:
        ``S' = S − Σ w var κ`` replaces ``S`` in ``M`` and ``t``, a row is unobservable when
        ``S' ≤ MIN_RELIABILITY · S``, and what the correction moved joins the bias bounds
    gate : as :func:`geo6d.solve_pose`: False keeps ``t`` wherever the depth spread allows it
        (``observable`` that rule alone), e.g. for gradients of the closed form

    Returns
    -------
    :class:`TorchPoseSolution`; ``t`` is NaN where ``S`` is negligible (no depth
    variation: translation unobservable), flagged by ``observable``.  A row whose
    rotation is not unique (rank(M) < 2, e.g. all-zero ΔABC) raises, as the numpy twin.
    """
    points = _points(points)
    mask = _mask(mask, points)
    t0 = _batch_vec(t0, "t0", points)
    dabc = _per_point(dabc, "dabc", points)
    check = checks_enabled()
    if check and not bool(torch.isfinite(dabc[mask]).all()):
        raise ValueError("expected finite values in 'dabc' where mask is True, got non-finite entries")
    w = mask.to(points.dtype)
    if weights is not None:
        weights = _float_tensor(weights, "weights")
        if tuple(weights.shape) != tuple(mask.shape):
            raise ValueError(f"expected 'weights' of shape {tuple(mask.shape)}, got shape {tuple(weights.shape)}")
        wv = weights[mask] if check else None
        if check and (not bool(torch.isfinite(wv).all()) or bool((wv < 0).any())):
            raise ValueError("expected finite non-negative 'weights' where mask is True")
        w = torch.where(mask, weights.to(points.dtype), torch.zeros_like(w))
    if check and bool((w.sum(1) <= 0).any()):
        raise ValueError("expected a positive total weight per row, got a row with zero weight")
    q = _zero_invalid(dabc, mask)
    u = _uv(points, t0, mask)
    k = kappa(points, t0, mask=mask)
    wk = w * k
    S = (wk * k).sum(1)  # (B,)
    var_sum = torch.zeros_like(S)
    reliable = torch.ones_like(S, dtype=torch.bool)
    if kappa_variance is not None:  # the errors-in-variables correction of the numpy twin
        kv = _float_tensor(kappa_variance, "kappa_variance")
        if tuple(kv.shape) != tuple(mask.shape):
            raise ValueError(f"expected 'kappa_variance' of shape {tuple(mask.shape)}, got shape {tuple(kv.shape)}")
        if check and (not bool(torch.isfinite(kv[mask]).all()) or bool((kv[mask] < 0).any())):
            raise ValueError("expected finite non-negative 'kappa_variance' where mask is True")
        var_sum = (w * torch.where(mask, kv.to(points.dtype), torch.zeros_like(w))).sum(1)
        S_raw, S = S, S - var_sum
        reliable = S > MIN_RELIABILITY * S_raw
    # the core's rule: depth spread sqrt(S / Σw)·d0 (weighted RMS of Δd/d) above tol (1e3·eps)
    spread = torch.sqrt(S.clamp_min(0) / w.sum(1)) * t0[:, 2]
    tol = 1e3 * torch.finfo(points.dtype).eps if tol is None else float(tol)
    observable = reliable & (spread > tol)
    S_safe = torch.where(observable, S, torch.ones_like(S))
    qbar = (wk[..., None] * q).sum(1)  # (B, 3)
    ubar = (wk[..., None] * u).sum(1)
    M = torch.einsum("bn,bni,bnj->bij", w, q, u)
    M = M - torch.where(observable[:, None, None], qbar[:, :, None] * ubar[:, None, :] / S_safe[:, None, None],
                        torch.zeros_like(M))
    U, sv, Vh = torch.linalg.svd(M)
    # the numpy twin's rule: a rotation is unique only for rank(M) ≥ 2
    bad = ~(sv[:, 1] > RANK_RTOL * sv[:, 0].clamp_min(1e-300)) | (sv[:, 0] == 0)
    if check and bool(bad.any()):
        rows = torch.nonzero(bad).flatten().tolist()
        raise DegenerateConfiguration(f"degenerate configuration in rows {rows}: rank(M) < 2 (σ2/σ1 ≤ RANK_RTOL = {RANK_RTOL:g}: "
                         f"collinear or coincident points / ΔABC, or a planar surface seen nearly head-on), the "
                         f"rotation is not unique; singular values of M: {sv[bad].tolist()}")
    V = Vh.mT
    det = torch.sign(torch.linalg.det(V @ U.mT))  # ±1; sign() keeps its gradient exactly 0
    det = torch.where(det == 0, torch.ones_like(det), det)
    D = torch.diag_embed(torch.stack([torch.ones_like(det), torch.ones_like(det), det], dim=-1))
    R = V @ D @ U.mT
    Rq = torch.einsum("bij,bnj->bni", R, q)
    t_all = (wk[..., None] * (Rq - u)).sum(1) / S_safe[:, None]
    t_used = torch.where(observable[:, None], t_all, torch.zeros_like(t_all))
    r = Rq - k[..., None] * t_used[:, None, :] - u
    rms = torch.sqrt((w * (r * r).sum(-1)).sum(1) / w.sum(1))
    cov, rot_se, rot_bias, t_se, t_bias, sigma, confident = _uncertainty(
        Rq, k, r, w, t_used, observable, torch.finfo(points.dtype).eps, var_sum)
    if gate:
        observable = observable & confident.to(observable.device)
    t = torch.where(observable[:, None], t_all, torch.full_like(t_all, float("nan")))
    return TorchPoseSolution(R, t, rms, observable, spread, cov, rot_se, rot_bias, t_se, t_bias, sigma)
