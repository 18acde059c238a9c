"""Metrics in forked workers (a torch DataLoader's, a raw ``os.fork``) after the parent used them.

GNU OpenMP does not survive ``fork``: numba ends a forked child that starts a
parallel region after its parent did ("Terminating: fork() called from a
process already using GNU OpenMP").  Every parallel kernel goes through
``geo6d._numba.jit_parallel``, whose dispatcher takes the serial twin when
``parallel_allowed()`` is false; the serial twin gives the same bits, so the
workers' values must equal the parent's exactly.
"""
from __future__ import annotations

import os
import pickle
import sys

import numba
import numpy as np
import pytest

import geo6d.metrics as M
from geo6d import _numba

from conftest import random_rotation

pytestmark = [
    pytest.mark.skipif(sys.platform != "linux", reason="fork start method"),
    pytest.mark.skipif(numba.config.DISABLE_JIT, reason="no OpenMP threads without the JIT (and slow)"),
]

#: Model size and batch size: B × m above ModelIndex._SERIAL, so the parent runs the
#: parallel ADD-S kernel (and starts its OpenMP threads) rather than the serial one.
N_MODEL, BATCH, N_ITEMS = 3000, 48, 4


def _model(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(scale=0.05, size=(N_MODEL, 3))


def _poses(seed: int):
    rng = np.random.default_rng(1000 + seed)
    R_gt = np.stack([random_rotation(seed * BATCH + k) for k in range(BATCH)])
    R_est = np.stack([random_rotation(10_000 + seed * BATCH + k) for k in range(BATCH)])
    t_gt = rng.uniform(-0.1, 0.1, (BATCH, 3)) + [0.0, 0.0, 1.0]
    t_est = t_gt + rng.normal(scale=0.01, size=(BATCH, 3))
    return R_est, t_est, R_gt, t_gt


def _metrics(item: int, model_seed: int) -> dict:
    """Every metric with a parallel kernel, for pose batch ``item`` on model ``model_seed``."""
    pts = _model(model_seed)
    R_est, t_est, R_gt, t_gt = _poses(item)
    return {
        "add": M.add(R_est, t_est, R_gt, t_gt, pts),
        "adds": M.adds(R_est, t_est, R_gt, t_gt, pts),
        "adds_pred_to_gt": M.adds(R_est, t_est, R_gt, t_gt, pts, "pred_to_gt"),
        "nearest": M.model_index(pts).nearest(pts[::7] + 0.003)[0],
        "rotation": M.rotation_error_deg(R_est, R_gt),
        "decomposition": np.array(M.add_loss_decomposition(R_est, t_est, R_gt, t_gt, pts)),
        "diameter": M.diameter(pts[:500]),
        "parallel_allowed": _numba.parallel_allowed(),
    }


class _MetricsDataset:
    """A torch-style map dataset whose items are metrics (model 0: index built in the parent;
    model 1: index built inside the worker)."""

    def __init__(self, model_seed: int):
        self.model_seed = model_seed

    def __len__(self) -> int:
        return N_ITEMS

    def __getitem__(self, i: int) -> dict:
        return _metrics(i, self.model_seed)


def _assert_same(got: dict, want: dict) -> None:
    for key, value in want.items():
        if key != "parallel_allowed":
            np.testing.assert_array_equal(np.asarray(got[key]), np.asarray(value), err_msg=key)


@pytest.fixture(scope="module")
def parent_values():
    # Both models' metrics in the parent: its numba threading layer (OpenMP) is now running.
    values = {(i, s): _metrics(i, s) for s in (0, 1) for i in range(N_ITEMS)}
    assert all(v["parallel_allowed"] for v in values.values())
    M._index._INDEX_CACHE.pop(next(reversed(M._index._INDEX_CACHE)))  # model 1: rebuilt in the child
    return values


@pytest.mark.parametrize("model_seed", [0, 1])
def test_metrics_in_forked_dataloader_workers_equal_the_parents(parent_values, model_seed):
    torch = pytest.importorskip("torch")
    loader = torch.utils.data.DataLoader(
        _MetricsDataset(model_seed), batch_size=None, num_workers=2,
        multiprocessing_context="fork", timeout=300,
    )
    items = list(loader)
    assert len(items) == N_ITEMS
    for i, got in enumerate(items):
        assert got["parallel_allowed"] is False  # the workers really are forked children
        _assert_same({k: np.asarray(v) for k, v in got.items()}, parent_values[(i, model_seed)])


def test_metrics_in_a_raw_forked_child_equal_the_parents(parent_values):
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: compute, send, leave without running the parent's atexit/pytest code
        code = 1
        try:
            os.close(read)
            payload = pickle.dumps([_metrics(i, s) for s in (0, 1) for i in range(N_ITEMS)])
            with os.fdopen(write, "wb") as f:
                f.write(payload)
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as f:
        payload = f.read()
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, (
        f"expected the forked child to exit with 0, got wait status {status} "
        f"(signal {os.WTERMSIG(status) if os.WIFSIGNALED(status) else None})")
    got = pickle.loads(payload)
    want = [parent_values[(i, s)] for s in (0, 1) for i in range(N_ITEMS)]
    for g, w in zip(got, want):
        assert g["parallel_allowed"] is False
        _assert_same(g, w)
