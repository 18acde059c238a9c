"""The paired bootstrap of the study against hand-computed cases."""
from __future__ import annotations

import numpy as np
import pytest

from geo6d.app.stats import paired_bootstrap


def test_seed_only_case_by_hand():
    # per-seed differences 0.1 and 0.3, constant over instances: a replicate's mean is 0.1, 0.2 or 0.3
    # with probabilities 1/4, 1/2, 1/4, so the 2.5 % and 97.5 % quantiles are 0.1 and 0.3
    a = np.array([[0.6] * 5, [0.8] * 5])
    b = np.array([[0.5] * 5, [0.5] * 5])
    d = paired_bootstrap(a, b, n_boot=4000)
    assert d.mean == pytest.approx(0.2)
    assert d.lo == pytest.approx(0.1) and d.hi == pytest.approx(0.3)
    assert d.verdict == "better" and d.n_seeds == 2 and d.n_instances == 5
    assert paired_bootstrap(b, a, n_boot=4000).verdict == "worse"


def test_instance_case_by_hand():
    # one seed, differences (1, 1, 0, 0): a replicate is Binomial(4, 1/2)/4; P(0) = P(1) = 1/16 > 2.5 %,
    # so the 95 % interval is [0, 1] and contains 0: not a resolved difference
    d = paired_bootstrap([[1, 1, 0, 0]], [[0, 0, 0, 0]], n_boot=20000)
    assert d.mean == 0.5 and d.lo == 0.0 and d.hi == 1.0 and d.verdict == "unresolved"
    # at the 80 % level the interval is the 10 % / 90 % quantiles: 0.25 and 0.75 (P(≤0) = 1/16, P(≤0.25) = 5/16)
    d80 = paired_bootstrap([[1, 1, 0, 0]], [[0, 0, 0, 0]], n_boot=20000, level=0.8)
    assert d80.lo == 0.25 and d80.hi == 0.75


def test_one_seed_gives_no_verdict():
    # one seed, every instance better: the instance interval excludes 0, but the seed's luck is unknown
    d = paired_bootstrap([[1] * 50], [[0] * 50], n_boot=2000)
    assert d.lo > 0.99 and d.n_seeds == 1 and d.verdict == "unresolved"
    assert paired_bootstrap([[1] * 50] * 2, [[0] * 50] * 2, n_boot=2000).verdict == "better"


def test_pairing_cancels_what_the_rows_share():
    g = np.random.default_rng(0)
    hard = g.uniform(size=(3, 400)) < 0.5  # instances both rows get right or wrong together
    a, b = hard.copy(), hard.copy()
    a[:, :20] = True
    b[:, :20] = False  # a is better on exactly 20 instances (5 points)
    d = paired_bootstrap(a, b, n_boot=4000)
    assert d.mean == pytest.approx(0.05) and d.verdict == "better" and d.lo > 0.02
    # unpaired, the shared noise would swamp it: shuffling b's instances breaks the pairing
    assert paired_bootstrap(a, b[:, g.permutation(400)], n_boot=4000).hi - paired_bootstrap(a, b, n_boot=4000).hi > 0


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="same shape"):
        paired_bootstrap(np.ones((2, 3)), np.ones((3, 3)))
    with pytest.raises(ValueError, match="'level'"):
        paired_bootstrap([1.0], [0.0], level=1.0)
    with pytest.raises(ValueError, match="finite"):
        paired_bootstrap([[np.nan]], [[0.0]])
    with pytest.raises(ValueError, match="n_boot"):
        paired_bootstrap([1.0], [0.0], n_boot=10)


def test_an_interval_that_touches_zero_is_not_resolved():
    # per-seed differences 0 and 0.2, constant over instances: replicates 0, 0.1, 0.2 with probabilities
    # 1/4, 1/2, 1/4, so the 95 % interval is exactly [0, 0.2]: it does not exclude 0
    a = np.array([[0.5] * 4, [0.7] * 4])
    b = np.array([[0.5] * 4, [0.5] * 4])
    d = paired_bootstrap(a, b, n_boot=4000)
    assert d.lo == 0.0 and d.hi == pytest.approx(0.2) and d.verdict == "unresolved"
    mirrored = paired_bootstrap(b, a, n_boot=4000)
    assert mirrored.hi == 0.0 and mirrored.lo == pytest.approx(-0.2) and mirrored.verdict == "unresolved"


def test_an_interval_across_zero_is_not_resolved_with_enough_seeds():
    # per-seed differences −0.1 and +0.1: the interval [−0.1, +0.1] holds 0 whatever the seed count
    a = np.array([[0.4] * 4, [0.6] * 4])
    b = np.full((2, 4), 0.5)
    d = paired_bootstrap(a, b, n_boot=4000)
    assert d.lo == pytest.approx(-0.1) and d.hi == pytest.approx(0.1)
    assert d.n_seeds == 2 and d.verdict == "unresolved"


@pytest.mark.parametrize("bad, why", [(np.ones((2, 3, 1)), "shape \\(2, 3, 1\\)"), (np.ones((0, 3)), "shape \\(0, 3\\)"),
                                      (np.ones((2, 0)), "shape \\(2, 0\\)")])
def test_arrays_that_are_not_seeds_by_instances_are_refused(bad, why):
    with pytest.raises(ValueError, match=f"expected 'a' as a finite \\(seeds, instances\\) array, got {why}"):
        paired_bootstrap(bad, bad)


def test_the_kept_weights_give_the_intervals_of_fresh_draws():
    # The replicates' weights are kept per (seed, shapes): the intervals must be those of weights drawn
    # afresh (the stream of the docstring: seed counts, then instance counts), whichever cell came first.
    from geo6d.app import stats

    g = np.random.default_rng(3)
    cells = [(g.uniform(size=(3, 57)) < p, g.uniform(size=(3, 57)) < 0.5) for p in (0.4, 0.6)]
    stats._weights.cache_clear()
    kept = [paired_bootstrap(a, b, n_boot=500, seed=7) for a, b in cells]
    assert stats._weights.cache_info().hits == 1  # the second cell reused the first one's draws
    for (a, b), d in zip(cells, kept):
        rng = np.random.default_rng(7)
        ws = rng.multinomial(3, np.full(3, 1 / 3), size=500) / 3
        wi = rng.multinomial(57, np.full(57, 1 / 57), size=500) / 57
        reps = (ws * (wi @ (a.astype(float) - b).T)).sum(1)
        lo, hi = np.quantile(reps, [0.025, 0.975], method="inverted_cdf")
        assert (d.lo, d.hi) == (lo, hi)
    ws, wi = stats._weights(7, 3, 57, 500, True)
    assert not ws.flags.writeable and not wi.flags.writeable  # no caller can change a later interval
    # too large to keep: drawn afresh, the same numbers
    big = stats._WEIGHTS_CACHED_BYTES
    try:
        stats._WEIGHTS_CACHED_BYTES = 0
        assert paired_bootstrap(*cells[0], n_boot=500, seed=7) == kept[0]
    finally:
        stats._WEIGHTS_CACHED_BYTES = big


def test_weight_tables_are_kept_up_to_the_byte_limit_and_no_further():
    from geo6d.app import stats

    a, b = np.eye(3, 57), np.zeros((3, 57))
    size = 500 * (3 + 57) * 8  # both tables' float64 bytes
    big = stats._WEIGHTS_CACHED_BYTES
    try:
        for limit, kept in ((size, True), (size - 1, False)):
            stats._weights.cache_clear()
            stats._WEIGHTS_CACHED_BYTES = limit
            paired_bootstrap(a, b, n_boot=500)
            assert (stats._weights.cache_info().currsize == 1) is kept, limit
    finally:
        stats._WEIGHTS_CACHED_BYTES = big


def test_the_fewest_replicates_allowed():
    d = paired_bootstrap([[1, 0]] * 2, [[0, 0]] * 2, n_boot=100)
    assert d.n_boot == 100 and 0 <= d.lo <= d.mean <= d.hi <= 1
