"""The vehicle clock: seconds since start, running ``speed`` times faster than the monotonic clock."""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class SimClock:
    """``now_s()`` = speed x (monotonic seconds since creation)."""

    speed: float = 1.0
    _t0: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        if not (self.speed > 0.0 and self.speed <= 1000.0):
            raise ValueError(f"speed: {self.speed!r} is not in (0, 1000]")

    def now_s(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    def to_real_s(self, sim_duration_s: float) -> float:
        return sim_duration_s / self.speed

    def monotonic_at(self, sim_time_s: float) -> float:
        return self._t0 + sim_time_s / self.speed


@dataclass
class ManualClock:
    """A clock that only moves when told to (``MockFleet(..., manual=True)`` and ``fleet.step``)."""

    time_s: float = 0.0
    speed: float = 1.0

    def now_s(self) -> float:
        return self.time_s

    def advance(self, dt_s: float) -> None:
        if not dt_s >= 0.0:
            raise ValueError(f"dt_s: {dt_s!r} must be >= 0")
        self.time_s += dt_s

    def to_real_s(self, sim_duration_s: float) -> float:
        return 0.0
