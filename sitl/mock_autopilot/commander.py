"""PX4 commander + navigator for a multicopter (pure, no I/O): flight modes, arming with pre-arm checks,
takeoff, land with PX4's land detector and auto-disarm, RTL, hold, OFFBOARD with PX4's setpoint-stream
rules, RC and its mode switch, and the failsafes of PX4's failsafe framework (``failsafe.py``).

PX4 sources followed (read to learn, not copied): src/modules/commander/Commander.cpp (arming and mode
requests; refused ones are answered TEMPORARILY_REJECTED), src/modules/commander/failsafe/failsafe.cpp
(``Failsafe::checkStateAndMode``, ``checkModeFallback``), src/modules/manual_control/ManualControl.cpp
(``ManualControl::Run``: the mode switch's position is requested at the first valid RC input, at boot and
after every RC regain), src/modules/commander/HealthAndArmingChecks/checks/rcAndDataLinkCheck.cpp
(arming without a GCS link refused when NAV_DLL_ACT > 0; modes that need manual control refused without
RC), src/modules/navigator/{loiter,land,rtl,rtl_direct}.cpp and ``navigation.py``.

Two modes are kept apart as in PX4: ``intended_mode`` (what the user, GCS or RC, asked for) and ``mode``
(the navigation state flown and reported, which a failsafe can replace). Every method takes the time
``now_s`` (the vehicle's clock) so the state machine is deterministic. ``guidance`` turns the current mode
into a :class:`VelocityCommand` for the flight model, or ``None`` when the motors are not running.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

import numpy as np

from sitl.mock_autopilot.dynamics import AirframeState, VelocityCommand
from sitl.mock_autopilot.failsafe import (
    MANUAL_FALLBACKS,
    OFFBOARD_LOSS_ACTIONS,
    Action,
    BatteryWarning,
    Clear,
    FailsafeFramework,
    Rule,
    Selection,
    Takeover,
    battery_rule,
    geofence_rule,
    link_loss_ignored,
    mode_from_action,
    rc_or_dll_loss_rule,
)
from sitl.mock_autopilot.navigation import (
    LandDetector,
    TakeoffRamp,
    TakeoffState,
    land_speed_m_s,
    return_altitude_m,
    stop_point_ned_m,
)
from sitl.mock_autopilot.params import ParameterStore
from sitl.mock_autopilot.trajectory import ACCEL_FEED_FORWARD_S, AutoTrajectory

POSITION_GAIN_PER_S = 1.0  # MPC_XY_P / MPC_Z_P ~ 1
TAKEOFF_ACCEPTANCE_M = 0.3
WANT_TAKEOFF_CLIMB_M_S = 0.3  # FlightTask::_checkTakeoff: a climb faster than this is a take-off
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
    STABILIZED = (7, 0)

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
    battery_fraction: float | None = 1.0  # None: the level is not known (SYS_STATUS says -1)
    motors_failed: bool = False
    arming_denied_by_fault: bool = False
    rc_signal: bool = False  # RC (manual control) input valid now
    rc_mode: FlightMode | None = None  # the mode the RC mode switch's slot selects (None: unassigned)
    gcs_connected: bool = True  # a GCS heartbeat within COM_DL_LOSS_T
    gcs_lost: bool = False  # a GCS was connected and has sent no heartbeat for COM_DL_LOSS_T
    geofence_breached: bool = False  # injected breach (the distance limits are checked here too)
    home_set: bool = True


@dataclass
class ModeEvent:
    """A mode or arming change, for the log and for tests."""

    time_s: float
    text: str
    mode: FlightMode
    armed: bool


# Modes that need PX4's manual control input (mode_req_manual_control): refused for arming without RC.
MANUAL_MODES = frozenset({FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL, FlightMode.STABILIZED})
POSITION_MODES = frozenset({
    FlightMode.POSCTL, FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.RTL, FlightMode.MISSION,
    FlightMode.OFFBOARD,
})  # fmt: skip
# failsafe.py's mode names -> the mock's modes (PX4 reports Descend as AUTO / LAND)
_FAILSAFE_MODES = {
    "POSCTL": FlightMode.POSCTL, "ALTCTL": FlightMode.ALTCTL, "STAB": FlightMode.STABILIZED,
    "HOLD": FlightMode.HOLD, "RTL": FlightMode.RTL, "LAND": FlightMode.LAND, "DESCEND": FlightMode.LAND,
}  # fmt: skip
RC_LOSS_CAUSE = "manual control lost"
GCS_LOSS_CAUSE = "GCS connection lost"
OFFBOARD_LOSS_CAUSE = "offboard setpoints lost"
POSITION_LOSS_CAUSE = "no position estimate"


_FAILSAFE_NAMES = {mode: ("STAB" if mode is FlightMode.STABILIZED else mode.name) for mode in FlightMode}


def _failsafe_name(mode: FlightMode) -> str:
    return _FAILSAFE_NAMES[mode]


@dataclass
class Commander:
    """PX4's commander + navigator for the subset Guardian uses."""

    params: ParameterStore
    mode: FlightMode = FlightMode.HOLD
    armed: bool = False
    events: list[ModeEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.intended_mode = self.mode
        self.failsafe = FailsafeFramework(lambda: self.params["COM_FAIL_ACT_T"])
        self.selection = Selection()
        self.land_detector = LandDetector()
        self.terminated = False
        self._hold_target_ned_m: np.ndarray | None = None
        self._takeoff_target_ned_m: np.ndarray | None = None
        self._land_xy_m: np.ndarray | None = None
        self._trajectory: AutoTrajectory | None = None  # Hold / Land / RTL horizontal setpoint
        self._trajectory_mode: FlightMode | None = None
        self._rtl_phase = "climb"
        self._rtl_return_height_m = 0.0
        self._setpoint: Setpoint | None = None
        self._armed_at_s = 0.0
        self.takeoff_ramp = TakeoffRamp()  # PX4's smooth take-off (spool-up, then the upward speed ramp)
        self._climb_wanted = False  # the last guidance asked for a climb (want_takeoff)
        self._landed_since_s: float | None = None
        self._has_flown_since_arming = False
        self._landed_state = LandedState.ON_GROUND
        self._last_update_s: float | None = None
        self._mode_requested = False
        self._rc_lost_at_arming = True
        self._rc_seen: bool | None = None  # RC valid at the last update (None: before the first)
        self._battery_warning_at_arming = BatteryWarning.NONE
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

    def offboard_signal_lost(self, now_s: float) -> bool:
        """offboard_control_signal_lost: no setpoint for more than COM_OF_LOSS_T."""
        return self.last_setpoint_s is None or now_s - self.last_setpoint_s > self.params["COM_OF_LOSS_T"]

    def arm(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> Outcome:
        if self.armed:
            return CommandResult.ACCEPTED, "already armed"
        reason = self.prearm_failure(now_s, airframe, cond)
        if reason:
            return CommandResult.DENIED, f"Arming denied: {reason}"
        self.armed = True
        self.terminated = False
        self._armed_at_s = now_s
        self._has_flown_since_arming = False
        self._landed_since_s = now_s if airframe.on_ground else None
        self._hold_target_ned_m = airframe.position_ned_m.copy()
        self._rc_lost_at_arming = not cond.rc_signal  # Failsafe::updateArmingState
        self._battery_warning_at_arming = self.battery_warning(cond)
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
        """A user's mode request (GCS command or RC switch): it changes the intended mode if the mode can
        run now; the failsafe framework decides on the next update what is flown."""
        if mode is self.intended_mode and mode is self.mode:
            return CommandResult.ACCEPTED, "mode unchanged"
        if mode in POSITION_MODES and not cond.position_valid:
            return CommandResult.DENIED, f"Switching to {mode.name} denied: no position estimate"
        if mode is FlightMode.OFFBOARD and not self.setpoint_stream_ok(now_s):
            return CommandResult.DENIED, "Switching to OFFBOARD denied: no setpoint stream"
        if mode is FlightMode.MISSION:
            return CommandResult.DENIED, "Switching to MISSION denied: no mission"
        if mode is FlightMode.TAKEOFF:
            return self.takeoff(now_s, airframe, cond)
        if mode in MANUAL_MODES and not cond.rc_signal:
            return CommandResult.DENIED, f"Switching to {mode.name} denied: no manual control input"
        self._request(mode, now_s, airframe, cond)
        return CommandResult.ACCEPTED, f"mode {mode.name}"

    def takeoff(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> Outcome:
        if not cond.position_valid:
            return CommandResult.DENIED, "Takeoff denied: no position estimate"
        if not self.armed:
            return CommandResult.DENIED, "Takeoff denied: disarmed"
        if not airframe.on_ground:
            return CommandResult.DENIED, "Takeoff denied: already flying"
        self._request(FlightMode.TAKEOFF, now_s, airframe, cond)
        return CommandResult.ACCEPTED, "takeoff"

    def pilot_takeover(self, mode: FlightMode, now_s: float, airframe: AirframeState) -> None:
        """A pilot with RC moves the mode switch: the mode is requested as the user's (it wins over a
        failsafe that allows a takeover)."""
        if mode is not self.intended_mode or mode is not self.mode:
            self.intended_mode = mode
            self._mode_requested = True
            self._apply_selection(now_s, airframe, why="pilot takeover")

    def rc_switch(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> Outcome | None:
        """ManualControl::evaluateModeSlot: request the mode of the switch's slot (None: unassigned)."""
        if cond.rc_mode is None:
            return None
        outcome = self.set_mode(cond.rc_mode, now_s, airframe, cond)
        self._log(now_s, f"RC mode switch: {cond.rc_mode.name} {outcome[0].name.lower()}")
        return outcome

    # ----- the per-tick update -------------------------------------------------------------------
    def update(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> None:
        """Run the checks, the failsafe framework and the land detector for this tick."""
        dt = 0.0 if self._last_update_s is None else max(0.0, now_s - self._last_update_s)
        self._last_update_s = now_s
        rc_regained = cond.rc_signal and not self._rc_seen
        self._rc_seen = cond.rc_signal
        if cond.rc_signal:
            self._rc_lost_at_arming = False  # RC loss counts again once RC is back
        elif not self.armed:
            self._rc_lost_at_arming = True
        if rc_regained:
            self.rc_switch(now_s, airframe, cond)
        if cond.motors_failed:
            return
        self._update_landed(now_s, airframe)
        armed_for_s = now_s - self._armed_at_s if self.armed else None
        self.takeoff_ramp.update(dt, armed_for_s, self.land_detector.landed, self._climb_wanted, self.params)
        target = self._takeoff_target_ned_m
        if (
            self.armed
            and self.mode is FlightMode.TAKEOFF
            and target is not None
            and abs(airframe.position_ned_m[2] - target[2]) < TAKEOFF_ACCEPTANCE_M
        ):
            self._hold_target_ned_m = target.copy()
            self.intended_mode = FlightMode.HOLD  # takeoff done: the navigator switches to Hold
            self.mode = FlightMode.HOLD
            self._log(now_s, "mode HOLD (takeoff complete)")
        failing = self._failing_conditions(now_s, airframe, cond)
        requested, self._mode_requested = self._mode_requested, False
        self.selection = self.failsafe.update(
            dt, self.armed, _failsafe_name(self.intended_mode), failing,
            lambda name: self._mode_can_run(name, now_s, cond), requested,
        )
        self._apply_selection(now_s, airframe)

    def guidance(self, airframe: AirframeState, cond: VehicleConditions) -> VelocityCommand | None:
        """The velocity the airframe should fly now, or None with motors off; until the smooth take-off
        is over (``TakeoffRamp``), no setpoint before its ramp and its upward speed limit during it, as
        ``MulticopterPositionControl::Run`` applies them in every mode."""
        command = self._mode_guidance(airframe, cond)
        if command is None:
            self._climb_wanted = False
            return None
        velocity = command.velocity_ned_m_s
        # FlightTask::_checkTakeoff: a climb asked for (or a position above) while landed
        self._climb_wanted = -velocity[2] > WANT_TAKEOFF_CLIMB_M_S
        ramp = self.takeoff_ramp
        if ramp.state is TakeoffState.FLIGHT:
            return command
        speed_up = self.params["MPC_TKO_SPEED" if self.mode is FlightMode.TAKEOFF else "MPC_Z_VEL_MAX_UP"]
        limit_up = ramp.limit_up_m_s(speed_up, self.params)
        if ramp.state < TakeoffState.RAMPUP:  # not taken off: the setpoint is emptied, no thrust
            return VelocityCommand((0.0, 0.0, -limit_up))
        capped = (velocity[0], velocity[1], max(velocity[2], -limit_up))
        return dataclasses.replace(command, velocity_ned_m_s=capped)

    def _mode_guidance(self, airframe: AirframeState, cond: VehicleConditions) -> VelocityCommand | None:
        """The velocity the current mode asks for (before the take-off ramp), or None with motors off."""
        if not self.armed or cond.motors_failed or self.terminated:
            return None
        p = airframe.position_ned_m
        mode = self.mode
        if mode is FlightMode.TAKEOFF and self._takeoff_target_ned_m is not None:
            v = _toward(p, self._takeoff_target_ned_m)
            v[2] = max(v[2], -self.params["MPC_TKO_SPEED"])
            return VelocityCommand(tuple(v))
        if mode is FlightMode.LAND:
            v = np.zeros(3)
            if self._land_xy_m is not None and cond.position_valid:
                v[:2] = self._auto_xy(airframe, self._land_xy_m)
            v[2] = land_speed_m_s(-p[2], self.params)
            return VelocityCommand(tuple(v))
        if mode is FlightMode.RTL:
            return VelocityCommand(tuple(self._rtl_velocity(airframe)))
        if mode is FlightMode.OFFBOARD and self._setpoint is not None:
            return _offboard_command(self._setpoint, airframe)
        if airframe.on_ground:  # armed on the ground in hold-like modes: idle, stay put
            return VelocityCommand((0.0, 0.0, 0.0))
        if mode in (FlightMode.ALTCTL, FlightMode.STABILIZED, FlightMode.MANUAL):
            # sticks centred: no position hold, the vehicle brakes and keeps its altitude
            z = self._hold_target_ned_m[2] if self._hold_target_ned_m is not None else p[2]
            return VelocityCommand((0.0, 0.0, POSITION_GAIN_PER_S * (z - p[2])))
        target = self._hold_target_ned_m if self._hold_target_ned_m is not None else p
        v = _toward(p, target)
        v[:2] = self._auto_xy(airframe, target)
        return VelocityCommand(tuple(v))

    def _auto_xy(self, airframe: AirframeState, target_ned_m: np.ndarray) -> np.ndarray:
        """The horizontal velocity of the auto modes: FlightTaskAuto's smoothed setpoint toward the target
        (``trajectory.py``: MPC_XY_CRUISE, MPC_ACC_HOR, MPC_JERK_AUTO), flown as PositionControl does,
        feed-forward + MPC_XY_P x position error (the acceleration fed forward through the velocity)."""
        now = self._last_update_s if self._last_update_s is not None else 0.0
        if self._trajectory is None or self._trajectory_mode is not self.mode:
            self._trajectory = AutoTrajectory.start(
                airframe.position_ned_m, airframe.velocity_ned_m_s, airframe.acceleration_ned_m_s2, now
            )
            self._trajectory_mode = self.mode
        t = self._trajectory
        t.advance(target_ned_m, now, self.params["MPC_XY_CRUISE"], self.params["MPC_ACC_HOR"],
                  self.params["MPC_JERK_AUTO"])
        error = t.position_m - np.asarray(airframe.position_ned_m[:2], dtype=float)
        v = t.velocity_m_s + ACCEL_FEED_FORWARD_S * t.acceleration_m_s2 + POSITION_GAIN_PER_S * error
        # a vehicle behind its setpoint catches up no faster than the cruise speed (or the setpoint's own)
        limit = max(self.params["MPC_XY_CRUISE"], float(np.linalg.norm(t.velocity_m_s)))
        speed = float(np.linalg.norm(v))
        return v if speed <= limit else v * (limit / speed)

    @property
    def landed_state(self) -> LandedState:
        return self._landed_state

    @property
    def in_failsafe(self) -> bool:
        """vehicle_status.failsafe (HEARTBEAT system_status CRITICAL while armed)."""
        return self.armed and self.selection.in_failsafe

    @property
    def yaw_rate_limit_param(self) -> str:
        """The yaw-rate limit that applies in the current mode: MC_YAWRATE_MAX for setpoints the rate
        controller follows (OFFBOARD, manual modes), MPC_YAWRAUTO_MAX in the auto modes."""
        auto = self.mode.value[0] == 4
        return "MPC_YAWRAUTO_MAX" if auto else "MC_YAWRATE_MAX"

    def battery_warning(self, cond: VehicleConditions) -> BatteryWarning:
        """battery_status.warning from the level and BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR."""
        level = cond.battery_fraction
        if level is None:
            return BatteryWarning.NONE
        if level < self.params["BAT_EMERGEN_THR"]:
            return BatteryWarning.EMERGENCY
        if level < self.params["BAT_CRIT_THR"]:
            return BatteryWarning.CRITICAL
        if level < self.params["BAT_LOW_THR"]:
            return BatteryWarning.LOW
        return BatteryWarning.NONE

    def geofence_breached(self, airframe: AirframeState, cond: VehicleConditions) -> bool:
        """Geofence::checkAll's home distance limits: GF_MAX_HOR_DIST / GF_MAX_VER_DIST (0: off) from home,
        or an injected breach."""
        if cond.geofence_breached:
            return True
        if not cond.position_valid:
            return False
        p = airframe.position_ned_m
        horizontal, vertical = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
        return (horizontal > 0 and math.hypot(p[0], p[1]) > horizontal) or (vertical > 0 and -p[2] > vertical)

    # ----- internals -----------------------------------------------------------------------------
    def prearm_failure(self, now_s: float, airframe: AirframeState, cond: VehicleConditions) -> str:
        if cond.arming_denied_by_fault:
            return "pre-arm check failed (injected)"
        if cond.motors_failed:
            return "motor failure"
        if not cond.position_valid:
            return "no position estimate"
        if cond.battery_fraction is not None and cond.battery_fraction < self.params["BAT_LOW_THR"]:
            return f"low battery ({cond.battery_fraction:.0%})"
        if not airframe.on_ground:
            return "not landed"
        if self.mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.MISSION, FlightMode.MANUAL):
            return f"mode {self.mode.name} does not allow arming"
        rc_used = int(self.params["COM_RC_IN_MODE"]) != 4
        if self.intended_mode in MANUAL_MODES and rc_used and not cond.rc_signal:
            return "no manual control input"
        if int(self.params["NAV_DLL_ACT"]) > 0 and not cond.gcs_connected:
            return "no connection to the ground control station"
        if self.mode is FlightMode.OFFBOARD and not self.setpoint_stream_ok(now_s):
            return "no offboard setpoint stream"
        return ""

    def _mode_can_run(self, name: str, now_s: float, cond: VehicleConditions) -> bool:
        """FailsafeBase::modeCanRun for the mock's sensors: position modes need a position estimate,
        RTL a home, OFFBOARD its setpoints; LAND / DESCEND / ALTCTL / STAB run on altitude and attitude."""
        if name in ("POSCTL", "HOLD", "TAKEOFF", "MISSION"):
            return cond.position_valid
        if name == "RTL":
            return cond.position_valid and cond.home_set
        if name == "OFFBOARD":
            return cond.position_valid and not self.offboard_signal_lost(now_s)
        return True

    def _failing_conditions(
        self, now_s: float, airframe: AirframeState, cond: VehicleConditions
    ) -> dict[str, Rule]:
        """Failsafe::checkStateAndMode (src/modules/commander/failsafe/failsafe.cpp) for the conditions the
        mock models: RC loss, GCS connection loss, geofence, battery, the mode fallback; name -> rule."""
        failing: dict[str, Rule] = {}
        intended = _failsafe_name(self.intended_mode)
        rc_lost = not cond.rc_signal
        exempt = link_loss_ignored(intended, int(self.params["COM_RCL_EXCEPT"]))
        rc_loss_ignored = exempt or self._rc_lost_at_arming
        if int(self.params["COM_RC_IN_MODE"]) != 4 and not rc_loss_ignored and rc_lost:
            failing["rc"] = rc_or_dll_loss_rule(int(self.params["NAV_RCL_ACT"]), RC_LOSS_CAUSE)
        # GCS connection loss (Commander::dataLinkCheck: a GCS once heard, then silent for COM_DL_LOSS_T)
        # takes NAV_DLL_ACT, except while the user's mode is Land
        dll_act = int(self.params["NAV_DLL_ACT"])
        if dll_act != 0 and cond.gcs_lost and self.intended_mode is not FlightMode.LAND:
            failing["gcs"] = rc_or_dll_loss_rule(dll_act, GCS_LOSS_CAUSE)
        if self.geofence_breached(airframe, cond):
            failing["geofence"] = geofence_rule(int(self.params["GF_ACTION"]))
        warning = self.battery_warning(cond)
        if warning is not BatteryWarning.NONE:
            act = int(self.params["COM_LOW_BAT_ACT"]) if warning > self._battery_warning_at_arming else 0
            failing[f"battery {warning.name}"] = battery_rule(act, warning)
        fallback = self._mode_fallback(now_s, cond, rc_lost)
        if fallback is not None:
            failing["mode fallback"] = fallback
        return failing

    def _mode_fallback(self, now_s: float, cond: VehicleConditions, rc_lost: bool) -> Rule | None:
        """Failsafe::checkModeFallback: offboard loss per COM_OBL_RC_ACT (a manual fallback without RC
        becomes NAV_RCL_ACT's action), then RTL if the intended mode cannot run. Cleared when its
        condition clears, so the vehicle returns to the intended mode (OFFBOARD) when setpoints resume."""
        intended = self.intended_mode
        action, cause = Action.NONE, ""
        mode = _failsafe_name(intended)
        if intended is FlightMode.OFFBOARD and self.offboard_signal_lost(now_s):
            action = OFFBOARD_LOSS_ACTIONS.get(int(self.params["COM_OBL_RC_ACT"]), Action.FALLBACK_POSCTL)
            cause = OFFBOARD_LOSS_CAUSE
            if action is Action.DISARM:
                return Rule(action, Clear.WHEN_CONDITION_CLEARS, Takeover.ALWAYS, cause)
            mode = "TERMINATION" if action is Action.TERMINATE else mode_from_action(action, mode)
        if mode == "POSCTL" and not self._mode_can_run(mode, now_s, cond):
            action, mode = Action.FALLBACK_ALTCTL, "ALTCTL"
            cause = cause or POSITION_LOSS_CAUSE
        if rc_lost and action in MANUAL_FALLBACKS:
            action = rc_or_dll_loss_rule(int(self.params["NAV_RCL_ACT"]), RC_LOSS_CAUSE).action
            if action is Action.NONE:
                action = Action.HOLD  # NAV_RCL_ACT 0: PX4 leaves the nav state; the mock holds (fidelity doc)
        if not self._mode_can_run(mode, now_s, cond):
            action = Action.RTL
            cause = cause or POSITION_LOSS_CAUSE
            if not cond.position_valid:
                cause = POSITION_LOSS_CAUSE
        if action is Action.NONE:
            return None
        return Rule(action, Clear.WHEN_CONDITION_CLEARS, Takeover.ALWAYS, cause)

    def _request(
        self, mode: FlightMode, now_s: float, airframe: AirframeState, cond: VehicleConditions
    ) -> None:
        self.intended_mode = mode
        self._mode_requested = True
        self.selection = self.failsafe.update(
            0.0, self.armed, _failsafe_name(mode), self._failing_conditions(now_s, airframe, cond),
            lambda name: self._mode_can_run(name, now_s, cond), True,
        )
        self._mode_requested = False
        self._apply_selection(now_s, airframe)

    def _apply_selection(self, now_s: float, airframe: AirframeState, why: str = "") -> None:
        """Fly what the failsafe framework selected: Disarm and Terminate stop the motors, other actions
        replace the intended mode by theirs."""
        selection = self.selection
        if self.armed and selection.action is Action.DISARM:
            self._do_disarm(now_s, f"disarmed (failsafe: {selection.cause})")
            return
        if self.armed and selection.action is Action.TERMINATE and not self.terminated:
            self.terminated = True
            self._log(now_s, f"flight termination (failsafe: {selection.cause})")
            return
        name = mode_from_action(selection.action, _failsafe_name(self.intended_mode))
        mode = _FAILSAFE_MODES.get(name, self.intended_mode)
        if mode is self.mode:
            return
        if selection.action > Action.WARN:
            delayed = f", {selection.delayed.name} in {self.failsafe.delay_left_s:.0f} s" if (
                selection.delayed is not Action.NONE
            ) else ""
            why = f"failsafe: {selection.cause}{delayed}"
        elif not why and self.mode is not self.intended_mode and mode is self.intended_mode:
            why = "failsafe cleared"
        self._enter(mode, now_s, airframe, why=why)

    def _enter(self, mode: FlightMode, now_s: float, airframe: AirframeState, why: str = "") -> None:
        p = airframe.position_ned_m
        in_air = not airframe.on_ground
        if mode is FlightMode.TAKEOFF:
            self._takeoff_target_ned_m = np.array([p[0], p[1], -self.params["MIS_TAKEOFF_ALT"]])
        elif mode is FlightMode.LAND:
            # Land::on_activation: a multicopter lands at its pre-projected stop point
            stop = stop_point_ned_m(p, airframe.velocity_ned_m_s, self.params) if in_air else p
            self._land_xy_m = stop[:2].copy()
        elif mode is FlightMode.RTL:
            self._rtl_phase = "climb"
            self._rtl_return_height_m = return_altitude_m(math.hypot(p[0], p[1]), -p[2], self.params)
            self._hold_target_ned_m = p.copy()
        elif mode is FlightMode.HOLD and in_air:
            # Loiter: MissionBlock::setLoiterItemFromCurrentPositionWithBraking -> preproject_stop_point
            self._hold_target_ned_m = stop_point_ned_m(p, airframe.velocity_ned_m_s, self.params)
        elif mode is not FlightMode.OFFBOARD or self._hold_target_ned_m is None:
            self._hold_target_ned_m = p.copy()
        self.mode = mode
        self._trajectory = None  # FlightTaskAuto activates from the vehicle's current state
        self._log(now_s, f"mode {mode.name}" + (f" ({why})" if why else ""))

    def _do_disarm(self, now_s: float, why: str) -> None:
        self.armed = False
        self._landed_state = LandedState.ON_GROUND
        self._log(now_s, why)
        if self.mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.TAKEOFF) or self.intended_mode in (
            FlightMode.LAND, FlightMode.RTL, FlightMode.TAKEOFF,
        ):
            self.mode = self.intended_mode = FlightMode.HOLD
            self._log(now_s, "mode HOLD (after disarm)")

    def _descent_commanded(self, airframe: AirframeState) -> bool:
        """A descent is being commanded (the land detector's _in_descend)."""
        if self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl_phase == "land"):
            return True
        if self.mode is FlightMode.OFFBOARD and self._setpoint is not None:
            command = _offboard_command(self._setpoint, airframe)
            return command.velocity_ned_m_s[2] > 0.1  # DESCENT_TRAJECTORY_VZ_THRESHOLD-like
        return False

    def _update_landed(self, now_s: float, airframe: AirframeState) -> None:
        was_landed = self.land_detector.landed
        on_ground = airframe.on_ground
        descending = on_ground and self._descent_commanded(airframe)  # only matters on the ground
        _, _, landed = self.land_detector.update(
            now_s, self.params, self.armed, on_ground, descending, float(airframe.velocity_ned_m_s[2])
        )
        if not self.armed:
            self._landed_state = LandedState.ON_GROUND
            return
        if not airframe.on_ground:
            self._has_flown_since_arming = True
        if not landed:
            self._landed_since_s = None
            self._landed_state = {
                FlightMode.TAKEOFF: LandedState.TAKEOFF, FlightMode.LAND: LandedState.LANDING,
            }.get(self.mode, LandedState.IN_AIR)
            return
        self._landed_state = LandedState.ON_GROUND
        if self._landed_since_s is None:
            self._landed_since_s = now_s
            if self._has_flown_since_arming and not was_landed:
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

    def _rtl_velocity(self, airframe: AirframeState) -> np.ndarray:
        """RtlDirect's states: climb to the return altitude at the start point, return at MPC_XY_CRUISE,
        descend to RTL_DESCEND_ALT above home at MPC_Z_V_AUTO_DN, land on the land speed profile."""
        p = airframe.position_ned_m
        distance = math.hypot(p[0], p[1])
        return_z = -self._rtl_return_height_m
        if self._rtl_phase == "climb":
            if p[2] - return_z < TAKEOFF_ACCEPTANCE_M:
                self._rtl_phase = "return"
            else:
                start = self._hold_target_ned_m if self._hold_target_ned_m is not None else p
                v = _toward(p, np.array([start[0], start[1], return_z]))
                v[:2] = self._auto_xy(airframe, start)
                v[2] = max(v[2], -self.params["MPC_Z_V_AUTO_UP"])
                return v
        if self._rtl_phase == "return":
            if distance < self.params["NAV_ACC_RAD"]:
                self._rtl_phase = "descend"
            else:
                v = _toward(p, np.array([0.0, 0.0, return_z]))
                v[:2] = self._auto_xy(airframe, np.zeros(2))  # at most MPC_XY_CRUISE
                return v
        descend_z = -min(self.params["RTL_DESCEND_ALT"], self._rtl_return_height_m)
        if self._rtl_phase == "descend":
            if p[2] - descend_z >= -TAKEOFF_ACCEPTANCE_M:
                self._rtl_phase = "land"
            else:
                v = _toward(p, np.array([0.0, 0.0, descend_z]))
                v[:2] = self._auto_xy(airframe, np.zeros(2))
                v[2] = min(v[2], self.params["MPC_Z_V_AUTO_DN"])
                return v
        v = _toward(p, np.array([0.0, 0.0, p[2]]))
        v[:2] = self._auto_xy(airframe, np.zeros(2))
        v[2] = land_speed_m_s(-p[2], self.params)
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
