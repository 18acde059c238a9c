"""Paired comparisons of two ablation rows over seeds and test instances (numpy only).

Two rows trained with the same seeds and evaluated on the same test instances
give per-instance correctness ``a[s, i]``, ``b[s, i]`` (seed s, instance i).
Their difference in accuracy is ``Δ = mean_s mean_i (a − b)``.  Its
uncertainty has two sources: the training seed and the finite test set.
:func:`paired_bootstrap` resamples both, *paired*: each replicate draws
seeds with replacement and instances with replacement, the same draws for both
rows (so what the rows share cancels), and returns the percentile interval of
the replicates.  A difference is called real only when its interval excludes 0
(:attr:`PairedDifference.verdict`).
"""
from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["PairedDifference", "paired_bootstrap", "MIN_SEEDS"]

#: Seeds a verdict needs: with one, the interval holds the test set's sampling only, and a
#: training seed's luck would read as an effect.
MIN_SEEDS = 2


@dataclass(frozen=True)
class PairedDifference:
    """``mean`` = Δ (fraction; ×100 for points), ``lo``/``hi`` its percentile interval at ``level``."""

    mean: float
    lo: float
    hi: float
    level: float
    n_seeds: int
    n_instances: int
    n_boot: int

    @property
    def verdict(self) -> str:
        """``"better"`` (interval above 0), ``"worse"`` (below 0) or ``"unresolved"`` (contains 0,
        or fewer than :data:`MIN_SEEDS` seeds)."""
        if self.n_seeds < MIN_SEEDS:
            return "unresolved"
        if self.lo > 0:
            return "better"
        if self.hi < 0:
            return "worse"
        return "unresolved"

    def to_dict(self) -> dict:
        return {**asdict(self), "verdict": self.verdict}


def _matrix(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]  # one accuracy per seed
    if a.ndim != 2 or a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"expected '{name}' as a finite (seeds, instances) array, got shape {np.shape(x)}")
    return a


def paired_bootstrap(a, b, *, level: float = 0.95, n_boot: int = 10000, seed: int = 0,
                     resample_instances: bool = True) -> PairedDifference:
    """Paired bootstrap interval of ``mean(a) − mean(b)`` over seeds and test instances.

    Parameters
    ----------
    a, b : (n_seeds, n_instances) arrays (e.g. 0/1 correctness) of the same seeds and
        test instances, or (n_seeds,) per-seed accuracies (then only seeds are resampled)
    level : coverage of the percentile interval, in (0, 1)
    n_boot : bootstrap replicates
    seed : the resampling seed (the interval is deterministic in it)
    resample_instances : also resample the test instances (the test set is a sample too)

    Returns
    -------
    PairedDifference
    """
    A, B = _matrix(a, "a"), _matrix(b, "b")
    if A.shape != B.shape:
        raise ValueError(f"expected 'a' and 'b' of the same shape (paired), got {A.shape} and {B.shape}")
    if not 0 < float(level) < 1:
        raise ValueError(f"expected 'level' in (0, 1), got {level}")
    if int(n_boot) < 100:
        raise ValueError(f"expected 'n_boot' ≥ 100, got {n_boot}")
    n_boot = int(n_boot)
    d = A - B
    S, N = d.shape
    resample = bool(resample_instances) and N > 1
    draw = _weights if n_boot * (S + N) * 8 <= _WEIGHTS_CACHED_BYTES else _weights.__wrapped__
    ws, wi = draw(int(seed), S, N, n_boot, resample)
    if resample:
        per_seed = wi @ d.T  # (n_boot, S): each seed's mean difference on the drawn instances
    else:
        per_seed = np.broadcast_to(d.mean(1), (n_boot, S))
    reps = (ws * per_seed).sum(1)
    alpha = (1.0 - float(level)) / 2
    lo, hi = np.quantile(reps, [alpha, 1.0 - alpha], method="inverted_cdf")
    return PairedDifference(float(d.mean()), float(lo), float(hi), float(level), S, N, n_boot)


#: Largest weight table (bytes) that :func:`_weights` keeps.
_WEIGHTS_CACHED_BYTES = 64 << 20


@functools.lru_cache(maxsize=8)
def _weights(seed: int, S: int, N: int, n_boot: int, resample: bool):
    """The replicates' seed weights (n_boot, S) and instance weights (n_boot, N) or None: multinomial
    counts (sampling with replacement without materialising the indices), drawn from ``seed`` alone.
    They depend on the shapes, not on the data, so every cell of a table of one split shape shares
    them: kept (read-only, a few tables) because drawing them is nearly all of an interval's cost
    (0.2 s for 10,000 replicates of 400 instances); the same numbers as drawing them again."""
    rng = np.random.default_rng(seed)
    ws = rng.multinomial(S, np.full(S, 1.0 / S), size=n_boot) / S
    wi = rng.multinomial(N, np.full(N, 1.0 / N), size=n_boot) / N if resample else None
    for w in (ws, wi):
        if w is not None:
            w.setflags(write=False)
    return ws, wi
