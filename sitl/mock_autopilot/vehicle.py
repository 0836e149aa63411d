"""One mock PX4 vehicle: ties the commander, the flight model, parameters, faults, telemetry and the
MAVLink endpoint together. ``tick`` advances it (the fleet calls it); ``truth`` is what really happens."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sitl.mock_autopilot.clock import ManualClock, SimClock
from sitl.mock_autopilot.commander import (
    Commander,
    CommandResult,
    FlightMode,
    LandedState,
    ModeEvent,
    Outcome,
    Setpoint,
    VehicleConditions,
)
from sitl.mock_autopilot.dynamics import (
    AirframeState,
    FlightLimits,
    Wind,
    step_powered,
    step_unpowered,
)
from sitl.mock_autopilot.endpoint import MavlinkEndpoint, require_loopback
from sitl.mock_autopilot.faults import Faults
from sitl.mock_autopilot.geodesy import GeodeticPoint, ned_to_geodetic
from sitl.mock_autopilot.mavlink import mavlink2 as m
from sitl.mock_autopilot.params import ParamError, ParameterStore
from sitl.mock_autopilot.telemetry import (
    PRODUCIBLE_IDS,
    MessageSchedule,
    TelemetryInputs,
    encode,
    link_rates_hz,
)
from sitl.mock_autopilot.tlog import TlogWriter

LOG = logging.getLogger("sitl.mock_autopilot")

PX4_SITL_HOME = GeodeticPoint(47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
OFFBOARD_PORT_REMOTE_BASE = 14540  # the client listens here (+instance)
OFFBOARD_PORT_LOCAL_BASE = 14580  # PX4 binds here (+instance)
MAX_PHYSICS_STEP_S = 0.02
FORCE_DISARM_MAGIC = 21196
POSITION_FRAMES = (m.MAV_FRAME_LOCAL_NED,)
BODY_FRAMES = (m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED)
IGNORE_POSITION = 0b0000_0000_0111
IGNORE_VELOCITY = 0b0000_0011_1000
IGNORE_YAW = 0b0100_0000_0000
IGNORE_YAW_RATE = 0b1000_0000_0000
# Commands Commander answers TEMPORARILY_REJECTED when it refuses them (arming, mode, takeoff, land, RTL)
COMMANDER_COMMANDS = frozenset({
    m.MAV_CMD_COMPONENT_ARM_DISARM, m.MAV_CMD_DO_SET_MODE, m.MAV_CMD_NAV_TAKEOFF, m.MAV_CMD_NAV_LAND,
    m.MAV_CMD_NAV_RETURN_TO_LAUNCH, m.MAV_CMD_NAV_LOITER_UNLIM,
})  # fmt: skip


@dataclass
class VehicleConfig:
    """How to start one vehicle. ``instance`` i means system id i+1 and PX4 SITL's ports."""

    instance: int = 0
    home: GeodeticPoint = PX4_SITL_HOME
    bind_host: str = "127.0.0.1"
    bind_port: int | None = None  # default 14580 + instance; 0 lets the OS pick
    remote_host: str = "127.0.0.1"
    remote_port: int | None = None  # default 14540 + instance: where the client listens
    follow_sender: bool = False  # answer whoever spoke last instead of remote_host:remote_port
    params: dict[str, float] = field(default_factory=dict)  # PX4 parameter overrides
    faults: Faults = field(default_factory=Faults)
    tlog_path: str | None = None
    wind: Wind | None = None
    battery_drain_per_s: float = 1.0 / 1200.0  # fraction of capacity per armed second (20 min)
    seed: int = 0
    # --- PX4 fidelity that the existing flows do not expect, opt in (docs/px4-fidelity.md) ---
    estimator_converge_s: float = 0.0  # no global position and no home for this long after boot
    serial_baud: int | None = None  # stream rates scaled to a serial link of this baud rate (None: UDP)
    refusals_temporarily_rejected: bool = False  # refused arm / mode / takeoff: TEMPORARILY_REJECTED

    def __post_init__(self) -> None:
        if not 0 <= self.instance <= 248:
            raise ValueError(f"instance: {self.instance!r} is not in [0, 248]")
        for name in ("bind_port", "remote_port"):
            port = getattr(self, name)
            if port is not None and not 0 <= port <= 65535:
                raise ValueError(f"{name}: {port!r} is not a UDP port")
        require_loopback(self.bind_host, "bind_host")
        require_loopback(self.remote_host, "remote_host")
        if not 0.0 <= self.estimator_converge_s <= 600.0:
            raise ValueError(f"estimator_converge_s: {self.estimator_converge_s!r} is not in [0, 600] s")
        if self.serial_baud is not None and not 1200 <= self.serial_baud <= 3_000_000:
            raise ValueError(f"serial_baud: {self.serial_baud!r} is not in [1200, 3000000]")

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def resolved_bind_port(self) -> int:
        return OFFBOARD_PORT_LOCAL_BASE + self.instance if self.bind_port is None else self.bind_port

    @property
    def resolved_remote_port(self) -> int:
        return OFFBOARD_PORT_REMOTE_BASE + self.instance if self.remote_port is None else self.remote_port


@dataclass(frozen=True)
class VehicleTruth:
    """The true state of a vehicle (not what telemetry says): local NED about its home, and global."""

    system_id: int
    time_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    acceleration_ned_m_s2: tuple[float, float, float]
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    mode: FlightMode
    armed: bool
    landed: bool
    landed_state: LandedState
    battery_fraction: float
    position_valid: bool
    failed: bool
    silent: bool

    @property
    def relative_altitude_m(self) -> float:
        return -self.position_ned_m[2]


class MockVehicle:
    """A PX4 multicopter seen through MAVLink. Create it through :class:`MockFleet`."""

    def __init__(self, config: VehicleConfig, clock: SimClock | ManualClock) -> None:
        self.config = config
        self.system_id = config.system_id
        self.clock = clock
        self.params = ParameterStore()
        self.params.set("MAV_SYS_ID", self.system_id)
        self.params.update(config.params)
        self.commander = Commander(self.params)
        self.airframe = AirframeState()
        self.faults = config.faults
        self.schedule = MessageSchedule(link_rates_hz(config.serial_baud))
        self.status_texts_received: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) from the companion
        self.tlog = TlogWriter(config.tlog_path) if config.tlog_path else None
        remote = None if config.follow_sender else (config.remote_host, config.resolved_remote_port)
        self.endpoint = MavlinkEndpoint(
            self.system_id, self._on_message, lambda: self.faults, clock.now_s, remote, self.tlog, config.seed
        )
        self.on_event: Callable[[MockVehicle, ModeEvent], None] | None = None
        self.rejected_setpoints = 0
        self.setpoints_received = 0
        self.last_setpoint_monotonic: float | None = None
        self.setpoint_receipt_hook: Callable[[m.MAVLink_message, float], None] | None = None
        self._rng = np.random.default_rng(config.seed)
        self._last_tick_s: float | None = None
        self._armed_time_s = 0.0
        self._events_reported = 0
        self._takeover_done_at: float | None = None
        self._gcs_mode_done_at: float | None = None
        self._gcs_heartbeat_s: float | None = None
        self._first_tries: set[int] = set()
        self._follow_up: Callable[[], object] | None = None

    # ----- life cycle -----------------------------------------------------------------------------
    async def open(self) -> tuple[str, int]:
        return await self.endpoint.open(self.config.bind_host, self.config.resolved_bind_port)

    def close(self) -> None:
        self.endpoint.close()
        if self.tlog is not None:
            self.tlog.close()

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) the vehicle receives on: a client sending there reaches it."""
        return self.endpoint.local_address

    # ----- state ----------------------------------------------------------------------------------
    def now_s(self) -> float:
        return self.clock.now_s()

    def conditions(self, now_s: float) -> VehicleConditions:
        faults = self.faults
        rc_mode = None if faults.rc_mode is None else FlightMode[faults.rc_mode]
        gcs_seen = self._gcs_heartbeat_s
        return VehicleConditions(
            position_valid=not faults.position_lost(now_s),
            battery_fraction=self.battery_fraction(now_s),
            motors_failed=faults.vehicle_failed(now_s),
            arming_denied_by_fault=faults.deny_arming,
            rc_signal=faults.rc_signal(now_s, self.params["COM_RC_LOSS_T"]),
            rc_mode=rc_mode,
            gcs_connected=gcs_seen is not None and now_s - gcs_seen <= self.params["COM_DL_LOSS_T"],
            gcs_lost=gcs_seen is not None and now_s - gcs_seen > self.params["COM_DL_LOSS_T"],
            geofence_breached=faults.geofence_breached(now_s),
            home_set=self.home_set(now_s),
        )

    def home_set(self, now_s: float) -> bool:
        """PX4 sets home once the estimator has a valid global position (estimator_converge_s)."""
        return now_s >= self.config.estimator_converge_s

    def battery_fraction(self, now_s: float | None = None) -> float | None:
        """The battery level (0..1), None when it is not known."""
        if self.faults.battery_unknown:
            return None
        forced = self.faults.forced_battery_fraction(self.now_s() if now_s is None else now_s)
        if forced is not None:
            return forced
        return max(0.0, 1.0 - self.config.battery_drain_per_s * self._armed_time_s)

    def limits(self) -> FlightLimits:
        """The multicopter model's PX4 parameters: this vehicle's values of those the store holds, with
        the yaw-rate limit of the current mode (MPC_YAWRAUTO_MAX in the auto modes, else MC_YAWRATE_MAX)."""
        values = dict(self.params.values)
        values["MC_YAWRATE_MAX"] = values[self.commander.yaw_rate_limit_param]
        return FlightLimits.from_px4(values)

    def truth(self) -> VehicleTruth:
        now = self._last_tick_s if self._last_tick_s is not None else 0.0
        a = self.airframe
        geo = ned_to_geodetic(self.config.home, *a.position_ned_m)
        return VehicleTruth(
            system_id=self.system_id,
            time_s=now,
            position_ned_m=tuple(float(x) for x in a.position_ned_m),
            velocity_ned_m_s=tuple(float(x) for x in a.velocity_ned_m_s),
            acceleration_ned_m_s2=tuple(float(x) for x in a.acceleration_ned_m_s2),
            latitude_deg=geo.latitude_deg,
            longitude_deg=geo.longitude_deg,
            altitude_amsl_m=float(geo.altitude_amsl_m),
            roll_rad=a.roll_rad,
            pitch_rad=a.pitch_rad,
            yaw_rad=a.yaw_rad,
            mode=self.commander.mode,
            armed=self.commander.armed,
            landed=a.on_ground,
            landed_state=self.commander.landed_state,
            battery_fraction=self.battery_fraction(now),
            position_valid=not self.faults.position_lost(now),
            failed=self.faults.vehicle_failed(now),
            silent=self.endpoint.silent,
        )

    @property
    def events(self) -> list[ModeEvent]:
        """Every mode and arming change so far, with its time on the vehicle clock."""
        return self.commander.events

    # ----- the tick -------------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Advance the vehicle to ``now_s`` and send the telemetry that is due."""
        last = self._last_tick_s if self._last_tick_s is not None else now_s
        dt = max(0.0, now_s - last)
        self._last_tick_s = now_s
        self._apply_timed_faults(now_s)
        cond = self.conditions(now_s)
        self.commander.update(now_s, self.airframe, cond)
        if self.commander.armed:
            self._armed_time_s += dt
        if dt > 0.0:
            self._step_airframe(dt, cond)
        if cond.motors_failed and self.airframe.on_ground and not self.endpoint.silent:
            self.endpoint.silent = True
            LOG.info("sys %d t=%.2f vehicle failure: on the ground, link silent", self.system_id, now_s)
        self._flush_events()
        due = self.schedule.due(now_s)
        if due and not self.endpoint.silent:
            inputs = self._telemetry_inputs(now_s, cond)
            for message_id in due:
                self._send_telemetry(message_id, inputs)

    def _step_airframe(self, dt: float, cond: VehicleConditions) -> None:
        steps = max(1, math.ceil(dt / MAX_PHYSICS_STEP_S))
        h = dt / steps
        command = self.commander.guidance(self.airframe, cond)
        limits = self.limits()
        for _ in range(steps):
            if command is None:
                self.airframe = step_unpowered(self.airframe, h, limits)
            else:
                self.airframe = step_powered(self.airframe, command, limits, h, self.config.wind, self._rng)

    def _apply_timed_faults(self, now_s: float) -> None:
        at = self.faults.takeover_at_s
        if at is not None and now_s >= at and self._takeover_done_at != at:
            self._takeover_done_at = at
            mode = FlightMode[self.faults.takeover_mode]
            self.commander.pilot_takeover(mode, now_s, self.airframe)
        at = self.faults.gcs_mode_at_s
        if at is not None and now_s >= at and self._gcs_mode_done_at != at:
            self._gcs_mode_done_at = at
            mode = FlightMode[self.faults.gcs_mode]
            result, text = self.commander.set_mode(mode, now_s, self.airframe, self.conditions(now_s))
            LOG.info("sys %d t=%.2f GCS mode %s: %s (%s)", self.system_id, now_s, mode.name, result.name,
                     text)

    def _flush_events(self) -> None:
        events = self.commander.events
        while self._events_reported < len(events):
            event = events[self._events_reported]
            self._events_reported += 1
            LOG.info(
                "sys %d t=%.2f %s [mode=%s armed=%s]",
                self.system_id, event.time_s, event.text, event.mode.name, event.armed,
            )
            if "failsafe" in event.text:
                self.status_text(event.text, m.MAV_SEVERITY_WARNING)
            if self.on_event is not None:
                self.on_event(self, event)

    def _telemetry_inputs(self, now_s: float, cond: VehicleConditions) -> TelemetryInputs:
        a = self.airframe
        home = self.config.home
        geo = ned_to_geodetic(home, *a.position_ned_m)
        return TelemetryInputs(
            time_s=now_s,
            unix_time_s=time.time(),
            position_ned_m=tuple(float(x) for x in a.position_ned_m),
            velocity_ned_m_s=tuple(float(x) for x in a.velocity_ned_m_s),
            roll_rad=a.roll_rad,
            pitch_rad=a.pitch_rad,
            yaw_rad=a.yaw_rad,
            roll_rate_rad_s=a.roll_rate_rad_s,
            pitch_rate_rad_s=a.pitch_rate_rad_s,
            yaw_rate_rad_s=a.yaw_rate_rad_s,
            latitude_deg=geo.latitude_deg,
            longitude_deg=geo.longitude_deg,
            altitude_amsl_m=geo.altitude_amsl_m,
            home_latitude_deg=home.latitude_deg,
            home_longitude_deg=home.longitude_deg,
            home_altitude_amsl_m=home.altitude_amsl_m,
            mode=self.commander.mode,
            armed=self.commander.armed,
            landed_state=self.commander.landed_state,
            battery_fraction=cond.battery_fraction,
            position_valid=cond.position_valid,
            prearm_ok=self.commander.armed or not self._prearm_reason(now_s, cond),
            failed=cond.motors_failed,
            system_id=self.system_id,
            in_failsafe=self.commander.in_failsafe,
            terminated=self.commander.terminated,
            global_position_valid=now_s >= self.config.estimator_converge_s,
            home_set=cond.home_set,
        )

    def _prearm_reason(self, now_s: float, cond: VehicleConditions) -> str:
        return self.commander.prearm_failure(now_s, self.airframe, cond)

    def status_text(self, text: str, severity: int) -> None:
        """STATUSTEXT as PX4 sends it for denials and failsafes (50 characters at most)."""
        raw = text[:50].encode("ascii", "replace")
        self.endpoint.send(self.endpoint.mav.statustext_encode(severity, raw))

    def _send_telemetry(self, message_id: int, inputs: TelemetryInputs) -> bool:
        message = encode(message_id, self.endpoint.mav, inputs)
        if message is None:
            return False
        self.endpoint.send(message)
        return True

    # ----- incoming -------------------------------------------------------------------------------
    def _on_message(self, msg: m.MAVLink_message, addr: tuple[str, int]) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type == m.MAV_TYPE_GCS:
            now_s = self.now_s()
            if not self.faults.gcs_link_lost(now_s):
                self._gcs_heartbeat_s = now_s  # telemetry_status: a GCS on this link
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif kind == "PARAM_REQUEST_LIST":
            if self._for_me(msg):
                for index, name in enumerate(self.params.names):
                    self._send_param(name, index)
        elif kind == "PARAM_REQUEST_READ":
            self._on_param_read(msg)
        elif kind == "PARAM_SET":
            self._on_param_set(msg)
        elif kind == "STATUSTEXT":  # from the companion (MAVSDK's server utility): kept for the tests
            self.status_texts_received.append((int(msg.severity), str(msg.text).rstrip("\x00")))
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.endpoint.send(self.endpoint.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
        elif (
            kind == "SET_MODE"
            and msg.target_system == self.system_id
            and msg.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        ):
            self._set_mode((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
        self._flush_events()

    def _for_me(self, msg: m.MAVLink_message) -> bool:
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, self.system_id) and target_component in (0, 1)

    def _on_setpoint(self, msg: m.MAVLink_message) -> None:
        if msg.target_system != self.system_id:
            return
        now = self.now_s()
        self.last_setpoint_monotonic = time.monotonic()
        if self.setpoint_receipt_hook is not None:
            self.setpoint_receipt_hook(msg, self.last_setpoint_monotonic)
        setpoint = decode_setpoint(msg, self.airframe.yaw_rad)
        if setpoint is None:
            self.rejected_setpoints += 1
            return
        self.setpoints_received += 1
        self.commander.on_setpoint(setpoint, now)

    def _on_command(self, msg: m.MAVLink_message) -> None:
        if not self._for_me(msg):
            return
        command = msg.command
        faults = self.faults
        if faults.withholds_ack(command):
            return
        if faults.wants_second_try(command) and command not in self._first_tries:
            self._first_tries.add(command)
            return
        self._first_tries.discard(command)
        try:
            result, text = self._execute(msg)
        except (ValueError, OverflowError, ParamError) as error:  # bad parameters: still acknowledged
            result, text = CommandResult.FAILED, str(error)
        if text:
            LOG.debug("sys %d: command %d -> %s (%s)", self.system_id, command, result.name, text)
        refused = result is CommandResult.DENIED
        if refused and self.config.refusals_temporarily_rejected and command in COMMANDER_COMMANDS:
            result = CommandResult.TEMPORARILY_REJECTED  # Commander::handle_command's answer to a refusal
        self.endpoint.send(
            self.endpoint.mav.command_ack_encode(
                command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
        if refused and text:
            self.status_text(text, m.MAV_SEVERITY_CRITICAL)
        follow_up = self._follow_up
        if follow_up is not None:
            self._follow_up = None
            follow_up()

    def _execute(self, msg: m.MAVLink_message) -> Outcome:
        now = self.now_s()
        cond = self.conditions(now)
        c = self.commander
        command = msg.command
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        if command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                return c.arm(now, self.airframe, cond)
            return c.disarm(now, self.airframe, force=_as_int(p[1]) == FORCE_DISARM_MAGIC)
        if command == m.MAV_CMD_DO_SET_MODE:
            if not _as_int(p[0]) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return CommandResult.UNSUPPORTED, "only custom modes"
            return self._set_mode(_as_int(p[1]), _as_int(p[2]))
        if command == m.MAV_CMD_NAV_TAKEOFF:
            altitude_amsl = msg.param7 if msg.get_type() == "COMMAND_LONG" else msg.z
            if math.isfinite(altitude_amsl):
                height = altitude_amsl - self.config.home.altitude_amsl_m
                if not 0.5 <= height <= 80.0:
                    return CommandResult.DENIED, f"takeoff altitude {altitude_amsl} out of range"
                self.params.set("MIS_TAKEOFF_ALT", height)
            return c.takeoff(now, self.airframe, cond)
        if command == m.MAV_CMD_NAV_LAND:
            return c.set_mode(FlightMode.LAND, now, self.airframe, cond)
        if command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.set_mode(FlightMode.RTL, now, self.airframe, cond)
        if command == m.MAV_CMD_NAV_LOITER_UNLIM:
            return c.set_mode(FlightMode.HOLD, now, self.airframe, cond)
        if command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(_as_int(p[0]), p[1], now)
        if command == m.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(_as_int(p[0]), now, cond)
        if command == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now, cond)
        if command == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            message_id = _as_int(p[0])
            interval_us = int(self.schedule.current_interval_s(message_id) * 1e6) or -1
            self._follow_up = lambda: self.endpoint.send(
                self.endpoint.mav.message_interval_encode(message_id, interval_us)
            )
            return CommandResult.ACCEPTED, ""
        return CommandResult.UNSUPPORTED, f"command {command} not supported"

    def _set_mode(self, main: int, sub: int) -> Outcome:
        now = self.now_s()
        mode = FlightMode.from_main_sub(main, sub)
        if mode is None:
            return CommandResult.DENIED, f"unknown mode main={main} sub={sub}"
        if mode is FlightMode.OFFBOARD and self.faults.reject_offboard:
            return CommandResult.DENIED, "OFFBOARD rejected (injected)"
        return self.commander.set_mode(mode, now, self.airframe, self.conditions(now))

    def _set_message_interval(self, message_id: int, interval_us: float, now_s: float) -> Outcome:
        if message_id not in PRODUCIBLE_IDS:
            return CommandResult.DENIED, f"message {message_id} not produced"
        if interval_us == 0:
            self.schedule.set_interval(message_id, None, now_s)
        elif interval_us < 0:
            self.schedule.set_interval(message_id, 0.0, now_s)
        else:
            self.schedule.set_interval(message_id, interval_us / 1e6, now_s)
        return CommandResult.ACCEPTED, ""

    def _request_message(self, message_id: int, now_s: float, cond: VehicleConditions) -> Outcome:
        if message_id not in PRODUCIBLE_IDS:
            return CommandResult.DENIED, f"message {message_id} not produced"
        inputs = self._telemetry_inputs(now_s, cond)
        self._follow_up = lambda: self._send_telemetry(message_id, inputs)
        return CommandResult.ACCEPTED, ""

    # ----- parameters -----------------------------------------------------------------------------
    def _send_param(self, name: str, index: int) -> None:
        value, param_type = self.params.wire_value(name)
        self.endpoint.send(
            self.endpoint.mav.param_value_encode(
                name.encode(), value, param_type, len(self.params.names), index
            )
        )

    def _on_param_read(self, msg: m.MAVLink_message) -> None:
        if not self._for_me(msg):
            return
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params.names):
                return
            name = self.params.names[msg.param_index]
        if name not in self.params.values:
            return  # PX4 stays silent on unknown names; the client times out
        self._send_param(name, self.params.index_of(name))

    def _on_param_set(self, msg: m.MAVLink_message) -> None:
        if not self._for_me(msg):
            return
        name = _param_name(msg.param_id)
        try:
            self.params.set_from_wire(name, msg.param_value, msg.param_type)
        except ParamError as error:
            LOG.info("sys %d: PARAM_SET refused: %s", self.system_id, error)
            if name not in self.params.values:
                return
        LOG.info("sys %d: param %s = %s", self.system_id, name, self.params[name])
        self._send_param(name, self.params.index_of(name))  # the echo (old value if refused)


def _as_int(value: float, default: int = 0) -> int:
    """A command parameter as an int; NaN / infinite (MAVSDK sends NaN for unused ones) -> default."""
    return int(value) if math.isfinite(value) else default


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


def decode_setpoint(msg: m.MAVLink_message, yaw_rad: float) -> Setpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED -> Setpoint, or None if the frame, mask or values are unusable."""
    mask = msg.type_mask
    frame = msg.coordinate_frame
    use_position = (mask & IGNORE_POSITION) != IGNORE_POSITION
    use_velocity = (mask & IGNORE_VELOCITY) != IGNORE_VELOCITY
    position = (msg.x, msg.y, msg.z) if use_position else None
    velocity = (msg.vx, msg.vy, msg.vz) if use_velocity else None
    yaw = None if mask & IGNORE_YAW else msg.yaw
    yaw_rate = None if mask & IGNORE_YAW_RATE else msg.yaw_rate
    if position is None and velocity is None:
        return None  # acceleration / thrust setpoints are not modelled
    used = [*(position or ()), *(velocity or ()), *(v for v in (yaw, yaw_rate) if v is not None)]
    if not all(math.isfinite(v) for v in used):
        return None
    if frame in BODY_FRAMES:
        if position is not None:
            return None
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        vx, vy, vz = velocity
        velocity = (c * vx - s * vy, s * vx + c * vy, vz)
    elif frame not in POSITION_FRAMES:
        return None
    return Setpoint(position, velocity, yaw, yaw_rate)
