"""Shared by the service tests (not a test module): guardian services against mock PX4 vehicles.

* ``ServiceThread``: one ``GuardianService`` on its own event loop in its own thread (so freezing its loop
  does not freeze the mock, and the services do not share a loop with each other).
* ``ScriptedWorld``: the in-test world on the test's loop. For every guardian it sends signed RANGE
  datagrams (true distance from the mock vehicle's true position to a fixed Target 2, plus noise) and
  TARGET1 broadcasts; for a guardian without a real peer it plays the peer ("echo peer": it mirrors the
  service's own state/desire/zone back, flies the mirror image of the guardian about Target 1's virtual
  point and reports its own range), so the agreement rule lets a lone service through the ladder.
  ``faults`` switches each feed off or corrupts it per guardian.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.frames import MissionFrame
from companion.links import Clocks, Kind, LinkKeys, PeerState, Range, Signer, Target1, open_endpoint
from companion.links.endpoint import LinkEndpoint
from companion.links.validate import ValidatorConfig, peer_link_config
from companion.mission import Mission, load_mission
from companion.operator import send_command, socket_path
from companion.service import GuardianService, ServiceConfig, ServiceResult
from companion.statemachine import MissionState
from sitl.mock_autopilot import GeodeticPoint, MockVehicle
from sitl.mock_autopilot.testing import free_udp_ports

KEY = bytes(range(32))
KEYS = LinkKeys.single(KEY)
TARGET2_NED_M = np.array([40.0, 30.0, -10.0])  # ~50 m from Target 1: zone Ω1 (beyond z3 = 30 m)

TEST_OVERRIDES = (
    "mission.rate_hz=10.0",
    'mission.engagement="auto"',
    "flight.takeoff_altitude_m=3.0",
    'flight.abort_action="land"',
    "flight.command_retry_s=0.5",
    "control.height_above_target1_m=4.0",
    "control.r1_m=4.0",
    "safety.altitude_floor_m=2.0",
    "target1.speed_m_s=0.0",
)


def test_mission(*extra: str) -> Mission:
    ports = free_udp_ports(6)
    links = (
        f"links.peer_ports=[{ports[0]},{ports[1]}]",
        f"links.range_ports=[{ports[2]},{ports[3]}]",
        f"links.target1_ports=[{ports[4]},{ports[5]}]",
    )
    return load_mission("realistic", [*TEST_OVERRIDES, *links, *extra])


test_mission.__test__ = False  # type: ignore[attr-defined]  # not a test


def home_for(mission: Mission, north_east_m: tuple[float, float]) -> GeodeticPoint:
    o = mission.mission.origin
    lat, lon, alt = MissionFrame(o.lat_deg, o.lon_deg, o.alt_m).to_geodetic(
        [north_east_m[0], north_east_m[1], 0.0]
    )
    return GeodeticPoint(float(lat), float(lon), float(alt))


@contextlib.contextmanager
def socket_dir() -> Iterator[Path]:
    base = Path(tempfile.mkdtemp(prefix="gsv"))  # short: Unix socket paths are limited to 107 bytes
    try:
        yield base / "run"
    finally:
        shutil.rmtree(base, ignore_errors=True)


class ServiceThread:
    def __init__(self, config: ServiceConfig) -> None:
        self.service = GuardianService(config)
        self.config = config
        self.result: ServiceResult | None = None
        self.error: BaseException | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._main, name=f"guardian-{config.drone_id}", daemon=True)

    def _main(self) -> None:
        async def body() -> None:
            self.loop = asyncio.get_running_loop()
            self._ready.set()
            self.result = await self.service.run()

        try:
            asyncio.run(body())
        except BaseException as error:  # reported by the test
            self.error = error
        finally:
            self._ready.set()

    def start(self) -> ServiceThread:
        self._thread.start()
        self._ready.wait(5.0)
        return self

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout_s: float = 15.0) -> ServiceResult | None:
        if self._thread.is_alive() and self.loop is not None:
            self.service.request_stop(self.loop, "test teardown")
        self._thread.join(timeout_s)
        return self.result

    async def join(self, timeout_s: float) -> ServiceResult | None:
        await asyncio.to_thread(self._thread.join, timeout_s)
        return self.result

    async def command(self, command: str) -> dict[str, Any]:
        assert self.config.socket_dir is not None
        path = socket_path(self.config.socket_dir, self.config.drone_id)
        return await asyncio.to_thread(send_command, path, command, self.config.drone_id)

    @property
    def state(self) -> MissionState:
        d = self.service.decision
        return d.state if d is not None else MissionState.IDLE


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


class ScriptedWorld:
    """The in-test world for one or two guardians (see the module docstring)."""

    def __init__(self, slots: list[GuardianSlot], rate_hz: float = 10.0, seed: int = 0) -> None:
        self.slots = slots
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
            no_check = ValidatorConfig(KEYS, frozenset(), frozenset())
            slot.range_sock = await open_endpoint(
                ("127.0.0.1", 0),
                no_check,
                Signer(100 + slot.drone_id, KEYS),
                remote=("127.0.0.1", links.range_ports[row]),
            )
            slot.target1_sock = await open_endpoint(
                ("127.0.0.1", 0), no_check, Signer(200, KEYS), remote=("127.0.0.1", links.target1_ports[row])
            )
            if slot.echo_peer:
                other = 1 - row
                slot.peer_sock = await open_endpoint(
                    ("127.0.0.1", links.peer_ports[other]),
                    peer_link_config(KEYS, slot.drone_id),
                    Signer(3 - slot.drone_id, KEYS),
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
        return float(np.linalg.norm(TARGET2_NED_M - position_ned_m) + self.rng.normal(0.0, 0.05))

    def _send(self, slot: GuardianSlot) -> None:
        now = self.clocks.wall_s()
        f = slot.faults
        position = self.truth_ned_m(slot)
        if not f.range_silent and slot.range_sock is not None:
            value = (
                f.range_value_m if f.range_value_m is not None else self._range_m(position) + f.range_offset_m
            )
            slot.range_sock.send(Range(value, now, True, 100))
        if not f.target1_silent and slot.target1_sock is not None:
            slot.target1_sock.send(Target1(f.target1_ned_m, (0.0, 0.0, 0.0), now))
        if slot.echo_peer and not f.peer_silent and slot.peer_sock is not None:
            self._echo(slot, position, now)

    def _echo(self, slot: GuardianSlot, position: np.ndarray, now: float) -> None:
        assert slot.peer_sock is not None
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


async def wait_for(
    predicate: Callable[[], bool], timeout_s: float, what: str, describe: Callable[[], object] | None = None
) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        if loop.time() > deadline:
            detail = f": {describe()}" if describe is not None else ""
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}{detail}")
        await asyncio.sleep(0.05)


def distance_to_orbit_m(world: ScriptedWorld, slot: GuardianSlot) -> float:
    """| |p - c| - r1 | for Target 1's virtual point c (Target 1 is at the origin in these tests)."""
    c = np.array([0.0, 0.0, -slot.mission.control.height_above_target1_m])
    return abs(float(np.linalg.norm(world.truth_ned_m(slot) - c)) - slot.mission.control.r1_m)


def horizontal_distance_m(a: np.ndarray, b: np.ndarray) -> float:
    return math.hypot(float(a[0] - b[0]), float(a[1] - b[1]))
