"""PX4 Navigator and land-detector arithmetic the mock's commander flies by (pure, no I/O).

- the stop point of Hold and Land entered at speed: ``Navigator::preproject_stop_point``
  (src/modules/navigator/navigator_main.cpp) with ``math::trajectory::computeBrakingDistanceFromVelocity``
  (src/lib/mathlib/math/TrajMath.hpp);
- the RTL return altitude: ``RTL::computeReturnAltitude`` (src/modules/navigator/rtl.cpp);
- the landing speed profile: ``FlightTaskAuto``
  (src/modules/flight_mode_manager/tasks/Auto/FlightTaskAuto.cpp, MPC_LAND_ALT1 / MPC_LAND_ALT2 between
  MPC_Z_V_AUTO_DN and MPC_LAND_SPEED);
- the smooth take-off: ``TakeoffHandling`` (src/modules/mc_pos_control/Takeoff/Takeoff.cpp) as
  ``MulticopterPositionControl::Run`` uses it (spool-up, then the ramp of the upward speed limit);
- the land detector's stages: ``MulticopterLandDetector``
  (src/modules/land_detector/MulticopterLandDetector.cpp) and the hysteresis of ``LandDetector``
  (src/modules/land_detector/LandDetector.cpp).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from sitl.mock_autopilot.params import ParameterStore
from sitl.multicopter.model import GRAVITY_M_S2

BRAKING_DELAY_ACCEL_FRACTION = 0.6  # preproject_stop_point passes 0.6 * MPC_JERK_AUTO as accel_delay_max


def braking_distance_m(speed_m_s: float, accel_m_s2: float, jerk_m_s3: float) -> float:
    """computeBrakingDistanceFromVelocity(v, jerk, accel, 0.6 jerk): v (v / 2a + 0.6 jerk / jerk)."""
    delay_accel = BRAKING_DELAY_ACCEL_FRACTION * jerk_m_s3
    return speed_m_s * (speed_m_s / (2.0 * accel_m_s2) + delay_accel / jerk_m_s3)


def stop_point_ned_m(
    position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, params: ParameterStore
) -> np.ndarray:
    """Navigator::preproject_stop_point: the current position moved along the course over ground by the
    braking distance (MPC_ACC_HOR, MPC_JERK_AUTO); the altitude is the current one."""
    p = np.array(position_ned_m, dtype=float)
    vn, ve = float(velocity_ned_m_s[0]), float(velocity_ned_m_s[1])
    speed = math.hypot(vn, ve)
    if speed < 1e-6:
        return p
    distance = braking_distance_m(speed, params["MPC_ACC_HOR"], params["MPC_JERK_AUTO"])
    course = math.atan2(ve, vn)
    p[0] += distance * math.cos(course)
    p[1] += distance * math.sin(course)
    return p


def return_altitude_m(distance_to_home_m: float, height_m: float, params: ParameterStore) -> float:
    """RTL::computeReturnAltitude for a multicopter, as a height above home: with RTL_CONE_ANG > 0, within
    NAV_ACC_RAD of home 2 x the distance, within RTL_MIN_DIST the cone's height (at least 2 x NAV_ACC_RAD),
    else RTL_RETURN_ALT; never below the current height nor above RTL_RETURN_ALT. RTL_CONE_ANG 0: at
    least RTL_RETURN_ALT."""
    return_alt = params["RTL_RETURN_ALT"]
    cone_deg = params["RTL_CONE_ANG"]
    if cone_deg <= 0:
        return max(height_m, return_alt)
    acceptance = params["NAV_ACC_RAD"]
    altitude = return_alt
    if distance_to_home_m <= acceptance:
        altitude = 2.0 * distance_to_home_m
    else:
        if distance_to_home_m <= params["RTL_MIN_DIST"]:
            half_angle = math.radians(min(max(cone_deg, 1.0), 89.0))
            altitude = min(distance_to_home_m / math.tan(half_angle), altitude)
        altitude = max(altitude, 2.0 * acceptance)
    return min(max(altitude, height_m), max(return_alt, height_m))


def land_speed_m_s(height_m: float, params: ParameterStore) -> float:
    """The auto-land descent speed at ``height_m`` above ground: MPC_Z_V_AUTO_DN above MPC_LAND_ALT1,
    MPC_LAND_SPEED below MPC_LAND_ALT2, linear in between (FlightTaskAuto's gradual land speed)."""
    fast, slow = params["MPC_Z_V_AUTO_DN"], params["MPC_LAND_SPEED"]
    alt1, alt2 = params["MPC_LAND_ALT1"], params["MPC_LAND_ALT2"]
    if height_m >= alt1:
        return fast
    if height_m <= alt2 or alt1 <= alt2:
        return slow
    return slow + (fast - slow) * (height_m - alt2) / (alt1 - alt2)


class TakeoffState(enum.IntEnum):
    """TakeoffHandling's states, in their order (``TakeoffState`` in Takeoff.hpp)."""

    DISARMED = 0
    SPOOLUP = 1
    READY_FOR_TAKEOFF = 2
    RAMPUP = 3
    FLIGHT = 4


@dataclass
class TakeoffRamp:
    """PX4's smooth take-off (``TakeoffHandling::updateTakeoffState`` and ``updateRamp``, Takeoff.cpp).

    Armed, the motors spool up for COM_SPOOLUP_TIME; then, once a climb is wanted while landed, the
    upward speed limit ramps over MPC_TKO_RAMP_T from ``-g / MPC_Z_VEL_P_ACC`` (the setpoint whose P term
    cancels gravity: no thrust, ``generateInitialRampValue``) to the climb speed asked for; landed again,
    it waits for the next climb. Before the ramp ``MulticopterPositionControl::Run`` empties the setpoint
    and commands no thrust (``not_taken_off``): :meth:`limit_up_m_s` is then the initial ramp value, which
    keeps the vehicle on the ground. The vehicle lifts off once the limit passes zero, about
    ``MPC_TKO_RAMP_T * g / (g + MPC_Z_VEL_P_ACC * MPC_TKO_SPEED)`` into the ramp (1.86 s with PX4's
    defaults, after the 1 s spool-up). Not modelled: the tilt limit MPC_TILTMAX_LND until FLIGHT."""

    state: TakeoffState = TakeoffState.DISARMED
    progress: float = 0.0

    def update(
        self, dt_s: float, armed_for_s: float | None, landed: bool, want_takeoff: bool, params: ParameterStore
    ) -> TakeoffState:
        """One controller tick; ``armed_for_s`` is None while disarmed."""
        if armed_for_s is None:
            self.state, self.progress = TakeoffState.DISARMED, 0.0
            return self.state
        if self.state is TakeoffState.DISARMED:
            self.state = TakeoffState.SPOOLUP
        if self.state is TakeoffState.SPOOLUP and armed_for_s >= params["COM_SPOOLUP_TIME"]:
            self.state = TakeoffState.READY_FOR_TAKEOFF
        if self.state is TakeoffState.READY_FOR_TAKEOFF and want_takeoff:
            self.state, self.progress = TakeoffState.RAMPUP, 0.0
        elif self.state is TakeoffState.RAMPUP:
            ramp_s = params["MPC_TKO_RAMP_T"]
            self.progress = 1.0 if ramp_s <= dt_s else min(1.0, self.progress + dt_s / ramp_s)
            if self.progress >= 1.0:
                self.state = TakeoffState.FLIGHT
        elif self.state is TakeoffState.FLIGHT and landed:
            self.state = TakeoffState.READY_FOR_TAKEOFF
        return self.state

    def limit_up_m_s(self, desired_up_m_s: float, params: ParameterStore) -> float:
        """The upward speed limit now (``updateRamp``): the initial value before the ramp, then the ramp."""
        if self.state is TakeoffState.FLIGHT:
            return desired_up_m_s
        initial = -GRAVITY_M_S2 / max(params["MPC_Z_VEL_P_ACC"], 0.01)
        if self.state is TakeoffState.RAMPUP:
            return initial + self.progress * (desired_up_m_s - initial)
        return initial


@dataclass
class _Hysteresis:
    """systemlib::Hysteresis with a delay on the false -> true change only (as the land detector sets it)."""

    state: bool = True
    _since_s: float | None = None

    def update(self, condition: bool, now_s: float, delay_s: float) -> bool:
        if not condition:
            self.state, self._since_s = False, None
        elif not self.state:
            self._since_s = now_s if self._since_s is None else self._since_s
            if now_s - self._since_s >= delay_s:
                self.state = True
        return self.state


@dataclass
class LandDetector:
    """MulticopterLandDetector's three stages, each held for LNDMC_TRIG_TIME / 3 before the next:
    ground contact (armed, a descent commanded, no vertical movement faster than LNDMC_Z_VEL_MAX, low
    thrust: here, the airframe resting on the ground), maybe landed (ground contact, minimal thrust),
    landed (maybe landed). Disarmed, all three are true."""

    ground_contact: _Hysteresis = None  # type: ignore[assignment]
    maybe_landed: _Hysteresis = None  # type: ignore[assignment]
    landed_: _Hysteresis = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.ground_contact = _Hysteresis()
        self.maybe_landed = _Hysteresis()
        self.landed_ = _Hysteresis()

    def update(
        self,
        now_s: float,
        params: ParameterStore,
        armed: bool,
        resting_on_ground: bool,
        descent_commanded: bool,
        vertical_speed_m_s: float,
    ) -> tuple[bool, bool, bool]:
        """(ground contact, maybe landed, landed) after this update."""
        stage_s = params["LNDMC_TRIG_TIME"] / 3.0
        if not armed:
            contact = maybe = landed = True
        else:
            still = abs(vertical_speed_m_s) <= params["LNDMC_Z_VEL_MAX"]
            # ground contact needs a commanded descent until (maybe) landed
            commanded = descent_commanded or self.maybe_landed.state or self.landed_.state
            contact = resting_on_ground and still and commanded
            maybe = contact and self.ground_contact.state
            landed = maybe and self.maybe_landed.state
        a = self.ground_contact.update(contact, now_s, stage_s)
        b = self.maybe_landed.update(maybe and a, now_s, stage_s)
        c = self.landed_.update(landed and b, now_s, stage_s)
        return a, b, c

    @property
    def landed(self) -> bool:
        return self.landed_.state
