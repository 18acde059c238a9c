"""DistributedDataParallel helpers (torchrun: gloo on CPU, nccl on CUDA).

Under ``torchrun`` / ``python -m torch.distributed.run`` the environment holds
``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK``; :func:`init` then starts the
process group, otherwise everything runs as one process (rank 0 of 1).
Each global batch is split across the ranks (:func:`shard`) so that, with
DDP's gradient averaging, ``k`` ranks take the same optimisation steps as one
process on the whole batch.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["DistInfo", "check_device", "init", "shutdown", "shard", "all_reduce_sums", "barrier", "broadcast_object"]


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def check_device(device) -> torch.device:
    """``device`` as a ``torch.device`` this machine has; ``ValueError`` otherwise (a CUDA
    device without CUDA, an index past the devices, a name torch does not know)."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise ValueError(f"expected 'device' as cpu, cuda or cuda:N, got {device!r}") from exc
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            why = "this torch is a CPU-only build" if torch.version.cuda is None else "no CUDA device is visible"
            raise ValueError(f"expected 'device' cpu here ({why}), got {device!r}")
        if dev.index is not None and dev.index >= n:
            raise ValueError(f"expected 'device' cuda:0 … cuda:{n - 1}, got {device!r}")
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"expected 'device' cpu here (MPS is not available), got {device!r}")
    return dev


def init(device: str = "cpu") -> DistInfo:
    """Start the process group when launched by torchrun (``WORLD_SIZE`` > 1)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", "0"))
    backend = "nccl" if str(device).startswith("cuda") else "gloo"
    if str(device).startswith("cuda"):
        torch.cuda.set_device(local)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return DistInfo(rank, world, local, backend)


def shutdown(info: DistInfo) -> None:
    if info.distributed and dist.is_initialized():
        dist.destroy_process_group()


def shard(indices: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """This rank's part of a global batch: ``indices[rank::world_size]``."""
    return indices[info.rank :: info.world_size]


def all_reduce_sums(values: dict[str, float], info: DistInfo, device="cpu") -> dict[str, float]:
    """Sum each float over the ranks (identity for one process)."""
    if not info.distributed or not values:
        return dict(values)
    keys = sorted(values)
    buf = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=device)
    dist.all_reduce(buf, op=dist.ReduceOp.SUM)
    return {k: float(v) for k, v in zip(keys, buf.tolist())}


def barrier(info: DistInfo) -> None:
    if info.distributed:
        dist.barrier()


def broadcast_object(obj, info: DistInfo):
    """Rank 0's ``obj`` on every rank."""
    if not info.distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]
