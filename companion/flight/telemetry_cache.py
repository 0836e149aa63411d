"""A timestamped latest-value cache: every consumer knows how old each input is.

Pure (no I/O): readers put values with the time they were received on a monotonic clock; consumers ask for
the value and its age. Used for the autopilot's telemetry streams and the links' latest datagrams alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Stamped:
    """A value and the monotonic time (s) it was received."""

    value: Any
    received_s: float


class LatestValues:
    """Latest value per stream name, with receive times and update counts."""

    def __init__(self, clock_s: Callable[[], float]) -> None:
        self._clock_s = clock_s
        self._latest: dict[str, Stamped] = {}
        self._updates: dict[str, int] = {}

    def put(self, name: str, value: Any) -> None:
        self._latest[name] = Stamped(value, self._clock_s())
        self._updates[name] = self._updates.get(name, 0) + 1

    def get(self, name: str) -> Stamped | None:
        return self._latest.get(name)

    def value(self, name: str, default: Any = None) -> Any:
        stamped = self._latest.get(name)
        return default if stamped is None else stamped.value

    def age_s(self, name: str) -> float:
        """Seconds since ``name`` was last received; infinity if never."""
        stamped = self._latest.get(name)
        return math.inf if stamped is None else self._clock_s() - stamped.received_s

    def updates(self, name: str) -> int:
        return self._updates.get(name, 0)

    def names(self) -> list[str]:
        return sorted(self._latest)
