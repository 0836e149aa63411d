"""Time alignment of the two guardians' range samples with their positions (pure, no I/O).

The estimator's observation (paper eq. for varpi) combines both guardians' positions and both ranges as if
they were taken at one instant. In flight they are not: each range has its own measurement time, our
position comes from telemetry at ~30 Hz, and the peer's range and position arrive over the link tens of
milliseconds later. At orbit speeds of a few m/s that mismatch is decimetres, against a range noise of
centimetres. So:

- each own range is stored with our position extrapolated (by our velocity) to that range's measurement
  time (:meth:`OwnRangeHistory.add`);
- the peer sends its position at its range's measurement time (:func:`position_at`, on the sender side);
- a peer range is paired with the own sample measured nearest to it (:meth:`OwnRangeHistory.nearest`),
  on the local clock (the peer's time converted with the estimated clock offset).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

MAX_EXTRAPOLATION_S = 0.2  # never extrapolate a position further than this (stale telemetry stays stale)


def position_at(
    position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, position_time_s: float, wanted_time_s: float
) -> np.ndarray:
    """Position extrapolated at constant velocity from ``position_time_s`` to ``wanted_time_s`` (clamped)."""
    lead_s = min(max(float(wanted_time_s - position_time_s), -MAX_EXTRAPOLATION_S), MAX_EXTRAPOLATION_S)
    return position_ned_m + lead_s * velocity_ned_m_s


@dataclass(frozen=True)
class RangeSample:
    measured_time_s: float  # local wall clock
    range_m: float
    position_ned_m: np.ndarray  # where we were at measured_time_s, mission frame


class OwnRangeHistory:
    """The last few own range samples, each with our position at its measurement time."""

    def __init__(self, length: int = 16) -> None:
        self._samples: deque[RangeSample] = deque(maxlen=length)

    def add(self, sample: RangeSample) -> None:
        self._samples.append(sample)

    def latest(self) -> RangeSample | None:
        return self._samples[-1] if self._samples else None

    def nearest(self, time_s: float, max_skew_s: float) -> RangeSample | None:
        """The sample measured nearest ``time_s`` (the first of equals), if within ``max_skew_s`` of it."""
        samples = iter(self._samples)
        best = next(samples, None)
        if best is None:
            return None
        best_gap = abs(best.measured_time_s - time_s)
        for sample in samples:  # min(key=...) without a call per sample
            gap = abs(sample.measured_time_s - time_s)
            if gap < best_gap:
                best, best_gap = sample, gap
        return best if best_gap <= max_skew_s else None


@dataclass(frozen=True)
class RangePair:
    """What one tick hands the estimator from the two guardians' ranges."""

    own: RangeSample | None  # our range this tick (None: ours dropped out or failed its check)
    use_peer: bool  # the peer's range goes in too
    skew_s: float  # own minus peer measurement time when paired (NaN otherwise)


def pair_ranges(
    history: OwnRangeHistory, own_valid: bool, peer_time_s: float | None, now_s: float, max_skew_s: float
) -> RangePair:
    """Pair the peer's range (measured at ``peer_time_s`` on the local clock; None: no valid fresh one)
    with our own range measured nearest to it, within ``max_skew_s``.

    Without a valid own range this tick the peer's goes in alone when it was measured within
    ``max_skew_s`` of now: the estimator still hears Target 2 (it predicts on one range, and the take-down
    holds its r3 countdown only on a tick with no return at all; a dropout of ours flew the radius out to
    r2 for a tick, 2 % of ticks in the dry run). An older peer range is unused.
    """
    if not own_valid:
        fresh = peer_time_s is not None and abs(now_s - peer_time_s) <= max_skew_s
        return RangePair(None, fresh, math.nan)
    latest = history.latest()
    if peer_time_s is None:
        return RangePair(latest, False, math.nan)
    paired = history.nearest(peer_time_s, max_skew_s)
    if paired is None:
        return RangePair(latest, False, math.nan)
    return RangePair(paired, True, paired.measured_time_s - peer_time_s)
