"""asyncio UDP endpoints for the links: receive + validate + keep the latest value per kind, and send.

An endpoint answers PINGs with PONGs and feeds PONGs to a per-sender ``ClockOffsetEstimator``. Consumers
read ``latest(kind)`` (the payload with its receive time on the monotonic clock) and ``age_s(kind)``.
``latest`` never goes back in time: an accepted datagram older (by sequence number) than the latest one of
its kind — reordered or delayed on the way, which the replay window allows — is counted as ``reordered``
and passed to ``on_datagram`` but does not replace the newer value. With ``kernel_timestamps`` each
``Received`` also carries the kernel's receive time of its datagram (``links.kernel_time``).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from companion.links import codec
from companion.links.clock import ClockOffsetEstimator
from companion.links.codec import Datagram, Kind, Ping, Pong
from companion.links.kernel_time import kernel_receive_wall_s
from companion.links.keys import LinkKeys
from companion.links.validate import DatagramValidator, Rejection, ValidatorConfig

Address = tuple[str, int]


@dataclass(frozen=True)
class Clocks:
    """Wall clock (signed into datagrams) and monotonic clock (for ages); injectable for tests."""

    wall_s: Callable[[], float] = time.time
    monotonic_s: Callable[[], float] = time.monotonic


@dataclass(frozen=True)
class Received:
    datagram: Datagram
    received_monotonic_s: float
    received_wall_s: float
    source: Address
    kernel_received_wall_s: float = math.nan  # the kernel's receive time (wall clock), if stamped

    @property
    def payload(self) -> codec.Payload:
        return self.datagram.payload


SEQUENCE_BLOCK = 1 << 24  # sequence numbers reserved per write of the store (days of datagrams)


class SequenceStore:
    """The next unreserved sequence number of one sender, kept in a file, so that a restarted sender
    continues above every number it has used whatever its wall clock says (issue 17: a companion that
    booted before its clock was set started below what its peer had seen and was locked out).

    ``reserve(at_least)`` returns the start of a block of ``block`` numbers, no lower than ``at_least``
    nor than anything reserved before, and writes the block's end to the file (atomically: a temporary
    file, fsync, rename) before any of it is used. A crash loses at most the rest of a block.
    """

    def __init__(self, path: str | os.PathLike[str], block: int = SEQUENCE_BLOCK) -> None:
        self.path = Path(path)
        self.block = block
        self.write_errors = 0
        self.last_error = ""

    def stored(self) -> int:
        """The next unreserved number in the file (0 if there is no file); ``OSError`` if unreadable."""
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW)
        except FileNotFoundError:
            return 0
        with os.fdopen(fd, "rb") as file:
            text = file.read(64).decode("ascii", "replace").strip()
        if not text.isdigit():
            raise OSError(f"sequence file {self.path}: {text[:20]!r} is not a sequence number")
        return int(text)

    def reserve(self, at_least: int) -> int:
        start = max(self.stored(), at_least)
        self._write(start + self.block)
        return start

    def _write(self, value: int) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        try:
            os.write(fd, f"{value}\n".encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)
        dir_fd = os.open(self.path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


class Signer:
    """Signs outgoing payloads with our sender id and a strictly increasing sequence number.

    With a ``SequenceStore`` the numbers continue above every number this sender used before, across
    restarts, whatever the wall clock says. Without one, the first number is the wall clock in
    microseconds, so a restarted sender continues above what its peers have seen only if its clock has
    not gone back (at up to a million datagrams per second).
    """

    def __init__(
        self, sender_id: int, keys: LinkKeys, clocks: Clocks | None = None, store: SequenceStore | None = None
    ) -> None:
        self.sender_id = sender_id
        self.keys = keys
        self.clocks = clocks or Clocks()
        self.store = store
        self._sequence = int(self.clocks.wall_s() * 1e6)
        self._reserved_end = math.inf
        if store is not None:
            self._sequence = store.reserve(self._sequence)
            self._reserved_end = self._sequence + store.block

    def _reserve_more(self) -> None:
        assert self.store is not None
        try:
            self._sequence = self.store.reserve(self._sequence)
        except OSError as err:  # keep signing (the numbers still increase); the next block tries again
            self.store.write_errors += 1
            self.store.last_error = f"{type(err).__name__}: {err}"
        self._reserved_end = self._sequence + self.store.block

    def sign(self, payload: codec.Payload, timestamp_s: float | None = None) -> bytes:
        self._sequence += 1
        if self._sequence >= self._reserved_end:
            self._reserve_more()
        return codec.encode(
            payload,
            sender_id=self.sender_id,
            sequence=self._sequence,
            timestamp_s=self.clocks.wall_s() if timestamp_s is None else timestamp_s,
            key=self.keys.signing_key,
        )


@dataclass
class SendCounters:
    sent: Counter[str] = field(default_factory=Counter)
    errors: int = 0
    last_error: str = ""


class LinkEndpoint(asyncio.DatagramProtocol):
    def __init__(
        self,
        validator: DatagramValidator,
        signer: Signer | None = None,
        *,
        clocks: Clocks | None = None,
        default_remote: Address | None = None,
        on_datagram: Callable[[Received], None] | None = None,
        kernel_timestamps: bool = False,
    ) -> None:
        self.validator = validator
        self.kernel_timestamps = kernel_timestamps
        self._fd = -1
        self.signer = signer
        self.clocks = clocks or Clocks()
        self.default_remote = default_remote
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None
        self.send_counters = SendCounters()
        self.reordered = 0  # accepted, but older than the latest value of its kind: not made latest
        self.clock_offsets: dict[int, ClockOffsetEstimator] = {}
        self._latest: dict[Kind, Received] = {}
        self._ping_nonces = itertools.count(1)
        self._pings_out: dict[int, float] = {}  # nonce -> t1 (our wall clock)

    # --- asyncio protocol -------------------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]  # a _SelectorDatagramTransport
        if self.kernel_timestamps:
            sock = transport.get_extra_info("socket")
            self._fd = sock.fileno() if sock is not None else -1
            kernel_receive_wall_s(self._fd)  # the first call turns stamping on

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable etc.: count, keep going
        self.send_counters.errors += 1

    def datagram_received(self, data: bytes, addr: Address) -> None:
        kernel_s = kernel_receive_wall_s(self._fd) if self._fd >= 0 else math.nan
        wall_s, mono_s = self.clocks.wall_s(), self.clocks.monotonic_s()
        datagram = self.validator.accept(data, wall_s)
        if datagram is None:
            return
        received = Received(datagram, mono_s, wall_s, addr, kernel_s)
        kind = codec.KIND_OF_CODE[datagram.header.kind]  # the validator has checked it
        current = self._latest.get(kind)
        if (
            current is None
            or current.datagram.header.sender_id != datagram.header.sender_id
            or datagram.header.sequence > current.datagram.header.sequence
        ):
            self._latest[kind] = received
        else:
            self.reordered += 1
        try:
            if kind is Kind.PING:
                self._answer_ping(received)
            elif kind is Kind.PONG:
                self._take_pong(received)
            if self.on_datagram is not None:
                self.on_datagram(received)
        except Exception as err:  # a consumer's bug must not stop the receive path; count it
            self.validator.rejected[Rejection.INTERNAL_ERROR] += 1
            self.validator.last_rejection[Rejection.INTERNAL_ERROR] = f"consumer: {err!r}"

    # --- consumers --------------------------------------------------------------------------------
    def latest(self, kind: Kind) -> Received | None:
        return self._latest.get(kind)

    def age_s(self, kind: Kind, now_monotonic_s: float | None = None) -> float:
        """Seconds since the latest accepted datagram of ``kind`` arrived; inf if none ever did."""
        got = self._latest.get(kind)
        if got is None:
            return math.inf
        now = self.clocks.monotonic_s() if now_monotonic_s is None else now_monotonic_s
        return now - got.received_monotonic_s

    def clock_offset(self, sender_id: int) -> ClockOffsetEstimator:
        return self.clock_offsets.setdefault(sender_id, ClockOffsetEstimator())

    def counters(self) -> dict[str, object]:
        """JSON-ready: accepted per kind, rejected per reason, sent per kind, send errors, reordered."""
        out: dict[str, object] = dict(self.validator.counters())
        out["sent"] = dict(self.send_counters.sent)
        out["send_errors"] = self.send_counters.errors
        out["reordered"] = self.reordered
        return out

    # --- sending ----------------------------------------------------------------------------------
    def send(
        self, payload: codec.Payload, remote: Address | None = None, *, timestamp_s: float | None = None
    ) -> bool:
        """Sign and send; False (counted) if there is no transport, signer or destination, or it failed."""
        remote = remote or self.default_remote
        if self.transport is None or self.signer is None or remote is None or self.transport.is_closing():
            self.send_counters.errors += 1
            return False
        try:
            self.transport.sendto(self.signer.sign(payload, timestamp_s), remote)
        except (OSError, ValueError, TypeError, OverflowError) as err:
            self.send_counters.errors += 1
            self.send_counters.last_error = f"{type(err).__name__}: {err}"
            return False
        self.send_counters.sent[codec.KIND_OF[type(payload)].name] += 1
        return True

    def send_ping(self, remote: Address | None = None) -> bool:
        nonce = next(self._ping_nonces)
        t1_s = self.clocks.wall_s()
        self._pings_out[nonce] = t1_s
        if len(self._pings_out) > 64:  # unanswered pings: forget the oldest
            self._pings_out.pop(next(iter(self._pings_out)))
        return self.send(Ping(nonce), remote, timestamp_s=t1_s)

    def _answer_ping(self, received: Received) -> None:
        ping = received.payload
        assert isinstance(ping, Ping)
        self.send(
            Pong(
                nonce=ping.nonce,
                origin_time_s=received.datagram.header.timestamp_s,
                receive_time_s=received.received_wall_s,
                transmit_time_s=self.clocks.wall_s(),
            ),
            received.source,
        )

    def _take_pong(self, received: Received) -> None:
        pong = received.payload
        assert isinstance(pong, Pong)
        t1 = self._pings_out.pop(pong.nonce, None)
        if t1 is None or t1 != pong.origin_time_s:  # not ours, or already answered
            return
        self.clock_offset(received.datagram.header.sender_id).add(
            t1, pong.receive_time_s, pong.transmit_time_s, received.received_wall_s
        )

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def open_endpoint(
    local: Address,
    config: ValidatorConfig,
    signer: Signer | None = None,
    *,
    remote: Address | None = None,
    clocks: Clocks | None = None,
    on_datagram: Callable[[Received], None] | None = None,
    kernel_timestamps: bool = False,
) -> LinkEndpoint:
    """Bind a UDP endpoint on ``local`` (port 0 picks a free one: read ``local_address``)."""
    loop = asyncio.get_running_loop()
    _transport, endpoint = await loop.create_datagram_endpoint(
        lambda: LinkEndpoint(
            DatagramValidator(config),
            signer,
            clocks=clocks,
            default_remote=remote,
            on_datagram=on_datagram,
            kernel_timestamps=kernel_timestamps,
        ),
        local_addr=local,
    )
    return endpoint


def local_address(endpoint: LinkEndpoint) -> Address:
    assert endpoint.transport is not None
    host, port = endpoint.transport.get_extra_info("sockname")[:2]
    return host, port


class PeriodicSender:
    """Sends ``provider()`` (unless None) at ``rate_hz``, and a PING every ``ping_period_s``."""

    def __init__(
        self,
        endpoint: LinkEndpoint,
        provider: Callable[[], codec.Payload | None],
        rate_hz: float,
        *,
        ping_period_s: float | None = 1.0,
        remote: Address | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.endpoint = endpoint
        self.provider = provider
        self.period_s = 1.0 / rate_hz
        self.ping_period_s = ping_period_s
        self.remote = remote
        self.provider_errors = 0
        self._task: asyncio.Task[None] | None = None

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        next_s = loop.time()
        next_ping_s = next_s
        while True:
            self.send_now()
            now = loop.time()
            if self.ping_period_s is not None and now >= next_ping_s:
                self.endpoint.send_ping(self.remote)
                next_ping_s = now + self.ping_period_s
            next_s += self.period_s
            if next_s < now:  # fell behind (loop was blocked): do not burst to catch up
                next_s = now
            await asyncio.sleep(next_s - now)

    def send_now(self) -> None:
        """Send ``provider()`` at once, e.g. right after a fresh measurement (the timer keeps its pace)."""
        try:
            payload = self.provider()
        except Exception:  # the provider is the service's; keep the link alive and count it
            self.provider_errors += 1
            return
        if payload is not None:
            self.endpoint.send(payload, self.remote)

    def start(self) -> asyncio.Task[None]:
        self._task = asyncio.get_running_loop().create_task(self.run())
        return self._task

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
