"""The world's feeds to the services: one range sensor per guardian (sender 100 + N, RANGE datagrams to
its range port) and the Target-1 broadcast (sender 200, TARGET1 to both Target-1 ports).

Payload builders are pure; ``FeedSocket`` signs and sends them on one non-blocking UDP socket, with an
optional injected loss fraction (counted). Ranges are computed by the caller from the vehicles' true
positions in the mission frame and Target 2's true position; noise, dropouts and outliers come from
``sitl.world.model.measure_ranges`` with the mission's sensor section.
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass, field

import numpy as np

from companion.links.codec import Range, Target1
from companion.links.endpoint import Signer
from companion.links.keys import LinkKeys
from companion.mission import SensorSection
from sitl.world.model import measure_ranges

RANGE_SENDER_BASE = 100
TARGET1_SENDER = 200
TARGET1_RATE_HZ = 20.0
RANGE_QUALITY = 90


def range_sender_id(drone: int) -> int:
    return RANGE_SENDER_BASE + drone


def range_payloads(
    sensor: SensorSection,
    guardians_ned_m: np.ndarray,
    target2_ned_m: np.ndarray,
    returns: bool,
    measured_time_s: float,
    rng: np.random.Generator,
) -> list[Range]:
    """One RANGE per guardian (index 0 = guardian 1); ``returns`` False: no return (Target 2 fell)."""
    guardians = np.asarray(guardians_ned_m, dtype=float)[None, :, :]
    ranges, valid = measure_ranges(sensor, guardians, np.asarray(target2_ned_m)[None, :], rng)
    out = []
    for i in range(ranges.shape[1]):
        ok = bool(valid[0, i]) and returns
        out.append(
            Range(
                range_m=float(ranges[0, i]) if ok else math.nan,
                measured_time_s=measured_time_s,
                valid=ok,
                quality=RANGE_QUALITY if ok else 0,
            )
        )
    return out


def target1_payload(position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, fix_time_s: float) -> Target1:
    return Target1(
        position_ned_m=tuple(float(x) for x in position_ned_m),
        velocity_ned_m_s=tuple(float(x) for x in velocity_ned_m_s),
        fix_time_s=fix_time_s,
    )


@dataclass
class FeedCounters:
    sent: int = 0
    dropped: int = 0  # by injected loss or a silenced sensor
    errors: int = 0


@dataclass
class FeedSocket:
    """Signs payloads as ``sender_id`` and sends them to ``destinations`` on 127.0.0.1."""

    sender_id: int
    keys: LinkKeys
    destinations: list[tuple[str, int]]
    rng: np.random.Generator
    loss_fraction: float = 0.0
    counters: FeedCounters = field(default_factory=FeedCounters)

    def __post_init__(self) -> None:
        self.signer = Signer(self.sender_id, self.keys)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(("127.0.0.1", 0))

    def send(self, payload: Range | Target1, silenced: bool = False) -> int:
        """Send to every destination (each copy may be lost); returns how many left."""
        if silenced:
            self.counters.dropped += len(self.destinations)
            return 0
        sent = 0
        for destination in self.destinations:
            if self.loss_fraction > 0.0 and self.rng.random() < self.loss_fraction:
                self.counters.dropped += 1
                continue
            try:
                self.sock.sendto(self.signer.sign(payload), destination)
            except OSError:  # e.g. ICMP port unreachable from a previous send: the service is not up
                self.counters.errors += 1
                continue
            sent += 1
        self.counters.sent += sent
        return sent

    def close(self) -> None:
        self.sock.close()
