"""Turns the state machine's ``VehicleCommand`` of each tick into autopilot calls (asyncio shell).

A change of command starts one transition task (arm + take off, OFFBOARD, HOLD, LAND, RTL) so the control
loop never waits on a mode change; a failed transition is logged and retried every ``retry_s`` while the
command stays the same (e.g. HOLD after the autopilot link comes back). In OFFBOARD every tick streams the
safety-filtered velocity setpoint and kicks the watchdog; every tick beats the watchdog's heartbeat.

The offboard stream is ours to end. MAVSDK re-sends the last setpoint at 20 Hz, and PX4 falls back into
OFFBOARD on it once a failsafe that took the vehicle out of OFFBOARD clears (see
``companion.flight.autopilot``). So:

* leaving OFFBOARD for HOLD/LAND/RTL first zeroes the setpoint (while the vehicle is still in OFFBOARD),
  then commands the mode, and once telemetry shows it ends the stream (``stop_offboard_stream``: no mode
  command); the watchdog stays armed after the last setpoint until telemetry shows the vehicle out of
  OFFBOARD or the zero setpoint is confirmed sent, so a failed zeroing or a stalled loop is still caught;
* RELEASE (a takeover: the pilot, a GCS or PX4's own failsafe has the vehicle) ends the stream at once
  and commands nothing, ever: no setpoint, no mode change, and OFFBOARD is never requested again by this
  object until the state machine asks for it in a new sortie;
* NONE (on the ground) ends a stream still running.

A mode command is never sent over a mode someone else chose: each attempt (the retries of a failed
transition included: a lost ack, then the pilot's switch, then our retry would take the vehicle back) first
checks that the reported mode is one this commander asked for since a mode was last confirmed, or the mode
the transition started from; otherwise it withholds the command (a "command_withheld" event) and waits for
the state machine, which sees the takeover and releases the vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable
from typing import Any

from companion.core.statemachine import MODE_OF_COMMAND, TAKEOFF_DONE_MODE, VehicleCommand
from companion.flight.autopilot import (
    HOLD,
    LAND,
    OFFBOARD,
    RETURN_TO_LAUNCH,
    AutopilotAdapter,
    AutopilotError,
)
from companion.flight.watchdog import SetpointWatchdog

Vector3 = tuple[float, float, float]


class VehicleCommander:
    def __init__(
        self,
        adapter: AutopilotAdapter,
        watchdog: SetpointWatchdog,
        *,
        takeoff_altitude_m: float,
        retry_s: float,
        on_event: Callable[..., Any] = lambda name, **fields: None,
    ) -> None:
        self.adapter = adapter
        self.watchdog = watchdog
        self.takeoff_altitude_m = takeoff_altitude_m
        self.retry_s = retry_s
        self.on_event = on_event
        self.command = VehicleCommand.NONE
        self.setpoints_sent = 0
        self.setpoint_errors = 0
        self.last_setpoint_sent_wall_s: float | None = None
        self.last_setpoint_sent_monotonic_s: float | None = None
        self._setpoint: tuple[Vector3, float] = ((0.0, 0.0, 0.0), 0.0)
        self._transition: asyncio.Task[None] | None = None
        self._zero_sent = False  # the zero setpoint went out after the last flown setpoint
        self._own_modes: set[str] = set()  # the modes asked for since one was last confirmed

    # ---- per tick ----------------------------------------------------------------------------------
    async def apply(self, command: VehicleCommand, velocity_ned_m_s: Vector3 | None, yaw_deg: float) -> bool:
        """Apply this tick's command; returns True when a setpoint went out this tick."""
        return self.apply_now(command, velocity_ned_m_s, yaw_deg)

    def apply_now(self, command: VehicleCommand, velocity_ned_m_s: Vector3 | None, yaw_deg: float) -> bool:
        """``apply`` without awaiting: transitions start as tasks, the setpoint goes to MAVSDK at once
        (so a tick can run inside a datagram callback). Needs a running event loop."""
        self.watchdog.heartbeat()
        if velocity_ned_m_s is not None:
            self._setpoint = (velocity_ned_m_s, yaw_deg)
        if command is not self.command:
            previous, self.command = self.command, command
            if command is VehicleCommand.RELEASE and self.adapter.offboard_streaming:
                with contextlib.suppress(AutopilotError):  # at once, in this tick (the task retries)
                    self._end_stream()
            self._start_transition(command, previous)
        if command is not VehicleCommand.OFFBOARD or velocity_ned_m_s is None:
            if self.stream_harmless:
                self.watchdog.disarm()
            return False
        try:
            self.adapter.set_velocity_ned_now(velocity_ned_m_s, yaw_deg)  # no executor hop (latency)
        except AutopilotError as error:
            self.setpoint_errors += 1
            self.on_event("setpoint_error", error=str(error))
            return False
        self._zero_sent = False
        self.setpoints_sent += 1
        self.last_setpoint_sent_monotonic_s = time.monotonic()
        self.last_setpoint_sent_wall_s = time.time()
        self.watchdog.kick()
        return True

    @property
    def stream_harmless(self) -> bool:
        """Nothing flies the last setpoint: no stream, the zero setpoint confirmed sent, or telemetry shows
        the vehicle out of OFFBOARD. Until then the watchdog stays armed."""
        a = self.adapter
        return not a.offboard_streaming or self._zero_sent or a.flight_mode != OFFBOARD

    def _end_stream(self) -> None:
        try:
            self.adapter.stop_offboard_stream()
        except AutopilotError as error:
            self.on_event("stream_stop_failed", error=str(error))
            raise
        self.on_event("offboard_stream_stopped", command=self.command.value)

    # ---- transitions -------------------------------------------------------------------------------
    def _start_transition(self, command: VehicleCommand, previous: VehicleCommand) -> None:
        if self._transition is not None and not self._transition.done():
            self._transition.cancel()
        action = self._action_for(command)
        self._transition = None
        target = MODE_OF_COMMAND.get(command)
        if target is not None:
            self._own_modes.add(target)
            if command is VehicleCommand.TAKEOFF:
                self._own_modes.add(TAKEOFF_DONE_MODE)  # PX4 holds by itself at the altitude
        if action is not None:
            started_in = self.adapter.flight_mode
            self._transition = asyncio.get_running_loop().create_task(
                self._retrying(command, action, started_in), name=f"command-{command.value}"
            )
        self.on_event("command", command=command.value, previous=previous.value)

    def _action_for(self, command: VehicleCommand) -> Callable[[], Awaitable[None]] | None:
        a = self.adapter

        async def leave_offboard_then(call: Callable[[], Awaitable[None]], mode: str) -> None:
            # While we stream, the vehicle may be in OFFBOARD whatever telemetry says: the reported mode
            # lags a mode change by up to a HEARTBEAT period (1 s on PX4), so a HOLD reported just after
            # OFFBOARD was entered is the old HOLD. Zero and command the mode anyway (both harmless if
            # the vehicle is already there); the mode command's acknowledgement is the confirmation. A
            # zeroing that fails is retried only while telemetry shows OFFBOARD (the watchdog stays armed
            # until the vehicle is out of it: ``stream_harmless``).
            streaming = a.offboard_streaming
            if streaming:
                try:
                    await a.set_velocity_ned((0.0, 0.0, 0.0), self._setpoint[1])
                    self._zero_sent = True
                except AutopilotError:
                    if a.flight_mode == OFFBOARD:
                        raise
            if streaming or a.flight_mode != mode:
                await call()
            await a.wait_for_mode(mode)
            self._own_modes = {mode}
            if a.offboard_streaming:  # out of OFFBOARD for good: nothing left for PX4 to fall back on
                self._end_stream()

        async def end_stream() -> None:
            self._end_stream()

        if command is VehicleCommand.TAKEOFF:
            return self._takeoff
        if command is VehicleCommand.OFFBOARD:

            async def start_offboard() -> None:
                await a.start_offboard(*self._setpoint)
                self._own_modes = {OFFBOARD}

            return start_offboard
        if command is VehicleCommand.HOLD:
            return lambda: leave_offboard_then(a.hold, HOLD)
        if command is VehicleCommand.LAND:
            return lambda: leave_offboard_then(a.land, LAND)
        if command is VehicleCommand.RTL:
            return lambda: leave_offboard_then(a.return_to_launch, RETURN_TO_LAUNCH)
        if a.offboard_streaming:  # RELEASE or NONE: end the stream, no mode change
            return end_stream
        return None  # nothing to do

    async def _takeoff(self) -> None:
        a = self.adapter
        await a.set_takeoff_altitude(self.takeoff_altitude_m)
        if not a.armed:
            await a.arm()
        await a.takeoff()

    async def _retrying(
        self, command: VehicleCommand, action: Callable[[], Awaitable[None]], started_in: str | None
    ) -> None:
        attempt = 0
        while self.command is command:
            attempt += 1
            mode = self.adapter.flight_mode
            ours = mode is None or mode == started_in or mode in self._own_modes
            if MODE_OF_COMMAND.get(command) is not None and not (
                ours or (mode == HOLD and self.watchdog.tripped)  # the watchdog's HOLD is ours too
            ):
                self.on_event("command_withheld", command=command.value, attempt=attempt, mode=mode)
                await asyncio.sleep(self.retry_s)
                continue
            try:
                await action()
            except AutopilotError as error:
                self.on_event("command_failed", command=command.value, attempt=attempt, error=str(error))
                await asyncio.sleep(self.retry_s)
                continue
            self.on_event("command_done", command=command.value, attempt=attempt)
            return

    @property
    def transition_busy(self) -> bool:
        return self._transition is not None and not self._transition.done()

    async def leave_safe(self) -> str:
        """Shutdown: leave the vehicle holding (or landing/returning if it is); returns what it did."""
        if self._transition is not None and not self._transition.done():
            self._transition.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._transition
        self.watchdog.disarm()
        a = self.adapter
        mode = a.flight_mode
        if self.command is VehicleCommand.RELEASE:
            with contextlib.suppress(AutopilotError):
                a.stop_offboard_stream()
            return "released to the pilot: nothing commanded"
        if not a.armed:
            return "on the ground, disarmed"
        # The reported mode lags our own commands by up to a HEARTBEAT period: a HOLD reported while we
        # stream setpoints is the HOLD before our OFFBOARD showed, not a hold the vehicle is in.
        streaming = self.command is VehicleCommand.OFFBOARD or a.offboard_streaming
        if mode in (LAND, RETURN_TO_LAUNCH) or (mode == HOLD and not streaming):
            return f"left in {mode}"
        try:
            if mode == OFFBOARD or streaming:
                await a.set_velocity_ned((0.0, 0.0, 0.0), self._setpoint[1])
            await a.hold()
        except AutopilotError as error:
            return f"HOLD failed on shutdown ({error}); PX4's offboard-loss failsafe will act"
        return "commanded HOLD"
