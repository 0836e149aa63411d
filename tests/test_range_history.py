"""Range samples paired by measurement time, each with the position it was measured from."""

from __future__ import annotations

import numpy as np

from companion.range_history import MAX_EXTRAPOLATION_S, OwnRangeHistory, RangeSample, position_at


def test_position_is_extrapolated_at_constant_velocity() -> None:
    p = position_at(np.array([1.0, 2.0, -10.0]), np.array([2.0, 0.0, -1.0]), 100.0, 100.05)
    assert np.allclose(p, [1.1, 2.0, -10.05])


def test_extrapolation_is_clamped() -> None:
    p = position_at(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.0, 10.0)
    assert np.allclose(p, [MAX_EXTRAPOLATION_S, 0.0, 0.0])


def test_nearest_sample_within_the_skew_bound() -> None:
    history = OwnRangeHistory(length=4)
    for i in range(6):  # 20 Hz; the two oldest fall out
        history.add(RangeSample(10.0 + 0.05 * i, 5.0 + i, np.full(3, float(i))))
    assert history.latest().range_m == 10.0
    assert history.nearest(10.16, max_skew_s=0.02).range_m == 8.0
    assert history.nearest(10.02, max_skew_s=0.02) is None  # that sample fell out of the history
    assert history.nearest(11.0, max_skew_s=0.25) is None
    assert OwnRangeHistory().nearest(0.0, 1.0) is None
