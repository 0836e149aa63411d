"""Range samples paired by measurement time, each with the position it was measured from."""

from __future__ import annotations

import numpy as np

from companion.flight.range_history import (
    MAX_EXTRAPOLATION_S,
    OwnRangeHistory,
    RangeSample,
    pair_ranges,
    position_at,
)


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


def _history() -> OwnRangeHistory:
    history = OwnRangeHistory()
    for i in range(5):  # 20 Hz from t = 10.0 to 10.2
        history.add(RangeSample(10.0 + 0.05 * i, 5.0 + i, np.full(3, float(i))))
    return history


def test_a_peer_range_is_paired_with_the_own_range_measured_nearest_to_it() -> None:
    pair = pair_ranges(_history(), True, 10.06, now_s=10.21, max_skew_s=0.25)
    assert pair.use_peer and pair.own.range_m == 6.0 and np.isclose(pair.skew_s, -0.01)
    alone = pair_ranges(_history(), True, None, now_s=10.21, max_skew_s=0.25)  # no peer range: ours alone
    assert not alone.use_peer and alone.own.range_m == 9.0 and np.isnan(alone.skew_s)
    unpaired = pair_ranges(_history(), True, 9.0, now_s=10.21, max_skew_s=0.25)  # too old to pair
    assert not unpaired.use_peer and unpaired.own.range_m == 9.0


def test_without_an_own_range_a_recent_peer_range_goes_in_alone() -> None:
    # our return dropped out this tick: the core still hears Target 2 through the peer's range
    pair = pair_ranges(_history(), False, 10.18, now_s=10.21, max_skew_s=0.25)
    assert pair.own is None and pair.use_peer
    stale = pair_ranges(_history(), False, 9.9, now_s=10.21, max_skew_s=0.25)  # older than a pair may be
    assert stale.own is None and not stale.use_peer
    none = pair_ranges(_history(), False, None, now_s=10.21, max_skew_s=0.25)
    assert none.own is None and not none.use_peer


def test_nearest_takes_the_first_of_equally_near_samples() -> None:
    history = OwnRangeHistory()
    for i, t in enumerate((10.0, 10.25, 10.5, 10.25)):  # exact in binary: the ties are exact
        history.add(RangeSample(t, float(i), np.zeros(3)))
    assert history.nearest(10.375, max_skew_s=0.2).range_m == 1.0  # 10.25 and 10.5 tie: the first
    assert history.nearest(10.25, max_skew_s=0.0).range_m == 1.0
    assert history.nearest(9.0, max_skew_s=0.5) is None
