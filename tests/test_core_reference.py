import numpy as np
import pytest
from scipy import stats

from geo6d import STRATEGIES, Intrinsics, reference_point
from conftest import DTYPES

# A tiny crop worked by hand: four points, one an outlier in x.
CROP = np.array([[0.0, 0.0, 1.0], [0.2, 0.1, 1.2], [0.4, -0.1, 1.4], [4.0, 0.0, 1.8]])
K = Intrinsics(fx=100.0, fy=200.0, cx=50.0, cy=40.0)
ROI = (40, 20, 80, 60)  # centre (60, 40)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("strategy, expected", [
    ("mean", [4.6 / 4, 0.0, 5.4 / 4]),
    ("median", [0.3, 0.0, 1.3]),
    # trim 0.25 of 4 cuts one point per tail and axis
    ("trimmed_mean", [0.3, 0.0, 1.3]),
    # centre (60, 40) at d0 = 1.35 → x0 = 10·1.35/100, y0 = 0
    ("roi_center_mean_depth", [0.135, 0.0, 1.35]),
    # d0 = nearest depth 1.0 → x0 = 10·1.0/100
    ("roi_center_nearest_depth", [0.1, 0.0, 1.0]),
])
def test_strategies_hand_worked(strategy, expected, dtype):
    t0 = reference_point(CROP.astype(dtype), strategy, roi=ROI, K=K, trim=0.25)
    assert t0.dtype == dtype
    np.testing.assert_allclose(t0, expected, rtol=1e-6, atol=1e-7)


def test_trimmed_mean_matches_scipy():
    rng = np.random.default_rng(3)
    pts = rng.normal([0, 0, 1.0], 0.1, (101, 3))
    pts[:7] += 5.0  # outliers
    for trim in (0.0, 0.1, 0.2):
        np.testing.assert_allclose(
            reference_point(pts, "trimmed_mean", trim=trim), stats.trim_mean(pts, trim, axis=0), rtol=1e-12
        )


def test_mean_float32_accumulates_in_float64():
    rng = np.random.default_rng(1)
    pts = (rng.uniform(-0.05, 0.05, (262_144, 3)) + [0.1, 0.2, 5.0]).astype(np.float32)
    np.testing.assert_allclose(reference_point(pts), pts.astype(np.float64).mean(0), rtol=1e-7)


def test_reference_errors():
    with pytest.raises(ValueError, match="needs roi and K"):
        reference_point(CROP, "roi_center_mean_depth")
    with pytest.raises(ValueError, match="needs K"):
        reference_point(CROP, "roi_center_nearest_depth", roi=ROI)
    with pytest.raises(ValueError, match="'strategy' in"):
        reference_point(CROP, "centroid")
    with pytest.raises(ValueError, match="at least 3 points in 'points', got 2"):
        reference_point(CROP[:2])
    with pytest.raises(ValueError, match="positive depth"):
        reference_point(CROP * [1, 1, -1])
    with pytest.raises(ValueError, match="u1 >= u0"):
        reference_point(CROP, "roi_center_mean_depth", roi=(80, 20, 40, 60), K=K)
    with pytest.raises(ValueError, match=r"'trim' in \[0, 0.5\)"):
        reference_point(CROP, "trimmed_mean", trim=0.5)
    assert len(STRATEGIES) == 5


def test_mean_is_the_documented_block_sum_of_2048_rows():
    """The mean's summation order is part of its definition (docs: blocks of 2048 rows, each summed in
    order in float64, block sums added in order): written out here with the literal 2048, not read
    back from the module, and shown to differ from another block size on the same data."""
    rng = np.random.default_rng(11)
    pts = rng.uniform(-3, 3, (5 * 2048 + 37, 3))
    pts[:, 2] = rng.uniform(0.5, 1.5, len(pts))  # positive depth

    def blockwise(block):
        total = np.zeros(3)
        for lo in range(0, len(pts), block):
            s = np.zeros(3)
            for p in pts[lo:lo + block]:
                s += p
            total += s
        return total / len(pts)

    want = blockwise(2048)
    np.testing.assert_array_equal(reference_point(pts), want)
    assert not np.array_equal(blockwise(2049), want)  # the block size is visible in the bits


@pytest.mark.parametrize("strategy", ["roi_center_mean_depth", "roi_center_nearest_depth"])
def test_roi_center_hand_worked(strategy):
    # the ROI's centre (200, 150) px, off the principal point (320, 240), at fx = 500, fy = 400:
    # x0 = (200 − 320)·d0/500, y0 = (150 − 240)·d0/400, d0 the mean (or nearest) depth
    K = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
    pts = np.array([[0.0, 0.0, 0.8], [0.1, 0.0, 1.0], [0.0, 0.1, 1.2]])
    d0 = 1.0 if strategy == "roi_center_mean_depth" else 0.8
    np.testing.assert_allclose(reference_point(pts, strategy, roi=(100, 50, 300, 250), K=K),
                               [-120 * d0 / 500, -90 * d0 / 400, d0], rtol=1e-15)


def test_one_registry_of_strategies():
    """Issue 21: the strategies are registered once (geo6d.reference.STRATEGY_SPECS); the numpy and
    torch functions cover exactly its per-coordinate entries, and the ROI ones need roi and K in both."""
    from geo6d import reference as ref

    assert STRATEGIES == tuple(ref.STRATEGY_SPECS)
    per_coordinate = {k for k, s in ref.STRATEGY_SPECS.items() if not s.needs_roi}
    assert set(ref._NUMPY) == per_coordinate
    assert {s.depth for s in ref.STRATEGY_SPECS.values() if s.needs_roi} == {"mean", "nearest"}
    with pytest.raises(ValueError, match=r"expected 'strategy' in \("):
        ref.check_strategy("centroid")
    with pytest.raises(ValueError, match=r"expected 'strategy' in \("):
        ref.check_strategy(None)
    torch = pytest.importorskip("torch")
    from geo6d.nn import functional as F

    assert set(F._TORCH) == per_coordinate
    pts = torch.rand(2, 10, 3, dtype=torch.float64) + torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64)
    for name, spec in ref.STRATEGY_SPECS.items():
        if spec.needs_roi:
            with pytest.raises(ValueError, match="roi"):
                F.reference_point(pts, name)
            with pytest.raises(ValueError, match="roi"):
                ref.reference_point(pts[0].numpy(), name)
