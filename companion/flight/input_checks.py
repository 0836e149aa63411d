"""Per-tick checks of the service's inputs that feed the state machine's failsafes (pure, no I/O).

* Range plausibility: a RANGE datagram with a return is implausible when its value is beyond
  ``failsafe.max_range_m``, its quality is below ``failsafe.min_range_quality``, or it jumps from the
  previous accepted return faster than ``failsafe.max_range_rate_m_s`` (plus 6 sigma of the sensor noise)
  and from the return before it (used or not): two returns in a row that agree are used, so an outlier
  that was accepted (the first return after a reset has nothing to be compared with) cannot refuse the good
  returns after it (with 25 % outliers of 30 m it did, for up to 1.5 s: a range-implausible failsafe at
  take-off in 3 of 6 dry runs). A frozen sensor is implausible too: a return bit-identical to the two
  before it (``FROZEN_READINGS`` in a row, the estimator's range screen's rule: a sensor with noise does
  not repeat itself exactly). An implausible range is not given to the estimator (it predicts only that
  step). One outlier is normal for a real sensor; ``failsafe.implausible_ticks`` implausible returns in a
  row raise RANGE_IMPLAUSIBLE.
* Estimator health: the estimate is diverged when it is not finite, when the position standard deviation
  sqrt(trace P_pos) exceeds ``failsafe.max_position_sigma_m``, or when the estimator's innovation gate
  refused ``failsafe.max_rejected_ticks`` updates in a row (innovations out of bounds; ticks without a
  range pair do not break the run).
* Battery: MAVLink's battery_remaining -1 means "unknown", and MAVSDK 4 passes it on as -1 % (measured
  against the mock: ``Battery(remaining_fraction=-1.0)``); a negative or NaN level is unknown
  (:func:`known_battery_fraction` gives NaN), its own case: no battery failsafe in flight, a failed
  ``guardian preflight``, an event in the flight log.
* Target 1 plausibility (:class:`Target1Plausibility`): a Target-1 fix is used only when its speed is at
  most ``failsafe.target1_max_speed_m_s``, its position lies inside the geofence, and, against the last
  plausible fix, its position is within ``failsafe.target1_max_jump_m`` of where that fix and its velocity
  put it and its velocity changed no faster than ``failsafe.target1_max_accel_m_s2``. The service keeps
  the last plausible fix and ages it, so a glitching broadcaster is Target 1 lost (RTL) after
  ``failsafe.target1_timeout_s``, and the guardians never follow the glitch meanwhile.
* Geofence: a cylinder about the mission origin, radius ``failsafe.geofence_radius_m`` and height
  ``failsafe.geofence_max_altitude_m`` (mission frame, NED: the height is -z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.estimators import FROZEN_READINGS
from companion.mission import FailsafeSection


@dataclass
class RangePlausibility:
    limits: FailsafeSection
    range_sigma_m: float
    last_range_m: float = math.nan
    last_time_s: float = math.nan
    implausible_in_row: int = 0
    implausible_total: int = 0
    previous_m: float = math.nan  # the previous return within the range and quality limits, used or not
    previous_time_s: float = math.nan
    raw_m: float = math.nan  # the previous return as received (any value)
    repeats: int = 0  # returns in a row equal to raw_m, bit for bit, before this one

    def check(self, range_m: float, measured_time_s: float, quality: int) -> bool:
        """Check one new return (call once per datagram); True when it may be used."""
        lim = self.limits
        self.repeats = self.repeats + 1 if range_m == self.raw_m else 0
        self.raw_m = range_m
        frozen = self.repeats >= FROZEN_READINGS - 1
        ok = 0.0 <= range_m <= lim.max_range_m and quality >= lim.min_range_quality and not frozen
        if ok and math.isfinite(self.last_range_m):
            previous_m, previous_time_s = self.previous_m, self.previous_time_s
            self.previous_m, self.previous_time_s = range_m, measured_time_s
            ok = self._within_reach(range_m, measured_time_s, self.last_range_m, self.last_time_s) or (
                math.isfinite(previous_m)
                and self._within_reach(range_m, measured_time_s, previous_m, previous_time_s)
            )
        if ok:
            self.last_range_m, self.last_time_s = range_m, measured_time_s
            self.implausible_in_row = 0
        else:
            self.implausible_in_row += 1
            self.implausible_total += 1
        return ok

    def _within_reach(self, range_m: float, time_s: float, from_m: float, from_time_s: float) -> bool:
        dt_s = max(0.0, time_s - from_time_s)
        return abs(range_m - from_m) <= self.limits.max_range_rate_m_s * dt_s + 6.0 * self.range_sigma_m

    @property
    def plausible(self) -> bool:
        """False once ``implausible_ticks`` returns in a row were implausible (until a plausible one)."""
        return self.implausible_in_row < self.limits.implausible_ticks

    def reset(self) -> None:
        self.last_range_m = self.last_time_s = math.nan
        self.previous_m = self.previous_time_s = math.nan
        self.raw_m, self.repeats = math.nan, 0
        self.implausible_in_row = 0


@dataclass
class EstimatorHealth:
    limits: FailsafeSection
    rejected_in_row: int = 0
    position_sigma_m: float = math.nan

    def update(
        self, valid: bool, position_ned_m: np.ndarray, covariance: np.ndarray, refused_in_row: int
    ) -> bool:
        """One estimator step (batch row 0 already taken); True while the estimate is healthy.

        ``refused_in_row`` is the estimator's count of gate refusals since its last accepted update
        (``EstimatorState.refused_in_row``): a step without a range pair neither adds to it nor resets
        it. Counted per tick here instead, a lock-out under 25 % outliers (about every other tick without
        a pair) never got past 11 of 40 while the gate refused 40 pairs in a row."""
        self.rejected_in_row = refused_in_row
        if not valid:
            self.position_sigma_m = math.nan
            return True  # no estimate yet (no return so far): nothing can have diverged
        # trace of the position block, summed in the order ndarray.trace sums it; math.sqrt = np.sqrt here
        item = covariance.item
        self.position_sigma_m = math.sqrt(max(0.0, item(0, 0) + item(1, 1) + item(2, 2)))
        north, east, down = position_ned_m.tolist()
        finite = (
            math.isfinite(north)
            and math.isfinite(east)
            and math.isfinite(down)
            and np.count_nonzero(np.isfinite(covariance)) == covariance.size
        )
        return (
            finite
            and self.position_sigma_m <= self.limits.max_position_sigma_m
            and self.rejected_in_row < self.limits.max_rejected_ticks
        )

    def reset(self) -> None:
        self.rejected_in_row = 0


@dataclass
class Target1Plausibility:
    limits: FailsafeSection
    position_ned_m: tuple[float, float, float] | None = None  # the last plausible fix
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fix_time_s: float = math.nan
    implausible_total: int = 0
    last_reason: str = ""  # why the latest refused fix was refused

    def check(
        self,
        position_ned_m: tuple[float, float, float],
        velocity_ned_m_s: tuple[float, float, float],
        fix_time_s: float,
    ) -> bool:
        """Check one new fix (once per datagram); True when it may be used (it becomes the reference)."""
        why = self._refusal(position_ned_m, velocity_ned_m_s, fix_time_s)
        if why:
            self.implausible_total += 1
            self.last_reason = why
            return False
        self.position_ned_m, self.velocity_ned_m_s = position_ned_m, velocity_ned_m_s
        self.fix_time_s = fix_time_s
        return True

    def _refusal(
        self,
        position_ned_m: tuple[float, float, float],
        velocity_ned_m_s: tuple[float, float, float],
        fix_time_s: float,
    ) -> str:
        lim = self.limits
        (pn, pe, pd), (vn, ve, vd) = position_ned_m, velocity_ned_m_s
        speed_m_s = math.sqrt(vn * vn + ve * ve + vd * vd)
        if not speed_m_s <= lim.target1_max_speed_m_s:  # NaN too
            return f"speed {speed_m_s:.1f} m/s above failsafe.target1_max_speed_m_s"
        if not (math.isfinite(pn) and math.isfinite(pe) and math.isfinite(pd)):
            return "position not finite"
        if not inside_geofence(np.array(position_ned_m), lim):
            return "outside the geofence"
        if self.position_ned_m is None:
            return ""
        dt_s = fix_time_s - self.fix_time_s
        if not dt_s > 0.0:  # the same fix again is fine; another one at that time or older is not
            return "" if position_ned_m == self.position_ned_m else "fix time not after the last plausible"
        (qn, qe, qd), (un, ue, ud) = self.position_ned_m, self.velocity_ned_m_s
        off_n, off_e, off_d = pn - qn - un * dt_s, pe - qe - ue * dt_s, pd - qd - ud * dt_s
        jump_m = math.sqrt(off_n * off_n + off_e * off_e + off_d * off_d)
        if jump_m > lim.target1_max_jump_m + 0.5 * lim.target1_max_accel_m_s2 * dt_s * dt_s:
            return f"jumped {jump_m:.1f} m from its track, above failsafe.target1_max_jump_m"
        accel_m_s2 = math.sqrt((vn - un) ** 2 + (ve - ue) ** 2 + (vd - ud) ** 2) / dt_s
        if accel_m_s2 > lim.target1_max_accel_m_s2:
            return f"accelerated {accel_m_s2:.1f} m/s^2, above failsafe.target1_max_accel_m_s2"
        return ""

    def reset(self) -> None:
        self.position_ned_m, self.fix_time_s = None, math.nan
        self.velocity_ned_m_s = (0.0, 0.0, 0.0)


def inside_geofence(position_ned_m: np.ndarray, limits: FailsafeSection) -> bool:
    north, east, down = position_ned_m.tolist()
    return math.hypot(north, east) <= limits.geofence_radius_m and -down <= limits.geofence_max_altitude_m


def known_battery_fraction(remaining_fraction: float) -> float:
    """The battery level 0..1, or NaN when the autopilot does not know it (-1 on MAVLink, or NaN)."""
    return remaining_fraction if remaining_fraction >= 0.0 else math.nan  # NaN >= 0 is False
