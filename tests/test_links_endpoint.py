"""asyncio UDP endpoints on 127.0.0.1: latest value and age, counters, ping/pong offset, periodic sender."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import Callable

import pytest
from links_helpers import KEY, peer_state, range_

from companion.links.codec import Kind
from companion.links.endpoint import Clocks, PeriodicSender, Signer, local_address, open_endpoint
from companion.links.keys import LinkKeys
from companion.links.validate import Rejection, ValidatorConfig

KEYS = LinkKeys.single(KEY)


def config(senders: set[int]) -> ValidatorConfig:
    return ValidatorConfig(keys=KEYS, allowed_senders=frozenset(senders), allowed_kinds=frozenset(Kind))


async def until(condition: Callable[[], bool], limit_s: float = 5.0) -> None:
    """Wait for ``condition`` (a liveness bound, not a timing assertion)."""
    deadline = time.monotonic() + limit_s
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        await asyncio.sleep(0.005)


async def pair(clocks_b: Clocks | None = None):
    a = await open_endpoint(("127.0.0.1", 0), config({2}), Signer(1, KEYS))
    b = await open_endpoint(
        ("127.0.0.1", 0), config({1}), Signer(2, KEYS, clocks_b), remote=local_address(a), clocks=clocks_b
    )
    a.default_remote = local_address(b)
    return a, b


async def test_peer_state_arrives_with_its_age_and_is_counted() -> None:
    a, b = await pair()
    try:
        assert b.latest(Kind.PEER_STATE) is None and b.age_s(Kind.PEER_STATE) == math.inf
        assert a.send(peer_state())
        await until(lambda: b.latest(Kind.PEER_STATE) is not None)
        got = b.latest(Kind.PEER_STATE)
        assert got is not None and got.payload == peer_state(range_time_s=got.payload.range_time_s)
        assert got.datagram.header.sender_id == 1
        assert 0.0 <= b.age_s(Kind.PEER_STATE) < math.inf
        later = got.received_monotonic_s + 2.5
        assert math.isclose(b.age_s(Kind.PEER_STATE, later), 2.5)
        assert b.counters()["accepted"] == {"PEER_STATE": 1}
        assert a.counters()["sent"] == {"PEER_STATE": 1}
    finally:
        a.close()
        b.close()


async def test_garbage_forgery_and_replay_are_counted_and_the_endpoint_keeps_working() -> None:
    a, b = await pair()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        target = local_address(b)
        raw.sendto(b"\x00" * 5, target)
        raw.sendto(b"\xff" * 4000, target)
        signed = Signer(1, LinkKeys.single(bytes(32))).sign(range_())  # wrong key
        raw.sendto(signed, target)
        assert a.signer is not None
        good = a.signer.sign(range_())  # the same sender's sequence, so a's later datagrams stay newer
        raw.sendto(good, target)
        raw.sendto(good, target)  # replay
        await until(lambda: sum(b.validator.rejected.values()) >= 4 and b.latest(Kind.RANGE) is not None)
        assert b.validator.rejected == {Rejection.WRONG_SIZE: 2, Rejection.BAD_MAC: 1, Rejection.REPLAYED: 1}
        assert a.send(peer_state())
        await until(lambda: b.latest(Kind.PEER_STATE) is not None)
    finally:
        raw.close()
        a.close()
        b.close()


async def test_ping_pong_estimates_the_peer_clock_offset() -> None:
    offset = 0.3  # within the timestamp window; B's wall clock runs ahead of A's
    a, b = await pair(Clocks(wall_s=lambda: time.time() + offset))
    try:
        for _ in range(5):
            assert a.send_ping()
            await asyncio.sleep(0.01)
        await until(
            lambda: a.clock_offset(2).offset_s() is not None and a.counters()["accepted"].get("PONG") == 5
        )
        est = a.clock_offset(2)
        assert abs(est.offset_s() - offset) <= est.uncertainty_s() + 1e-6
        assert b.counters()["sent"] == {"PONG": 5}
    finally:
        a.close()
        b.close()


async def test_periodic_sender_streams_and_pings() -> None:
    a, b = await pair()
    count = {"n": 0}

    def provide():
        count["n"] += 1
        if count["n"] == 3:
            raise RuntimeError("provider bug")  # counted, the sender keeps going
        return peer_state(orbit_step=count["n"])

    sender = PeriodicSender(a, provide, rate_hz=100.0, ping_period_s=0.05)
    sender.start()
    try:
        await until(
            lambda: b.validator.accepted[Kind.PEER_STATE] >= 10 and a.clock_offset(2).best() is not None
        )
    finally:
        await sender.stop()
        a.close()
        b.close()
    assert sender.provider_errors == 1
    assert sum(b.validator.rejected.values()) == 0


async def test_send_without_destination_is_counted_not_raised() -> None:
    a = await open_endpoint(("127.0.0.1", 0), config({2}), Signer(1, KEYS))
    try:
        assert a.send(range_()) is False
        assert a.counters()["send_errors"] == 1
    finally:
        a.close()
    assert a.send(range_(), ("127.0.0.1", 9)) is False


def test_preset_configs_take_only_their_kinds_and_sender() -> None:
    from links_helpers import NOW_S, sign, target1

    from companion.links.validate import (
        DatagramValidator,
        peer_link_config,
        range_feed_config,
        target1_config,
    )

    rng = DatagramValidator(range_feed_config(KEYS, 101))
    assert rng.accept(sign(range_(), sender=101), NOW_S) is not None
    assert rng.accept(sign(target1(), sender=101, seq=2), NOW_S) is None
    assert rng.accept(sign(range_(), sender=2, seq=3), NOW_S) is None
    assert rng.rejected == {Rejection.UNEXPECTED_KIND: 1, Rejection.UNEXPECTED_SENDER: 1}
    t1 = DatagramValidator(target1_config(KEYS, 200))
    assert t1.accept(sign(target1(), sender=200), NOW_S) is not None
    peer = DatagramValidator(peer_link_config(KEYS, 2, max_age_s=0.2))
    assert peer.accept(sign(peer_state(), sender=2), NOW_S) is not None
    assert peer.accept(sign(peer_state(), sender=2, seq=2, ts=NOW_S - 0.3), NOW_S) is None


class DelayingRelay(asyncio.DatagramProtocol):
    """Between A and B on loopback: forwards A's datagrams to B at once and B's to A ``delay_s`` later
    (an attacker on the path holding the PONGs back)."""

    def __init__(self, a: tuple[str, int], b: tuple[str, int], delay_s: float) -> None:
        self.a, self.b, self.delay_s = a, b, delay_s
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        assert self.transport is not None
        if addr == self.a:
            self.transport.sendto(data, self.b)
        else:
            asyncio.get_running_loop().call_later(self.delay_s, self.transport.sendto, data, self.a)


async def test_pongs_held_back_by_the_path_give_no_clock_offset() -> None:
    """The issue's attack over a real link: PONGs delayed 0.9 s are accepted as datagrams (inside the
    1 s age window) but refused as clock samples, so the service has no offset to pair ranges with."""
    a, b = await pair()
    loop = asyncio.get_running_loop()
    transport, _relay = await loop.create_datagram_endpoint(
        lambda: DelayingRelay(local_address(a), local_address(b), 0.9), local_addr=("127.0.0.1", 0)
    )
    try:
        a.default_remote = transport.get_extra_info("sockname")[:2]
        for _ in range(5):
            assert a.send_ping()
            await asyncio.sleep(0.01)
        await until(lambda: a.counters()["accepted"].get("PONG") == 5)
        est = a.clock_offset(2)
        assert est.refused_round_trip == 5 and est.best() is None
        assert est.peer_to_local_checked(time.time()) is None
    finally:
        transport.close()
        a.close()
        b.close()


# --- sequence numbers across restarts, whatever the wall clock says (issue 17, item 6) -------------------
def restarted_sender_accepted(tmp_path, store_file: bool) -> tuple[bool, list]:
    """A sender that signed for a while, then restarts with its clock an hour behind (a companion that
    boots before its clock is set), and signs again once the clock is right: does its peer accept it?"""
    from links_helpers import NOW_S

    from companion.links.endpoint import SequenceStore
    from companion.links.validate import DatagramValidator

    validator = DatagramValidator(config({1}))
    store = (lambda: SequenceStore(tmp_path / "sequence-drone1")) if store_file else (lambda: None)
    first = Signer(1, KEYS, Clocks(wall_s=lambda: NOW_S), store())
    for _ in range(100):
        assert validator.accept(first.sign(range_()), NOW_S) is not None
    clock = [NOW_S + 5.0 - 3600.0]  # the restart: its clock an hour behind
    second = Signer(1, KEYS, Clocks(wall_s=lambda: clock[0]), store())
    clock[0] = NOW_S + 5.0  # time sync sets the clock; datagrams are now on time
    results = [validator.accept(second.sign(range_()), NOW_S + 5.0) for _ in range(3)]
    return all(r is not None for r in results), list(validator.rejected)


def test_a_sender_restarted_with_an_earlier_clock_is_accepted(tmp_path) -> None:
    accepted, rejections = restarted_sender_accepted(tmp_path, store_file=True)
    assert accepted and rejections == []
    # without the store (the wall-clock seed) it is locked out: what the issue found
    accepted, rejections = restarted_sender_accepted(tmp_path / "none", store_file=False)
    assert not accepted and rejections == [Rejection.SEQUENCE_TOO_OLD]


def test_the_sequence_store_reserves_blocks_before_using_them(tmp_path) -> None:
    from companion.links.endpoint import SequenceStore

    store = SequenceStore(tmp_path / "seq", block=10)
    signer = Signer(1, KEYS, Clocks(wall_s=lambda: 0.0), store)
    used = [signer.sign(range_()) for _ in range(25)]
    sequences = [int.from_bytes(d[6:14], "big") for d in used]
    assert sequences == sorted(set(sequences)) and sequences[0] == 1
    assert store.stored() > sequences[-1]  # the file is always ahead of every number used
    again = Signer(1, KEYS, Clocks(wall_s=lambda: 0.0), SequenceStore(tmp_path / "seq", block=10))
    assert int.from_bytes(again.sign(range_())[6:14], "big") > sequences[-1]
    (tmp_path / "bad").write_text("not a number\n")
    with pytest.raises(OSError, match="is not a sequence number"):
        Signer(1, KEYS, store=SequenceStore(tmp_path / "bad"))
