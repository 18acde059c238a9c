"""The Geo6D plug-in: wrap any per-point backbone into a direct pose regressor.

:class:`Geo6D` does what the paper adds around a network:

1. reference point ``t0`` of each crop (``config.strategy``),
2. input channels (``config.kind`` ∈ absolute / offset / geo6d, with the
   ``d·d0``, ``t0/(d·d0)`` and exact-``κ`` channels switchable with any base, RGB
   optional), optionally in the allocentric frame, raw or standardised per channel,
3. ``backbone(inputs (B,N,C), mask (B,N)) -> features (B,N,F)`` — *yours*
   (or the dense host of :mod:`geo6d.nn.dense`, per pixel of an S×S grid),
4. :class:`Geo6DHead` (or the dense host's per-pixel heads): a translation
   head regressing ``Δt = t − t0`` (or the
   absolute ``t`` for the ablation), a rotation head (continuous 6D by
   default) and the per-point Geo head regressing ``ΔABC`` (or the offset /
   absolute object coordinates for the ablation).

The Geo head is a training signal: at inference it is not evaluated unless
``pose_source`` is ``"solver"`` (the closed-form pose of docs/design.md §5 from
its output) or ``"fused"``: the head's and the solver's poses weighted by their
uncertainties (:meth:`Geo6D.fuse`: the solver's stated error per crop against the
head's error calibrated on validation crops, :meth:`Geo6D.calibrate_fusion`); an
uncalibrated model weighs them equally.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import nn

from . import functional as F
from .options import (FRAMES, GEO_TARGETS, HOSTS, POSE_SOURCES, REPRESENTATIONS, SCALINGS,
                      TRANSLATIONS, host_spec)
from .rotation import project_to_so3, ray_rotation, rotation_dim, to_matrix
from .._config import DictConfig

__all__ = ["ModelConfig", "Geo6DOutput", "Geo6DHead", "Geo6D", "masked_pool"]



def _check_pixels(pixels, per_pixel: bool, shape) -> None:
    """``Geo6D.forward``'s ``pixels``: (B, P) long indices into the dense host's grid."""
    if not per_pixel:
        raise ValueError("expected pixels=None for a host without per-pixel poses (the global host), "
                         f"got a {type(pixels).__name__}")
    if not isinstance(pixels, torch.Tensor) or pixels.dtype != torch.long or pixels.ndim != 2 \
            or pixels.shape[0] != shape[0]:
        got = getattr(pixels, "dtype", type(pixels).__name__)
        raise ValueError(f"expected 'pixels' as a (B={shape[0]}, P) long tensor, got {got} of shape "
                         f"{tuple(getattr(pixels, 'shape', ()))}")
    if F.checks_enabled() and pixels.numel() and not (0 <= int(pixels.min()) and int(pixels.max()) < shape[1]):
        raise ValueError(f"expected 'pixels' in [0, {shape[1]}), got [{int(pixels.min())}, {int(pixels.max())}]")


def _check_pose_source(source: str, geo_head: bool, geo_target: str) -> None:
    """The pose-source rule (one definition, for the config and for a forward's override):
    the solver and the fusion need the Geo head's ΔABC."""
    if source not in POSE_SOURCES:
        raise ValueError(f"expected 'pose_source' in {POSE_SOURCES}, got {source!r}")
    if source != "head" and not (geo_head and geo_target == "geo6d"):
        raise ValueError(
            f"expected geo_head=True and geo_target='geo6d' for pose_source {source!r} "
            f"(the solver needs ΔABC), got geo_head={geo_head}, geo_target={geo_target!r}"
        )


@dataclass
class ModelConfig(DictConfig):
    """Every ablation switch of the paper's Tables 5–6 (defaults: full Geo6D, global host).

    Every combination of switches is honoured or refused; none is silently ignored.

    Attributes
    ----------
    kind : {"geo6d", "offset", "absolute"} (geo6d.KINDS)
        The three base channels: ``Δx, Δy, Δd`` (:func:`geo6d.camera_features` kind
        "geo6d"), the vanilla offset ``x − t0``, or the absolute ``x``.
    dd0, t0_over_dd0 : bool or None
        Append the ``d·d0`` channel / the three ``t0/(d·d0)`` channels.  ``None`` (default):
        on for ``kind="geo6d"``, off otherwise; ``True`` adds them to any base (the paper's
        row (3) "vanilla XYD + D·d0" is ``kind="offset", dd0=True``).
    exact_kappa : bool
        Append ``κ = Δd/(d·d0)``, the exact coefficient of ``t`` (any base).
    rgb : bool
        Concatenate per-point RGB (0–1) to the inputs.
    frame : {"camera", "allocentric"}
        ``"allocentric"`` rotates each crop by ``R_rayᵀ`` (:func:`geo6d.nn.rotation.ray_rotation`:
        the ray through ``t0`` becomes the optical axis) before the features are computed,
        regresses the rotation and ``Δt`` in that frame and rotates them back.  The identity
        holds in any rotated frame (it is algebra on ``x = R a + t``), so the Geo head keeps
        its meaning, while the channels that carry the crop's lateral position (``x0/d0``,
        ``t0/(d·d0)``'s x, y) become 0: a lateral shift changes the inputs only through the
        perspective of occlusion and sampling.
    strategy : str
        Reference-point strategy (:data:`geo6d.STRATEGIES`).
    translation : {"offset", "absolute", "auto"}
        Regress ``Δt = t − t0`` or ``t``; "auto" = absolute iff ``kind == "absolute"``.
    geo_head : bool
        Train with the per-point Geo head.
    geo_target : {"geo6d", "offset", "absolute"} (the Geo head's target: ΔABC, a − a0 or a)
        Its target: ΔABC, ``a_i − a_0`` or ``a_i`` (needs ``geo_head``).
    lambda_geo : float or None
        Weight λ of the Geo loss; ``None`` = 1.0 (the official weight).  Needs ``geo_head``.
    rotation : {"6d", "quaternion"}; ``None`` = quaternion for the dense host (as the
        paper's hosts), 6D for the global one.
    host : {"global", "dense"}
        ``"global"``: the PointNet of :mod:`geo6d.nn.regressor` with one pooled pose;
        ``"dense"``: the ES6D-style CNN of :mod:`geo6d.nn.dense` (points must be an S×S grid).
    input_scaling : {"standardised", "raw"} or None
        Standardise each input channel with training statistics, or feed the raw channels
        (the official code); ``None`` = raw for the dense host, standardised for the global.
    width, hidden : int
        Backbone feature width and head hidden width.
    pose_source : {"head", "solver", "fused"}
        Which pose inference returns (solver/fused need ``geo_target == "geo6d"``).
    score_weight, top_k, loss_pixels, loss_model_points :
        Dense host: ``w`` of the loss ``mean(ADD·s − w log s)``, the k of the inference rule,
        the valid pixels per crop and the model points the loss uses.
    """

    kind: str = "geo6d"
    dd0: bool | None = None
    t0_over_dd0: bool | None = None
    exact_kappa: bool = False
    rgb: bool = False
    frame: str = "camera"
    strategy: str = "mean"
    translation: str = "auto"
    geo_head: bool = True
    geo_target: str = "geo6d"
    lambda_geo: float | None = None
    rotation: str | None = None
    host: str = "global"
    input_scaling: str | None = None
    width: int = 128
    hidden: int = 128
    pose_source: str = "head"
    score_weight: float = 0.01
    top_k: int = 32
    loss_pixels: int = 24  # ES6D takes every 20th valid pixel: ~15 of a 300-pixel crop
    loss_model_points: int = 64

    RENAMED_KEYS: ClassVar[dict[str, str]] = {"inputs": "kind"}  # issue 21 (configs saved before)
    RENAMED_VALUES: ClassVar[dict] = {"geo_target": {"relative": "geo6d"}}

    def __post_init__(self):
        def choice(name, options):
            if getattr(self, name) not in options:
                raise ValueError(f"expected '{name}' in {options}, got {getattr(self, name)!r}")

        choice("kind", F.KINDS)
        choice("host", HOSTS)
        choice("frame", FRAMES)
        choice("strategy", F.STRATEGIES)
        choice("translation", TRANSLATIONS)
        choice("geo_target", GEO_TARGETS)
        if self.rotation is not None:
            choice("rotation", REPRESENTATIONS)
        if self.input_scaling is not None:
            choice("input_scaling", SCALINGS)
        for name in ("dd0", "t0_over_dd0"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, bool):
                raise ValueError(f"expected '{name}' as True, False or None, got {v!r}")
        if not self.geo_head and self.geo_target != "geo6d":
            raise ValueError(f"expected geo_head=True for geo_target {self.geo_target!r} (a Geo-head target), got False")
        if not self.geo_head and self.lambda_geo is not None:
            raise ValueError(f"expected geo_head=True for lambda_geo={self.lambda_geo} (the Geo loss weight), got False")
        _check_pose_source(self.pose_source, self.geo_head, self.geo_target)
        if self.frame == "allocentric" and self.translation_mode != "offset":
            raise ValueError("expected translation 'offset' for frame 'allocentric' (Δt is regressed in the "
                             f"crop's frame), got {self.translation_mode!r}")
        if self.lambda_geo is not None and not float(self.lambda_geo) >= 0:
            raise ValueError(f"expected a non-negative 'lambda_geo', got {self.lambda_geo}")
        for name in ("width", "hidden", "top_k", "loss_pixels", "loss_model_points"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"expected a positive '{name}', got {getattr(self, name)}")
        if not float(self.score_weight) >= 0:
            raise ValueError(f"expected a non-negative 'score_weight', got {self.score_weight}")

    @property
    def translation_mode(self) -> str:
        if self.translation != "auto":
            return self.translation
        return "absolute" if self.kind == "absolute" else "offset"

    @property
    def use_dd0(self) -> bool:
        return self.kind == "geo6d" if self.dd0 is None else self.dd0

    @property
    def use_t0_over_dd0(self) -> bool:
        return self.kind == "geo6d" if self.t0_over_dd0 is None else self.t0_over_dd0

    @property
    def rotation_repr(self) -> str:
        return self.rotation or host_spec(self.host).rotation

    @property
    def scaling(self) -> str:
        return self.input_scaling or host_spec(self.host).scaling

    @property
    def geo_weight(self) -> float:
        return 1.0 if self.lambda_geo is None else float(self.lambda_geo)

    @property
    def channel_names(self) -> list[str]:
        """The input channels in order (before RGB)."""
        base = {"geo6d": ["Δx", "Δy", "Δd"], "offset": ["x−x0", "y−y0", "d−d0"], "absolute": ["x", "y", "d"]}
        names = list(base[self.kind])
        if self.use_dd0:
            names.append("d·d0")
        if self.use_t0_over_dd0:
            names += ["x0/(d·d0)", "y0/(d·d0)", "d0/(d·d0)"]
        if self.exact_kappa:
            names.append("κ")
        return names

    @property
    def in_channels(self) -> int:
        return len(self.channel_names) + (3 if self.rgb else 0)


class Geo6DOutput(NamedTuple):
    """What :class:`Geo6D` returns (batch B, points N), all in the camera frame.

    R (B,3,3), t (B,3): the pose (from ``pose_source``); t0 (B,3); dt (B,3) the
    translation head's ``Δt`` (or ``t``) in metres; rot: raw rotation output (B,6|4), or
    per pixel (B,N,6|4) for the dense host; dabc (B,N,3) Geo head output (in the crop's
    frame) or None; R_head, t_head: the heads' pose; solver: a
    :class:`~geo6d.nn.functional.TorchPoseSolution` (in the crop's frame) or None;
    dense host only (else None): R_pix (B,N,3,3), t_pix (B,N,3) per-pixel poses and
    score (B,N) per-pixel confidences in (0, 1); pixels (B,P): where R_pix, t_pix and rot
    were evaluated (``forward(pixels=...)``: they are then (B,P,·)), None for every pixel.
    """

    R: torch.Tensor
    t: torch.Tensor
    t0: torch.Tensor
    dt: torch.Tensor
    rot: torch.Tensor
    dabc: torch.Tensor | None
    R_head: torch.Tensor
    t_head: torch.Tensor
    solver: F.TorchPoseSolution | None
    R_pix: torch.Tensor | None = None
    t_pix: torch.Tensor | None = None
    score: torch.Tensor | None = None
    pixels: torch.Tensor | None = None


def masked_pool(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B,N,F), (B,N) → (B, 2F): ``[max, mean]`` over the valid points."""
    neg = torch.finfo(x.dtype).min
    mx = torch.where(mask[..., None], x, torch.full_like(x, neg)).max(dim=1).values
    w = mask.to(x.dtype)[..., None]
    mean = (x * w).sum(1) / w.sum(1).clamp_min(1.0)
    return torch.cat([mx, mean], dim=-1)


class Geo6DHead(nn.Module):
    """Translation-offset, rotation and (optional) per-point Geo heads on per-point features.

    ``forward(features (B,N,F), mask (B,N), with_geo) -> (dt_norm (B,3), rot (B,R), geo_norm (B,N,3)|None)``;
    outputs are in standardised units (:class:`Geo6D` rescales them).
    """

    def __init__(self, feat_dim: int, hidden: int = 128, rotation: str = "6d", geo_head: bool = True):
        super().__init__()
        self.rotation = rotation
        self.trunk = nn.Sequential(nn.Linear(2 * feat_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.translation = nn.Linear(hidden, 3)
        self.rot = nn.Linear(hidden, rotation_dim(rotation))
        # start the rotation head at the identity, away from Gram–Schmidt's singular set
        with torch.no_grad():
            self.rot.weight.mul_(0.1)
            self.rot.bias.copy_(torch.tensor([1.0, 0, 0, 0, 1, 0] if rotation == "6d" else [1.0, 0, 0, 0]))
        self.geo = (nn.Sequential(nn.Linear(feat_dim, hidden), nn.ReLU(), nn.Linear(hidden, 3))
                    if geo_head else None)

    def forward(self, features: torch.Tensor, mask: torch.Tensor, with_geo: bool = True):
        g = self.trunk(masked_pool(features, mask))
        geo = self.geo(features) if (with_geo and self.geo is not None) else None
        return self.translation(g), self.rot(g), geo


class Geo6D(nn.Module):
    """Geo6D inputs/targets/heads around ``backbone`` (see the module docstring).

    Parameters
    ----------
    backbone : nn.Module
        ``backbone(inputs (B,N,C), mask (B,N)) -> (B,N,feat_dim)``, C = ``config.in_channels``.
    feat_dim : int
    config : ModelConfig
        ``host="dense"`` uses :class:`geo6d.nn.dense.DenseHead` (per-pixel pose, vote and
        confidence), ``"global"`` :class:`Geo6DHead`.

    Call ``fit_normalizer`` on training batches before training (or load a
    checkpoint): inputs (when ``config.scaling == "standardised"``) and targets are
    scaled with its statistics.
    """

    def __init__(self, backbone: nn.Module, feat_dim: int, config: ModelConfig | None = None):
        super().__init__()
        self.config = config or ModelConfig()
        c = self.config
        self.backbone = backbone
        if host_spec(c.host).per_pixel:
            from .dense import DenseHead

            self.head = DenseHead(feat_dim, c.hidden, c.rotation_repr, c.geo_head)
        else:
            self.head = Geo6DHead(feat_dim, c.hidden, c.rotation_repr, c.geo_head)
        C = c.in_channels
        self.register_buffer("in_mean", torch.zeros(C))
        self.register_buffer("in_std", torch.ones(C))
        self.register_buffer("t_mean", torch.zeros(3))
        self.register_buffer("t_std", torch.ones(3))
        self.register_buffer("geo_std", torch.ones(3))
        # the head's mean squared rotation (rad²) and translation (m²) errors on validation crops,
        # the prior of the fusion (calibrate_fusion); −1: not calibrated (not NaN: states compare equal)
        self.register_buffer("fusion_var", torch.full((2,), -1.0, dtype=torch.float64))

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As :meth:`torch.nn.Module.load_state_dict`; a state saved before the fusion's calibration
        existed loads uncalibrated (``fusion_var`` −1)."""
        if "fusion_var" not in state_dict:
            state_dict = {**state_dict, "fusion_var": torch.full((2,), -1.0, dtype=torch.float64)}
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    @torch.no_grad()
    def calibrate_fusion(self, source, batch_size: int = 256) -> tuple[float, float]:
        """Set the fusion's prior from the head's own errors on ``source`` (validation crops, a
        :func:`geo6d.nn.batches.make_source`): the mean squared rotation angle (rad²) and the mean
        squared translation error (m²); returns them."""
        was = self.training
        self.eval()
        sq_rot, sq_t, n = 0.0, 0.0, 0
        for s in range(0, len(source), batch_size):
            b = source.batch(torch.arange(s, min(len(source), s + batch_size)))
            out = self(b["points"], b["mask"], b["rgb"], b["roi"], b["K"], pose_source="head")
            R, t = out.R_head.double(), out.t_head.double()
            Rg, tg = b["R"].double(), b["t"].double()
            cos = ((R.mT @ Rg).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
            sq_rot += float((torch.arccos(cos.clamp(-1, 1)) ** 2).sum())
            sq_t += float(((t - tg) ** 2).sum())
            n += len(R)
        self.train(was)
        if n == 0:
            raise ValueError("expected validation crops to calibrate the fusion on, got none")
        self.fusion_var.copy_(torch.tensor([sq_rot / n, sq_t / n], dtype=torch.float64))
        return sq_rot / n, sq_t / n

    def fuse(self, R_head, t_head, solver):
        """The fused pose and the solver's weights ``(R, t, w_rot, w_t)``, each weight (B,) in [0, 1].

        Inverse-variance weights: the head's variance is its calibrated mean squared error
        (:attr:`fusion_var`), the solver's its stated one per crop, ``3·se² + bias²`` (``se`` the
        worst-direction standard error, ``bias`` the bias bound of :func:`geo6d.nn.functional.solve_pose`).
        Rotation: the projection onto SO(3) of the weighted sum (the weighted chordal mean);
        translation: the weighted mean, the head's alone where the solver has no t.  Uncalibrated
        (``fusion_var`` −1): both weights ½."""
        ok = solver.observable
        v = self.fusion_var.to(solver.rotation_se)
        calibrated = (v >= 0).all()  # a tensor, not a Python branch: torch.compile traces one graph
        s_rot = 3 * solver.rotation_se ** 2 + solver.rotation_bias ** 2
        s_t = 3 * solver.translation_se ** 2 + solver.translation_bias ** 2
        half = torch.full_like(s_rot, 0.5)
        w_rot = torch.where(calibrated, torch.nan_to_num(v[0] / (v[0] + s_rot), nan=0.0), half)
        w_t = torch.where(ok, torch.where(calibrated, torch.nan_to_num(v[1] / (v[1] + s_t), nan=0.0), half),
                          torch.zeros_like(half))
        wr = w_rot.to(R_head.dtype)[:, None, None]
        R = project_to_so3((1 - wr) * R_head + wr * torch.nan_to_num(solver.R))
        wt = w_t.to(t_head.dtype)[:, None]
        t = (1 - wt) * t_head + wt * torch.nan_to_num(solver.t)
        return R, t, w_rot, w_t

    # ------------------------------------------------------------------ preprocessing
    def reference(self, points, mask, roi=None, K=None) -> torch.Tensor:
        return F.reference_point(points, self.config.strategy, mask=mask, roi=roi, K=K)

    def to_frame(self, points, t0):
        """``(points', t0', R_ray)``: the crop in its input frame (``R_ray`` None for the camera frame)."""
        if self.config.frame == "camera":
            return points, t0, None
        Rr = ray_rotation(t0)
        return torch.einsum("bji,bnj->bni", Rr, points), torch.einsum("bji,bj->bi", Rr, t0), Rr

    def raw_inputs(self, points, mask, t0, rgb=None) -> torch.Tensor:
        """(B,N,C) unscaled input channels (``config.channel_names``, then RGB) of points
        already in the input frame; 0 at padded points."""
        c = self.config
        g = None
        if c.use_dd0 or c.use_t0_over_dd0 or c.exact_kappa:
            g = F.camera_features(points, t0, "geo6d", mask=mask, exact=c.exact_kappa)
        # Geo6D's own first three channels are g's: computed once
        base = g if c.kind == "geo6d" and g is not None else F.camera_features(points, t0, c.kind, mask=mask)
        feats = [base[..., :3]]
        if g is not None:
            if c.use_dd0:
                feats.append(g[..., 3:4])
            if c.use_t0_over_dd0:
                feats.append(g[..., 4:7])
            if c.exact_kappa:
                feats.append(g[..., 7:8])
        feats = torch.cat(feats, -1)
        if c.rgb:
            if rgb is None:
                raise ValueError("expected 'rgb' (B, N, 3) for a model with config.rgb=True, got None")
            if tuple(rgb.shape) != tuple(points.shape):
                raise ValueError(f"expected 'rgb' of shape {tuple(points.shape)}, got {tuple(rgb.shape)}")
            feats = torch.cat([feats, torch.where(mask[..., None], rgb.to(feats.dtype), torch.zeros_like(feats[..., :3]))], -1)
        return feats

    def translation_target(self, t, t0) -> torch.Tensor:
        return F.translation_target(t, t0) if self.config.translation_mode == "offset" else t

    def geo_target(self, points, mask, R, t, t0) -> torch.Tensor:
        """(B,N,3) the Geo head's target (``config.geo_target``) in the crop's input frame;
        ``points``, ``R``, ``t`` and ``t0`` in the camera frame."""
        P, t0f, Rr = self.to_frame(points, t0)
        if Rr is not None:
            R, t = Rr.mT @ R, torch.einsum("bji,bj->bi", Rr, t)
        return F.object_targets(P, R, t, t0f, self.config.geo_target, mask=mask)

    def _translation_stats(self, P, mask, t_f, t0f):
        """What the translation output is scaled by: Δt (global, offset), t (absolute) or the
        per-pixel vote residual ``t − x_i`` (dense, offset)."""
        if host_spec(self.config.host).per_pixel and self.config.translation_mode == "offset":
            return (t_f[:, None, :] - P)[mask]
        return self.translation_target(t_f, t0f)

    @torch.no_grad()
    def fit_normalizer(self, points, mask, R, t, rgb=None, roi=None, K=None) -> None:
        """Fit the per-channel input statistics and the target scales on training data."""
        t0 = self.reference(points, mask, roi, K)
        P, t0f, Rr = self.to_frame(points, t0)
        t_f = t if Rr is None else torch.einsum("bji,bj->bi", Rr, t)
        if self.config.scaling == "standardised":
            x = self.raw_inputs(P, mask, t0f, rgb)[mask]
            self.in_mean.copy_(x.mean(0).to(self.in_mean))
            self.in_std.copy_(x.std(0).clamp_min(1e-6).to(self.in_std))
        dt = self._translation_stats(P, mask, t_f, t0f)
        self.t_mean.copy_(dt.mean(0).to(self.t_mean))
        self.t_std.copy_(dt.std(0).clamp_min(1e-6).to(self.t_std) if dt.shape[0] > 1 else torch.ones(3))
        g = self.geo_target(points, mask, R, t, t0)[mask]
        self.geo_std.copy_(g.std(0).clamp_min(1e-9).to(self.geo_std))

    # ------------------------------------------------------------------ forward
    def forward(self, points, mask=None, rgb=None, roi=None, K=None, *, with_geo: bool | None = None,
                pose_source: str | None = None, pixels: torch.Tensor | None = None) -> Geo6DOutput:
        """Pose of each crop.

        Parameters
        ----------
        points : (B,N,3) camera-frame points (metres); mask : (B,N) bool.  The dense host
            takes an S×S grid in row-major order (N = S²), mask = the valid pixels.
        rgb : (B,N,3) in [0, 1] when ``config.rgb``; roi (B,4), K: for ROI strategies
        with_geo : evaluate the Geo head (default: in training mode, or when the pose needs it)
        pose_source : override ``config.pose_source``
        pixels : (B, P) long, dense host only: evaluate the per-pixel rotation and translation
            only at these pixels of the grid (``R_pix``, ``t_pix`` and ``rot`` are then
            (B, P, ·), and ``out.pixels`` holds them) — what a loss needs, e.g. the dense loss's
            own pixels (:meth:`geo6d.nn.losses.Geo6DLoss.pixel_index`; ``train_step`` passes
            them).  The pose, the scores and the Geo head are unchanged: the pose rule's
            pixels are evaluated too.  None: every pixel.
        """
        c = self.config
        source = c.pose_source if pose_source is None else pose_source
        _check_pose_source(source, c.geo_head, c.geo_target)
        if mask is None:
            mask = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
        per_pixel = host_spec(c.host).per_pixel
        if pixels is not None:
            _check_pixels(pixels, per_pixel, points.shape[:2])
        if with_geo is None:
            with_geo = self.training or source != "head"
        t0 = self.reference(points, mask, roi, K)
        P, t0f, Rr = self.to_frame(points, t0)
        x = (self.raw_inputs(P, mask, t0f, rgb) - self.in_mean) / self.in_std
        x = torch.where(mask[..., None], x, torch.zeros_like(x))
        x = x.to(self.in_mean.dtype)
        # the dense head takes the backbone's features split (its global part applied once per crop)
        feats = self.backbone.forward_split(x, mask) if per_pixel else self.backbone(x, mask)
        R_pix = t_pix = score = None
        if per_pixel:
            rot, R_pix, t_pix, score, geo_n, R_head, t_head = self._dense(feats, P, mask, with_geo, pixels)
            dt = t_head - t0f if c.translation_mode == "offset" else t_head
        else:
            dt_n, rot, geo_n = self.head(feats, mask, with_geo)
            dt = (dt_n * self.t_std + self.t_mean).to(points.dtype)
            R_head = to_matrix(rot, c.rotation_repr).to(points.dtype)
            t_head = F.recover_translation(dt, t0f) if c.translation_mode == "offset" else dt
        dabc = None if geo_n is None else (geo_n * self.geo_std).to(points.dtype)
        R, t, solver = R_head, t_head, None
        if source != "head":
            solver = F.solve_pose(P, t0f, dabc, mask=mask)
            ok = solver.observable[:, None]
            if source == "solver":
                R = solver.R
                t = torch.where(ok, solver.t, t_head)  # t is not observable from a flat crop: keep the head's
            else:
                R, t, _, _ = self.fuse(R_head, t_head, solver)
        if Rr is not None:  # back from the crop's frame to the camera's
            R, R_head = Rr @ R, Rr @ R_head
            t, t_head = torch.einsum("bij,bj->bi", Rr, t), torch.einsum("bij,bj->bi", Rr, t_head)
            dt = torch.einsum("bij,bj->bi", Rr, dt)
            if R_pix is not None:
                R_pix = Rr[:, None] @ R_pix
                t_pix = torch.einsum("bij,bnj->bni", Rr, t_pix)
        return Geo6DOutput(R, t, t0, dt, rot, dabc, R_head, t_head, solver, R_pix, t_pix, score, pixels)

    def _dense(self, feats, P, mask, with_geo, pixels):
        """The dense host's outputs in the crop's frame: ``(rot, R_pix, t_pix, score, geo, R_head,
        t_head)``, the per-pixel ones at ``pixels`` (every pixel when None)."""
        from .dense import grid_side, pose_at, pose_pixels

        c = self.config
        B, N = mask.shape
        side = grid_side(N)
        logit, geo_n = self.head.dense_outputs(feats, side, with_geo, pixels)
        score = torch.sigmoid(logit).to(P.dtype)
        best, top, w = pose_pixels(score, mask, c.top_k)
        # the pose rule reads the best pixel's rotation and the top pixels' votes: evaluated
        # after the loss's pixels, then split off (at every pixel: picked from all)
        at = None if pixels is None else torch.cat([pixels, best[:, None], top], 1)
        rot, tr = self.head.pose_outputs(feats, side, at)
        R_all = to_matrix(rot, c.rotation_repr).to(P.dtype)
        o = (tr * self.t_std + self.t_mean).to(P.dtype)
        P_at = P if at is None else torch.gather(P, 1, at[..., None].expand(-1, -1, 3))
        t_all = P_at + o if c.translation_mode == "offset" else o  # the vote: own point + head output
        if at is None:
            return (rot, R_all, t_all, score, geo_n, *pose_at(R_all, t_all, best, top, w))
        n, k = pixels.shape[1], top.shape[1]  # the pose rule's pixels sit at n (best) and n + 1 … n + k (top)
        pos_top = torch.arange(n + 1, n + 1 + k, device=top.device).expand(B, k)
        R_head, t_head = pose_at(R_all, t_all, torch.full_like(best, n), pos_top, w)
        return rot[:, :n], R_all[:, :n], t_all[:, :n], score, geo_n, R_head, t_head
