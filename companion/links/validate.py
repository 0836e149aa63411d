"""Checking received datagrams: size, version, kind, MAC, sender, values, timestamp, replay window.

``DatagramValidator.accept`` never raises: every datagram is either returned decoded or counted under one
``Rejection`` reason and dropped. The sequence window is updated only after everything else passed, so a
forged or stale datagram cannot advance it.
"""

from __future__ import annotations

import hmac
import math
from collections import Counter
from dataclasses import dataclass, field
from enum import Enum

from companion.core.statemachine import MissionState, Zone
from companion.links import codec
from companion.links.clock import SYNC_TOLERANCE_S
from companion.links.codec import (
    OPERATOR_COMMAND_NAMES,
    Datagram,
    Kind,
    MissionDigest,
    OperatorAck,
    OperatorCommand,
    PeerState,
    Ping,
    Pong,
    Range,
    Target1,
)
from companion.links.keys import LinkKeys

GROUND_SENDER_ID = 250  # the ground station's sender id on the ground link


class Rejection(Enum):
    WRONG_SIZE = "wrong_size"
    BAD_MAGIC = "bad_magic"
    UNKNOWN_VERSION = "unknown_version"
    UNKNOWN_KIND = "unknown_kind"
    BAD_MAC = "bad_mac"
    UNEXPECTED_SENDER = "unexpected_sender"
    UNEXPECTED_KIND = "unexpected_kind"
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    STALE_TIMESTAMP = "stale_timestamp"
    FUTURE_TIMESTAMP = "future_timestamp"
    REPLAYED = "replayed"
    SEQUENCE_TOO_OLD = "sequence_too_old"
    INTERNAL_ERROR = "internal_error"


@dataclass(frozen=True)
class ValueLimits:
    max_abs_position_m: float = 50_000.0
    max_speed_m_s: float = 150.0
    max_range_m: float = 20_000.0
    max_abs_angle_deg: float = 360.0
    max_abs_phase_rad: float = 1_000.0
    max_state_code: int = max(MissionState)
    max_zone_code: int = max(Zone)


@dataclass(frozen=True)
class ValidatorConfig:
    keys: LinkKeys
    allowed_senders: frozenset[int]
    allowed_kinds: frozenset[Kind]
    max_age_s: float = 1.0  # how far the header timestamp may lag our wall clock
    max_future_s: float = SYNC_TOLERANCE_S  # how far it may lead it (clock disagreement)
    replay_window: int = 64
    limits: ValueLimits = field(default_factory=ValueLimits)


class ReplayWindow:
    """Sliding window over sequence numbers of one sender (RFC 4303 style, ``size`` most recent)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.highest: int | None = None
        self.bitmap = 0  # bit i set: highest - i has been accepted

    def check(self, sequence: int) -> Rejection | None:
        if self.highest is None or sequence > self.highest:
            return None
        offset = self.highest - sequence
        if offset >= self.size:
            return Rejection.SEQUENCE_TOO_OLD
        if self.bitmap >> offset & 1:
            return Rejection.REPLAYED
        return None

    def mark(self, sequence: int) -> None:
        if self.highest is None or sequence > self.highest:
            shift = self.size if self.highest is None else sequence - self.highest
            self.bitmap = ((self.bitmap << shift) | 1) & ((1 << self.size) - 1) if shift < self.size else 1
            self.highest = sequence
        else:
            self.bitmap |= 1 << (self.highest - sequence)


def check_values(payload: codec.Payload, limits: ValueLimits) -> tuple[Rejection, str] | None:
    """A (reason, field) for the first non-finite or out-of-range value, else None."""
    checks: list[tuple[str, tuple[float, ...], float]] = []
    if isinstance(payload, PeerState):
        range_values = (payload.range_m,) if payload.range_valid else ()
        checks = [
            ("position_ned_m", payload.position_ned_m, limits.max_abs_position_m),
            ("velocity_ned_m_s", payload.velocity_ned_m_s, limits.max_speed_m_s),
            ("attitude_deg", payload.attitude_deg, limits.max_abs_angle_deg),
            ("range_m", range_values, limits.max_range_m),
            ("range_time_s", (payload.range_time_s,), math.inf),
            ("orbit_phase_rad", (payload.orbit_phase_rad,), limits.max_abs_phase_rad),
        ]
        if payload.range_valid and payload.range_m < 0:
            return Rejection.OUT_OF_RANGE, "range_m"
        for name, code, top in (
            ("mission_state", payload.mission_state, limits.max_state_code),
            ("desired_state", payload.desired_state, limits.max_state_code),
            ("zone", payload.zone, limits.max_zone_code),
        ):
            if code > top:
                return Rejection.OUT_OF_RANGE, name
    elif isinstance(payload, Target1):
        checks = [
            ("position_ned_m", payload.position_ned_m, limits.max_abs_position_m),
            ("velocity_ned_m_s", payload.velocity_ned_m_s, limits.max_speed_m_s),
            ("fix_time_s", (payload.fix_time_s,), math.inf),
        ]
    elif isinstance(payload, Range):
        if payload.quality > 100:
            return Rejection.OUT_OF_RANGE, "quality"
        checks = [("measured_time_s", (payload.measured_time_s,), math.inf)]
        if payload.valid:
            if not math.isfinite(payload.range_m):
                return Rejection.NON_FINITE, "range_m"
            if not 0.0 <= payload.range_m <= limits.max_range_m:
                return Rejection.OUT_OF_RANGE, "range_m"
    elif isinstance(payload, Pong):
        checks = [
            ("origin_time_s", (payload.origin_time_s,), math.inf),
            ("receive_time_s", (payload.receive_time_s,), math.inf),
            ("transmit_time_s", (payload.transmit_time_s,), math.inf),
        ]
    elif isinstance(payload, OperatorCommand | OperatorAck):
        if payload.command not in OPERATOR_COMMAND_NAMES:
            return Rejection.OUT_OF_RANGE, "command"
        if isinstance(payload, OperatorAck):
            if payload.mission_state > limits.max_state_code:
                return Rejection.OUT_OF_RANGE, "mission_state"
            if payload.zone > limits.max_zone_code:
                return Rejection.OUT_OF_RANGE, "zone"
    elif not isinstance(payload, Ping | MissionDigest):  # their integers have no range to check
        return Rejection.UNKNOWN_KIND, type(payload).__name__
    for name, values, top in checks:  # per field: all finite, then all within the bound
        for v in values:
            if not math.isfinite(v):
                return Rejection.NON_FINITE, name
        for v in values:
            if abs(v) > top:
                return Rejection.OUT_OF_RANGE, name
    return None


class DatagramValidator:
    """Accept or reject raw datagrams for one endpoint; counts every outcome."""

    def __init__(self, config: ValidatorConfig) -> None:
        self.config = config
        self.accepted: Counter[Kind] = Counter()
        self.rejected: Counter[Rejection] = Counter()
        self.last_rejection: dict[Rejection, str] = {}
        self._windows: dict[int, ReplayWindow] = {}
        # one keyed HMAC per accepted key, copied per datagram (codec.mac_with): the same MAC, cheaper
        self._keyed_macs = tuple(codec.keyed_mac(k) for k in config.keys.accepted_keys)

    def _reject(self, reason: Rejection, detail: str) -> None:
        self.rejected[reason] += 1
        self.last_rejection[reason] = detail

    def accept(self, data: bytes, now_wall_s: float) -> Datagram | None:
        """The decoded datagram, or None (counted by reason). Never raises."""
        try:
            return self._accept(data, now_wall_s)
        except Exception as err:  # a bug must not take the link down; count it loudly
            self._reject(Rejection.INTERNAL_ERROR, f"{type(err).__name__}: {err}")
            return None

    def _accept(self, data: bytes, now_wall_s: float) -> Datagram | None:
        cfg = self.config
        size = len(data)
        if not codec.MIN_DATAGRAM_SIZE <= size <= codec.MAX_DATAGRAM_SIZE:
            self._reject(Rejection.WRONG_SIZE, f"{size} bytes")
            return None
        if data[:2] != codec.MAGIC:
            self._reject(Rejection.BAD_MAGIC, repr(bytes(data[:2])))
            return None
        header = codec.decode_header(data)
        if header.version != codec.VERSION:
            self._reject(Rejection.UNKNOWN_VERSION, f"version {header.version}")
            return None
        kind = codec.KIND_OF_CODE.get(header.kind)
        if kind is None:
            self._reject(Rejection.UNKNOWN_KIND, f"kind {header.kind}")
            return None
        if size != codec.DATAGRAM_SIZE[kind]:
            self._reject(
                Rejection.WRONG_SIZE, f"{size} bytes for {kind.name}, not {codec.DATAGRAM_SIZE[kind]}"
            )
            return None
        signed, mac = bytes(data[: -codec.MAC_SIZE]), bytes(data[-codec.MAC_SIZE :])
        if not any(hmac.compare_digest(codec.mac_with(k, signed), mac) for k in self._keyed_macs):
            self._reject(Rejection.BAD_MAC, f"{kind.name} from sender {header.sender_id}")
            return None
        if header.sender_id not in cfg.allowed_senders:
            self._reject(Rejection.UNEXPECTED_SENDER, f"sender {header.sender_id}")
            return None
        if kind not in cfg.allowed_kinds:
            self._reject(Rejection.UNEXPECTED_KIND, kind.name)
            return None
        if not math.isfinite(header.timestamp_s):
            self._reject(Rejection.NON_FINITE, "timestamp_s")
            return None
        lag_s = now_wall_s - header.timestamp_s
        if lag_s > cfg.max_age_s:
            self._reject(Rejection.STALE_TIMESTAMP, f"{lag_s:.3f} s old")
            return None
        if -lag_s > cfg.max_future_s:
            self._reject(Rejection.FUTURE_TIMESTAMP, f"{-lag_s:.3f} s ahead")
            return None
        try:
            payload = codec.decode_payload(kind, data)
        except codec.FieldError as err:
            self._reject(Rejection.OUT_OF_RANGE, f"{kind.name}.{err}")
            return None
        bad = check_values(payload, cfg.limits)
        if bad is not None:
            self._reject(bad[0], f"{kind.name}.{bad[1]}")
            return None
        window = self._windows.get(header.sender_id)
        if window is None:
            window = self._windows[header.sender_id] = ReplayWindow(cfg.replay_window)
        replay = window.check(header.sequence)
        if replay is not None:
            self._reject(replay, f"sequence {header.sequence} from sender {header.sender_id}")
            return None
        window.mark(header.sequence)
        self.accepted[kind] += 1
        return Datagram(header, payload)

    def counters(self) -> dict[str, dict[str, int]]:
        """A JSON-ready snapshot: accepted per kind name, rejected per reason value."""
        return {
            "accepted": {k.name: n for k, n in self.accepted.items()},
            "rejected": {r.value: n for r, n in self.rejected.items()},
        }


def peer_link_config(keys: LinkKeys, peer_id: int, **options: object) -> ValidatorConfig:
    """The peer link: PEER_STATE, PING/PONG and MISSION from the other guardian only."""
    kinds = frozenset({Kind.PEER_STATE, Kind.PING, Kind.PONG, Kind.MISSION})
    return ValidatorConfig(keys, frozenset({peer_id}), kinds, **options)  # type: ignore[arg-type]


def target1_config(keys: LinkKeys, sender_id: int, **options: object) -> ValidatorConfig:
    """The Target-1 broadcast: TARGET1 from its broadcaster only."""
    return ValidatorConfig(keys, frozenset({sender_id}), frozenset({Kind.TARGET1}), **options)  # type: ignore[arg-type]


def range_feed_config(keys: LinkKeys, sender_id: int, **options: object) -> ValidatorConfig:
    """The range feed: RANGE from this guardian's sensor driver only."""
    return ValidatorConfig(keys, frozenset({sender_id}), frozenset({Kind.RANGE}), **options)  # type: ignore[arg-type]


def ground_link_config(operator_keys: LinkKeys, **options: object) -> ValidatorConfig:
    """A service's ground port: OPERATOR_COMMAND from the ground station only, checked with the operator
    key only (the drones' link key signs nothing the ground link accepts, and the reverse)."""
    kinds = frozenset({Kind.OPERATOR_COMMAND})
    return ValidatorConfig(operator_keys, frozenset({GROUND_SENDER_ID}), kinds, **options)  # type: ignore[arg-type]


def ground_ack_config(
    operator_keys: LinkKeys, drone_ids: frozenset[int], **options: object
) -> ValidatorConfig:
    """The ground station: OPERATOR_ACK from the drones it commands, checked with the operator key."""
    kinds = frozenset({Kind.OPERATOR_ACK})
    return ValidatorConfig(operator_keys, drone_ids, kinds, **options)  # type: ignore[arg-type]
