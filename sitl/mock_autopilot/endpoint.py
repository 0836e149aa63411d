"""The vehicle's MAVLink link: one asyncio UDP socket, MAVLink 2 framing, link faults, tlog recording.

Addressing as PX4 SITL's offboard-API link (``mavlink start -u 14580+i -o 14540+i``): the vehicle binds
127.0.0.1:14580+i and sends to 127.0.0.1:14540+i, where the client listens (``udpin://0.0.0.0:14540+i``).
The client answers from that socket, so its replies arrive on the vehicle's bound port. With
``remote=None`` the endpoint instead answers whoever spoke last (as PX4 does for a udpout client).
Only loopback peers are allowed: nothing is ever sent outside 127.0.0.0/8.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import random
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from sitl.mock_autopilot.faults import Faults
from sitl.mock_autopilot.mavlink import mavlink2 as m
from sitl.mock_autopilot.tlog import TlogWriter

LOG = logging.getLogger("sitl.mock_autopilot")


def require_loopback(host: str, what: str) -> str:
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"{what}: {host!r} is not an IP address") from None
    if not address.is_loopback:
        raise ValueError(f"{what}: {host!r} is not a loopback address (the mock only talks on 127.0.0.0/8)")
    return host


@dataclass
class LinkStats:
    """Counters of the link, by direction and reason."""

    sent: Counter = field(default_factory=Counter)  # message id -> count put on the wire
    received: Counter = field(default_factory=Counter)  # message id -> count accepted
    dropped_out: int = 0
    dropped_in: int = 0
    blackout_out: int = 0
    blackout_in: int = 0
    bad_packets: int = 0
    first_sent_s: dict[int, float] = field(default_factory=dict)
    last_sent_s: dict[int, float] = field(default_factory=dict)


class MavlinkEndpoint(asyncio.DatagramProtocol):
    """UDP socket + MAVLink 2 parser/packer for one vehicle (system id ``system_id``, component 1)."""

    def __init__(
        self,
        system_id: int,
        on_message: Callable[[m.MAVLink_message, tuple[str, int]], None],
        faults: Callable[[], Faults],
        now_s: Callable[[], float],
        remote: tuple[str, int] | None,
        tlog: TlogWriter | None = None,
        seed: int = 0,
    ) -> None:
        self.system_id = system_id
        self.mav = m.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self.mav.robust_parsing = True
        self._parser = m.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self._parser.robust_parsing = True
        self._on_message = on_message
        self._faults = faults
        self._now_s = now_s
        self.remote = None if remote is None else (require_loopback(remote[0], "remote host"), int(remote[1]))
        self._follow_sender = remote is None
        self.tlog = tlog
        self.stats = LinkStats()
        self.silent = False
        self._rng = random.Random(seed)
        self._transport: asyncio.DatagramTransport | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self, bind_host: str, bind_port: int) -> tuple[str, int]:
        require_loopback(bind_host, "bind host")
        self._loop = asyncio.get_running_loop()
        transport, _ = await self._loop.create_datagram_endpoint(
            lambda: self, local_addr=(bind_host, bind_port)
        )
        self._transport = transport
        return self.local_address

    @property
    def local_address(self) -> tuple[str, int]:
        assert self._transport is not None, "endpoint not open"
        return self._transport.get_extra_info("sockname")[:2]

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    # ----- out ------------------------------------------------------------------------------------
    def send(self, message: m.MAVLink_message) -> None:
        """Pack and send ``message`` to the client, through the outbound faults."""
        if self._transport is None or self.remote is None or self.silent:
            return
        packet = message.pack(self.mav)
        now = self._now_s()
        faults = self._faults()
        if faults.in_blackout(now):
            self.stats.blackout_out += 1
            return
        if faults.drops(faults.drop_out_fraction, self._rng):
            self.stats.dropped_out += 1
            return
        message_id = message.get_msgId()
        self.stats.sent[message_id] += 1
        self.stats.first_sent_s.setdefault(message_id, now)
        self.stats.last_sent_s[message_id] = now
        delay = faults.delay_s(self._rng)
        if delay > 0.0 and self._loop is not None:
            self._loop.call_later(delay, self._put_on_wire, packet, self.remote)
        else:
            self._put_on_wire(packet, self.remote)

    def _put_on_wire(self, packet: bytes, remote: tuple[str, int]) -> None:
        if self._transport is None:
            return
        if self.tlog is not None:
            self.tlog.record(packet)
        self._transport.sendto(packet, remote)

    # ----- in -------------------------------------------------------------------------------------
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.silent:
            return
        faults = self._faults()
        if faults.in_blackout(self._now_s()):
            self.stats.blackout_in += 1
            return
        if faults.drops(faults.drop_in_fraction, self._rng):
            self.stats.dropped_in += 1
            return
        delay = faults.delay_s(self._rng)
        if delay > 0.0 and self._loop is not None:
            self._loop.call_later(delay, self._deliver, data, addr)
        else:
            self._deliver(data, addr)

    def _deliver(self, data: bytes, addr: tuple[str, int]) -> None:
        if self._transport is None:
            return
        self._reset_parser()  # UDP: a packet never spans datagrams, so a leftover partial frame is junk
        try:
            messages = self._parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.stats.bad_packets += 1
            return
        for message in messages:
            if message.get_type() == "BAD_DATA":
                self.stats.bad_packets += 1
                continue
            if self.tlog is not None:
                self.tlog.record(message.get_msgbuf())
            if self._follow_sender and addr[0].startswith("127."):
                self.remote = addr
            self.stats.received[message.get_msgId()] += 1
            try:
                self._on_message(message, addr)
            except Exception:  # a message the vehicle cannot digest is counted, never fatal
                self.stats.bad_packets += 1
                LOG.exception("sys %d: error handling %s", self.system_id, message.get_type())

    def _reset_parser(self) -> None:
        parser = self._parser
        if len(parser.buf) - parser.buf_index > 0:
            self.stats.bad_packets += 1
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = m.HEADER_LEN_V1 + 2
        parser.have_prefix_error = False

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable: client not up yet
        LOG.debug("sys %d: socket error %s", self.system_id, exc)
