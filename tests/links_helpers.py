"""Shared builders for the link tests (not a test module)."""

from __future__ import annotations

from companion.links import codec
from companion.links.codec import Kind, PeerState, Range, Target1
from companion.links.keys import LinkKeys
from companion.links.validate import DatagramValidator, ValidatorConfig

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
NOW_S = 1_765_000_000.0
ALL_KINDS = frozenset(Kind)


def validator(
    senders: frozenset[int] = frozenset({2}), kinds: frozenset[Kind] = ALL_KINDS, keys: LinkKeys | None = None
) -> DatagramValidator:
    return DatagramValidator(
        ValidatorConfig(keys=keys or LinkKeys.single(KEY), allowed_senders=senders, allowed_kinds=kinds)
    )


def peer_state(**changes: object) -> PeerState:
    fields: dict[str, object] = dict(
        position_ned_m=(10.0, -5.0, -20.0),
        velocity_ned_m_s=(1.0, 2.0, -0.5),
        attitude_deg=(1.5, -2.0, 90.0),
        range_m=42.5,
        range_time_s=NOW_S - 0.02,
        orbit_phase_rad=1.25,
        orbit_step=17,
        mission_state=3,
        desired_state=4,
        zone=2,
        range_valid=True,
        engagement_authorised=False,
    )
    fields.update(changes)
    return PeerState(**fields)  # type: ignore[arg-type]


def target1(**changes: object) -> Target1:
    fields: dict[str, object] = dict(
        position_ned_m=(100.0, 50.0, -30.0), velocity_ned_m_s=(3.0, 0.0, 0.0), fix_time_s=NOW_S - 0.1
    )
    fields.update(changes)
    return Target1(**fields)  # type: ignore[arg-type]


def range_(**changes: object) -> Range:
    fields: dict[str, object] = dict(range_m=37.25, measured_time_s=NOW_S - 0.01, valid=True, quality=90)
    fields.update(changes)
    return Range(**fields)  # type: ignore[arg-type]


def sign(
    payload: codec.Payload, *, sender: int = 2, seq: int = 1, ts: float = NOW_S, key: bytes = KEY
) -> bytes:
    return codec.encode(payload, sender_id=sender, sequence=seq, timestamp_s=ts, key=key)
