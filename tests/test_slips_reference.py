"""geo6d.reference_point at the edges of its inputs (issue 23): a one-pixel-wide or one-row ROI
(both ends inclusive: u1 = u0 is a box), hand-worked through the pinhole back-projection of its
centre, and the count of bad depths its error names."""
from __future__ import annotations

import numpy as np
import pytest

from geo6d import reference_point

K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
PTS = np.array([[0.01, 0.02, 0.8], [-0.01, 0.0, 0.9], [0.0, -0.02, 1.3]])


@pytest.mark.parametrize("roi", [(100, 50, 100, 80), (100, 50, 140, 50), (100, 50, 100, 50)])
@pytest.mark.parametrize("strategy, d0", [("roi_center_mean_depth", 1.0), ("roi_center_nearest_depth", 0.8)])
def test_a_roi_one_pixel_wide_or_high_is_a_box(roi, strategy, d0):
    # centre ((u0 + u1)/2, (v0 + v1)/2), back-projected at d0 (the mean or the smallest depth)
    uc, vc = 0.5 * (roi[0] + roi[2]), 0.5 * (roi[1] + roi[3])
    want = [(uc - 320.0) * d0 / 500.0, (vc - 240.0) * d0 / 510.0, d0]
    np.testing.assert_allclose(reference_point(PTS, strategy, roi=roi, K=K), want, rtol=1e-14, atol=0)


def test_an_inverted_roi_is_refused():
    for roi in ((100, 50, 99, 80), (100, 50, 140, 49)):
        with pytest.raises(ValueError, match=r"expected 'roi' with u1 >= u0 and v1 >= v0"):
            reference_point(PTS, "roi_center_mean_depth", roi=roi, K=K)


def test_the_error_counts_the_points_at_or_behind_the_camera():
    # depths 0.5 and 0.7 m are fine (below 1 m, so a count of "d <= 1" would differ); 0 and −0.2 are not
    pts = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.7], [0.0, 0.0, -0.2]])
    with pytest.raises(ValueError, match=r"expected positive depth in 'points', got 2 points with d <= 0"):
        reference_point(pts)
