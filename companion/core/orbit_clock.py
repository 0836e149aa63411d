"""The step counter k (the orbit phase) both guardians share, derived from a time they agree on (pure).

k = floor((wall_time_s - epoch_s) * rate_hz), with ``epoch_s`` a whole second of the wall clock (Unix time)
fixed when the guardian enters TAKEOFF: ``floor(wall_time_s)``. The wall clocks of the two guardians are
assumed synchronised (NTP/GPS), as the links already require for their timestamp window.

Agreement: every PEER_STATE carries the sender's k (``orbit_step``), computed at the moment it is signed,
and the header timestamp (the sender's wall clock at that moment). So the receiver recovers the sender's
epoch exactly: ``floor(timestamp_s - orbit_step / rate_hz)`` lies in ``[epoch, epoch + 1/rate + delay)``
and floors to the epoch while one step plus the signing delay is under a second (rate_hz >= 2). The two
guardians enter TAKEOFF within about one link period; if they fall on different sides of a whole second
their epochs differ by one, and each adopts the *earlier* of its own and its peer's epoch, so they agree
within one link period and before either flies the orbit (PROTECT needs both at take-off altitude).
A new sortie (``reset``) forgets the epoch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class SharedStepClock:
    rate_hz: float
    epoch_s: int | None = None

    def fix(self, wall_time_s: float) -> None:
        """Fix the epoch at the current whole second unless one is known already."""
        if self.epoch_s is None:
            self.epoch_s = math.floor(wall_time_s)

    def observe_peer(self, peer_timestamp_s: float, peer_step: int) -> None:
        """A PEER_STATE from a guardian that has fixed its epoch: adopt its epoch if it is earlier."""
        if not (math.isfinite(peer_timestamp_s) and peer_step >= 0):
            return
        peer_epoch_s = math.floor(peer_timestamp_s - peer_step / self.rate_hz)
        if self.epoch_s is None or peer_epoch_s < self.epoch_s:
            self.epoch_s = peer_epoch_s

    def step(self, wall_time_s: float) -> int:
        """k at ``wall_time_s``; 0 before an epoch is fixed (nothing flies the orbit then)."""
        if self.epoch_s is None:
            return 0
        return max(0, math.floor((wall_time_s - self.epoch_s) * self.rate_hz))

    def reset(self) -> None:
        self.epoch_s = None
