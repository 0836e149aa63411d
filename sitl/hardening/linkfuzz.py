"""Link fuzzing: random, mutated and forged datagrams, each with the one rejection it must get.

A :class:`LinkFuzzer` makes datagrams for one link (peer, Target 1 or range feed): legitimate ones (fresh,
valid, signed with the right key by the right sender) and bad ones of many categories (bit flips,
truncations, extensions, random bytes, the wrong key, replays, field values out of range re-signed with
the RIGHT key, wrong sender / kind / version / magic / timestamp re-signed with the right key). Each
:class:`Case` names the ``Rejection`` it must get (``expected``), so a run checks the validator's counters
reason by reason, not only "something was rejected". Replays are the one category with a set of
acceptable reasons (replayed, too old or stale, depending on how long ago the original was sent).

:func:`fuzz_endpoint` sends a stream of cases over loopback UDP to a running ``LinkEndpoint`` in batches
(waiting until every datagram of a batch has been counted, so none is lost in the kernel) and returns a
:class:`FuzzReport`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import random
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.links import codec
from companion.links.codec import (
    OPERATOR_COMMAND_NAMES,
    Kind,
    OperatorAck,
    OperatorCommand,
    PeerState,
    Ping,
    Pong,
    Range,
    Target1,
)
from companion.links.endpoint import LinkEndpoint, Received, Signer, local_address, open_endpoint
from companion.links.keys import LinkKeys
from companion.links.validate import (
    GROUND_SENDER_ID,
    Rejection,
    ValidatorConfig,
    ValueLimits,
    ground_ack_config,
    ground_link_config,
    peer_link_config,
    range_feed_config,
    target1_config,
)

REPLAY_REASONS = frozenset({Rejection.REPLAYED, Rejection.SEQUENCE_TOO_OLD, Rejection.STALE_TIMESTAMP})
FUZZ_KEY = bytes(range(100, 132))
WRONG_KEY = bytes(range(7, 39))
NON_FINITE = (math.nan, math.inf, -math.inf)


@dataclass(frozen=True)
class LinkProfile:
    name: str
    sender_id: int  # the one sender the link accepts
    own_id: int  # the endpoint's own sender id (it answers PINGs with it)
    kinds: tuple[Kind, ...]
    config: Callable[[LinkKeys], ValidatorConfig]


LINKS: dict[str, LinkProfile] = {
    "peer": LinkProfile(
        "peer",
        2,
        1,
        (Kind.PEER_STATE, Kind.PING, Kind.PONG, Kind.MISSION),
        lambda keys: peer_link_config(keys, 2),
    ),
    "target1": LinkProfile("target1", 200, 1, (Kind.TARGET1,), lambda keys: target1_config(keys, 200)),
    "range": LinkProfile("range", 101, 1, (Kind.RANGE,), lambda keys: range_feed_config(keys, 101)),
    "ground": LinkProfile("ground", GROUND_SENDER_ID, 1, (Kind.OPERATOR_COMMAND,), ground_link_config),
    "ground-ack": LinkProfile(
        "ground-ack",
        1,
        GROUND_SENDER_ID,
        (Kind.OPERATOR_ACK,),
        lambda keys: ground_ack_config(keys, frozenset({1})),
    ),
}


@dataclass(frozen=True)
class Case:
    category: str
    data: bytes
    expected: frozenset[Rejection]  # empty: legitimate, must be accepted
    kind: Kind | None = None  # of a legitimate case
    sequence: int = 0  # of a legitimate case


# --- random valid payloads ------------------------------------------------------------------------
def _vec(rng: random.Random, limit: float) -> tuple[float, float, float]:
    return (rng.uniform(-limit, limit), rng.uniform(-limit, limit), rng.uniform(-limit, limit))


def valid_payload(kind: Kind, rng: random.Random, now_s: float, limits: ValueLimits) -> codec.Payload:
    """A random payload of ``kind`` whose every value is inside ``limits``."""
    if kind is Kind.PEER_STATE:
        range_valid = rng.random() < 0.8
        return PeerState(
            position_ned_m=_vec(rng, limits.max_abs_position_m),
            velocity_ned_m_s=_vec(rng, limits.max_speed_m_s),
            attitude_deg=_vec(rng, limits.max_abs_angle_deg),
            range_m=rng.uniform(0.0, limits.max_range_m) if range_valid else math.nan,
            range_time_s=now_s - rng.uniform(0.0, 0.5) if range_valid else 0.0,
            orbit_phase_rad=rng.uniform(-limits.max_abs_phase_rad, limits.max_abs_phase_rad),
            orbit_step=rng.randrange(2**32),
            mission_state=rng.randint(0, limits.max_state_code),
            desired_state=rng.randint(0, limits.max_state_code),
            zone=rng.randint(0, limits.max_zone_code),
            range_valid=range_valid,
            engagement_authorised=rng.random() < 0.5,
        )
    if kind is Kind.PING:
        return Ping(nonce=rng.randrange(2**64))
    if kind is Kind.PONG:
        t1 = now_s - rng.uniform(0.0, 0.5)
        return Pong(rng.randrange(2**64), t1, t1 + 0.01, t1 + 0.011)
    if kind is Kind.TARGET1:
        return Target1(
            _vec(rng, limits.max_abs_position_m), _vec(rng, limits.max_speed_m_s), now_s - rng.random()
        )
    if kind is Kind.MISSION:
        return codec.MissionDigest(tuple(rng.randrange(2**64) for _ in range(codec.FINGERPRINT_SLOTS)))
    if kind is Kind.OPERATOR_COMMAND:
        command = rng.choice(list(OPERATOR_COMMAND_NAMES))
        return OperatorCommand(rng.randint(0, 2**16 - 1), command, rng.randrange(2**64))
    if kind is Kind.OPERATOR_ACK:
        return OperatorAck(
            rng.randint(0, 2**16 - 1),
            rng.choice(list(OPERATOR_COMMAND_NAMES)),
            rng.randrange(2**64),
            accepted=rng.random() < 0.5,
            mission_state=rng.randint(0, limits.max_state_code),
            zone=rng.randint(0, limits.max_zone_code),
        )
    valid = rng.random() < 0.9
    return Range(
        range_m=rng.uniform(0.0, limits.max_range_m) if valid else math.nan,
        measured_time_s=now_s - rng.uniform(0.0, 0.5),
        valid=valid,
        quality=rng.randint(0, 100),
    )


def _beyond(rng: random.Random, limit: float) -> float:
    """A finite value strictly outside [-limit, limit]."""
    return rng.choice((-1.0, 1.0)) * limit * (1.0 + rng.uniform(1e-6, 10.0))


def _bad_float(rng: random.Random, limit: float) -> tuple[float, Rejection]:
    if math.isinf(limit) or rng.random() < 0.5:
        return rng.choice(NON_FINITE), Rejection.NON_FINITE
    return _beyond(rng, limit), Rejection.OUT_OF_RANGE


def _with_component(vec: tuple[float, ...], index: int, value: float) -> tuple[float, ...]:
    return (*vec[:index], value, *vec[index + 1 :])


def bad_payload(
    kind: Kind, rng: random.Random, now_s: float, limits: ValueLimits
) -> tuple[codec.Payload, Rejection]:
    """A payload of ``kind`` with exactly one value out of range or non-finite, and its rejection."""
    good = valid_payload(kind, rng, now_s, limits)
    if isinstance(good, PeerState):
        vectors = {
            "position_ned_m": limits.max_abs_position_m,
            "velocity_ned_m_s": limits.max_speed_m_s,
            "attitude_deg": limits.max_abs_angle_deg,
        }
        choice = rng.choice([*vectors, "range_m", "range_time_s", "orbit_phase_rad", "code"])
        if choice in vectors:
            value, reason = _bad_float(rng, vectors[choice])
            vec = _with_component(getattr(good, choice), rng.randrange(3), value)
            return dataclasses.replace(good, **{choice: vec}), reason
        if choice == "range_m":  # a valid range: the negative check comes first, so -inf is out of range
            value, reason = rng.choice(
                (
                    (math.nan, Rejection.NON_FINITE),
                    (math.inf, Rejection.NON_FINITE),
                    (-math.inf, Rejection.OUT_OF_RANGE),
                    (-rng.uniform(1e-9, 1e9), Rejection.OUT_OF_RANGE),
                    (limits.max_range_m * (1.0 + rng.uniform(1e-6, 10.0)), Rejection.OUT_OF_RANGE),
                )
            )
            return dataclasses.replace(good, range_m=value, range_valid=True), reason
        if choice == "range_time_s":
            return dataclasses.replace(good, range_time_s=rng.choice(NON_FINITE)), Rejection.NON_FINITE
        if choice == "orbit_phase_rad":
            value, reason = _bad_float(rng, limits.max_abs_phase_rad)
            return dataclasses.replace(good, orbit_phase_rad=value), reason
        name, top = rng.choice(
            [
                ("mission_state", limits.max_state_code),
                ("desired_state", limits.max_state_code),
                ("zone", limits.max_zone_code),
            ]
        )
        return dataclasses.replace(good, **{name: rng.randint(top + 1, 255)}), Rejection.OUT_OF_RANGE
    if isinstance(good, Target1):
        choice = rng.choice(("position_ned_m", "velocity_ned_m_s", "fix_time_s"))
        if choice == "fix_time_s":
            return dataclasses.replace(good, fix_time_s=rng.choice(NON_FINITE)), Rejection.NON_FINITE
        limit = limits.max_abs_position_m if choice == "position_ned_m" else limits.max_speed_m_s
        value, reason = _bad_float(rng, limit)
        return dataclasses.replace(
            good, **{choice: _with_component(getattr(good, choice), rng.randrange(3), value)}
        ), reason
    if isinstance(good, Range):
        choice = rng.choice(("range_m", "measured_time_s", "quality"))
        if choice == "quality":
            return dataclasses.replace(good, quality=rng.randint(101, 255)), Rejection.OUT_OF_RANGE
        if choice == "measured_time_s":
            return dataclasses.replace(good, measured_time_s=rng.choice(NON_FINITE)), Rejection.NON_FINITE
        if rng.random() < 0.5:
            return dataclasses.replace(good, range_m=rng.choice(NON_FINITE), valid=True), Rejection.NON_FINITE
        value = rng.choice((-rng.uniform(1e-9, 1e9), limits.max_range_m * (1 + rng.uniform(1e-6, 10.0))))
        return dataclasses.replace(good, range_m=value, valid=True), Rejection.OUT_OF_RANGE
    if isinstance(good, Pong):
        name = rng.choice(("origin_time_s", "receive_time_s", "transmit_time_s"))
        return dataclasses.replace(good, **{name: rng.choice(NON_FINITE)}), Rejection.NON_FINITE
    if isinstance(good, OperatorCommand | OperatorAck):
        bad_command = rng.choice([c for c in range(256) if c not in OPERATOR_COMMAND_NAMES])
        if isinstance(good, OperatorAck) and rng.random() < 0.5:
            name, top = rng.choice([("mission_state", limits.max_state_code), ("zone", limits.max_zone_code)])
            return dataclasses.replace(good, **{name: rng.randint(top + 1, 255)}), Rejection.OUT_OF_RANGE
        return dataclasses.replace(good, command=bad_command), Rejection.OUT_OF_RANGE
    raise ValueError(f"{kind.name} has no value to put out of range")


# --- byte-level helpers ---------------------------------------------------------------------------
def resign(body: bytes, key: bytes) -> bytes:
    """``body`` (header + payload) with a fresh HMAC under ``key``."""
    return body + codec.compute_mac(key, body)


def structural_reason(data: bytes) -> Rejection | None:
    """The reason a datagram fails before its MAC is checked, else None (then only the MAC can fail)."""
    if not codec.MIN_DATAGRAM_SIZE <= len(data) <= codec.MAX_DATAGRAM_SIZE:
        return Rejection.WRONG_SIZE
    if data[:2] != codec.MAGIC:
        return Rejection.BAD_MAGIC
    if data[2] != codec.VERSION:
        return Rejection.UNKNOWN_VERSION
    if data[3] not in {k.value for k in Kind}:
        return Rejection.UNKNOWN_KIND
    if len(data) != codec.DATAGRAM_SIZE[Kind(data[3])]:
        return Rejection.WRONG_SIZE
    return None


def forged(data: bytes) -> frozenset[Rejection]:
    """What a datagram that was changed without the key must get."""
    return frozenset({structural_reason(data) or Rejection.BAD_MAC})


class LinkFuzzer:
    """Cases for one link; ``next_case()`` draws a category (legitimate with ``legit_fraction``)."""

    def __init__(
        self,
        link: LinkProfile,
        rng: random.Random,
        *,
        key: bytes = FUZZ_KEY,
        wrong_key: bytes = WRONG_KEY,
        clock: Callable[[], float] = time.time,
        legit_fraction: float = 0.1,
        limits: ValueLimits | None = None,
    ) -> None:
        self.link = link
        self.rng = rng
        self.key = key
        self.wrong_key = wrong_key
        self.clock = clock
        self.legit_fraction = legit_fraction
        self.limits = limits or ValueLimits()
        self.sequence = int(clock() * 1e6)  # as a Signer starts; every case takes the next number
        self.recorded: list[bytes] = []  # legitimate datagrams sent, for replays
        self.categories: dict[str, Callable[[], Case]] = {
            "bit_flip": self.bit_flip,
            "truncated": self.truncated,
            "extended": self.extended,
            "random_bytes": self.random_bytes,
            "random_body": self.random_body,
            "wrong_key": self.wrong_key_case,
            "replay": self.replay,
            "bad_value": self.bad_value,
            "bad_flag_byte": self.bad_flag_byte,
            "spoofed_sender": self.spoofed_sender,
            "wrong_kind": self.wrong_kind,
            "bad_version": self.bad_version,
            "bad_magic": self.bad_magic,
            "bad_timestamp": self.bad_timestamp,
        }
        if not any(k in (Kind.PEER_STATE, Kind.RANGE) for k in link.kinds):
            del self.categories["bad_flag_byte"]

    # helpers
    def _kind(self) -> Kind:
        return self.rng.choice(self.link.kinds)

    def _body(
        self,
        payload: codec.Payload,
        *,
        sender: int | None = None,
        timestamp_s: float | None = None,
        version: int = codec.VERSION,
        magic: bytes = codec.MAGIC,
        kind: Kind | None = None,
    ) -> bytes:
        self.sequence += 1  # a fresh sequence number: only the value under test is wrong
        kind = kind or codec.KIND_OF[type(payload)]
        header = codec.HEADER.pack(
            magic,
            version,
            kind,
            self.link.sender_id if sender is None else sender,
            self.sequence,
            self.clock() if timestamp_s is None else timestamp_s,
        )
        return header + codec.PAYLOAD_FORMATS[kind].pack(*codec._payload_fields(payload))

    def signed(self, payload: codec.Payload) -> bytes:
        """``payload`` from the link's sender, the next sequence number, now, the right key."""
        return resign(self._body(payload), self.key)

    def _valid(self, kind: Kind | None = None) -> codec.Payload:
        return valid_payload(kind or self._kind(), self.rng, self.clock(), self.limits)

    # categories
    def legit(self) -> Case:
        kind = self._kind()
        data = resign(self._body(self._valid(kind)), self.key)
        self.recorded.append(data)
        if len(self.recorded) > 4096:
            del self.recorded[:2048]
        return Case("legit", data, frozenset(), kind, self.sequence)

    def _unsent_valid(self) -> bytes:
        """A valid datagram that is never sent as such (its sequence number stays unused)."""
        return resign(self._body(self._valid()), self.key)

    def bit_flip(self) -> Case:
        data = bytearray(self._unsent_valid())
        for bit in self.rng.sample(range(len(data) * 8), self.rng.randint(1, 8)):
            data[bit // 8] ^= 1 << (bit % 8)
        return Case("bit_flip", bytes(data), forged(bytes(data)))

    def truncated(self) -> Case:
        valid = self._unsent_valid()
        data = valid[: self.rng.randrange(len(valid))]
        return Case("truncated", data, forged(data))

    def extended(self) -> Case:
        data = self._unsent_valid() + self.rng.randbytes(self.rng.randint(1, 1400))
        return Case("extended", data, forged(data))

    def random_bytes(self) -> Case:
        size = self.rng.choice(
            (self.rng.randint(0, 1400), self.rng.choice(list(codec.DATAGRAM_SIZE.values())))
        )
        data = self.rng.randbytes(size)
        return Case("random_bytes", data, forged(data))

    def random_body(self) -> Case:
        """A well-formed header for an accepted kind, the right size, random payload and MAC."""
        kind = self._kind()
        header = codec.HEADER.pack(
            codec.MAGIC, codec.VERSION, kind, self.link.sender_id, self.sequence + 1, self.clock()
        )
        data = header + self.rng.randbytes(codec.DATAGRAM_SIZE[kind] - len(header))
        return Case("random_body", data, frozenset({Rejection.BAD_MAC}))

    def wrong_key_case(self) -> Case:
        return Case(
            "wrong_key", resign(self._body(self._valid()), self.wrong_key), frozenset({Rejection.BAD_MAC})
        )

    def replay(self) -> Case:
        if not self.recorded:
            return self.legit()
        return Case("replay", self.rng.choice(self.recorded[-200:]), REPLAY_REASONS)

    def bad_value(self) -> Case:
        kinds = [k for k in self.link.kinds if k not in (Kind.PING, Kind.MISSION)]  # any u64 is a fingerprint
        payload, reason = bad_payload(self.rng.choice(kinds), self.rng, self.clock(), self.limits)
        return Case("bad_value", resign(self._body(payload), self.key), frozenset({reason}))

    def bad_flag_byte(self) -> Case:
        """PEER_STATE flags with an unknown bit, or RANGE ``valid`` not 0/1 (re-signed)."""
        kind = self.rng.choice([k for k in self.link.kinds if k in (Kind.PEER_STATE, Kind.RANGE)])
        body = bytearray(self._body(self._valid(kind)))
        if kind is Kind.PEER_STATE:
            body[-1] |= 1 << self.rng.randint(2, 7)
        else:
            body[-2] = self.rng.randint(2, 255)
        return Case("bad_flag_byte", resign(bytes(body), self.key), frozenset({Rejection.OUT_OF_RANGE}))

    def spoofed_sender(self) -> Case:
        sender = self.link.own_id if self.rng.random() < 0.25 else self.rng.randrange(2**16)
        if sender == self.link.sender_id:
            sender = (sender + 1) % 2**16
        data = resign(self._body(self._valid(), sender=sender), self.key)
        return Case("spoofed_sender", data, frozenset({Rejection.UNEXPECTED_SENDER}))

    def wrong_kind(self) -> Case:
        kind = self.rng.choice([k for k in Kind if k not in self.link.kinds])
        data = resign(self._body(valid_payload(kind, self.rng, self.clock(), self.limits)), self.key)
        return Case("wrong_kind", data, frozenset({Rejection.UNEXPECTED_KIND}))

    def bad_version(self) -> Case:
        version = self.rng.choice([v for v in range(256) if v != codec.VERSION])
        data = resign(self._body(self._valid(), version=version), self.key)
        return Case("bad_version", data, frozenset({Rejection.UNKNOWN_VERSION}))

    def bad_magic(self) -> Case:
        magic = self.rng.randbytes(2)
        if magic == codec.MAGIC:
            magic = b"GE"
        data = resign(self._body(self._valid(), magic=magic), self.key)
        return Case("bad_magic", data, frozenset({Rejection.BAD_MAGIC}))

    def bad_timestamp(self) -> Case:
        now = self.clock()
        which = self.rng.randrange(3)
        if which == 0:
            ts, reason = self.rng.choice(NON_FINITE), Rejection.NON_FINITE
        elif which == 1:
            ts, reason = now - self.rng.uniform(1.5, 1e9), Rejection.STALE_TIMESTAMP
        else:
            ts, reason = now + self.rng.uniform(1.0, 1e9), Rejection.FUTURE_TIMESTAMP
        data = resign(self._body(self._valid(), timestamp_s=ts), self.key)
        return Case("bad_timestamp", data, frozenset({reason}))

    def next_case(self) -> Case:
        if self.rng.random() < self.legit_fraction:
            return self.legit()
        return self.categories[self.rng.choice(list(self.categories))]()


# --- running against an endpoint over UDP -----------------------------------------------------------
@dataclass
class FuzzReport:
    link: str
    sent: int = 0
    legit: int = 0
    accepted: int = 0
    accepted_forgeries: int = 0  # accepted datagrams that were not one of the legitimate ones
    latest_violations: int = 0  # batches after which latest() was not the last legitimate datagram
    internal_errors: int = 0
    loop_exceptions: int = 0
    lost: int = 0  # sent but never counted by the endpoint (kernel drops); makes the accounting inexact
    by_category: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    expected: Counter[str] = field(default_factory=Counter)  # exact-reason cases only
    replays: int = 0
    accounting_errors: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return (
            self.accepted_forgeries == 0
            and self.latest_violations == 0
            and self.internal_errors == 0
            and self.loop_exceptions == 0
            and self.accepted == self.legit
            and not self.accounting_errors
            and sum(self.rejected.values()) == self.sent - self.legit
        )


def check_accounting(report: FuzzReport) -> None:
    """Exact-reason cases must match reason by reason; replays take up the rest of REPLAY_REASONS."""
    replay_values = {r.value for r in REPLAY_REASONS}
    surplus = 0
    for reason in {*report.rejected, *report.expected}:
        extra = report.rejected[reason] - report.expected[reason]
        if reason in replay_values and extra >= 0:
            surplus += extra
        elif extra != 0:
            report.accounting_errors.append(
                f"{reason}: counted {report.rejected[reason]}, expected {report.expected[reason]}"
            )
    if surplus != report.replays:
        report.accounting_errors.append(
            f"replays: {report.replays} sent, {surplus} counted as replay/old/stale"
        )


async def fuzz_endpoint(
    link_name: str, count: int, *, seed: int = 1, batch: int = 64, drain_limit_s: float = 5.0
) -> FuzzReport:
    """Send ``count`` cases to a fresh endpoint for ``link_name`` on 127.0.0.1; check every outcome."""
    link = LINKS[link_name]
    keys = LinkKeys.single(FUZZ_KEY)
    fuzzer = LinkFuzzer(link, random.Random(seed))
    report = FuzzReport(link_name)
    legit_sent: dict[int, bytes] = {}

    def on_datagram(received: Received) -> None:
        header = received.datagram.header
        sent = legit_sent.pop(header.sequence, None)
        again = codec.encode(
            received.payload,
            sender_id=header.sender_id,
            sequence=header.sequence,
            timestamp_s=header.timestamp_s,
            key=FUZZ_KEY,
        )
        if header.sender_id != link.sender_id or sent != again:
            report.accepted_forgeries += 1

    loop = asyncio.get_running_loop()
    previous_handler = loop.get_exception_handler()

    def on_loop_exception(loop: asyncio.AbstractEventLoop, context: dict) -> None:
        report.loop_exceptions += 1

    loop.set_exception_handler(on_loop_exception)
    endpoint: LinkEndpoint = await open_endpoint(
        ("127.0.0.1", 0), link.config(keys), Signer(link.own_id, keys), on_datagram=on_datagram
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    target = local_address(endpoint)
    started = time.perf_counter()

    def counted() -> int:
        v = endpoint.validator
        return sum(v.accepted.values()) + sum(v.rejected.values())

    try:
        while report.sent < count:
            last_legit: dict[Kind, int] = {}
            for _ in range(min(batch, count - report.sent)):
                case = fuzzer.next_case()
                report.by_category[case.category] += 1
                if not case.expected:
                    report.legit += 1
                    legit_sent[case.sequence] = case.data
                    last_legit[case.kind] = case.sequence
                elif case.expected == REPLAY_REASONS:
                    report.replays += 1
                else:
                    (reason,) = case.expected
                    report.expected[reason.value] += 1
                try:
                    sock.sendto(case.data, target)
                except BlockingIOError:
                    await asyncio.sleep(0.001)
                    sock.sendto(case.data, target)
                report.sent += 1
            deadline = time.monotonic() + drain_limit_s
            while counted() < report.sent - report.lost and time.monotonic() < deadline:
                await asyncio.sleep(0)
            report.lost = report.sent - counted()
            for kind, sequence in last_legit.items():
                latest = endpoint.latest(kind)
                if latest is None or latest.datagram.header.sequence != sequence:
                    report.latest_violations += 1
    finally:
        report.seconds = time.perf_counter() - started
        sock.close()
        endpoint.close()
        await asyncio.sleep(0)
        loop.set_exception_handler(previous_handler)
    v = endpoint.validator
    report.accepted = sum(v.accepted.values())
    report.rejected = Counter({r.value: n for r, n in v.rejected.items()})
    report.internal_errors = v.rejected[Rejection.INTERNAL_ERROR]
    check_accounting(report)
    return report


__all__ = [
    "LINKS",
    "REPLAY_REASONS",
    "Case",
    "FuzzReport",
    "LinkFuzzer",
    "bad_payload",
    "fuzz_endpoint",
    "resign",
    "structural_reason",
    "valid_payload",
]
