"""The peer link through the world: a two-socket UDP relay between the guardians, so the dry run can
cut it for a span or drop a share of its datagrams.

Guardian N sends its peer datagrams to ``relay_ports[N-1]``. What socket 1 receives (from guardian 1) is
sent on from socket 2 to guardian 2's peer port, and the other way round, so each guardian sees its
peer's datagrams coming from the address it sends to (PONGs go back the same way).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

HOST = "127.0.0.1"


@dataclass
class RelayCounters:
    forwarded: list[int] = field(default_factory=lambda: [0, 0])  # index: from guardian 1, 2
    dropped: list[int] = field(default_factory=lambda: [0, 0])


class _Side(asyncio.DatagramProtocol):
    def __init__(self, relay: PeerRelay, index: int) -> None:
        self.relay = relay
        self.index = index
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.relay.forward(self.index, data)

    def error_received(self, exc: Exception) -> None:  # the other guardian is not up yet: keep going
        pass


class PeerRelay:
    """``await PeerRelay.open(peer_ports, rng)``; ``blocked()`` True cuts the link; ``close()``."""

    def __init__(self, peer_ports: tuple[int, int], rng: np.random.Generator) -> None:
        self.peer_ports = peer_ports
        self.rng = rng
        self.loss_fraction = 0.0
        self.blocked: Callable[[], bool] = lambda: False
        self.counters = RelayCounters()
        self._sides: list[_Side] = []

    @classmethod
    async def open(cls, peer_ports: tuple[int, int], rng: np.random.Generator) -> PeerRelay:
        relay = cls(peer_ports, rng)
        loop = asyncio.get_running_loop()
        try:
            for index in (0, 1):
                _transport, side = await loop.create_datagram_endpoint(
                    lambda i=index: _Side(relay, i), local_addr=(HOST, 0)
                )
                relay._sides.append(side)
        except BaseException:
            relay.close()
            raise
        return relay

    @property
    def relay_ports(self) -> tuple[int, int]:
        """Where guardian 1 and guardian 2 send their peer datagrams."""
        ports = [s.transport.get_extra_info("sockname")[1] for s in self._sides if s.transport is not None]
        return ports[0], ports[1]

    def forward(self, from_index: int, data: bytes) -> None:
        to_index = 1 - from_index
        if self.blocked() or (self.loss_fraction > 0.0 and self.rng.random() < self.loss_fraction):
            self.counters.dropped[from_index] += 1
            return
        transport = self._sides[to_index].transport
        if transport is None or transport.is_closing():
            self.counters.dropped[from_index] += 1
            return
        transport.sendto(data, (HOST, self.peer_ports[to_index]))
        self.counters.forwarded[from_index] += 1

    def close(self) -> None:
        for side in self._sides:
            if side.transport is not None:
                side.transport.close()
        self._sides = []
