"""Rotation parameterisations for a rotation head.

* ``"6d"`` (default): the continuous 6D representation of Zhou et al.,
  "On the Continuity of Rotation Representations in Neural Networks" (CVPR
  2019): the first two **columns** of ``R``.  A network output
  ``x = (a1, a2) ∈ R⁶`` maps to ``R = [b1 b2 b3]`` by Gram–Schmidt::

      b1 = a1 / ‖a1‖,  b2 = (a2 − (b1·a2) b1) / ‖a2 − (b1·a2) b1‖,  b3 = b1 × b2

  (``rotation_6d_to_matrix(matrix_to_rotation_6d(R)) = R`` for every rotation.)
* ``"quaternion"``: an unnormalised ``(w, x, y, z)`` mapped through its unit
  quaternion (discontinuous on SO(3): kept for comparison).

Also :func:`orthonormalize` (alias :func:`project_to_so3`), the batched SVD projection
(the torch twin of :func:`geo6d.orthonormalize`), used to fuse two rotation estimates.
"""
from __future__ import annotations

import torch

from .functional import checks_enabled

__all__ = [
    "REPRESENTATIONS",
    "rotation_dim",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "quaternion_to_matrix",
    "to_matrix",
    "orthonormalize",
    "project_to_so3",
    "ray_rotation",
]

from .options import REPRESENTATIONS  # noqa: E402  (the one list, torch-free for the command line)
_EPS = 1e-12


def rotation_dim(representation: str) -> int:
    """Number of network outputs for a representation (6 or 4)."""
    if representation not in REPRESENTATIONS:
        raise ValueError(f"expected 'representation' in {REPRESENTATIONS}, got {representation!r}")
    return 6 if representation == "6d" else 4


def _check_last(x, n: int, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"expected a torch.Tensor for '{name}', got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"expected a float tensor for '{name}', got dtype {x.dtype}")
    if x.shape[-1:] != (n,):
        raise ValueError(f"expected '{name}' of shape (..., {n}), got shape {tuple(x.shape)}")
    return x


def rotation_6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) → (..., 3, 3) rotation by Gram–Schmidt (columns b1, b2, b3 = b1 × b2)."""
    x = _check_last(x, 6, "x")
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    a2p = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2p / a2p.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) → (..., 6): the first two columns ``[R[:, 0], R[:, 1]]``."""
    if not isinstance(R, torch.Tensor) or R.shape[-2:] != (3, 3):
        raise ValueError(f"expected 'R' of shape (..., 3, 3), got {getattr(R, 'shape', type(R).__name__)}")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion ``(w, x, y, z)`` (any non-zero norm) → (..., 3, 3) rotation."""
    q = _check_last(q, 4, "q")
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def to_matrix(x: torch.Tensor, representation: str = "6d") -> torch.Tensor:
    """Network output in ``representation`` → rotation matrix."""
    rotation_dim(representation)
    return rotation_6d_to_matrix(x) if representation == "6d" else quaternion_to_matrix(x)


def orthonormalize(R: torch.Tensor) -> torch.Tensor:
    """Nearest rotation (Frobenius) of (..., 3, 3) matrices: ``U diag(1, 1, det(U Vᵀ)) Vᵀ``
    with ``R = U Σ Vᵀ`` (the twin of :func:`geo6d.orthonormalize`)."""
    if not isinstance(R, torch.Tensor) or R.shape[-2:] != (3, 3):
        raise ValueError(f"expected 'R' of shape (..., 3, 3), got {getattr(R, 'shape', type(R).__name__)}")
    U, sv, Vh = torch.linalg.svd(R)
    if checks_enabled():  # as the numpy twin: the nearest rotation of a rank < 2 matrix is not unique
        bad = sv[..., 1] <= 1e-9 * sv[..., 0].clamp_min(1e-300)
        if bool(bad.any()):
            raise ValueError("expected 'R' of rank >= 2 (its nearest rotation is otherwise not unique), got "
                             f"singular values {sv[bad][0].tolist()}")
    det = torch.sign(torch.linalg.det(U @ Vh))
    det = torch.where(det == 0, torch.ones_like(det), det)
    D = torch.diag_embed(torch.stack([torch.ones_like(det), torch.ones_like(det), det], dim=-1))
    return U @ D @ Vh


#: The name the heads use for :func:`orthonormalize` (kept working).
project_to_so3 = orthonormalize


def ray_rotation(t0: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) the smallest rotation ``R_ray`` with ``R_ray · e_z = t0/‖t0‖``.

    The allocentric frame of a crop (the viewpoint normalisation of CDPN / GDR-Net):
    in ``R_rayᵀ``-rotated camera coordinates the ray through ``t0`` is the optical axis,
    so a lateral shift of the object changes the rotated points only through
    perspective of occlusion and sampling.  Rodrigues about ``v = e_z × n`` with
    ``cos = n_z``: ``R = I + [v]× + [v]×² / (1 + n_z)``; defined for every ``t0`` with
    ``t0_z > 0`` (in front of the camera), which is checked.
    """
    if not isinstance(t0, torch.Tensor) or t0.ndim != 2 or t0.shape[-1] != 3:
        raise ValueError(f"expected 't0' as a (B, 3) tensor, got {tuple(getattr(t0, 'shape', ()))}")
    if checks_enabled() and not bool((t0[:, 2] > 0).all()):
        raise ValueError(f"expected t0[:, 2] > 0 (in front of the camera), got minimum {float(t0[:, 2].min()):.3g}")
    n = t0 / t0.norm(dim=-1, keepdim=True)
    zero = torch.zeros_like(n[:, 0])
    vx, vy = -n[:, 1], n[:, 0]  # e_z × n = (−n_y, n_x, 0)
    Kx = torch.stack([zero, zero, vy, zero, zero, -vx, -vy, vx, zero], dim=-1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=t0.dtype, device=t0.device).expand_as(Kx)
    return eye + Kx + (Kx @ Kx) / (1.0 + n[:, 2])[:, None, None]
