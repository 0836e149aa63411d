"""Datagram codec and validation: good datagrams accepted, bad ones rejected by reason, nothing raises."""

from __future__ import annotations

import hashlib
import hmac
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from links_helpers import (
    KEY,
    NOW_S,
    OTHER_KEY,
    peer_state,
    range_,
    sign,
    target1,
    validator,
)

from companion.links import codec
from companion.links.codec import Kind, Ping, Pong
from companion.links.keys import LinkKeys
from companion.links.validate import Rejection, ReplayWindow


@pytest.mark.parametrize(
    "payload",
    [peer_state(), target1(), range_(), Ping(nonce=7), Pong(5, NOW_S - 0.2, NOW_S - 0.1, NOW_S - 0.09)],
    ids=lambda p: type(p).__name__,
)
def test_good_datagram_round_trips_and_is_counted(payload: codec.Payload) -> None:
    v = validator()
    data = sign(payload, seq=10)
    assert len(data) == codec.DATAGRAM_SIZE[codec.KIND_OF[type(payload)]]
    got = v.accept(data, NOW_S)
    assert got is not None
    assert got.payload == payload
    assert (got.header.sender_id, got.header.sequence, got.header.timestamp_s) == (2, 10, NOW_S)
    assert v.accepted[codec.KIND_OF[type(payload)]] == 1
    assert sum(v.rejected.values()) == 0


def test_range_without_return_may_carry_nan() -> None:
    v = validator()
    got = v.accept(sign(range_(range_m=math.nan, valid=False, quality=0)), NOW_S)
    assert got is not None and got.payload.valid is False  # type: ignore[union-attr]


def rejected_as(data: bytes, reason: Rejection, **kw: object) -> None:
    v = validator(**kw)  # type: ignore[arg-type]
    assert v.accept(data, NOW_S) is None
    assert v.rejected == {reason: 1}, v.last_rejection
    assert sum(v.accepted.values()) == 0


def test_forged_mac_rejected() -> None:
    data = bytearray(sign(range_()))
    data[-1] ^= 0x01
    rejected_as(bytes(data), Rejection.BAD_MAC)


def test_tampered_payload_rejected() -> None:
    data = bytearray(sign(range_()))
    data[codec.HEADER.size + 3] ^= 0x40  # flip a bit inside range_m
    rejected_as(bytes(data), Rejection.BAD_MAC)


def test_wrong_key_rejected() -> None:
    rejected_as(sign(range_(), key=OTHER_KEY), Rejection.BAD_MAC)


def test_next_key_accepted_during_rotation() -> None:
    v = validator(keys=LinkKeys(signing_key=KEY, accepted_keys=(KEY, OTHER_KEY)))
    assert v.accept(sign(range_(), key=OTHER_KEY), NOW_S) is not None


def test_truncated_and_oversized_rejected() -> None:
    data = sign(peer_state())
    rejected_as(data[:-1], Rejection.WRONG_SIZE)
    rejected_as(data + b"\x00", Rejection.WRONG_SIZE)
    rejected_as(data + bytes(2000), Rejection.WRONG_SIZE)
    rejected_as(b"", Rejection.WRONG_SIZE)
    # a valid size of another kind with this kind's header
    rejected_as(
        sign(range_()) + bytes(codec.DATAGRAM_SIZE[Kind.TARGET1] - codec.DATAGRAM_SIZE[Kind.RANGE]),
        Rejection.WRONG_SIZE,
    )


def test_unknown_version_kind_magic_rejected() -> None:
    data = bytearray(sign(range_()))
    data[2] = 9
    rejected_as(bytes(data), Rejection.UNKNOWN_VERSION)
    data = bytearray(sign(range_()))
    data[3] = 200
    rejected_as(bytes(data), Rejection.UNKNOWN_KIND)
    data = bytearray(sign(range_()))
    data[0:2] = b"XX"
    rejected_as(bytes(data), Rejection.BAD_MAGIC)


def test_unexpected_sender_and_kind_rejected() -> None:
    rejected_as(sign(range_(), sender=3), Rejection.UNEXPECTED_SENDER)
    rejected_as(sign(peer_state()), Rejection.UNEXPECTED_KIND, kinds=frozenset({Kind.RANGE}))


def test_replayed_and_too_old_sequence_rejected() -> None:
    v = validator()
    first = sign(range_(), seq=100)
    assert v.accept(first, NOW_S) is not None
    assert v.accept(first, NOW_S) is None  # exact replay
    assert v.accept(sign(range_(), seq=99), NOW_S) is not None  # late but new: inside the window
    assert v.accept(sign(range_(), seq=100 - 64), NOW_S) is None  # fell out of the window
    assert v.rejected == {Rejection.REPLAYED: 1, Rejection.SEQUENCE_TOO_OLD: 1}
    assert v.accepted[Kind.RANGE] == 2


def test_stale_and_future_timestamps_rejected() -> None:
    rejected_as(sign(range_(), ts=NOW_S - 1.5), Rejection.STALE_TIMESTAMP)
    rejected_as(sign(range_(), ts=NOW_S + 1.0), Rejection.FUTURE_TIMESTAMP)
    rejected_as(sign(range_(), ts=math.nan), Rejection.NON_FINITE)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (range_(range_m=math.inf), Rejection.NON_FINITE),
        (range_(range_m=-1.0), Rejection.OUT_OF_RANGE),
        (range_(range_m=1e9), Rejection.OUT_OF_RANGE),
        (range_(quality=101), Rejection.OUT_OF_RANGE),
        (peer_state(position_ned_m=(math.nan, 0.0, 0.0)), Rejection.NON_FINITE),
        (peer_state(velocity_ned_m_s=(0.0, 1e4, 0.0)), Rejection.OUT_OF_RANGE),
        (peer_state(zone=9), Rejection.OUT_OF_RANGE),
        (peer_state(mission_state=200), Rejection.OUT_OF_RANGE),
        (peer_state(range_m=math.nan), Rejection.NON_FINITE),
        (target1(fix_time_s=math.inf), Rejection.NON_FINITE),
        (target1(position_ned_m=(0.0, 0.0, -1e6)), Rejection.OUT_OF_RANGE),
        (Pong(1, math.nan, NOW_S, NOW_S), Rejection.NON_FINITE),
    ],
)
def test_non_finite_and_out_of_range_values_rejected(payload: codec.Payload, reason: Rejection) -> None:
    rejected_as(sign(payload), reason)


def test_rejected_datagram_does_not_advance_the_window() -> None:
    v = validator()
    forged = bytearray(sign(range_(), seq=10**9))
    forged[-1] ^= 1
    assert v.accept(bytes(forged), NOW_S) is None
    assert v.accept(sign(range_(), seq=5), NOW_S) is not None


def test_replay_window_matches_a_set_model() -> None:
    window, seen, highest = ReplayWindow(8), set(), None
    for seq in [5, 3, 5, 9, 2, 1, 20, 13, 12, 13, 11, 25, 18]:
        expected_ok = highest is None or (seq > highest) or (highest - seq < 8 and seq not in seen)
        assert (window.check(seq) is None) == expected_ok, seq
        if expected_ok:
            window.mark(seq)
            seen.add(seq)
            highest = seq if highest is None else max(highest, seq)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_and_are_counted(data: bytes) -> None:
    v = validator()
    assert v.accept(data, NOW_S) is None
    assert sum(v.rejected.values()) == 1
    assert Rejection.INTERNAL_ERROR not in v.rejected


@settings(max_examples=200, deadline=None)
@given(st.integers(0, codec.DATAGRAM_SIZE[Kind.PEER_STATE] - 1), st.integers(1, 255))
def test_any_single_byte_corruption_is_rejected(index: int, xor: int) -> None:
    data = bytearray(sign(peer_state()))
    data[index] ^= xor
    v = validator()
    assert v.accept(bytes(data), NOW_S) is None
    assert Rejection.INTERNAL_ERROR not in v.rejected and sum(v.rejected.values()) == 1


@settings(max_examples=100, deadline=None)
@given(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.integers(0, 255),
)
def test_any_signed_range_is_either_accepted_valid_or_rejected(
    range_m: float, measured: float, valid: bool, quality: int
) -> None:
    v = validator()
    got = v.accept(
        sign(range_(range_m=range_m, measured_time_s=measured, valid=valid, quality=quality)), NOW_S
    )
    assert Rejection.INTERNAL_ERROR not in v.rejected
    if got is not None:
        r = got.payload
        assert math.isfinite(r.measured_time_s) and r.quality <= 100  # type: ignore[union-attr]
        assert not r.valid or (math.isfinite(r.range_m) and r.range_m >= 0)  # type: ignore[union-attr]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(list(Kind)), st.data())
def test_correctly_signed_random_payloads_never_raise(kind: Kind, data: st.DataObject) -> None:
    """A peer with the key sending arbitrary payload bytes: accepted with sane values, or rejected."""
    payload = data.draw(
        st.binary(min_size=codec.PAYLOAD_FORMATS[kind].size, max_size=codec.PAYLOAD_FORMATS[kind].size)
    )
    body = codec.HEADER.pack(codec.MAGIC, codec.VERSION, kind, 2, 1, NOW_S) + payload
    v = validator()
    got = v.accept(body + codec.compute_mac(KEY, body), NOW_S)
    assert Rejection.INTERNAL_ERROR not in v.rejected
    assert (got is None) == (sum(v.rejected.values()) == 1)
    if got is not None:
        assert (
            codec.encode(got.payload, sender_id=2, sequence=1, timestamp_s=NOW_S, key=KEY)[22:-32] == payload
        )


def test_unknown_flag_bits_and_non_boolean_valid_byte_are_rejected() -> None:
    body = bytearray(sign(range_())[:-32])
    body[38] = 2  # valid must be 0 or 1
    rejected_as(bytes(body) + codec.compute_mac(KEY, bytes(body)), Rejection.OUT_OF_RANGE)
    body = bytearray(sign(peer_state())[:-32])
    body[-1] |= 0x80  # an unknown PEER_STATE flag bit
    rejected_as(bytes(body) + codec.compute_mac(KEY, bytes(body)), Rejection.OUT_OF_RANGE)


def test_mac_on_a_copy_of_a_keyed_hmac_is_the_one_shot_hmac_sha256_and_leaves_it_keyed() -> None:
    keyed = codec.keyed_mac(KEY)
    for message in (b"", b"GD" + bytes(60), bytes(range(200))):
        expected = hmac.new(KEY, message, hashlib.sha256).digest()
        assert codec.mac_with(keyed, message) == expected  # and again: the template is not consumed
        assert codec.mac_with(keyed, message) == expected == codec.compute_mac(KEY, message)
    assert codec.mac_with(codec.keyed_mac(OTHER_KEY), b"x") != codec.mac_with(keyed, b"x")
