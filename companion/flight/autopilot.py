"""Autopilot adapter: PX4 through MAVSDK 4 (``mavsdk.asyncio``), as Guardian needs it.

One reader task per telemetry stream keeps a timestamped latest-value cache (position, velocity, flight
mode, armed, landed state, battery, health, GPS), converted at this edge into plain Guardian dataclasses so
nothing above this module sees a MAVSDK type. The attitude is polled instead
(:meth:`AutopilotAdapter.attitude`, MAVSDK's own latest value): PX4 streams it at 50 Hz or more, and each
subscribed message is a callback from MAVSDK's thread into Python that takes the GIL and wakes the event
loop, competing with the control loop (its setpoint call) for the interpreter; nothing needs its age.
Commands (arm, take off, offboard, hold, land, RTL) raise :class:`AutopilotError`, whose message names the
action and MAVSDK's result.

The telemetry flight mode is the truth about the vehicle's mode; MAVSDK's local ``offboard.is_active()`` is
only what MAVSDK believes it asked for. Command acks can arrive before the heartbeat that shows the new mode,
so every mode change here waits for telemetry to show it (:meth:`AutopilotAdapter.wait_for_mode`).

MAVSDK re-sends the last offboard setpoint at 20 Hz by itself: if the caller hangs, the vehicle keeps flying
its last command. The service therefore runs its own setpoint watchdog (``companion.flight.watchdog``) on top.

That re-send also outlives OFFBOARD: PX4's failsafe framework takes the offboard-loss action as a mode
fallback whose condition clears when setpoints arrive again (``Failsafe::checkModeFallback`` and the
fallback's ``checkFailsafe`` at the end of ``Failsafe::checkStateAndMode`` in
src/modules/commander/failsafe/failsafe.cpp; ``FailsafeBase::checkFailsafe`` removes an action on the
"invalid -> valid" transition and ``FailsafeBase::removeAction`` drops a ``WhenConditionClears`` one, in
src/modules/commander/failsafe/framework.cpp), and the user's intended mode is still OFFBOARD: a vehicle
PX4 took out of OFFBOARD on a lost stream falls back into OFFBOARD on the next setpoint, and flies it.
:meth:`AutopilotAdapter.stop_offboard_stream` ends MAVSDK's re-send without a mode command (MAVSDK's
``offboard.stop()`` also commands HOLD: ``OffboardImpl::stop`` in src/mavsdk/plugins/offboard/
offboard_impl.cpp, which would override a pilot or PX4's own failsafe).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

from companion.flight.telemetry_cache import LatestValues

# Flight-mode names as Guardian uses them (MAVSDK's FlightMode enum names).
OFFBOARD = "OFFBOARD"
HOLD = "HOLD"
LAND = "LAND"
RETURN_TO_LAUNCH = "RETURN_TO_LAUNCH"
TAKEOFF = "TAKEOFF"


class AutopilotError(Exception):
    """A command or connection to the autopilot failed; the message says which and why."""


@dataclass(frozen=True)
class GlobalPosition:
    latitude_deg: float
    longitude_deg: float
    absolute_altitude_m: float
    relative_altitude_m: float


@dataclass(frozen=True)
class VelocityNed:
    north_m_s: float
    east_m_s: float
    down_m_s: float


@dataclass(frozen=True)
class Attitude:
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


@dataclass(frozen=True)
class Battery:
    remaining_fraction: float
    voltage_v: float


@dataclass(frozen=True)
class GpsInfo:
    num_satellites: int
    fix_type: str  # MAVSDK FixType name: NO_GPS, NO_FIX, FIX_2D, FIX_3D, FIX_DGPS, RTK_FLOAT, RTK_FIXED


@dataclass(frozen=True)
class Health:
    local_position_ok: bool
    global_position_ok: bool
    home_position_ok: bool
    armable: bool


# Stream name -> (subscribe method of TelemetryAsync, converter to a Guardian dataclass or plain value).
def _position(p: Any) -> GlobalPosition:
    return GlobalPosition(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m, p.relative_altitude_m)


def _velocity(v: Any) -> VelocityNed:
    return VelocityNed(v.north_m_s, v.east_m_s, v.down_m_s)


def _attitude(a: Any) -> Attitude:
    return Attitude(a.roll_deg, a.pitch_deg, a.yaw_deg)


def _battery(b: Any) -> Battery:
    remaining = b.remaining_percent
    # MAVSDK 4 reports remaining_percent in 0..100; older bindings used 0..1.
    fraction = remaining / 100.0 if remaining > 1.0 else remaining
    return Battery(fraction, b.voltage_v)


def _health(h: Any) -> Health:
    return Health(h.is_local_position_ok, h.is_global_position_ok, h.is_home_position_ok, h.is_armable)


def _gps_info(g: Any) -> GpsInfo:
    return GpsInfo(int(g.num_satellites), g.fix_type.name)


def _name(enum_value: Any) -> str:
    return enum_value.name


STREAMS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "position": ("subscribe_position", _position),
    "velocity_ned": ("subscribe_velocity_ned", _velocity),
    "flight_mode": ("subscribe_flight_mode", _name),
    "armed": ("subscribe_armed", bool),
    "landed_state": ("subscribe_landed_state", _name),
    "battery": ("subscribe_battery", _battery),
    "health": ("subscribe_health", _health),
    "gps_info": ("subscribe_gps_info", _gps_info),
}


class AutopilotAdapter:
    """One PX4 vehicle over MAVSDK. Use ``async with AutopilotAdapter(url) as autopilot:``."""

    def __init__(self, url: str, *, clock_s: Callable[[], float] = time.monotonic) -> None:
        self.url = url
        self.telemetry = LatestValues(clock_s)
        self._mavsdk: Any = None
        self._system: Any = None
        self._action: Any = None
        self._offboard: Any = None
        self._tel: Any = None
        self._param: Any = None
        self._server_utility: Any = None
        self._offboard_setpoint: Any = None
        self._offboard_class: Any = None
        # MAVSDK holds a setpoint and re-sends it (until stop_offboard_stream)
        self.offboard_streaming = False
        self._readers: list[asyncio.Task[None]] = []

    # ---- connection -------------------------------------------------------------------------------
    async def __aenter__(self) -> AutopilotAdapter:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Open the connection, wait for an autopilot and start one reader task per stream."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.server_utility import ServerUtilityAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self._velocity_ned_yaw = VelocityNedYaw
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as error:
            await self.close()
            raise AutopilotError(f"cannot open autopilot connection {self.url!r}: {error}") from None
        self._system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if self._system is None:
            await self.close()
            raise AutopilotError(f"no autopilot heard on {self.url!r} within {timeout_s:g} s")
        # Plugins first, before we need their data (design.md).
        self._action = ActionAsync(self._system)
        self._offboard_class = OffboardAsync
        self._offboard = OffboardAsync(self._system)
        self._tel = TelemetryAsync(self._system)
        self._param = ParamAsync(self._system)
        self._server_utility = ServerUtilityAsync(self._system)
        for name, (method, convert) in STREAMS.items():
            stream = getattr(self._tel, method)()
            self._readers.append(asyncio.create_task(self._read(name, stream, convert), name=f"tel-{name}"))

    async def _read(self, name: str, stream: AsyncIterator[Any], convert: Callable[[Any], Any]) -> None:
        async for sample in stream:
            self.telemetry.put(name, convert(sample))

    async def close(self) -> None:
        for task in self._readers:
            task.cancel()
        for task in self._readers:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._readers.clear()
        if self._mavsdk is not None:
            mavsdk, self._mavsdk = self._mavsdk, None
            with contextlib.suppress(Exception):
                await mavsdk.destroy()

    async def send_status_text(self, severity: str, text: str) -> None:
        """A STATUSTEXT to the autopilot (and, if PX4 forwards it, to QGroundControl) through MAVSDK's
        server utility; ``severity`` is a ``StatusTextType`` name (INFO, WARNING, CRITICAL, ...)."""
        from mavsdk.asyncio.plugins.server_utility import StatusTextType

        if self._server_utility is None:
            raise AutopilotError("not connected")
        await self._server_utility.send_status_text(StatusTextType[severity], text)

    async def system_id(self) -> int:
        return int(await self._system.get_system_id())

    # ---- parameters (read only) -----------------------------------------------------------------
    async def get_param_float(self, name: str) -> float:
        """Read a REAL32 PX4 parameter; AutopilotError naming it and MAVSDK's result if that fails."""
        return float(await self._get_param(name, self._param.get_param_float))

    async def get_param_int(self, name: str) -> int:
        """Read an INT32 PX4 parameter; AutopilotError naming it and MAVSDK's result if that fails."""
        return int(await self._get_param(name, self._param.get_param_int))

    async def _get_param(self, name: str, getter: Callable[[str], Any]) -> Any:
        try:
            return await getter(name)
        except Exception as error:  # MAVSDK raises ParamError carrying .result (TIMEOUT, WRONG_TYPE...)
            result = getattr(error, "result", None)
            reason = getattr(result, "name", None) or str(error) or type(error).__name__
            raise AutopilotError(f"reading parameter {name} failed: {reason}") from None

    # ---- state from telemetry -------------------------------------------------------------------
    @property
    def flight_mode(self) -> str | None:
        return self.telemetry.value("flight_mode")

    @property
    def armed(self) -> bool:
        return bool(self.telemetry.value("armed", False))

    def flight_mode_now(self) -> str | None:
        """MAVSDK's own latest flight mode, from any thread and without the event loop (the watchdog's
        view while the loop may be frozen; the cache above is filled by the loop's reader tasks)."""
        if self._tel is None:
            return None
        try:
            return str(self._tel._plugin.flight_mode().name)
        except Exception:  # a closed plugin
            return None

    def healthy(self) -> bool:
        """Global and local position, home, and armable: what PX4 needs to fly offboard."""
        health: Health | None = self.telemetry.value("health")
        return bool(
            health
            and health.local_position_ok
            and health.global_position_ok
            and health.home_position_ok
            and health.armable
        )

    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Poll the telemetry cache until ``predicate()``; raise AutopilotError naming ``what`` on timeout."""
        deadline_s = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline_s:
                raise AutopilotError(f"timed out after {timeout_s:g} s waiting for {what}")
            await asyncio.sleep(0.02)

    async def wait_healthy(self, timeout_s: float = 30.0) -> None:
        await self.wait_until(self.healthy, timeout_s, "autopilot health (position, home, armable)")

    async def wait_for_mode(self, mode: str, timeout_s: float = 5.0) -> None:
        await self.wait_until(lambda: self.flight_mode == mode, timeout_s, f"flight mode {mode}")

    # ---- commands -----------------------------------------------------------------------------------
    async def _command(self, what: str, call: Callable[[], Any]) -> None:
        try:
            await call()
        except Exception as error:  # MAVSDK raises ActionError / OffboardError carrying .result
            result = getattr(error, "result", None)
            reason = getattr(result, "name", None) or str(error) or type(error).__name__
            raise AutopilotError(f"{what} failed: {reason}") from None

    async def arm(self) -> None:
        await self._command("arm", self._action.arm)
        await self.wait_until(lambda: self.armed, 5.0, "armed")

    async def disarm(self) -> None:
        await self._command("disarm", self._action.disarm)

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        await self._command("set takeoff altitude", lambda: self._action.set_takeoff_altitude(altitude_m))

    async def takeoff(self) -> None:
        await self._command("takeoff", self._action.takeoff)

    async def hold(self) -> None:
        await self._command("hold", self._action.hold)

    async def land(self) -> None:
        await self._command("land", self._action.land)

    async def return_to_launch(self) -> None:
        await self._command("return to launch", self._action.return_to_launch)

    async def set_velocity_ned(self, velocity_ned_m_s: tuple[float, float, float], yaw_deg: float) -> None:
        """Stream one offboard velocity setpoint (NED, m/s) with a yaw (deg, from north)."""
        setpoint = self._setpoint(velocity_ned_m_s, yaw_deg)
        self.offboard_streaming = True
        await self._command("set velocity setpoint", lambda: self._offboard.set_velocity_ned(setpoint))

    def _setpoint(self, velocity_ned_m_s: tuple[float, float, float], yaw_deg: float) -> Any:
        """MAVSDK's VelocityNedYaw of a finite setpoint; AutopilotError (nothing sent) if it is not."""
        north, east, down = velocity_ned_m_s
        north, east, down = float(north), float(east), float(down)
        finite = math.isfinite(north) and math.isfinite(east) and math.isfinite(down)
        if not (finite and math.isfinite(yaw_deg)):
            raise AutopilotError(f"refusing non-finite setpoint {velocity_ned_m_s!r}, yaw {yaw_deg!r}")
        return self._velocity_ned_yaw(north, east, down, float(yaw_deg))

    def set_velocity_ned_now(self, velocity_ned_m_s: tuple[float, float, float], yaw_deg: float) -> None:
        """The same setpoint without the executor hop of ``mavsdk.asyncio`` (it only queues a message).

        MAVSDK's offboard ``set_velocity_ned`` stores the setpoint and sends it; it does not wait for the
        vehicle, so calling the blocking plugin from the loop thread is short and saves the thread
        hand-off (the control loop's latency path). Raises AutopilotError like the async call.
        """
        setpoint = self._setpoint(velocity_ned_m_s, yaw_deg)
        self.offboard_streaming = True
        try:
            self._offboard._plugin.set_velocity_ned(setpoint)
        except Exception as error:
            result = getattr(error, "result", None)
            reason = getattr(result, "name", None) or str(error) or type(error).__name__
            raise AutopilotError(f"set velocity setpoint failed: {reason}") from None

    async def start_offboard(
        self, velocity_ned_m_s: tuple[float, float, float], yaw_deg: float, stream_first_s: float = 0.5
    ) -> None:
        """Stream a first setpoint, switch to OFFBOARD and wait for telemetry to show it.

        PX4 enters OFFBOARD only once setpoints stream at more than 2 Hz. MAVSDK re-sends the setpoint at
        20 Hz from the moment it is set, so streaming for ``stream_first_s`` before asking is enough.
        """
        await self.set_velocity_ned(velocity_ned_m_s, yaw_deg)
        await asyncio.sleep(stream_first_s)
        await self._command("start offboard", self._offboard.start)
        await self.wait_for_mode(OFFBOARD)

    async def stop_offboard(self) -> None:
        """MAVSDK's offboard stop: ends the re-send AND commands HOLD (see the module docstring); to end
        the stream alone, without a mode command, use :meth:`stop_offboard_stream`."""
        await self._command("stop offboard", self._offboard.stop)

    def stop_offboard_stream(self) -> None:
        """End MAVSDK's re-send of the last setpoint, with no mode command: the offboard plugin instance is
        destroyed (its deinit stops the setpoint timer) and a fresh one, which sends nothing until a
        setpoint is set, takes its place. Synchronous and short; a no-op while nothing streams."""
        if not self.offboard_streaming or self._offboard is None:
            return
        old, self.offboard_streaming = self._offboard, False
        self._offboard = self._offboard_class(self._system)
        try:
            old._plugin.destroy()
        except Exception as error:
            raise AutopilotError(f"stop offboard stream failed: {error}") from None

    def emergency_hold_blocking(self) -> None:
        """From any thread, without the event loop: zero the re-sent setpoint, then command HOLD.

        For the watchdog thread when the control loop has frozen. It calls MAVSDK's blocking plugin behind
        the same async plugin instance (``_plugin``), so the setpoint MAVSDK keeps re-sending is the one
        zeroed here, not a second stream from a second plugin.
        """
        offboard_blocking = self._offboard._plugin
        action_blocking = self._action._plugin
        try:
            if self.offboard_streaming:  # a fresh instance after stop_offboard_stream must stay silent
                zero = self._velocity_ned_yaw(0.0, 0.0, 0.0, self._last_yaw_deg())
                offboard_blocking.set_velocity_ned(zero)
        finally:
            action_blocking.hold()

    def attitude(self) -> Attitude | None:
        """The latest attitude MAVSDK has received (None before the first); any thread, no await."""
        if self._tel is None:
            return None
        try:
            euler = self._tel._plugin.attitude_euler()  # MAVSDK's cached value, no request to the vehicle
        except Exception:  # a closed plugin
            return None
        return _attitude(euler) if euler.timestamp_us else None

    def _last_yaw_deg(self) -> float:
        attitude = self.attitude()
        return attitude.yaw_deg if attitude is not None and math.isfinite(attitude.yaw_deg) else 0.0
