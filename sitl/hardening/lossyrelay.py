"""A UDP relay that loses a fraction of the datagrams each way (seeded), between a ground station and one
service's ground port: the "20 % loss on the link" of the ground-link tests and benchmark."""

from __future__ import annotations

import asyncio
import random

Address = tuple[str, int]


class LossyRelay(asyncio.DatagramProtocol):
    """Forwards what the drone sends to the last ground address heard, and anything else to the drone,
    dropping each datagram with probability ``loss``."""

    def __init__(self, drone: Address, loss: float, rng: random.Random) -> None:
        self.drone, self.loss, self.rng = drone, loss, rng
        self.ground: Address | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.dropped = self.passed = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Address) -> None:
        assert self.transport is not None
        if addr != self.drone:
            self.ground = addr
        if self.rng.random() < self.loss:
            self.dropped += 1
            return
        self.passed += 1
        target = self.drone if addr != self.drone else self.ground
        if target is not None:
            self.transport.sendto(data, target)


async def open_lossy_relay(
    drone: Address, loss: float, rng: random.Random
) -> tuple[asyncio.DatagramTransport, LossyRelay, Address]:
    """A relay on 127.0.0.1 (a free port) in front of ``drone``: (transport, relay, its address)."""
    loop = asyncio.get_running_loop()
    transport, relay = await loop.create_datagram_endpoint(
        lambda: LossyRelay(drone, loss, rng), local_addr=("127.0.0.1", 0)
    )
    host, port = transport.get_extra_info("sockname")[:2]
    return transport, relay, (host, port)
