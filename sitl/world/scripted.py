"""A scripted world for guardian services on one machine (tests, benchmarks): no physics of its own.

For every guardian (a ``GuardianSlot``: its mission, its mock vehicle) it sends signed RANGE datagrams
(true distance from the mock vehicle's true position to a fixed Target 2, plus 5 cm noise) and TARGET1
broadcasts (Target 1 still); for a guardian without a real peer it plays the peer ("echo peer": it mirrors
the service's own state/desire/zone and mission fingerprint back, sits opposite the guardian on the Ω1
circle about Target 1 and reports its own range), so the agreement rule lets a lone service through the
ladder. ``FeedFaults`` switch each feed off or corrupt it per guardian. ``on_range_sent(drone_id,
monotonic_s)`` sees each RANGE. The full world (Target 2 flying in, interception) is the dry run's.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.flight.frames import MissionFrame
from companion.links import Clocks, Kind, LinkKeys, PeerState, Range, Signer, Target1, open_endpoint
from companion.links.endpoint import LinkEndpoint
from companion.links.validate import ValidatorConfig, peer_link_config
from companion.mission import Mission
from sitl.mock_autopilot import MockVehicle

TARGET2_NED_M = np.array([70.0, 50.0, -10.0])  # ~86 m from Target 1: zone Ω1, far beyond z3 = 30 m


@dataclass
class FeedFaults:
    range_silent: bool = False  # no RANGE datagrams at all (feed dead)
    range_offset_m: float = 0.0  # added to the true range (a bias the estimator cannot explain)
    range_value_m: float | None = None  # send this range instead (e.g. beyond max_range_m)
    target1_silent: bool = False
    target1_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # where Target 1 says it is
    peer_silent: bool = False  # the echo peer stops talking


@dataclass
class GuardianSlot:
    drone_id: int
    mission: Mission
    vehicle: MockVehicle
    echo_peer: bool
    faults: FeedFaults = field(default_factory=FeedFaults)
    range_sock: LinkEndpoint | None = None
    target1_sock: LinkEndpoint | None = None
    peer_sock: LinkEndpoint | None = None
    echoed_digest_seq: int = -1  # the service's last MissionDigest echoed back


class ScriptedWorld:
    """The in-test world for one or two guardians (see the module docstring)."""

    def __init__(
        self,
        slots: list[GuardianSlot],
        keys: LinkKeys,
        rate_hz: float = 10.0,
        seed: int = 0,
        on_range_sent: Callable[[int, float], None] | None = None,
    ) -> None:
        self.slots = slots
        self.keys = keys
        self.target2_ned_m = TARGET2_NED_M.copy()  # a test may move it
        self.on_range_sent = on_range_sent
        self.period_s = 1.0 / rate_hz
        self.rng = np.random.default_rng(seed)
        self.clocks = Clocks()
        self._task: asyncio.Task[None] | None = None

    def _frame(self, mission: Mission) -> MissionFrame:
        o = mission.mission.origin
        return MissionFrame(o.lat_deg, o.lon_deg, o.alt_m)

    def truth_ned_m(self, slot: GuardianSlot) -> np.ndarray:
        t = slot.vehicle.truth()
        return self._frame(slot.mission).to_ned_m(t.latitude_deg, t.longitude_deg, t.altitude_amsl_m)

    async def start(self) -> ScriptedWorld:
        for slot in self.slots:
            links, row = slot.mission.links, slot.drone_id - 1
            no_check = ValidatorConfig(self.keys, frozenset(), frozenset())
            slot.range_sock = await open_endpoint(
                ("127.0.0.1", 0),
                no_check,
                Signer(100 + slot.drone_id, self.keys),
                remote=("127.0.0.1", links.range_ports[row]),
            )
            slot.target1_sock = await open_endpoint(
                ("127.0.0.1", 0),
                no_check,
                Signer(200, self.keys),
                remote=("127.0.0.1", links.target1_ports[row]),
            )
            if slot.echo_peer:
                other = 1 - row
                slot.peer_sock = await open_endpoint(
                    ("127.0.0.1", links.peer_ports[other]),
                    peer_link_config(self.keys, slot.drone_id),
                    Signer(3 - slot.drone_id, self.keys),
                    remote=("127.0.0.1", links.peer_ports[row]),
                )
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for slot in self.slots:
            for sock in (slot.range_sock, slot.target1_sock, slot.peer_sock):
                if sock is not None:
                    sock.close()

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        next_s = loop.time()
        while True:
            for slot in self.slots:
                self._send(slot)
            next_s += self.period_s
            await asyncio.sleep(max(0.0, next_s - loop.time()))

    def _range_m(self, position_ned_m: np.ndarray) -> float:
        return float(np.linalg.norm(self.target2_ned_m - position_ned_m) + self.rng.normal(0.0, 0.05))

    def _send(self, slot: GuardianSlot) -> None:
        now = self.clocks.wall_s()
        f = slot.faults
        position = self.truth_ned_m(slot)
        if not f.range_silent and slot.range_sock is not None:
            value = (
                f.range_value_m if f.range_value_m is not None else self._range_m(position) + f.range_offset_m
            )
            slot.range_sock.send(Range(value, now, True, 100))
            if self.on_range_sent is not None:
                self.on_range_sent(slot.drone_id, time.monotonic())
        if not f.target1_silent and slot.target1_sock is not None:
            slot.target1_sock.send(Target1(f.target1_ned_m, (0.0, 0.0, 0.0), now))
        if slot.echo_peer and not f.peer_silent and slot.peer_sock is not None:
            self._echo(slot, position, now)

    def _echo(self, slot: GuardianSlot, position: np.ndarray, now: float) -> None:
        assert slot.peer_sock is not None
        digest = slot.peer_sock.latest(Kind.MISSION)  # the same mission: its own fingerprint back
        if digest is not None and digest.datagram.header.sequence != slot.echoed_digest_seq:
            slot.echoed_digest_seq = digest.datagram.header.sequence
            slot.peer_sock.send(digest.payload)
        got = slot.peer_sock.latest(Kind.PEER_STATE)
        if got is None:
            return
        theirs: PeerState = got.payload  # the service's own state, echoed back
        # the anti-synchronised partner: opposite the guardian on the Ω1 circle about Target 1
        r1 = slot.mission.control.r1_m
        away = position[:2].copy()
        norm = float(np.linalg.norm(away))
        unit = away / norm if norm > 0.5 else np.array([0.0, 1.0])
        mirror = np.array([-r1 * unit[0], -r1 * unit[1], position[2]])
        slot.peer_sock.send(
            PeerState(
                position_ned_m=tuple(float(v) for v in mirror),
                velocity_ned_m_s=(
                    -theirs.velocity_ned_m_s[0],
                    -theirs.velocity_ned_m_s[1],
                    theirs.velocity_ned_m_s[2],
                ),
                attitude_deg=(0.0, 0.0, 0.0),
                range_m=self._range_m(mirror),
                range_time_s=now,
                orbit_phase_rad=theirs.orbit_phase_rad,
                orbit_step=theirs.orbit_step,
                mission_state=theirs.mission_state,
                desired_state=theirs.desired_state,
                zone=theirs.zone,
                range_valid=True,
                engagement_authorised=theirs.engagement_authorised,
            )
        )
