"""PX4 commander for a multicopter (pure, no I/O): flight modes, arming with pre-arm checks, takeoff,
land with auto-disarm, RTL, hold, OFFBOARD with PX4's setpoint-stream rules and failsafes.

Every method takes the time ``now_s`` (the vehicle's clock) so the state machine is deterministic.
``guidance`` turns the current mode into a :class:`VelocityCommand` for the flight model, or ``None`` when
the motors are not running.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from sitl.mock_autopilot.dynamics import AirframeState, VelocityCommand
from sitl.mock_autopilot.params import ParameterStore

POSITION_GAIN_PER_S = 1.0  # MPC_XY_P / MPC_Z_P ~ 1
TAKEOFF_ACCEPTANCE_M = 0.3
RTL_ARRIVAL_RADIUS_M = 1.0
SETPOINT_STREAM_MAX_GAP_S = 0.5  # "more than 2 Hz"


class FlightMode(enum.Enum):
    """PX4 modes as (main mode, sub mode); HEARTBEAT.custom_mode = (sub << 24) | (main << 16)."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)  # a pilot mode the authority tests switch to (no guidance of its own: holds)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (sub << 24) | (main << 16)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode | None:
        for mode in cls:
            mode_main, mode_sub = mode.value
            if mode_main == main and (main != 4 or mode_sub == sub):
                return mode
        return None


class CommandResult(enum.IntEnum):
    """MAV_RESULT values the commander returns."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


Outcome = tuple[CommandResult, str]  # MAV_RESULT and a reason for the log


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED, decoded: None = that part is ignored by the type mask."""

    position_ned_m: tuple[float, float, float] | None = None
    velocity_ned_m_s: tuple[float, float, float] | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class VehicleConditions:
    """What the commander's checks look at besides its own state (faults and sensors feed these)."""

    position_valid: bool = True
    battery_fraction: float = 1.0
    motors_failed: bool = False
    arming_denied_by_fault: bool = False


@dataclass
class ModeEvent:
    """A mode or arming change, for the log and for tests."""

    time_s: float
    text: str
    mode: FlightMode
    armed: bool


@dataclass
class Commander:
    """PX4's commander + navigator for the subset Guardian uses."""

    params: ParameterStore
    mode: FlightMode = FlightMode.HOLD
    armed: bool = False
    events: list[ModeEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._hold_target_ned_m: np.ndarray | None = None
        self._takeoff_target_ned_m: np.ndarray | None = None
        self._land_xy_m: np.ndarray | None = None
        self._rtl_phase = "climb"
        self._setpoint: Setpoint | None = None
        self._armed_at_s = 0.0
        self._landed_since_s: float | None = None
        self._has_flown_since_arming = False
        self._landed_state = LandedState.ON_GROUND
        self._battery_action_level = 0  # 0 none, 1 critical acted on, 2 emergency acted on
        self.last_setpoint_s: float | None = None

    # ----- inputs -------------------------------------------------------------------------------
    def on_setpoint(self, setpoint: Setpoint, now_s: float) -> None:
        self._setpoint = setpoint
        self.last_setpoint_s = now_s

    def setpoint_stream_ok(self, now_s: float) -> bool:
        """PX4's condition to enter OFFBOARD: setpoints are arriving at more than 2 Hz, i.e. the latest
        is younger than 0.5 s. As in PX4 (commander's offboard check looks at the age of the last
        setpoint), one fresh setpoint is enough, which is what MAVSDK's set-then-start() relies on."""
        return self.last_setpoint_s is not None and now_s - self.last_setpoint_s < SETPOINT_STREAM_MAX_GAP_S

    def arm(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> Outcome:
        if self.armed:
            return CommandResult.ACCEPTED, "already armed"
        reason = self.prearm_failure(now_s, airframe, cond)
        if reason:
            return CommandResult.DENIED, f"Arming denied: {reason}"
        self.armed = True
        self._armed_at_s = now_s
        self._has_flown_since_arming = False
        self._landed_since_s = now_s if airframe.on_ground else None
        self._hold_target_ned_m = airframe.position_ned_m.copy()
        self._log(now_s, "armed")
        return CommandResult.ACCEPTED, "armed"

    def disarm(self, now_s: float, airframe: AirframeState, force: bool = False) -> Outcome:
        if not self.armed:
            return CommandResult.ACCEPTED, "already disarmed"
        if not airframe.on_ground and not force:
            return CommandResult.DENIED, "Disarming denied: not landed"
        self._do_disarm(now_s, "disarmed" + (" (forced)" if force else ""))
        return CommandResult.ACCEPTED, "disarmed"

    def set_mode(
        self, mode: FlightMode, now_s: float, airframe: AirframeState, cond: VehicleConditions
    ) -> Outcome:
        if mode is self.mode:
            return CommandResult.ACCEPTED, "mode unchanged"
        needs_position = mode in (
            FlightMode.POSCTL, FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.RTL,
            FlightMode.MISSION, FlightMode.OFFBOARD,
        )
        if needs_position and not cond.position_valid:
            return CommandResult.DENIED, f"Switching to {mode.name} denied: no position estimate"
        if mode is FlightMode.OFFBOARD and not self.setpoint_stream_ok(now_s):
            return CommandResult.DENIED, "Switching to OFFBOARD denied: no setpoint stream"
        if mode is FlightMode.MISSION:
            return CommandResult.DENIED, "Switching to MISSION denied: no mission"
        if mode is FlightMode.TAKEOFF:
            return self.takeoff(now_s, airframe, cond)
        if mode is FlightMode.MANUAL:
            return CommandResult.DENIED, "Switching to MANUAL denied: no manual control"
        self._enter(mode, now_s, airframe)
        return CommandResult.ACCEPTED, f"mode {mode.name}"

    def takeoff(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> Outcome:
        if not cond.position_valid:
            return CommandResult.DENIED, "Takeoff denied: no position estimate"
        if not self.armed:
            return CommandResult.DENIED, "Takeoff denied: disarmed"
        if not airframe.on_ground:
            return CommandResult.DENIED, "Takeoff denied: already flying"
        self._enter(FlightMode.TAKEOFF, now_s, airframe)
        return CommandResult.ACCEPTED, "takeoff"

    def pilot_takeover(self, mode: FlightMode, now_s: float, airframe: AirframeState) -> None:
        """A pilot with RC moves the mode switch (only POSCTL or HOLD make sense here)."""
        if mode is not self.mode:
            self._enter(mode, now_s, airframe, why="pilot takeover")

    # ----- the per-tick update -------------------------------------------------------------------
    def update(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> None:
        """Run the checks and failsafes that depend on time and on the airframe."""
        if not self.armed:
            self._landed_state = LandedState.ON_GROUND
            return
        if cond.motors_failed:
            return
        self._update_landed(now_s, airframe)
        if not self.armed:
            return
        if self.mode is FlightMode.OFFBOARD and (
            self.last_setpoint_s is None
            or now_s - self.last_setpoint_s > self.params["COM_OF_LOSS_T"]
        ):
            self._offboard_loss(now_s, airframe)
        if not cond.position_valid and self.mode not in (FlightMode.LAND, FlightMode.ALTCTL):
            self._enter(FlightMode.LAND, now_s, airframe, why="failsafe: no position estimate")
        self._battery_failsafe(now_s, airframe, cond)
        target = self._takeoff_target_ned_m
        if (
            self.mode is FlightMode.TAKEOFF
            and target is not None
            and abs(airframe.position_ned_m[2] - target[2]) < TAKEOFF_ACCEPTANCE_M
        ):
            self._hold_target_ned_m = target.copy()
            self._enter(FlightMode.HOLD, now_s, airframe, why="takeoff complete", keep_target=True)

    def guidance(self, airframe: AirframeState, cond: VehicleConditions) -> VelocityCommand | None:
        """The velocity the airframe should fly now, or None with motors off."""
        if not self.armed or cond.motors_failed:
            return None
        p = airframe.position_ned_m
        if self.mode is FlightMode.TAKEOFF and self._takeoff_target_ned_m is not None:
            v = _toward(p, self._takeoff_target_ned_m)
            v[2] = max(v[2], -self.params["MPC_TKO_SPEED"])
            return VelocityCommand(tuple(v))
        if self.mode is FlightMode.LAND:
            v = np.zeros(3)
            if self._land_xy_m is not None and cond.position_valid:
                v[:2] = _toward(p, np.array([*self._land_xy_m, p[2]]))[:2]
            v[2] = self.params["MPC_LAND_SPEED"]
            return VelocityCommand(tuple(v))
        if self.mode is FlightMode.RTL:
            return VelocityCommand(tuple(self._rtl_velocity(airframe)))
        if self.mode is FlightMode.OFFBOARD and self._setpoint is not None:
            return _offboard_command(self._setpoint, airframe)
        if airframe.on_ground:  # armed on the ground in hold-like modes: idle, stay put
            return VelocityCommand((0.0, 0.0, 0.0))
        target = self._hold_target_ned_m if self._hold_target_ned_m is not None else p
        return VelocityCommand(tuple(_toward(p, target)))

    @property
    def landed_state(self) -> LandedState:
        return self._landed_state

    # ----- internals -----------------------------------------------------------------------------
    def prearm_failure(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> str:
        if cond.arming_denied_by_fault:
            return "pre-arm check failed (injected)"
        if cond.motors_failed:
            return "motor failure"
        if not cond.position_valid:
            return "no position estimate"
        if cond.battery_fraction < self.params["BAT_LOW_THR"]:
            return f"low battery ({cond.battery_fraction:.0%})"
        if not airframe.on_ground:
            return "not landed"
        if self.mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.MISSION, FlightMode.MANUAL):
            return f"mode {self.mode.name} does not allow arming"
        if self.mode is FlightMode.OFFBOARD and not self.setpoint_stream_ok(now_s):
            return "no offboard setpoint stream"
        return ""

    def _enter(
        self,
        mode: FlightMode,
        now_s: float,
        airframe: AirframeState,
        why: str = "",
        keep_target: bool = False,
    ) -> None:
        p = airframe.position_ned_m
        if mode is FlightMode.TAKEOFF:
            self._takeoff_target_ned_m = np.array([p[0], p[1], -self.params["MIS_TAKEOFF_ALT"]])
        elif mode is FlightMode.LAND:
            self._land_xy_m = p[:2].copy()
        elif mode is FlightMode.RTL:
            self._rtl_phase = "climb"
        elif not keep_target:
            self._hold_target_ned_m = p.copy()
        self.mode = mode
        self._log(now_s, f"mode {mode.name}" + (f" ({why})" if why else ""))

    def _do_disarm(self, now_s: float, why: str) -> None:
        self.armed = False
        self._landed_state = LandedState.ON_GROUND
        self._log(now_s, why)
        if self.mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.TAKEOFF):
            self.mode = FlightMode.HOLD
            self._log(now_s, "mode HOLD (after disarm)")

    def _update_landed(self, now_s: float, airframe: AirframeState) -> None:
        if not airframe.on_ground:
            self._has_flown_since_arming = True
            self._landed_since_s = None
            self._landed_state = {
                FlightMode.TAKEOFF: LandedState.TAKEOFF, FlightMode.LAND: LandedState.LANDING,
            }.get(self.mode, LandedState.IN_AIR)
            return
        self._landed_state = LandedState.ON_GROUND
        if self._landed_since_s is None:
            self._landed_since_s = now_s
            if self._has_flown_since_arming:
                self._log(now_s, "landed")
        wait_land = self.params["COM_DISARM_LAND"]
        wait_preflight = self.params["COM_DISARM_PRFLT"]
        if self._has_flown_since_arming and wait_land > 0 and now_s - self._landed_since_s >= wait_land:
            self._do_disarm(now_s, "disarmed (auto, landed)")
        elif (
            not self._has_flown_since_arming
            and self.mode is not FlightMode.TAKEOFF
            and wait_preflight > 0
            and now_s - self._armed_at_s >= wait_preflight
        ):
            self._do_disarm(now_s, "disarmed (auto, no takeoff)")

    def _offboard_loss(self, now_s: float, airframe: AirframeState) -> None:
        action = int(self.params["COM_OBL_RC_ACT"])
        why = "failsafe: offboard setpoints lost"
        if action in (6, 7):
            if airframe.on_ground or action == 6:
                self._do_disarm(now_s, f"disarmed ({why})")
                return
            action = 4
        mode = {3: FlightMode.RTL, 4: FlightMode.LAND}.get(action, FlightMode.HOLD)
        self._enter(mode, now_s, airframe, why=why)

    def _battery_failsafe(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> None:
        action = int(self.params["COM_LOW_BAT_ACT"])
        if action == 0 or airframe.on_ground:
            return
        if cond.battery_fraction < self.params["BAT_EMERGEN_THR"] and self._battery_action_level < 2:
            self._battery_action_level = 2
            if self.mode is not FlightMode.LAND:
                self._enter(FlightMode.LAND, now_s, airframe, why="failsafe: battery emergency")
        elif cond.battery_fraction < self.params["BAT_CRIT_THR"] and self._battery_action_level < 1:
            self._battery_action_level = 1
            mode = FlightMode.RTL if action == 3 else FlightMode.LAND
            if self.mode is not mode:
                self._enter(mode, now_s, airframe, why="failsafe: battery critical")

    def _rtl_velocity(self, airframe: AirframeState) -> np.ndarray:
        p = airframe.position_ned_m
        return_z = -max(self.params["RTL_RETURN_ALT"], -p[2])
        if self._rtl_phase == "climb":
            if p[2] - return_z < TAKEOFF_ACCEPTANCE_M or math.hypot(p[0], p[1]) < RTL_ARRIVAL_RADIUS_M:
                self._rtl_phase = "return"
            else:
                return np.array([0.0, 0.0, -self.params["MPC_Z_VEL_MAX_UP"]])
        if self._rtl_phase == "return":
            if math.hypot(p[0], p[1]) < RTL_ARRIVAL_RADIUS_M:
                self._rtl_phase = "land"
            else:
                v = _toward(p, np.array([0.0, 0.0, p[2]]))
                speed = math.hypot(v[0], v[1])
                cruise = self.params["MPC_XY_CRUISE"]
                if speed > cruise:
                    v[:2] *= cruise / speed
                return v
        v = _toward(p, np.array([0.0, 0.0, p[2]]))
        v[2] = self.params["MPC_LAND_SPEED"] if p[2] > -3.0 else self.params["MPC_Z_VEL_MAX_DN"]
        return v

    def _log(self, now_s: float, text: str) -> None:
        self.events.append(ModeEvent(now_s, text, self.mode, self.armed))


def _toward(position_ned_m: np.ndarray, target_ned_m: np.ndarray) -> np.ndarray:
    return POSITION_GAIN_PER_S * (np.asarray(target_ned_m, dtype=float) - position_ned_m)


def _offboard_command(setpoint: Setpoint, airframe: AirframeState) -> VelocityCommand:
    v = np.zeros(3)
    if setpoint.position_ned_m is not None:
        v = _toward(airframe.position_ned_m, np.asarray(setpoint.position_ned_m))
    if setpoint.velocity_ned_m_s is not None:
        v = v + np.asarray(setpoint.velocity_ned_m_s, dtype=float)
    return VelocityCommand(tuple(v), yaw_rad=setpoint.yaw_rad, yaw_rate_rad_s=setpoint.yaw_rate_rad_s)
