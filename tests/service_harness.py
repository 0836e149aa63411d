"""Shared by the service tests (not a test module): guardian services against mock PX4 vehicles.

* ``ServiceThread``: one ``GuardianService`` on its own event loop in its own thread (so freezing its loop
  does not freeze the mock, and the services do not share a loop with each other).
* the scripted world (``sitl.world.scripted``) on the test's loop sends the ranges, Target 1 and, for a
  lone service, plays its peer.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.statemachine import MissionState
from companion.flight.frames import MissionFrame
from companion.flight.service import GuardianService, ServiceConfig, ServiceResult
from companion.links import Kind, LinkKeys
from companion.links.operator_socket import send_command, socket_path
from companion.mission import Mission, load_mission
from sitl.mock_autopilot import GeodeticPoint
from sitl.world.scripted import FeedFaults, GuardianSlot, ScriptedWorld

__all__ = ["FeedFaults", "GuardianSlot", "ScriptedWorld"]
from sitl.mock_autopilot.testing import free_udp_ports

KEY = bytes(range(32))
KEYS = LinkKeys.single(KEY)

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


def test_mission(*extra: str, ports: list[int] | None = None) -> Mission:
    """The test mission on free link ports (pass ``ports``, 6 of them, when several missions must not
    collide: ports from separate ``free_udp_ports`` calls can repeat)."""
    ports = ports if ports is not None else free_udp_ports(6)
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


def echoes(slot: GuardianSlot, state: MissionState) -> bool:
    """The slot's echo peer would mirror ``state``: the world's latest PEER_STATE from the service says it
    (a test that silences the echo peer between sorties waits for this before letting it talk again)."""
    got = slot.peer_sock.latest(Kind.PEER_STATE) if slot.peer_sock is not None else None
    return got is not None and got.payload.mission_state == int(state)


def horizontal_distance_m(a: np.ndarray, b: np.ndarray) -> float:
    return math.hypot(float(a[0] - b[0]), float(a[1] - b[1]))
