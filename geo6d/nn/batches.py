"""Training / evaluation batches from a benchmark split, one interface for both layouts.

:func:`make_source` wraps a split of either benchmark:

* :class:`geo6d.sim.synthetic.PoseData` (point subsets, small): held as tensors
  on the device (:class:`PointSource`);
* :class:`geo6d.sim.grid.GridData` (S × S image grids, possibly
  memory-mapped): gathered batch by batch from the (memory-mapped) arrays, so
  memory is bounded by the batch, not the split (:class:`GridSource`).  A grid
  is handed to the model as ``N = S²`` points in row-major order with the valid
  pixels (visible ∧ depth measured) as the mask — the dense host reshapes it
  back, the global host treats it as a point set.

``source.batch(idx)`` returns the dict :func:`geo6d.nn.train.train_step` and
:func:`geo6d.nn.train.evaluate` consume: ``points`` (B,N,3), ``mask`` (B,N),
``rgb`` (B,N,3) in [0,1], ``R``, ``t``, ``roi``, ``K`` ((3,3) or (B,3,3)),
``model_points`` (B,M,3), ``symmetric`` (B,), ``diameter`` (B,) float64.
``source.batches(index_batches)`` iterates the batches of an epoch.

Real frames (:class:`geo6d.nn.data.PoseDataset`) are wrapped by :class:`DatasetSource`: each
batch is decoded from the files by a ``torch.utils.data.DataLoader`` (``workers`` processes),
so memory is bounded by the batch and the loader's prefetch; items the reader skips when
decoding are dropped from their batch (a batch with none left is not yielded).
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["PointSource", "GridSource", "DatasetSource", "make_source"]


class _Source:
    """What both layouts share: the object table (numpy and device copies) and ``obj``."""

    def __init__(self, d, device, dtype):
        self.device, self.dtype = torch.device(device), dtype
        self.obj = np.asarray(d.obj)
        self.model_points = np.asarray(d.model_points, dtype=np.float64)
        self.symmetric = np.asarray(d.symmetric, dtype=bool)
        self.diameter = np.asarray(d.diameter, dtype=np.float64)
        self.R = np.asarray(d.R, dtype=np.float64)
        self.t = np.asarray(d.t, dtype=np.float64)
        self._table_points = torch.as_tensor(self.model_points, dtype=dtype, device=self.device)
        self._table_sym = torch.as_tensor(self.symmetric, device=self.device)
        self._table_diam = torch.as_tensor(self.diameter, dtype=torch.float64, device=self.device)

    def __len__(self) -> int:
        return int(self.obj.shape[0])

    def _table(self, obj: torch.Tensor) -> dict:
        return {"model_points": self._table_points[obj], "symmetric": self._table_sym[obj],
                "diameter": self._table_diam[obj]}

    def batches(self, index_batches, epoch: int = 0):
        """The batches of one epoch, in order (``epoch`` only matters for streamed datasets)."""
        for idx in index_batches:
            yield self.batch(idx)


class PointSource(_Source):
    """A :class:`~geo6d.sim.synthetic.PoseData` split held as device tensors."""

    def __init__(self, d, device="cpu", dtype=torch.float32):
        super().__init__(d, device, dtype)
        T = lambda x, dt=dtype: torch.as_tensor(np.ascontiguousarray(x), dtype=dt, device=self.device)  # noqa: E731
        self._data = {"points": T(d.points), "mask": torch.as_tensor(d.mask, device=self.device), "rgb": T(d.rgb),
                      "R": T(d.R), "t": T(d.t), "roi": T(d.roi)}
        self._K = T(d.K)
        self._obj = torch.as_tensor(self.obj, device=self.device)

    def batch(self, idx) -> dict:
        idx = torch.as_tensor(idx, device=self.device)
        return {**{k: v[idx] for k, v in self._data.items()}, "K": self._K, **self._table(self._obj[idx])}


class GridSource(_Source):
    """A :class:`~geo6d.sim.grid.GridData` split, gathered per batch from its arrays."""

    def __init__(self, d, device="cpu", dtype=torch.float32):
        super().__init__(d, device, dtype)
        self._d = d
        self.side = int(d.points.shape[1])

    def batch(self, idx) -> dict:
        idx = np.asarray(torch.as_tensor(idx).cpu().numpy(), dtype=np.int64)
        order = np.argsort(idx, kind="stable")  # sorted reads from the memory map, then back in order
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        d, s = self._d, np.sort(idx)
        B, N = idx.size, self.side * self.side

        def take(a, dt):
            return torch.as_tensor(np.ascontiguousarray(np.asarray(a[s])[inv]), dtype=dt, device=self.device)

        points = take(d.points, self.dtype).view(B, N, 3)
        mask = take(d.mask, torch.bool).view(B, N) & (points[..., 2] > 0)
        rgb = take(d.rgb, torch.float32).view(B, N, 3).to(self.dtype) / 255.0
        obj = torch.as_tensor(self.obj[idx], device=self.device)
        return {"points": points, "mask": mask, "rgb": rgb, "R": take(d.R, self.dtype), "t": take(d.t, self.dtype),
                "roi": take(d.roi, self.dtype), "K": take(d.K, self.dtype), **self._table(obj)}


class DatasetSource:
    """A :class:`geo6d.nn.data.PoseDataset` streamed through a DataLoader (see the module docstring)."""

    #: training statistics (``fit_normalizer``) come from at most this many items: each is a decoded frame
    fit_items = 256

    def __init__(self, dataset, device="cpu", dtype=torch.float32, workers: int = 0):
        from .data import PoseDataset

        if not isinstance(dataset, PoseDataset):
            raise TypeError(f"expected a geo6d.nn.data.PoseDataset, got {type(dataset).__name__}")
        self.dataset, self.device, self.dtype, self.workers = dataset, torch.device(device), dtype, int(workers)

    def __len__(self) -> int:
        return len(self.dataset)

    def _to(self, b: dict) -> dict:
        """The batch on the device; float32 tensors in the model's dtype (``diameter`` stays float64)."""
        out = {}
        for k, v in b.items():
            if torch.is_tensor(v):
                v = v.to(self.device, self.dtype) if v.dtype == torch.float32 else v.to(self.device)
            out[k] = v
        return out

    def batches(self, index_batches, epoch: int = 0):
        from .data import collate

        self.dataset.set_epoch(epoch)  # before the workers fork / spawn: they carry it
        lists = [[int(i) for i in torch.as_tensor(idx).reshape(-1).tolist()] for idx in index_batches]
        loader = torch.utils.data.DataLoader(self.dataset, batch_sampler=lists, num_workers=self.workers,
                                             collate_fn=collate)
        for b in loader:
            if b is not None:
                yield self._to(b)

    def batch(self, idx) -> dict | None:
        """One batch decoded in this process (None when the reader skips every item)."""
        return next(iter(self.batches([idx], self.dataset.epoch)), None)


def make_source(split, device="cpu", dtype=torch.float32, workers: int = 0):
    """:class:`DatasetSource` for a :class:`~geo6d.nn.data.PoseDataset`, :class:`GridSource` for
    image-grid splits (:class:`geo6d.sim.grid.GridData`), :class:`PointSource` otherwise."""
    from geo6d.sim.grid import GridData

    from .data import PoseDataset

    if isinstance(split, PoseDataset):
        return DatasetSource(split, device, dtype, workers)
    return GridSource(split, device, dtype) if isinstance(split, GridData) else PointSource(split, device, dtype)
