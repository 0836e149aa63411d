"""The vehicle commander (``companion.flight.vehicle_commander``) against a fake adapter, pure asyncio:
leaving OFFBOARD while telemetry still reports the mode before it, and the shutdown (``leave_safe``): what
it leaves the vehicle doing, from the mode telemetry reports and what the commander itself is doing."""

from __future__ import annotations

import pytest

from companion.core.statemachine import VehicleCommand
from companion.flight.autopilot import HOLD, LAND, OFFBOARD, RETURN_TO_LAUNCH
from companion.flight.vehicle_commander import VehicleCommander


class FakeAdapter:
    """The adapter's surface leave_safe uses: the reported mode, armed, the stream, HOLD and setpoints."""

    def __init__(self, flight_mode: str, *, streaming: bool, armed: bool = True) -> None:
        self.flight_mode, self.offboard_streaming, self.armed = flight_mode, streaming, armed
        self.calls: list[str] = []

    async def set_velocity_ned(self, velocity_ned_m_s: tuple[float, float, float], yaw_deg: float) -> None:
        self.calls.append(f"setpoint {velocity_ned_m_s}")

    async def hold(self) -> None:
        self.calls.append("hold")

    def stop_offboard_stream(self) -> None:
        self.calls.append("stop stream")
        self.offboard_streaming = False

    async def wait_for_mode(self, mode: str) -> None:
        assert self.flight_mode == mode  # the stale report satisfies it at once


class FakeWatchdog:
    tripped = False

    def disarm(self) -> None:
        pass

    def heartbeat(self) -> None:
        pass


async def test_leaving_offboard_with_a_stale_hold_report_zeroes_commands_hold_then_ends_the_stream() -> None:
    """Found in CI: a HOLD failsafe just after OFFBOARD was entered, telemetry still showing the take-off's
    HOLD: the commander took HOLD as done, sent neither the zero setpoint nor the HOLD, ended the stream,
    and PX4's offboard-loss failsafe flew the vehicle home."""
    adapter = FakeAdapter(HOLD, streaming=True)
    c = commander(adapter, VehicleCommand.OFFBOARD)
    c.apply_now(VehicleCommand.HOLD, None, 0.0)
    assert c._transition is not None
    await c._transition
    assert adapter.calls == ["setpoint (0.0, 0.0, 0.0)", "hold", "stop stream"]


def commander(adapter: FakeAdapter, command: VehicleCommand) -> VehicleCommander:
    c = VehicleCommander(adapter, FakeWatchdog(), takeoff_altitude_m=5.0, retry_s=0.1)  # type: ignore[arg-type]
    c.command = command
    return c


async def test_a_stale_hold_report_while_streaming_still_zeroes_and_holds() -> None:
    """Found in CI: SIGTERM just after OFFBOARD was entered, telemetry still showing the take-off's HOLD
    (HEARTBEAT comes at 1 Hz): the service said "left in HOLD", stopped, and PX4's offboard-loss failsafe
    flew the vehicle home. A HOLD reported while we stream is not believed."""
    adapter = FakeAdapter(HOLD, streaming=True)
    done = await commander(adapter, VehicleCommand.OFFBOARD).leave_safe()
    assert done == "commanded HOLD" and adapter.calls == ["setpoint (0.0, 0.0, 0.0)", "hold"]


@pytest.mark.parametrize("mode", [HOLD, LAND, RETURN_TO_LAUNCH])
async def test_a_vehicle_already_holding_landing_or_returning_is_left_so(mode: str) -> None:
    adapter = FakeAdapter(mode, streaming=False)
    done = await commander(adapter, VehicleCommand.RTL if mode != HOLD else VehicleCommand.HOLD).leave_safe()
    assert done == f"left in {mode}" and adapter.calls == []


async def test_offboard_is_zeroed_then_held() -> None:
    adapter = FakeAdapter(OFFBOARD, streaming=True)
    assert await commander(adapter, VehicleCommand.OFFBOARD).leave_safe() == "commanded HOLD"
    assert adapter.calls == ["setpoint (0.0, 0.0, 0.0)", "hold"]


async def test_a_released_vehicle_gets_nothing_but_the_end_of_the_stream() -> None:
    adapter = FakeAdapter("POSCTL", streaming=True)
    done = await commander(adapter, VehicleCommand.RELEASE).leave_safe()
    assert done.startswith("released") and adapter.calls == ["stop stream"]


async def test_on_the_ground_disarmed_nothing_is_commanded() -> None:
    adapter = FakeAdapter(HOLD, streaming=False, armed=False)
    assert await commander(adapter, VehicleCommand.NONE).leave_safe() == "on the ground, disarmed"
    assert adapter.calls == []
