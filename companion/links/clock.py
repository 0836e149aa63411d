"""The peer's clock offset from PING/PONG exchanges (NTP-style, minimum round-trip filter).

For one exchange: we send at t1 (our clock), the peer receives at t2 and answers at t3 (its clock), we
receive at t4 (our clock). Then (RFC 5905 §8)::

    offset = ((t2 - t1) + (t3 - t4)) / 2      # peer clock minus our clock
    delay  = (t4 - t1) - (t3 - t2)            # round trip spent on the wire

The offset's error is at most delay / 2 (all of the round trip in one direction). Queueing only adds
delay, so among recent samples the one with the smallest delay is the most trustworthy; that is the one
used.

What is trusted (issue 17): anyone on the path can hold PONGs back, and a PONG delayed by d moves the
offset by up to d / 2 while staying inside the datagram age window. So a sample whose round trip exceeds
``max_round_trip_s`` (0.2 s) is refused, and so is one whose offset is beyond the clocks' documented sync
tolerance ``SYNC_TOLERANCE_S`` (0.5 s, the validator's ``max_future_s``: docs/range-feed.md asks for
synchronised clocks, and a peer further off has its datagrams refused anyway). The offset is *usable*, for
pairing ranges and for correcting the peer's times to our clock, only while its uncertainty is at most
``max_uncertainty_s`` (0.05 s); ``peer_to_local_checked`` returns None otherwise (and before the first
sample), and the consumer does without.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class OffsetSample:
    offset_s: float
    delay_s: float
    measured_at_s: float  # our clock (t4)


MAX_ROUND_TRIP_S = 0.2  # a PING/PONG round trip longer than this is not a clock sample
SYNC_TOLERANCE_S = 0.5  # the clocks agree within this (docs/range-feed.md; ValidatorConfig.max_future_s)
MAX_UNCERTAINTY_S = 0.05  # the offset pairs ranges and corrects times only while known this well


class ClockOffsetEstimator:
    def __init__(
        self,
        window: int = 16,
        max_sample_age_s: float = 60.0,
        *,
        max_round_trip_s: float = MAX_ROUND_TRIP_S,
        max_offset_s: float = SYNC_TOLERANCE_S,
        max_uncertainty_s: float = MAX_UNCERTAINTY_S,
    ) -> None:
        self._samples: deque[OffsetSample] = deque(maxlen=window)
        self.max_sample_age_s = max_sample_age_s
        self.max_round_trip_s = max_round_trip_s
        self.max_offset_s = max_offset_s
        self.max_uncertainty_s = max_uncertainty_s
        self.refused_round_trip = 0  # samples refused: round trip above max_round_trip_s
        self.refused_offset = 0  # samples refused: |offset| above max_offset_s
        self._added = 0  # samples added so far (the samples change only when it does)
        self._best_key: tuple[int, float | None, float] | None = None  # what _best was chosen for
        self._best: OffsetSample | None = None

    def add(self, t1_s: float, t2_s: float, t3_s: float, t4_s: float) -> OffsetSample | None:
        """Add one exchange; returns the sample, or None if it is refused: times inconsistent (negative
        delay), round trip above ``max_round_trip_s``, or offset beyond ``max_offset_s`` (counted)."""
        delay_s = (t4_s - t1_s) - (t3_s - t2_s)
        offset_s = ((t2_s - t1_s) + (t3_s - t4_s)) / 2.0
        if not (math.isfinite(delay_s) and math.isfinite(offset_s)) or delay_s < 0.0:
            return None
        if delay_s > self.max_round_trip_s:
            self.refused_round_trip += 1
            return None
        if abs(offset_s) > self.max_offset_s:
            self.refused_offset += 1
            return None
        sample = OffsetSample(offset_s, delay_s, t4_s)
        self._samples.append(sample)
        self._added += 1
        return sample

    def best(self, now_s: float | None = None) -> OffsetSample | None:
        """The minimum-delay sample among the recent ones (younger than ``max_sample_age_s`` if ``now_s``;
        the first of equals). Kept for the same samples and ``now_s``: a tick asks twice."""
        key = (self._added, now_s, self.max_sample_age_s)
        if key == self._best_key:
            return self._best
        best: OffsetSample | None = None
        for s in self._samples:
            if (now_s is None or now_s - s.measured_at_s <= self.max_sample_age_s) and (
                best is None or s.delay_s < best.delay_s
            ):
                best = s
        self._best_key, self._best = key, best
        return best

    def offset_s(self, now_s: float | None = None) -> float | None:
        """Peer clock minus our clock, or None before the first exchange."""
        best = self.best(now_s)
        return None if best is None else best.offset_s

    def uncertainty_s(self, now_s: float | None = None) -> float:
        """Bound on the offset's error (half the chosen round trip); inf before the first exchange."""
        best = self.best(now_s)
        return math.inf if best is None else best.delay_s / 2.0

    def usable(self, now_s: float | None = None) -> bool:
        """The offset is known to within ``max_uncertainty_s``."""
        return self.uncertainty_s(now_s) <= self.max_uncertainty_s

    def peer_to_local_checked(self, peer_time_s: float, now_s: float | None = None) -> float | None:
        """A time stamped by the peer, on our clock; None unless the offset is ``usable``."""
        best = self.best(now_s)
        if best is None or best.delay_s / 2.0 > self.max_uncertainty_s:
            return None
        return peer_time_s - best.offset_s

    def peer_to_local_s(self, peer_time_s: float, now_s: float | None = None) -> float:
        """A time stamped by the peer, on our clock (unchanged while no offset is known)."""
        offset = self.offset_s(now_s)
        return peer_time_s if offset is None else peer_time_s - offset


@dataclass(frozen=True)
class RangePair:
    """Our range and the peer's, with the peer's measurement time moved onto our clock."""

    own_range_m: float
    peer_range_m: float
    own_time_s: float  # our wall clock
    peer_time_s: float  # the peer's measurement time on our wall clock
    skew_s: float  # own_time_s - peer_time_s: how far apart the two measurements were taken
    uncertainty_s: float  # bound on the error of peer_time_s (inf while no offset is known)


def pair_ranges(
    own_range_m: float,
    own_time_s: float,
    peer_range_m: float,
    peer_time_on_peer_clock_s: float,
    offset: ClockOffsetEstimator,
    now_s: float | None = None,
) -> RangePair:
    """Pair the two guardians' ranges to Target 2 for one estimation step."""
    peer_time_s = offset.peer_to_local_s(peer_time_on_peer_clock_s, now_s)
    return RangePair(
        own_range_m=own_range_m,
        peer_range_m=peer_range_m,
        own_time_s=own_time_s,
        peer_time_s=peer_time_s,
        skew_s=own_time_s - peer_time_s,
        uncertainty_s=offset.uncertainty_s(now_s),
    )
