"""Wire format of every Guardian link datagram: fixed struct layouts, versioned, HMAC-SHA256 signed.

Layout (network byte order, see ``docs/range-feed.md`` for a byte-by-byte example)::

    header  22 bytes  magic "GD" | version u8 | kind u8 | sender_id u16 | sequence u64 | timestamp_s f64
    payload fixed size per kind (PAYLOAD_FORMATS)
    mac     32 bytes  HMAC-SHA256(key, header + payload)

``timestamp_s`` is the sender's wall clock (Unix seconds) when it signed the datagram. Payload times
(``range_time_s``, ``fix_time_s``...) are on the same clock. This module only packs and unpacks; checking a
datagram (MAC, replay, age, value ranges) is ``companion.links.validate``.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass
from enum import IntEnum

MAGIC = b"GD"
VERSION = 1
HEADER = struct.Struct("!2sBBHQd")
MAC_SIZE = 32
FLAG_RANGE_VALID = 0x01
FLAG_ENGAGEMENT_AUTHORISED = 0x02


KNOWN_PEER_FLAGS = FLAG_RANGE_VALID | FLAG_ENGAGEMENT_AUTHORISED


class FieldError(ValueError):
    """A payload field whose raw value has no meaning (an unknown flag bit, a boolean byte not 0/1)."""

    def __init__(self, field: str, value: object) -> None:
        super().__init__(f"{field} = {value!r}")
        self.field = field


class Kind(IntEnum):
    PEER_STATE = 1
    PING = 2
    PONG = 3
    TARGET1 = 4
    RANGE = 5
    MISSION = 6  # the sender's mission fingerprint, per section (peer link)
    OPERATOR_COMMAND = 7  # the ground link: ground station -> service (operator key)
    OPERATOR_ACK = 8  # the ground link: service -> ground station (operator key)


Vector3 = tuple[float, float, float]


@dataclass(frozen=True)
class PeerState:
    """A guardian's own state for its peer; positions in the mission frame (NED, metres)."""

    position_ned_m: Vector3
    velocity_ned_m_s: Vector3
    attitude_deg: Vector3  # roll, pitch, yaw
    range_m: float  # own range to Target 2 (NaN allowed only when range_valid is False)
    range_time_s: float  # sender wall clock of that range measurement
    orbit_phase_rad: float
    orbit_step: int
    mission_state: int  # companion.core.statemachine.MissionState value
    desired_state: int  # the state this guardian would move to if its peer agreed
    zone: int  # companion.core.statemachine.Zone value
    range_valid: bool
    engagement_authorised: bool


@dataclass(frozen=True)
class Ping:
    nonce: int


@dataclass(frozen=True)
class Pong:
    nonce: int
    origin_time_s: float  # t1: the PING's header timestamp, echoed
    receive_time_s: float  # t2: responder's wall clock when the PING arrived
    transmit_time_s: float  # t3: responder's wall clock when the PONG was sent


@dataclass(frozen=True)
class Target1:
    position_ned_m: Vector3
    velocity_ned_m_s: Vector3
    fix_time_s: float


@dataclass(frozen=True)
class Range:
    """Range from this guardian's sensor to Target 2."""

    range_m: float
    measured_time_s: float
    valid: bool  # False: the sensor has no return (range_m is then ignored)
    quality: int  # 0..100 percent, sensor-defined confidence


FINGERPRINT_SLOTS = 16  # MissionDigest carries this many per-section fingerprints (unused slots: 0)


@dataclass(frozen=True)
class MissionDigest:
    """A guardian's mission, one 64-bit fingerprint per section (``companion.mission.section_fingerprints``):
    the peers compare them before take-off. A kind of its own, so the other layouts (and range-feed
    drivers written against docs/range-feed.md) are unchanged; a guardian that predates it rejects it as an
    unknown kind, and one that has it never hears the other's digest and never takes off with it."""

    sections: tuple[int, ...]  # FINGERPRINT_SLOTS of them


# OPERATOR_COMMAND.command and OPERATOR_ACK.command codes (companion.links.operator_socket.COMMANDS)
OPERATOR_COMMAND_CODES: dict[str, int] = {"start": 1, "abort": 2, "engage": 3, "status": 4}
OPERATOR_COMMAND_NAMES: dict[int, str] = {v: k for k, v in OPERATOR_COMMAND_CODES.items()}


@dataclass(frozen=True)
class OperatorCommand:
    """An operator command for one drone over the ground link. ``command_id`` is the same in every
    re-send of one command (the service applies it once and acknowledges each copy)."""

    drone_id: int  # the drone it is for (a command for another drone is refused)
    command: int  # OPERATOR_COMMAND_CODES
    command_id: int


@dataclass(frozen=True)
class OperatorAck:
    """A service's answer to one OperatorCommand copy: what it did and the state it is in now."""

    drone_id: int
    command: int
    command_id: int
    accepted: bool
    mission_state: int  # companion.core.statemachine.MissionState value
    zone: int  # companion.core.statemachine.Zone value


Payload = PeerState | Ping | Pong | Target1 | Range | MissionDigest | OperatorCommand | OperatorAck

PAYLOAD_FORMATS: dict[Kind, struct.Struct] = {
    Kind.PEER_STATE: struct.Struct("!3d3d3ddddIBBBB"),
    Kind.PING: struct.Struct("!Q"),
    Kind.PONG: struct.Struct("!Qddd"),
    Kind.TARGET1: struct.Struct("!3d3dd"),
    Kind.RANGE: struct.Struct("!ddBB"),
    Kind.MISSION: struct.Struct(f"!{FINGERPRINT_SLOTS}Q"),
    Kind.OPERATOR_COMMAND: struct.Struct("!HBQ"),
    Kind.OPERATOR_ACK: struct.Struct("!HBQBBB"),
}
KIND_OF: dict[type, Kind] = {
    PeerState: Kind.PEER_STATE,
    Ping: Kind.PING,
    Pong: Kind.PONG,
    Target1: Kind.TARGET1,
    Range: Kind.RANGE,
    MissionDigest: Kind.MISSION,
    OperatorCommand: Kind.OPERATOR_COMMAND,
    OperatorAck: Kind.OPERATOR_ACK,
}
KIND_OF_CODE: dict[int, Kind] = {k.value: k for k in Kind}  # Kind(code) without the enum call
DATAGRAM_SIZE: dict[Kind, int] = {k: HEADER.size + f.size + MAC_SIZE for k, f in PAYLOAD_FORMATS.items()}
MIN_DATAGRAM_SIZE = min(DATAGRAM_SIZE.values())
MAX_DATAGRAM_SIZE = max(DATAGRAM_SIZE.values())


@dataclass(frozen=True)
class Header:
    version: int
    kind: int
    sender_id: int
    sequence: int
    timestamp_s: float


@dataclass(frozen=True)
class Datagram:
    header: Header
    payload: Payload


def _payload_fields(payload: Payload) -> tuple:
    if isinstance(payload, PeerState):
        flags = (FLAG_RANGE_VALID if payload.range_valid else 0) | (
            FLAG_ENGAGEMENT_AUTHORISED if payload.engagement_authorised else 0
        )
        return (
            *payload.position_ned_m,
            *payload.velocity_ned_m_s,
            *payload.attitude_deg,
            payload.range_m,
            payload.range_time_s,
            payload.orbit_phase_rad,
            payload.orbit_step,
            payload.mission_state,
            payload.desired_state,
            payload.zone,
            flags,
        )
    if isinstance(payload, Ping):
        return (payload.nonce,)
    if isinstance(payload, Pong):
        return (payload.nonce, payload.origin_time_s, payload.receive_time_s, payload.transmit_time_s)
    if isinstance(payload, Target1):
        return (*payload.position_ned_m, *payload.velocity_ned_m_s, payload.fix_time_s)
    if isinstance(payload, Range):
        return (payload.range_m, payload.measured_time_s, 1 if payload.valid else 0, payload.quality)
    if isinstance(payload, MissionDigest):
        if len(payload.sections) != FINGERPRINT_SLOTS:
            raise TypeError(f"MissionDigest needs {FINGERPRINT_SLOTS} sections, got {len(payload.sections)}")
        return payload.sections
    if isinstance(payload, OperatorCommand):
        return (payload.drone_id, payload.command, payload.command_id)
    if isinstance(payload, OperatorAck):
        return (
            payload.drone_id,
            payload.command,
            payload.command_id,
            1 if payload.accepted else 0,
            payload.mission_state,
            payload.zone,
        )
    raise TypeError(f"not a link payload: {type(payload).__name__}")


def _payload_from_fields(kind: Kind, f: tuple) -> Payload:
    if kind is Kind.PEER_STATE:
        if f[16] & ~KNOWN_PEER_FLAGS:
            raise FieldError("flags", f[16])
        return PeerState(
            position_ned_m=f[0:3],
            velocity_ned_m_s=f[3:6],
            attitude_deg=f[6:9],
            range_m=f[9],
            range_time_s=f[10],
            orbit_phase_rad=f[11],
            orbit_step=f[12],
            mission_state=f[13],
            desired_state=f[14],
            zone=f[15],
            range_valid=bool(f[16] & FLAG_RANGE_VALID),
            engagement_authorised=bool(f[16] & FLAG_ENGAGEMENT_AUTHORISED),
        )
    if kind is Kind.PING:
        return Ping(nonce=f[0])
    if kind is Kind.PONG:
        return Pong(nonce=f[0], origin_time_s=f[1], receive_time_s=f[2], transmit_time_s=f[3])
    if kind is Kind.TARGET1:
        return Target1(position_ned_m=f[0:3], velocity_ned_m_s=f[3:6], fix_time_s=f[6])
    if kind is Kind.MISSION:
        return MissionDigest(sections=tuple(f))
    if kind is Kind.OPERATOR_COMMAND:
        return OperatorCommand(drone_id=f[0], command=f[1], command_id=f[2])
    if kind is Kind.OPERATOR_ACK:
        if f[3] not in (0, 1):
            raise FieldError("accepted", f[3])
        return OperatorAck(f[0], f[1], f[2], accepted=f[3] == 1, mission_state=f[4], zone=f[5])
    if f[2] not in (0, 1):
        raise FieldError("valid", f[2])
    return Range(range_m=f[0], measured_time_s=f[1], valid=f[2] == 1, quality=f[3])


def keyed_mac(key: bytes) -> hmac.HMAC:
    """HMAC-SHA256 keyed with ``key``, nothing hashed yet: a receiver keeps one per key and MACs each
    datagram on a copy of it (:func:`mac_with`), which skips the key schedule (half the cost)."""
    return hmac.new(key, digestmod=hashlib.sha256)


def mac_with(keyed: hmac.HMAC, signed_part: bytes) -> bytes:
    """HMAC-SHA256 of ``signed_part`` under the key of ``keyed`` (left as it was)."""
    mac = keyed.copy()
    mac.update(signed_part)
    return mac.digest()


def compute_mac(key: bytes, signed_part: bytes) -> bytes:
    return mac_with(keyed_mac(key), signed_part)


def encode(payload: Payload, *, sender_id: int, sequence: int, timestamp_s: float, key: bytes) -> bytes:
    """Pack and sign one datagram; ``struct.error``/``TypeError`` on a payload that cannot be packed."""
    kind = KIND_OF[type(payload)]
    body = HEADER.pack(MAGIC, VERSION, kind, sender_id, sequence, timestamp_s) + PAYLOAD_FORMATS[kind].pack(
        *_payload_fields(payload)
    )
    return body + compute_mac(key, body)


def decode_header(data: bytes) -> Header:
    """The header of ``data`` (which must be at least ``HEADER.size`` long); magic is not checked here."""
    _magic, version, kind, sender_id, sequence, timestamp_s = HEADER.unpack_from(data)
    return Header(version, kind, sender_id, sequence, timestamp_s)


def decode_payload(kind: Kind, data: bytes) -> Payload:
    """The payload of a datagram whose size matches ``DATAGRAM_SIZE[kind]``; ``FieldError`` on bad flags."""
    return _payload_from_fields(kind, PAYLOAD_FORMATS[kind].unpack_from(data, HEADER.size))
