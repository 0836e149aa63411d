"""Helpers for tests and benchmarks that drive the mock: free loopback ports, fleet configs on them."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import os
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator
from types import ModuleType
from typing import TypeVar

from sitl.dryrun.ports import PortReservation
from sitl.mock_autopilot.commander import CommandResult, FlightMode, Outcome, Setpoint
from sitl.mock_autopilot.fleet import MockFleet
from sitl.mock_autopilot.vehicle import MockVehicle, VehicleConfig

T = TypeVar("T")


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports free on 127.0.0.1 right now, below the kernel's ephemeral range.

    Below it, because the mocks, MAVSDK and the world bind port 0 after these are chosen: a port-0 bind
    can be handed a port just released from the ephemeral range, and the later bind of the chosen port
    then fails with "Address already in use" (two CI failures). Same picking as the dry run's ports."""
    reservation = PortReservation(count)
    reservation.release()
    return reservation.ports


def loopback_configs(count: int, **overrides: object) -> Iterator[tuple[VehicleConfig, int]]:
    """``count`` vehicle configs (instances 0..count-1) that each bind a free port and send to a free
    client port; yields (config, client_port). Pass VehicleConfig fields as overrides.

    Both ports of every vehicle are chosen in one go (held open together, so all are distinct): with the
    mock binding port 0 later, the OS could hand it the client port just released, and the client's own
    bind then failed with "Address already in use" (seen once in CI)."""
    ports = free_udp_ports(2 * count)
    for instance in range(count):
        client_port, bind_port = ports[instance], ports[count + instance]
        fields = {"instance": instance, "bind_port": bind_port, "remote_port": client_port, **overrides}
        yield VehicleConfig(**fields), client_port


class FleetThread:
    """A :class:`MockFleet` on its own event loop in a background thread, for synchronous callers
    (plain pymavlink clients block). ``with FleetThread(configs) as fleet: fleet.vehicle(1).truth()``.
    Reading truth and assigning ``vehicle.faults`` fields from the caller's thread is safe (attribute
    reads/writes of immutable snapshots)."""

    def __init__(self, configs: list[VehicleConfig], speed: float = 1.0) -> None:
        self.fleet = MockFleet(configs, speed=speed)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> MockFleet:
        started = threading.Event()
        failure: list[BaseException] = []

        def main() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(self.fleet.start())
            except BaseException as error:  # reported to the caller below
                failure.append(error)
                started.set()
                loop.close()
                return
            started.set()
            loop.run_forever()
            loop.run_until_complete(self.fleet.stop())
            loop.close()

        self._thread = threading.Thread(target=main, name="mock-fleet", daemon=True)
        self._thread.start()
        if not started.wait(10.0):
            raise TimeoutError("mock fleet did not start within 10 s")
        if failure:
            raise failure[0]
        return self.fleet

    def call(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on the fleet's loop and return its result (for anything not thread-safe)."""
        assert self._loop is not None
        future: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            try:
                future.set_result(fn())
            except BaseException as error:
                future.set_exception(error)

        self._loop.call_soon_threadsafe(run)
        return future.result(10.0)

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10.0)


def mavutil_v2() -> ModuleType:
    """pymavlink's mavutil switched to MAVLink 2 (whatever was imported before)."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("common")
    return mavutil


class PlainClient:
    """A minimal blocking pymavlink GCS/companion: listens on ``udpin:127.0.0.1:port`` like MAVSDK does and
    answers the address it hears from. Only COMMAND_LONG, SET_POSITION_TARGET_LOCAL_NED and the
    parameter messages are sent."""

    def __init__(self, port: int, target_system: int = 1, source_system: int = 245) -> None:
        mavutil = mavutil_v2()
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=source_system, source_component=191
        )
        self.target_system = target_system
        self.m = mavutil.mavlink

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> PlainClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def recv(self, kinds: str | list[str], timeout_s: float = 3.0, condition: Callable | None = None):
        """Next message of ``kinds`` from our target (None on timeout)."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=kinds, blocking=True, timeout=left)
            if msg is None:
                return None
            if msg.get_srcSystem() == self.target_system and (condition is None or condition(msg)):
                return msg
        return None

    def drain(self) -> int:
        """Discard everything queued on the socket (a client that did not read for a while would
        otherwise find the kernel buffer full and the answers it waits for dropped)."""
        count = 0
        while self.conn.recv_match(blocking=False) is not None:
            count += 1
        return count

    def command(self, command: int, *params: float, timeout_s: float = 1.5, confirmation: int = 0):
        """Send COMMAND_LONG; the COMMAND_ACK result, or None if none came."""
        self.drain()
        p = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(self.target_system, 1, command, confirmation, *p)
        ack = self.recv("COMMAND_ACK", timeout_s, lambda a: a.command == command)
        return None if ack is None else ack.result

    def set_mode(self, main: int, sub: int = 0, timeout_s: float = 1.5):
        base = self.m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return self.command(self.m.MAV_CMD_DO_SET_MODE, base, main, sub, timeout_s=timeout_s)

    def velocity(self, north: float, east: float, down: float, yaw_rad: float = 0.0) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, self.target_system, 1, self.m.MAV_FRAME_LOCAL_NED, 0b0000_1001_1100_0111,
            0, 0, 0, north, east, down, 0, 0, 0, yaw_rad, 0,
        )

    def position(self, north: float, east: float, down: float, yaw_rad: float = 0.0) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, self.target_system, 1, self.m.MAV_FRAME_LOCAL_NED, 0b0000_1001_1111_1000,
            north, east, down, 0, 0, 0, 0, 0, 0, yaw_rad, 0,
        )

    def heartbeat(self, timeout_s: float = 3.0):
        return self.recv("HEARTBEAT", timeout_s)

    def custom_mode(self, timeout_s: float = 3.0) -> tuple[int, int, bool] | None:
        """(main, sub, armed) from the next HEARTBEAT."""
        self.drain()
        hb = self.heartbeat(timeout_s)
        if hb is None:
            return None
        armed = bool(hb.base_mode & self.m.MAV_MODE_FLAG_SAFETY_ARMED)
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF, armed


@contextlib.asynccontextmanager
async def manual_vehicle(**overrides: object) -> AsyncIterator[InProcessPilot]:
    """One vehicle of a manual (stepped) fleet on loopback, and an :class:`InProcessPilot` to fly it
    in-process (no client, deterministic). Pass VehicleConfig fields as overrides."""
    (config, _), = loopback_configs(1, **overrides)
    async with MockFleet([config], manual=True) as fleet:
        yield InProcessPilot(fleet, fleet.vehicles[0])


class InProcessPilot:
    """Commands a vehicle of a manual fleet as a MAVLink client would, calling its commander directly,
    and steps the fleet's clock (setpoints at ``SETPOINT_RATE_HZ`` while streaming)."""

    SETPOINT_RATE_HZ = 20.0

    def __init__(self, fleet: MockFleet, vehicle: MockVehicle) -> None:
        self.fleet = fleet
        self.vehicle = vehicle
        self.setpoint: Setpoint | None = None  # streamed while not None

    @property
    def now_s(self) -> float:
        return self.fleet.clock.now_s()

    def _call(self, name: str, *args: object) -> Outcome:
        v = self.vehicle
        now = self.now_s
        return getattr(v.commander, name)(*args, now, v.airframe, v.conditions(now))

    def arm(self) -> Outcome:
        return self._call("arm")

    def takeoff(self) -> Outcome:
        return self._call("takeoff")

    def set_mode(self, mode: FlightMode) -> Outcome:
        return self._call("set_mode", mode)

    def step(self, seconds: float) -> None:
        """Advance ``seconds`` of vehicle time, sending the current setpoint at the stream rate."""
        period = 1.0 / self.SETPOINT_RATE_HZ
        end = self.now_s + seconds
        while self.now_s < end - 1e-9:
            if self.setpoint is not None:
                self.vehicle.commander.on_setpoint(self.setpoint, self.now_s)
            self.fleet.step(min(period, end - self.now_s))

    def step_until(self, predicate: Callable[[], bool], timeout_s: float, what: str = "condition") -> float:
        """Step in ticks until ``predicate()``; the vehicle time it took. AssertionError on timeout."""
        start = self.now_s
        while not predicate():
            if self.now_s - start > timeout_s:
                raise AssertionError(f"{what} not reached in {timeout_s} s; truth {self.vehicle.truth()}")
            self.step(self.fleet.tick_s)
        return self.now_s - start

    def take_off_and_hold(self) -> None:
        assert self.arm()[0] is CommandResult.ACCEPTED
        assert self.takeoff()[0] is CommandResult.ACCEPTED
        self.step_until(lambda: self.vehicle.commander.mode is FlightMode.HOLD, 20.0, "takeoff complete")
        self.step(1.0)

    def fly_offboard(self, velocity_ned_m_s: tuple[float, float, float], seconds: float) -> None:
        """Stream ``velocity_ned_m_s``, switch to OFFBOARD, fly ``seconds``."""
        self.setpoint = Setpoint(velocity_ned_m_s=velocity_ned_m_s)
        self.step(0.2)
        assert self.set_mode(FlightMode.OFFBOARD)[0] is CommandResult.ACCEPTED
        self.step(seconds)
