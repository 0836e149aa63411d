"""The takeover matrix at the level of the service, against the in-process mock PX4 through real MAVSDK.

Every airborne state (TAKEOFF climbing, PROTECT, MONITOR, TAKEDOWN, INTERCEPTED, RETURN, drone 1's staggered
hold, ABORT with RTL) x every mode a pilot's RC switch, a GCS or PX4 itself switches to (POSCTL, ALTCTL,
MANUAL, STABILIZED, HOLD, RTL, LAND): each mock vehicle has an RC link (``Faults(rc_present=True)``, as PX4
needs for the manual modes) and the pilot moves its mode switch to the cell's mode (the mock's
``Commander.rc_switch``, a user's mode request with PX4's checks); the service must release the vehicle:
from the moment it has seen the takeover the mock receives no mode command and no setpoint (MAVSDK's
re-send included), and the flight log has a "takeover" event naming the
mode (read right after the cell). The cells whose mode is the very one the service commands (HOLD in
INTERCEPTED and in the staggered hold, RTL in RETURN and in ABORT/RTL) are no takeover (see
``companion.core.statemachine``): the service carries on.

To stay fast the eight states run at once (one mock vehicle, one service thread each) and each service flies
its seven sorties one after another: between two cells the test puts the vehicle back on the ground,
disarmed (the mock's airframe and commander, in process), the pilot puts the switch back in Hold, and sends
`start` again; the service is kept
running between sorties (its end-of-mission exit is switched off). The states beyond PROTECT are reached by
steering the facts the state machine sees (the zone, the closest range), the state machine's entry rules
being tested in tests/test_statemachine.py; what is under test here is the shell: the reported mode, the
command applied, the commander, the offboard stream and the flight log.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from service_harness import (
    KEYS,
    GuardianSlot,
    ScriptedWorld,
    ServiceThread,
    echoes,
    home_for,
    socket_dir,
    test_mission,
    wait_for,
)

from companion.core.statemachine import (
    MODE_OF_COMMAND,
    TAKEOVER_MODES,
    FailsafeReason,
    MissionState,
    VehicleCommand,
    Zone,
)
from companion.flight import service as service_module
from companion.flight.flightlog import read_log
from companion.flight.service import ServiceConfig
from sitl.mock_autopilot import Faults, FlightMode, MockFleet, MockVehicle, VehicleConfig
from sitl.mock_autopilot.commander import CommandResult
from sitl.mock_autopilot.dynamics import AirframeState
from sitl.mock_autopilot.testing import free_udp_ports

pytestmark = pytest.mark.slow

S = MissionState
MOCK_MODE = {
    name: FlightMode.RTL if name == "RETURN_TO_LAUNCH" else FlightMode[name] for name in TAKEOVER_MODES
}
MODE_COMMANDS = frozenset({17, 20, 21, 22, 176, 400})  # LOITER_UNLIM, RTL, LAND, TAKEOFF, DO_SET_MODE, ARM


@dataclass
class Column:
    """One state of the matrix: its service, vehicle, the facts steered and the mode commands seen."""

    name: str
    drone_id: int
    overrides: tuple[str, ...]
    guardian: ServiceThread | None = None
    slot: GuardianSlot | None = None
    log_path: Path | None = None
    steer: dict[str, Any] = dataclasses.field(default_factory=dict)
    mode_commands: list[tuple[float, int]] = dataclasses.field(default_factory=list)

    @property
    def service(self) -> service_module.GuardianService:
        assert self.guardian is not None
        return self.guardian.service

    @property
    def vehicle(self) -> MockVehicle:
        assert self.slot is not None
        return self.slot.vehicle

    def reported(self) -> str | None:
        return self.service.adapter.flight_mode

    def state(self) -> MissionState:
        assert self.guardian is not None
        return self.guardian.state


COLUMNS = (
    Column("TAKEOFF", 2, ("flight.takeoff_altitude_m=6.0",)),
    Column("PROTECT", 2, ()),
    Column("MONITOR", 2, ()),
    Column("TAKEDOWN", 2, ()),
    Column("INTERCEPTED", 2, ("flight.intercepted_hold_s=600.0",)),
    Column("RETURN", 2, ("flight.intercepted_hold_s=0.2",)),
    Column("STAGGERED_HOLD", 1, ("flight.intercepted_hold_s=0.2",)),
    Column("ABORT_RTL", 2, ('flight.abort_action="rtl"',)),
)


def steer(column: Column) -> None:
    """The state machine sees the column's steered facts (zone, closest range) instead of the world's."""
    service = column.service
    step = service.machine.step

    def steered(facts):  # type: ignore[no-untyped-def]
        changes = dict(column.steer)
        return step(dataclasses.replace(facts, **changes) if changes else facts)

    service.machine.step = steered  # type: ignore[method-assign]
    service._mission_ended = lambda: ""  # type: ignore[method-assign]  # keep flying sorties


def record_mode_commands(column: Column) -> None:
    """Every mode (or arming) command the mock receives, with its time on the vehicle clock."""
    vehicle = column.vehicle
    on_command, set_mode = vehicle._on_command, vehicle._set_mode

    def counting_command(msg):  # type: ignore[no-untyped-def]
        if msg.command in MODE_COMMANDS and msg.target_system == vehicle.system_id:
            column.mode_commands.append((vehicle.now_s(), int(msg.command)))
        return on_command(msg)

    def counting_set_mode(main, sub):  # type: ignore[no-untyped-def]
        column.mode_commands.append((vehicle.now_s(), -1))
        return set_mode(main, sub)

    vehicle._on_command = counting_command  # type: ignore[method-assign]
    vehicle._set_mode = counting_set_mode  # type: ignore[method-assign]


async def until(column: Column, predicate: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
    def describe() -> object:
        service = column.service
        return (column.reported(), service._applied_command, column.vehicle.truth().mode, service.status())

    await wait_for(predicate, timeout_s, f"{column.name}: {what}", describe)


async def reach(column: Column) -> None:
    """Fly the column's state, its commanded mode confirmed in telemetry."""
    c = column
    if c.name == "TAKEOFF":
        await until(c, lambda: c.state() is S.TAKEOFF and c.reported() == "TAKEOFF", "climbing in TAKEOFF")
        return
    await until(c, lambda: c.state() is S.PROTECT and c.reported() == "OFFBOARD", "PROTECT in OFFBOARD", 30.0)
    if c.name == "PROTECT":
        return
    if c.name == "ABORT_RTL":
        assert (await c.guardian.command("abort"))["ok"]  # type: ignore[union-attr]
        await until(c, lambda: c.state() is S.ABORT and c.reported() == "RETURN_TO_LAUNCH", "ABORT in RTL")
        return
    c.steer["zone"] = Zone.MONITOR if c.name == "MONITOR" else Zone.TAKEDOWN
    if c.name == "MONITOR":
        await until(c, lambda: c.state() is S.MONITOR, "MONITOR")
        return
    await until(c, lambda: c.state() is S.TAKEDOWN, "TAKEDOWN")
    if c.name == "TAKEDOWN":
        return
    c.steer["closest_range_m"] = 0.5  # Target 2 within the capture radius...
    await until(c, lambda: c.service.machine.mem.collapsed, "a range collapse")
    c.steer["closest_range_m"] = math.nan  # ...and then gone: an interception
    await until(c, lambda: c.state() is not S.TAKEDOWN, "an interception")
    c.steer.clear()
    if c.name == "INTERCEPTED":
        await until(c, lambda: c.state() is S.INTERCEPTED and c.reported() == "HOLD", "INTERCEPTED in HOLD")
    elif c.name == "RETURN":
        await until(c, lambda: c.state() is S.RETURN and c.reported() == "RETURN_TO_LAUNCH", "RETURN in RTL")
    else:  # drone 1 holds before its RTL while the peer is near
        await until(
            c,
            lambda: (
                c.state() is S.RETURN
                and c.service._applied_command is VehicleCommand.HOLD
                and c.reported() == "HOLD"
            ),
            "RETURN, holding before the RTL",
        )


def commanded_mode(column: Column) -> str | None:
    applied = column.service._applied_command
    return MODE_OF_COMMAND.get(applied) if applied is not None else None


async def one_cell(column: Column, mode: str) -> None:
    c, vehicle = column, column.vehicle
    assert (await c.guardian.command("start"))["ok"]  # type: ignore[union-attr]
    await until(c, lambda: c.state() is S.PREFLIGHT, "PREFLIGHT")
    await until(c, lambda: echoes(c.slot, S.PREFLIGHT), "the world hearing our PREFLIGHT")  # type: ignore[arg-type]
    c.slot.faults.peer_silent = False  # type: ignore[union-attr]  # the echo peer mirrors the new sortie
    await reach(c)
    takeover = mode != commanded_mode(c)
    before = c.service.decision
    assert before is not None
    injected_s = vehicle.now_s()
    assert move_the_switch(vehicle, MOCK_MODE[mode]) is CommandResult.ACCEPTED
    if not takeover:  # the very mode we command: the service carries on
        await asyncio.sleep(1.5)
        d = c.service.decision
        assert d is not None and d.takeover_mode is None and d.command is not VehicleCommand.RELEASE, d
        assert d.state is before.state, d.reason
        return
    await until(c, lambda: c.service.commander.command is VehicleCommand.RELEASE, "released", 5.0)
    await until(c, lambda: not c.service.adapter.offboard_streaming, "the offboard stream ended", 1.0)
    d = c.service.decision
    assert d is not None and d.takeover_mode == mode and d.failsafe is FailsafeReason.PILOT_TAKEOVER, d
    assert c.service.status()["takeover"] == mode
    await asyncio.sleep(1.0)  # what was already on its way (the mock's loop may lag on a busy machine)
    setpoints, commands = vehicle.setpoints_received, len(c.mode_commands)
    sent = c.service.commander.setpoints_sent
    await asyncio.sleep(1.0)
    late = vehicle.setpoints_received - setpoints
    assert late == 0, f"{late} setpoints reached the vehicle after the takeover"
    assert c.service.commander.setpoints_sent == sent
    assert c.mode_commands[commands:] == [], "mode commands after the takeover"
    assert not c.service.adapter.offboard_streaming
    since = [(e.time_s, e.text) for e in vehicle.events if e.time_s >= injected_s]
    assert vehicle.truth().mode is MOCK_MODE[mode], (
        since,
        [x for x in c.mode_commands if x[0] >= injected_s],
    )
    assert c.log_path is not None
    logged = [r for r in read_log(c.log_path) if r.get("event") == "takeover"]
    assert logged and logged[-1]["mode"] == mode, logged[-1:]


def move_the_switch(vehicle: MockVehicle, mode: FlightMode) -> CommandResult:
    """The pilot moves the RC mode switch to ``mode``: PX4's ManualControl requests the slot's mode."""
    vehicle.faults.rc_mode = mode.name
    now_s = vehicle.now_s()
    outcome = vehicle.commander.rc_switch(now_s, vehicle.airframe, vehicle.conditions(now_s))
    assert outcome is not None
    return outcome[0]


async def back_on_the_ground(column: Column) -> None:
    """The next sortie: the mock vehicle on the ground at home, disarmed; the service ready for `start`."""
    c, vehicle = column, column.vehicle
    c.steer.clear()
    # the echo peer only mirrors us: silent, so that its echo of our last state (ABORT) cannot pull the
    # next sortie back into ABORT (a real peer is started too)
    c.slot.faults.peer_silent = True  # type: ignore[union-attr]
    vehicle.airframe = AirframeState(position_ned_m=np.zeros(3))
    vehicle.commander.disarm(vehicle.now_s(), vehicle.airframe)
    assert move_the_switch(vehicle, FlightMode.HOLD) is CommandResult.ACCEPTED  # armable, no manual mode
    adapter = c.service.adapter
    await until(
        c, lambda: not adapter.armed and adapter.telemetry.value("landed_state") == "ON_GROUND", "disarmed"
    )
    if c.state() not in (S.IDLE, S.LANDED, S.ABORT, S.FAILSAFE):
        assert (await c.guardian.command("abort"))["ok"]  # type: ignore[union-attr]
    await until(c, lambda: c.state() in (S.IDLE, S.LANDED, S.ABORT, S.FAILSAFE), "a state that takes `start`")
    await until(
        c, lambda: "landed and disarmed" in c.service.decision.reason or c.state() is S.LANDED, "landed"
    )
    peer_timeout_s = c.service.mission.failsafe.peer_timeout_s
    await until(c, lambda: c.service._ages()["peer"] > peer_timeout_s, "the echo peer silent")


async def run_column(column: Column) -> list[str]:
    problems = []
    for mode in TAKEOVER_MODES:
        try:
            await one_cell(column, mode)
        except AssertionError as error:
            problems.append(f"{column.name} x {mode}: {error}")
        try:
            await back_on_the_ground(column)
        except AssertionError as error:
            problems.append(f"{column.name}: cannot start the next sortie: {error}")
            break
    return problems


async def test_takeover_matrix_of_the_service(tmp_path, monkeypatch) -> None:
    # drone 1 holds before its RTL for as long as its cells take
    monkeypatch.setattr(service_module, "RETURN_CLEAR_M", 1e6)
    monkeypatch.setattr(service_module, "RETURN_WAIT_MAX_S", 1e6)
    n = len(COLUMNS)
    ports = free_udp_ports(7 * n)
    columns = [dataclasses.replace(c, steer={}, mode_commands=[]) for c in COLUMNS]
    # link timeouts and the setpoint watchdog's deadline at 1 s: eight services, their MAVSDK clients and
    # their world share one interpreter and two cores, and a loop stalled past 0.25 s there (it happened on
    # a quiet machine) trips the watchdog into FAILSAFE before a cell's state is reached; neither the links
    # nor the watchdog are under test here (tests/test_watchdog.py, tests/test_service_authority_cases.py)
    timeouts = (
        "failsafe.peer_timeout_s=1.0", "failsafe.range_timeout_s=1.0", "flight.watchdog_deadline_s=1.0",
    )  # fmt: skip
    missions = [
        test_mission(*timeouts, *c.overrides, ports=ports[6 * i : 6 * i + 6]) for i, c in enumerate(columns)
    ]
    client_ports = ports[6 * n :]
    configs = [
        VehicleConfig(
            instance=i,
            home=home_for(m, (0.0, 0.0)),
            bind_port=0,
            remote_port=port,
            faults=Faults(rc_present=True),
        )
        for i, (m, port) in enumerate(zip(missions, client_ports, strict=True))
    ]
    with socket_dir() as sockets:
        async with MockFleet(configs) as fleet:
            for c, m, config in zip(columns, missions, configs, strict=True):
                c.slot = GuardianSlot(c.drone_id, m, fleet.vehicle(config.system_id), echo_peer=True)
                record_mode_commands(c)
            world = await ScriptedWorld([c.slot for c in columns if c.slot], KEYS).start()
            for c, m, port in zip(columns, missions, client_ports, strict=True):
                c.log_path = tmp_path / f"{c.name}.jsonl"
                url = f"udpin://127.0.0.1:{port}"
                c.guardian = ServiceThread(
                    ServiceConfig(m, c.drone_id, url, KEYS, sockets / c.name, c.log_path)
                )
                steer(c)
            try:
                for c in columns:
                    assert c.guardian is not None
                    c.guardian.start()
                await wait_for(lambda: all(c.service.ticks > 0 for c in columns), 30.0, "services ticking")
                results = await asyncio.gather(*(run_column(c) for c in columns))
            finally:
                for c in columns:
                    if c.guardian is not None:
                        await asyncio.to_thread(c.guardian.stop)
                await world.stop()
    problems = [p for column_problems in results for p in column_problems]
    assert not problems, "\n".join(problems)
