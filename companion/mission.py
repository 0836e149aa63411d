"""Mission files: TOML validated into frozen dataclasses (pure: parsing only, no other I/O).

One section of the file = one frozen dataclass; a field's metadata carries its unit (already part of the
key name: ``r1_m``, ``orbit_period_s``), its allowed range and, for strings, its allowed values. Unknown
keys, wrong types, out-of-range values and inconsistent combinations are refused with a
:class:`MissionError` naming the key path and the value. A later issue adds a section by writing a
dataclass and adding one field to :class:`Mission`.

Parameters the paper gives per step (nu, g(k), iota, v_check) are stored per second so the loop rate can
change without changing the flight path (``rate_hz`` is a separate key):
- ``control.orbit_period_s``      = 2 t / nu             (nu = 1/40 at t = 0.1 s -> 8 s)
- ``control.vertical_period_s``   = 16 t                 (g(k) = a cos(k pi / 8) -> 1.6 s at 10 Hz)
- ``control.iota_m_s``            = iota / t             (0.03 m/step -> 0.3 m/s)
- ``estimator.v_check_m_s``       = v_check / t
- ``estimator.compensator_delay_s`` = k~ t
``control.alpha`` stays a per-step contraction because Theorem 2's bound (|alpha| < 1/sqrt 3) is per step.
Heights and altitudes are positive up (metres above the mission origin); positions are NED (z down).

Flight safety (beyond the per-key ranges, each refusal names the key): the setpoint watchdog's deadline is
at most 1 s (under PX4's COM_OF_LOSS_T) and at least two control periods; the peer and range timeouts are
at most 2 s and at least two periods of their link; the interception radius is below the monitor orbit's
radius ``control.r2_m`` (guardians on that orbit must not declare an interception) and ``zones.z3_m``, and
not above ``flight.loss_radius_m``; Target 1's world model stays within its own plausibility bounds. With
``mission.purpose = "flight"`` (the default) also: an altitude floor at least ``MIN_ALTITUDE_FLOOR_M``
above the origin, a separation of at least ``MIN_SEPARATION_M`` and a ceiling inside the geofence.
``purpose = "simulation"`` (the paper's reproduction, with neither floor nor separation) is refused by the
service; so is ``engagement = "auto"`` unless the autopilot is the mock or ``--allow-auto-engagement`` is
given (:func:`check_flyable`).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

MIN_ALTITUDE_FLOOR_M = 1.0  # flight missions: setpoints stay this high above the origin, at least
MIN_SEPARATION_M = 0.5  # flight missions: the least safety.min_separation_m (two multicopters' span)


class MissionError(ValueError):
    """A mission file or override was refused; the message names the key path and the value."""


def _f(unit: str, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, **kw: Any):
    """Field metadata: unit and allowed range (inclusive unless ``lo_open``)."""
    meta = {"unit": unit, "min": lo, "max": hi, "lo_open": lo_open}
    return field(metadata=meta, **kw)


def _choice(*choices: str, **kw: Any):
    return field(metadata={"choices": choices}, **kw)


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the mission frame (NED about this point)."""

    # WGS-84 latitude of the mission frame's origin
    lat_deg: float = _f("deg", -90.0, 90.0)
    # WGS-84 longitude of the mission frame's origin
    lon_deg: float = _f("deg", -180.0, 180.0)
    # altitude of the origin above mean sea level (as PX4 reports it)
    alt_m: float = _f("m", -500.0, 9000.0)


@dataclass(frozen=True)
class MissionSection:
    # shown in logs and reports
    name: str
    origin: Origin
    # control-loop and estimator rate; per-second parameters are converted with it
    rate_hz: float = _f("Hz", 1.0, 200.0)
    # simulated mission length (guardian sim; the dry run's story budget); with after_interception =
    # "protect" also the service's: it returns this long after PROTECT began, when no target is tracked
    duration_s: float = _f("s", 0.0, 3600.0, lo_open=True)
    # who authorises take-down: an operator's `guardian engage`, or `auto` (dry runs only)
    engagement: str = _choice("operator", "auto", default="operator")
    # after an interception: `return` (RTL, the mission ends) or `protect` (hold, then protect Target 1
    # against the next Target 2; a new take-down needs a new `engage` unless engagement is `auto`)
    after_interception: str = _choice("return", "protect", default="return")
    # `flight`: the flight-safety rules apply (see "Flight safety" in companion/mission.py); `simulation`:
    # for `guardian sim` only (the paper's reproduction has no altitude floor and no separation), and
    # `guardian run` / `guardian dry-run` refuse to fly it
    purpose: str = _choice("flight", "simulation", default="flight")


@dataclass(frozen=True)
class GuardiansSection:
    """Initial guardian positions (NED, m): row 0 = guardian 1, row 1 = guardian 2."""

    # where guardian 1 and guardian 2 start the mission, NED about the origin
    start_ned_m: tuple[Vec3, Vec3]


@dataclass(frozen=True)
class EstimatorSection:
    # Target 2 estimator: the paper's `tpe`, `kf` on varpi, `ekf` on the raw ranges, `imm` (beyond the
    # paper): two kf models on varpi, quiet and manoeuvring, mixed by how well each predicts the ranges, or
    # `gsf` (beyond the paper): 16 kf components spread round the ranges' intersection circle within 12 m,
    # weighted by how well each predicts varpi and the circle's radius (companion.core.gsf_filter)
    kind: str = _choice("tpe", "kf", "ekf", "imm", "gsf")
    range_sigma_m: float = _f("m", 0.0, 10.0, lo_open=True)  # the filter's assumed range noise
    v_check_m_s: float = _f("m/s", 0.0, 100.0, lo_open=True)  # bound on T2 speed (paper v_check / t)
    forgetting_factor: float = _f("", 0.0, 1.0, lo_open=True, default=0.45)  # TPE gamma_1
    compensator_delay_s: float = _f("s", 0.0, 600.0, default=2.0)  # TPE k~ (as time)
    rls_initial_gain: float = _f("1/m^2", 0.0, 1e6, lo_open=True, default=1.0)  # TPE eta_1(0) = g I
    process_accel_m_s2: float = _f("m/s^2", 0.0, 100.0, lo_open=True, default=1.0)  # kf/ekf white accel
    # kf/ekf prior standard deviation of Target 2's position
    initial_position_sigma_m: float = _f("m", 0.0, 1e4, lo_open=True, default=30.0)
    # kf/ekf prior standard deviation of Target 2's velocity
    initial_velocity_sigma_m_s: float = _f("m/s", 0.0, 1e3, lo_open=True, default=5.0)
    # kf/ekf innovation gate; 0 = off. With it on, a range is used only within reach of one of its sensor's
    # two previous readings (at v_check_m_s plus the guardians' speed limit), against gross outliers
    gate_sigma: float = _f("sigma", 0.0, 1e3, default=0.0)
    ekf_switch_sigma_m: float = _f("m", 0.0, 1e4, lo_open=True, default=0.3)  # ekf: varpi until this sigma
    # imm: the manoeuvring model's white acceleration (the quiet model's is process_accel_m_s2)
    manoeuvre_accel_m_s2: float = _f("m/s^2", 0.0, 100.0, lo_open=True, default=2.0)
    # imm: mean time the target keeps to one model (quiet or manoeuvring) before switching
    manoeuvre_switch_s: float = _f("s", 0.0, 1e4, lo_open=True, default=5.0)
    # imm: the manoeuvring model's probability when the estimate starts
    manoeuvre_prior: float = _f("", 0.0, 1.0, default=0.5)
    # imm: each model also updates on the radius of the ranges' intersection circle (Target 2's distance
    # from the guardians' baseline, which varpi does not observe; companion.core.imm_filter)
    imm_ring_update: bool = True
    # kf/ekf with the gate on: start again from the current range pair once the gate has refused this many
    # updates in a row (a lock-out: the estimate drifted off and good ranges look like outliers), unless a
    # range jumped and stayed (a fault: failsafe.max_rejected_ticks ends it); 0 = never
    gate_lockout_ticks: int = _f("ticks", 0.0, 1e4, default=10)


@dataclass(frozen=True)
class ControlSection:
    # Per-step contraction of the tracking error, e+ = alpha e (Appendix B). Theorem 2's sufficient bound
    # is |alpha| < 1/sqrt(3); the error dynamics are stable for |alpha| < 1, which is what is enforced.
    alpha: float = _f("per step", -0.999, 0.999)
    # time for one orbit (paper: 2 t / nu)
    orbit_period_s: float = _f("s", 0.0, 3600.0, lo_open=True)
    vertical_amplitude: float = _f("fraction of r", 0.0, 2.0)  # a in g(k) = a cos(...)
    # period of the vertical term g(k) (paper: 16 t)
    vertical_period_s: float = _f("s", 0.0, 3600.0, lo_open=True)
    # orbit radius around Target 1 (protect, Omega1)
    r1_m: float = _f("m", 0.0, 500.0, lo_open=True)
    # orbit radius around Target 2 (monitor, Omega2)
    r2_m: float = _f("m", 0.0, 500.0, lo_open=True)
    # final radius of the take-down (Omega3): r3 shrinks from r2 to r_bar
    r_bar_m: float = _f("m", 0.0, 500.0, lo_open=True)
    # the r3 law's margin iota (paper: per step), per second
    iota_m_s: float = _f("m/s", 0.0, 100.0)
    height_above_target1_m: float = _f("m", -100.0, 1000.0)  # h: virtual point above Target 1
    formation_phase_deg: float = _f("deg", -360.0, 360.0, default=180.0)  # 180 = the paper's AS
    # beyond the paper: a in g(k) while encircling Target 2 (Omega2/Omega3); -1 = vertical_amplitude. A larger
    # vertical term observes Target 2's height better without shaking the orbit around Target 1.
    vertical_amplitude_target2: float = _f("fraction of r", -1.0, 2.0, default=-1.0)
    # beyond the paper: a in g(k) in the take-down (Omega3); -1 = vertical_amplitude_target2. A tall orbit
    # observes Target 2's height in Omega2; a flat one keeps the climb and descent limits for the chase
    vertical_amplitude_takedown: float = _f("fraction of r", -1.0, 2.0, default=-1.0)
    # beyond the paper: both guardians' height above Target 2's estimate while encircling it (Omega2 and
    # Omega3), a fraction of r, negative below. Level opposite guardians see Target 2 along their baseline
    # only; leaning lines of sight also observe its height to first order (and no mirror image)
    elevation_target2: float = _f("fraction of r", -2.0, 2.0, default=0.0)
    # yaw setpoint: the attitude law's `world` (north), or `face_target` (face the orbit centre)
    yaw_mode: str = _choice("world", "face_target", default="world")
    # beyond the paper: cap the law's feedback at the speed that stops within |e| at the acceleration limit
    # a, for a vehicle safety.velocity_lag_s late L: sqrt((a L)^2 + 2 a |e|) - a L
    braking_aware: bool = False
    # beyond the paper: "both" guardians close in (the paper), or "striker": guardian 1 closes in while
    # guardian 2 keeps the r2 orbit and keeps observing
    takedown_mode: str = _choice("both", "striker", default="both")
    # beyond the paper: a lead for the take-down: its orbit is centred this far ahead of the estimate along
    # its velocity (the guardians wait where Target 2 will be); 0 = off (the paper: on the estimate)
    takedown_lead_s: float = _f("s", 0.0, 10.0, default=0.0)
    # beyond the paper: the last takedown_level_m of the r3 countdown (r3 from r_bar + this down to r_bar)
    # flies level: the closing guardians' height offset (elevation_target2 and the vertical term) fades to
    # 0. Lowered by 0.8 r, the r_bar orbit is r_bar sqrt(1 + 0.8^2) = 0.64 m from the estimate at r_bar
    # 0.5 m: outside a 0.6 m capture radius even on a perfect estimate. 0 = off
    takedown_level_m: float = _f("m", 0.0, 100.0, default=0.0)
    # beyond the paper: the formation phase around Target 2. "fixed": formation_phase_deg (the paper's
    # law). "uncertainty": from formation_phase_deg towards formation_phase_min_deg as the estimate's sigma
    # across the guardians' baseline grows to formation_phase_sigma_m (two ranges from opposite sides see
    # Target 2 across their baseline only to second order; at 90 deg their lines of sight are square),
    # turning at most formation_phase_rate_deg_s, and never so narrow in a take-down with both guardians
    # closing in that they come within 1.5 safety.min_separation_m of each other
    formation_phase_law: str = _choice("fixed", "uncertainty", default="fixed")
    formation_phase_min_deg: float = _f("deg", 0.0, 360.0, default=90.0)
    formation_phase_sigma_m: float = _f("m", 0.0, 1e3, lo_open=True, default=1.0)
    formation_phase_rate_deg_s: float = _f("deg/s", 0.0, 3600.0, lo_open=True, default=20.0)


@dataclass(frozen=True)
class ZonesSection:
    # inner zone: Target 2 closer than this to Target 1's virtual point is a failed defence
    z1_m: float = _f("m", 0.0, 1e4, lo_open=True)
    # take-down zone boundary (Omega3 below it)
    z2_m: float = _f("m", 0.0, 1e4, lo_open=True)
    # warning zone boundary (Omega2 below it, Omega1 at or above)
    z3_m: float = _f("m", 0.0, 1e4, lo_open=True)
    # a zone is left only this far beyond its boundary (no chatter)
    hysteresis_m: float = _f("m", 0.0, 1e3, default=1.0)
    # least time in a zone before it may change again
    min_dwell_s: float = _f("s", 0.0, 600.0, default=0.5)
    # once in Omega3, stay there
    latch_takedown: bool = True
    # beyond the paper: decide the zone on the larger of the estimate's distance and the lower bound each
    # guardian's own range gives (triangle inequality), so an unsettled estimate cannot engage a far target
    range_lower_bound: bool = True
    # beyond the paper: zones on time to go. A Target 2 closing faster than this (its estimate's closing
    # speed on Target 1's virtual point) has its distance beyond z1 scaled by this speed over its own, so
    # it meets z2 and z3 as long before reaching z1 as one closing at this speed (the take-down's r3 countdown
    # runs at this speed too); slower targets keep the paper's distances. 0 = off (the paper)
    closing_speed_m_s: float = _f("m/s", 0.0, 100.0, default=0.0)


@dataclass(frozen=True)
class SafetySection:
    # horizontal speed limit of the filtered setpoint (PX4 MPC_XY_VEL_MAX or less)
    max_speed_xy_m_s: float = _f("m/s", 0.0, 100.0, lo_open=True)
    # climb speed limit (PX4 MPC_Z_VEL_MAX_UP or less)
    max_speed_up_m_s: float = _f("m/s", 0.0, 100.0, lo_open=True)
    # descent speed limit (PX4 MPC_Z_VEL_MAX_DN or less)
    max_speed_down_m_s: float = _f("m/s", 0.0, 100.0, lo_open=True)
    # horizontal change of the setpoint per second (PX4 MPC_ACC_HOR or less)
    max_accel_xy_m_s2: float = _f("m/s^2", 0.0, 1e6, lo_open=True)
    # vertical change of the setpoint per second
    max_accel_z_m_s2: float = _f("m/s^2", 0.0, 1e6, lo_open=True)
    # lowest height above the origin a setpoint may lead to
    altitude_floor_m: float = _f("m", -1000.0, 10000.0)
    # highest height above the origin a setpoint may lead to
    altitude_ceiling_m: float = _f("m", -1000.0, 10000.0)
    # the guardians are never commanded closer than this to each other
    min_separation_m: float = _f("m", 0.0, 1000.0)
    # speed at which guardians already too close are pushed apart
    separation_recovery_m_s: float = _f("m/s", 0.0, 100.0, default=1.0)
    # beyond the paper: outside the take-down no guardian is commanded closer than this to the estimate
    # of Target 2 (its approach is braked, it slides round); 0 = off (the paper)
    target2_clearance_m: float = _f("m", 0.0, 500.0, default=2.0)
    # how late the vehicle's velocity follows a setpoint (PX4's velocity loop: 0.62 s with PX4's default
    # gains, sitl.multicopter.model.velocity_step_lag_s): the Target-2 clearance, the separation braking and
    # the braking-aware law (control.braking_aware) start braking this much earlier, and the guardian
    # separation keeps the vehicles' lag-predicted positions (position + this x measured velocity) apart
    velocity_lag_s: float = _f("s", 0.0, 10.0, default=0.3)
    # beyond the paper: brake the guardians' approach to each other in time for velocity_lag_s, so lagging
    # vehicles stay min_separation_m apart: "outside_takedown" (where they fly fast: a guardian crossing to
    # the monitor orbit passed its peer at 5 m/s and came within 0.45 m), "always" (the take-down then
    # misses more often with takedown_mode "both"), or "off" (the one-step guard only)
    separation_braking: str = _choice("off", "outside_takedown", "always", default="outside_takedown")
    # beyond the paper: the orbit around Target 2 is centred no lower than this above altitude_floor_m, so a
    # Target 2 under the floor is shadowed from above, not pressed against the floor; once its estimate is
    # more than control.r_bar_m under the floor (out of reach) the status says so, and after 5 s of it the
    # take-down radius widens to r_bar_m + min_separation_m / 2
    shadow_height_m: float = _f("m", 0.0, 100.0, default=0.25)


@dataclass(frozen=True)
class Target1Section:
    """The protected ground vehicle: constant speed on a constant-curvature path (world model)."""

    # where the protected vehicle starts, NED about the origin
    start_ned_m: Vec3
    # its ground speed
    speed_m_s: float = _f("m/s", 0.0, 100.0)
    # its initial heading, from north
    heading_deg: float = _f("deg", -360.0, 360.0)
    turn_rate_deg_s: float = _f("deg/s", -90.0, 90.0)  # negative = left turn


@dataclass(frozen=True)
class Target2Section:
    """The hostile drone (world model): pursuit of a point above Target 1, optionally evasive."""

    # where the hostile drone starts, NED about the origin
    start_ned_m: Vec3
    # its approach speed
    speed_m_s: float = _f("m/s", 0.0, 100.0)
    # it flies at a point this far above Target 1
    aim_height_m: float = _f("m", -100.0, 1000.0, default=2.0)
    # `straight` pursuit, or `evasive` (weaving plus random acceleration)
    mode: str = _choice("straight", "evasive", default="straight")
    # standard deviation of a random offset of its start, per axis
    start_jitter_m: float = _f("m", 0.0, 1000.0, default=0.0)
    # evasive: amplitude of the sideways weave
    weave_amplitude_m: float = _f("m", 0.0, 1000.0, default=0.0)
    # evasive: period of the weave
    weave_period_s: float = _f("s", 0.0, 3600.0, lo_open=True, default=6.0)
    # evasive: the random acceleration per axis, as the diffusion sigma_a of an Ornstein-Uhlenbeck velocity
    # perturbation du = -u / tau dt + sigma_a dW (its mean over any 1 s has this standard deviation; the
    # perturbation's stationary sigma is sigma_a sqrt(tau / 2)); the same at every rate_hz
    accel_sigma_m_s2: float = _f("m/s^2", 0.0, 100.0, default=0.0)
    # evasive: correlation time of the random acceleration
    accel_correlation_s: float = _f("s", 0.0, 3600.0, lo_open=True, default=3.0)
    # evasive: speed bound
    max_speed_m_s: float = _f("m/s", 0.0, 100.0, lo_open=True, default=5.0)


@dataclass(frozen=True)
class SensorSection:
    """The range sensor (world model): Gaussian noise, dropouts and gross outliers."""

    # standard deviation of the Gaussian range noise
    range_sigma_m: float = _f("m", 0.0, 100.0)
    # chance that a range sample is missing
    dropout_probability: float = _f("", 0.0, 1.0, default=0.0)
    # chance that a range sample is a gross outlier
    outlier_probability: float = _f("", 0.0, 1.0, default=0.0)
    # standard deviation of an outlier's error
    outlier_sigma_m: float = _f("m", 0.0, 1e4, default=5.0)


@dataclass(frozen=True)
class SimSection:
    # a guardian this close to Target 2 takes it down (the world's hit rule)
    capture_radius_m: float = _f("m", 0.0, 100.0, lo_open=True)
    settle_s: float = _f("s", 0.0, 600.0, default=3.0)  # excluded from tracking RMSE after a zone change
    operator_delay_s: float = _f("s", 0.0, 3600.0, default=0.0)  # engagement="operator": authorisation lag
    # dry run: a new Target 2 this long after each hit (from target2.start_ned_m about Target 1's
    # current position, with its jitter); 0 = never (guardian sim stops at the first capture)
    target2_respawn_s: float = _f("s", 0.0, 3600.0, default=0.0)
    # how guardian sim flies the guardians: `px4` (PX4's velocity controller on a quadrotor airframe,
    # sitl.multicopter) or `ideal` (exactly the commanded velocity, p += dt v: the paper's kinematics)
    vehicle_model: str = _choice("px4", "ideal", default="px4")
    # vehicle_model = "px4": PX4 parameters by their PX4 names ([sim.px4] MPC_XY_VEL_P_ACC = 2.0), over PX4's
    # defaults; the simulator refuses unknown names and values outside PX4's ranges
    px4: dict[str, float] = field(default_factory=dict)


def _ports(default: tuple[int, int]):
    return field(metadata={"unit": "port", "min": 1.0, "max": 65535.0}, default=default)


@dataclass(frozen=True)
class LinksSection:
    """Where the service's UDP endpoints bind and send (guardian N uses index N-1 of each pair)."""

    # address every guardian endpoint binds
    bind_host: str = "127.0.0.1"
    # address of the other guardian
    peer_host: str = "127.0.0.1"
    # guardian N binds peer_ports[N-1] and sends to the other one
    peer_ports: tuple[int, int] = _ports((15601, 15602))
    # guardian N receives its range feed on range_ports[N-1]
    range_ports: tuple[int, int] = _ports((15611, 15612))
    # guardian N receives Target 1's broadcast on target1_ports[N-1]
    target1_ports: tuple[int, int] = _ports((15621, 15622))
    # rate of the peer-state datagrams
    peer_rate_hz: float = _f("Hz", 1.0, 200.0, default=10.0)
    max_range_pair_skew_s: float = _f("s", 0.0, 10.0, lo_open=True, default=0.25)  # older peer range: unused


@dataclass(frozen=True)
class FlightSection:
    """How the service flies the vehicle (take-off, abort, interception, watchdog)."""

    takeoff_altitude_m: float = _f("m", 0.5, 500.0, default=5.0)  # above the take-off point
    # take-off is complete within this of takeoff_altitude_m
    takeoff_tolerance_m: float = _f("m", 0.0, 50.0, lo_open=True, default=0.5)
    # what `guardian abort` makes the vehicle do
    abort_action: str = _choice("rtl", "land", "hold", default="rtl")
    interception_radius_m: float = _f("m", 0.0, 100.0, lo_open=True, default=1.5)  # range collapse
    # range collapse: consecutive ticks within interception_radius_m, then as many ticks with no return
    interception_ticks: int = _f("ticks", 1.0, 1e4, default=5)
    loss_radius_m: float = _f("m", 0.0, 1000.0, lo_open=True, default=5.0)  # loss after take-down
    # loss after take-down: consecutive no-return ticks
    loss_ticks: int = _f("ticks", 1.0, 1e4, default=25)
    # hold after an interception before returning
    intercepted_hold_s: float = _f("s", 0.0, 600.0, default=3.0)
    # PREFLIGHT gives up (back to IDLE) after this
    preflight_timeout_s: float = _f("s", 0.0, 3600.0, lo_open=True, default=60.0)
    # setpoint deadline: at most 1 s, below PX4's offboard-loss timeout (COM_OF_LOSS_T, 1 s by default), so
    # the watchdog holds before PX4 acts on a stale stream; at least two control periods (1 / rate_hz)
    watchdog_deadline_s: float = _f("s", 0.0, 1.0, lo_open=True, default=0.25)
    # how long `guardian run` waits for the autopilot
    autopilot_connect_timeout_s: float = _f("s", 0.0, 600.0, lo_open=True, default=30.0)
    command_retry_s: float = _f("s", 0.0, 60.0, lo_open=True, default=2.0)  # retry a failed mode change


@dataclass(frozen=True)
class FailsafeSection:
    """Input-age limits and failsafe thresholds (actions: companion.core.statemachine's table)."""

    # peer state older than this: peer lost (RTL). At most 2 s: the separation guard extrapolates the
    # peer's last report by its age, which at the speed limit is metres per second of guessing; at least
    # two peer-link periods (2 / links.peer_rate_hz)
    peer_timeout_s: float = _f("s", 0.0, 2.0, lo_open=True, default=0.5)
    # Target 1 broadcast older than this: Target 1 lost (RTL)
    target1_timeout_s: float = _f("s", 0.0, 60.0, lo_open=True, default=1.0)
    # range feed older than this: range lost (RTL). At most 2 s (the estimate of Target 2 is a prediction
    # only meanwhile); at least two control periods (2 / mission.rate_hz)
    range_timeout_s: float = _f("s", 0.0, 2.0, lo_open=True, default=0.5)
    autopilot_timeout_s: float = _f("s", 0.0, 60.0, lo_open=True, default=1.0)  # no position telemetry
    # battery at or below this: RTL
    low_battery_fraction: float = _f("", 0.0, 1.0, default=0.30)
    # battery at or below this: LAND
    critical_battery_fraction: float = _f("", 0.0, 1.0, default=0.15)
    geofence_radius_m: float = _f("m", 0.0, 1e5, lo_open=True, default=500.0)  # horizontal, about origin
    geofence_max_altitude_m: float = _f("m", 0.0, 1e4, lo_open=True, default=120.0)  # above origin
    # Target 1's broadcast is implausible when its position is further than this from where its previous
    # fix and velocity put it (a GPS glitch), ...
    target1_max_jump_m: float = _f("m", 0.0, 1e4, lo_open=True, default=10.0)
    # ... when it reports a speed above this, ...
    target1_max_speed_m_s: float = _f("m/s", 0.0, 200.0, lo_open=True, default=30.0)
    # ... or when its velocity changed faster than this since the previous fix; an implausible Target 1
    # is not used (the last plausible one is extrapolated) and counts as Target 1 lost (its failsafe)
    target1_max_accel_m_s2: float = _f("m/s^2", 0.0, 1e3, lo_open=True, default=10.0)
    max_range_m: float = _f("m", 0.0, 2e4, lo_open=True, default=1000.0)  # longer: implausible
    max_range_rate_m_s: float = _f("m/s", 0.0, 1e3, lo_open=True, default=20.0)  # faster jump: implausible
    # range samples of lower quality are implausible
    min_range_quality: int = _f("percent", 0.0, 100.0, default=0)
    implausible_ticks: int = _f("ticks", 1.0, 1e4, default=10)  # consecutive implausible -> failsafe
    max_position_sigma_m: float = _f("m", 0.0, 1e5, lo_open=True, default=200.0)  # sqrt(trace P_pos)
    # the gate refused this many updates in a row (ticks without a range pair do not break the run)
    max_rejected_ticks: int = _f("ticks", 1.0, 1e4, default=40)


@dataclass(frozen=True)
class Mission:
    mission: MissionSection
    guardians: GuardiansSection
    estimator: EstimatorSection
    control: ControlSection
    zones: ZonesSection
    safety: SafetySection
    target1: Target1Section
    target2: Target2Section
    sensor: SensorSection
    sim: SimSection
    links: LinksSection = field(default_factory=LinksSection)
    flight: FlightSection = field(default_factory=FlightSection)
    failsafe: FailsafeSection = field(default_factory=FailsafeSection)


# --------------------------------------------------------------------------- validation


def _fmt(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def _convert(tp: Any, value: Any, path: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise MissionError(f"{path} = {_fmt(value)}: expected a table [{path}]")
        return _build(tp, value, path)
    if origin is dict:
        if not isinstance(value, dict):
            raise MissionError(f"{path} = {_fmt(value)}: expected a table [{path}] of NAME = number")
        item_type = typing.get_args(tp)[1]
        return {str(k): _convert(item_type, v, f"{path}.{k}", {}) for k, v in value.items()}
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list) or len(value) != len(args):
            raise MissionError(f"{path} = {_fmt(value)}: expected an array of {len(args)} items")
        return tuple(
            _convert(a, v, f"{path}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if tp is bool:
        if not isinstance(value, bool):
            raise MissionError(f"{path} = {_fmt(value)}: expected true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MissionError(f"{path} = {_fmt(value)}: expected an integer")
        lo, hi = meta.get("min"), meta.get("max")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise MissionError(f"{path} = {_fmt(value)}: out of range [{lo:g}, {hi:g}]")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            unit = meta.get("unit")
            raise MissionError(f"{path} = {_fmt(value)}: expected a number" + (f" in {unit}" if unit else ""))
        try:
            number = float(value)
        except OverflowError:  # an integer beyond the float range
            raise MissionError(f"{path} = {_fmt(value)}: too large for a number") from None
        if not math.isfinite(number):
            raise MissionError(f"{path} = {_fmt(value)}: must be finite")
        lo, hi, unit = meta.get("min"), meta.get("max"), meta.get("unit", "")
        low_bad = lo is not None and (number <= lo if meta.get("lo_open") else number < lo)
        if low_bad or (hi is not None and number > hi):
            bracket = "(" if meta.get("lo_open") else "["
            raise MissionError(f"{path} = {_fmt(value)}: out of range {bracket}{lo}, {hi}] {unit}".rstrip())
        return number
    if tp is str:
        if not isinstance(value, str):
            raise MissionError(f"{path} = {_fmt(value)}: expected a string")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise MissionError(f"{path} = {_fmt(value)}: must be one of {', '.join(map(repr, choices))}")
        return value
    raise TypeError(f"unsupported schema type {tp!r} at {path}")  # a schema bug, not user input


def _build(cls: type, table: Mapping[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in table:
        if key not in fields:
            path = f"{prefix}.{key}" if prefix else key
            near = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.6)
            hint = f" (did you mean {near[0]!r}? units are part of key names)" if near else ""
            raise MissionError(f"{path} = {_fmt(table[key])}: unknown key{hint}")
    values: dict[str, Any] = {}
    for name, fld in fields.items():
        path = f"{prefix}.{name}" if prefix else name
        if name in table:
            values[name] = _convert(hints[name], table[name], path, fld.metadata)
        elif fld.default is dataclasses.MISSING and fld.default_factory is dataclasses.MISSING:
            raise MissionError(f"{path}: missing required key")
    return cls(**values)


def _check_consistency(m: Mission) -> None:
    def need(ok: bool, msg: str) -> None:
        if not ok:
            raise MissionError(msg)

    z = m.zones
    need(z.z1_m < z.z2_m, f"zones.z2_m = {z.z2_m}: must be greater than zones.z1_m ({z.z1_m})")
    need(z.z2_m < z.z3_m, f"zones.z3_m = {z.z3_m}: must be greater than zones.z2_m ({z.z2_m})")
    c = m.control
    need(c.r_bar_m < c.r2_m, f"control.r_bar_m = {c.r_bar_m}: must be less than control.r2_m ({c.r2_m})")
    need(
        c.vertical_amplitude_target2 == -1.0 or c.vertical_amplitude_target2 >= 0.0,
        f"control.vertical_amplitude_target2 = {c.vertical_amplitude_target2}: must be -1 (same as "
        "control.vertical_amplitude) or in [0, 2]",
    )
    need(
        c.vertical_amplitude_takedown == -1.0 or c.vertical_amplitude_takedown >= 0.0,
        f"control.vertical_amplitude_takedown = {c.vertical_amplitude_takedown}: must be -1 (same as "
        "control.vertical_amplitude_target2) or in [0, 2]",
    )
    s = m.safety
    need(
        s.target2_clearance_m < c.r2_m,
        f"safety.target2_clearance_m = {s.target2_clearance_m}: must be less than control.r2_m ({c.r2_m}), "
        "the monitor orbit's radius",
    )
    need(
        s.altitude_floor_m < s.altitude_ceiling_m,
        f"safety.altitude_ceiling_m = {s.altitude_ceiling_m}: must be above safety.altitude_floor_m "
        f"({s.altitude_floor_m})",
    )
    f = m.failsafe
    need(
        f.critical_battery_fraction <= f.low_battery_fraction,
        f"failsafe.critical_battery_fraction = {f.critical_battery_fraction}: must not exceed "
        f"failsafe.low_battery_fraction ({f.low_battery_fraction})",
    )
    for name in ("peer_ports", "range_ports", "target1_ports"):
        pair = getattr(m.links, name)
        need(pair[0] != pair[1], f"links.{name} = {list(pair)}: the two guardians need different ports")
    dt = 1.0 / m.mission.rate_hz
    need(
        m.mission.duration_s >= dt,
        f"mission.duration_s = {m.mission.duration_s}: shorter than one step ({dt} s)",
    )
    _check_flight_safety(m, need)


def _check_flight_safety(m: Mission, need: Any) -> None:
    """Flight safety: cross-key rules for the values that keep a flying guardian safe (module doc).

    The altitude floor and the separation apply to ``mission.purpose = "flight"`` only: the paper's
    simulation has neither (``purpose = "simulation"``, which the service refuses to fly)."""
    s, fl, f, t1 = m.safety, m.flight, m.failsafe, m.target1
    dt = 1.0 / m.mission.rate_hz
    if m.mission.purpose == "flight":
        need(
            s.altitude_floor_m >= MIN_ALTITUDE_FLOOR_M,
            f"safety.altitude_floor_m = {s.altitude_floor_m}: must be at least {MIN_ALTITUDE_FLOOR_M} m "
            "above the origin (a setpoint must never lead into the ground; mission.purpose = \"simulation\" "
            "lifts this for guardian sim)",
        )
        need(
            s.min_separation_m >= MIN_SEPARATION_M,
            f"safety.min_separation_m = {s.min_separation_m}: must be at least {MIN_SEPARATION_M} m (two "
            "multicopters' span; mission.purpose = \"simulation\" lifts this for guardian sim)",
        )
        need(
            s.altitude_ceiling_m <= f.geofence_max_altitude_m,
            f"safety.altitude_ceiling_m = {s.altitude_ceiling_m}: must not be above "
            f"failsafe.geofence_max_altitude_m ({f.geofence_max_altitude_m}): a setpoint may not lead "
            "outside the fence",
        )
    need(
        fl.watchdog_deadline_s >= 2.0 * dt,
        f"flight.watchdog_deadline_s = {fl.watchdog_deadline_s}: must be at least two control periods "
        f"({2.0 * dt:g} s at mission.rate_hz = {m.mission.rate_hz:g}), or every tick trips it",
    )
    need(
        f.range_timeout_s >= 2.0 * dt,
        f"failsafe.range_timeout_s = {f.range_timeout_s}: must be at least two control periods "
        f"({2.0 * dt:g} s at mission.rate_hz = {m.mission.rate_hz:g})",
    )
    peer_dt = 1.0 / m.links.peer_rate_hz
    need(
        f.peer_timeout_s >= 2.0 * peer_dt,
        f"failsafe.peer_timeout_s = {f.peer_timeout_s}: must be at least two peer-link periods "
        f"({2.0 * peer_dt:g} s at links.peer_rate_hz = {m.links.peer_rate_hz:g})",
    )
    need(
        fl.interception_radius_m < m.control.r2_m and fl.interception_radius_m < m.zones.z3_m,
        f"flight.interception_radius_m = {fl.interception_radius_m}: must be less than control.r2_m "
        f"({m.control.r2_m}) and zones.z3_m ({m.zones.z3_m}): guardians on the monitor orbit would "
        "declare an interception",
    )
    need(
        fl.interception_radius_m <= fl.loss_radius_m,
        f"flight.interception_radius_m = {fl.interception_radius_m}: must not exceed flight.loss_radius_m "
        f"({fl.loss_radius_m})",
    )
    need(
        t1.speed_m_s <= f.target1_max_speed_m_s,
        f"target1.speed_m_s = {t1.speed_m_s}: above failsafe.target1_max_speed_m_s "
        f"({f.target1_max_speed_m_s}): its own broadcast would be refused",
    )
    turn_accel_m_s2 = t1.speed_m_s * math.radians(abs(t1.turn_rate_deg_s))
    need(
        turn_accel_m_s2 <= f.target1_max_accel_m_s2,
        f"target1.turn_rate_deg_s = {t1.turn_rate_deg_s}: its turn at target1.speed_m_s = {t1.speed_m_s} "
        f"needs {turn_accel_m_s2:.3g} m/s^2, above failsafe.target1_max_accel_m_s2 "
        f"({f.target1_max_accel_m_s2})",
    )


def check_flyable(mission: Mission, *, autopilot_is_mock: bool, allow_auto_engagement: bool) -> str | None:
    """What refuses to fly this mission (None: nothing): a ``simulation`` mission, and ``engagement =
    "auto"`` unless the autopilot is the mock (a dry run) or the operator allowed it explicitly (SITL)."""
    if mission.mission.purpose != "flight":
        return (
            f"mission.purpose = {mission.mission.purpose!r}: for guardian sim only (its flight-safety values "
            "are not checked); fly a mission with purpose = \"flight\""
        )
    if mission.mission.engagement == "auto" and not (autopilot_is_mock or allow_auto_engagement):
        return (
            "mission.engagement = 'auto': take-down without an operator's `engage` is for the mock autopilot "
            "(a dry run) only; for SITL pass --allow-auto-engagement, otherwise set engagement = \"operator\""
        )
    return None


# --------------------------------------------------------------------------- fingerprints


# The sections the two guardians compare: every one but [links], whose addresses and ports are each drone's
# own (each sends to the other's address; the dry run relays the peer link through ports of its own).
SECTION_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Mission) if f.name != "links")


def section_fingerprints(mission: Mission) -> tuple[int, ...]:
    """One 64-bit fingerprint per compared section, in ``SECTION_NAMES`` order: the first 8 bytes of
    SHA-256 over the section's values as sorted JSON (floats by their shortest repr, so equal missions
    agree bit for bit on every machine). The two guardians compare them before take-off."""
    out = []
    for name in SECTION_NAMES:
        text = json.dumps(dataclasses.asdict(getattr(mission, name)), sort_keys=True, allow_nan=True)
        out.append(int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big"))
    return tuple(out)


def differing_sections(ours: Iterable[int], theirs: Iterable[int]) -> list[str]:
    """The names of the sections whose fingerprints differ (ours first: extra slots are not sections)."""
    return [name for name, a, b in zip(SECTION_NAMES, ours, theirs, strict=False) if a != b]


# --------------------------------------------------------------------------- loading and overrides


def parse_override(text: str) -> tuple[str, Any]:
    """``dotted.key=value`` -> (key, value); the value is read as TOML, else taken as a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise MissionError(f"--set {text!r}: expected dotted.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except (ValueError, RecursionError):  # not TOML (or nested/too long for tomllib): a string
        value = raw.strip()
    return key, value


def apply_overrides(raw: dict[str, Any], overrides: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """Set dotted keys in a (copied) raw mission table; the schema then validates the result."""
    out = _deep_copy(raw)
    for key, value in overrides:
        parts = key.split(".")
        node = out
        for i, part in enumerate(parts[:-1]):
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise MissionError(f"{'.'.join(parts[: i + 1])} = {_fmt(nxt)}: not a table, cannot set {key}")
            node = nxt
        node[parts[-1]] = value
    return out


def _deep_copy(table: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in table.items()}


def mission_from_dict(raw: Mapping[str, Any]) -> Mission:
    mission = _build(Mission, raw, "")
    _check_consistency(mission)
    return mission


def shipped_missions() -> list[str]:
    """Names of the missions shipped in ``companion.missions``."""
    root = resources.files("companion.missions")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def read_mission_text(name_or_path: str) -> tuple[str, str]:
    """Return (source label, TOML text) for a path, or for the name of a shipped mission."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            return str(path), path.read_text(encoding="utf-8")
        except OSError as exc:
            raise MissionError(f"mission file {name_or_path!r}: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            where = f"{exc.reason} at byte {exc.start}"
            raise MissionError(f"mission file {name_or_path!r}: not UTF-8 text ({where})") from None
    resource = resources.files("companion.missions").joinpath(f"{name_or_path}.toml")
    if not resource.is_file():
        known = ", ".join(shipped_missions())
        raise MissionError(f"mission {name_or_path!r}: no such file or shipped mission (shipped: {known})")
    return f"{name_or_path} (shipped)", resource.read_text(encoding="utf-8")


def load_mission(name_or_path: str, overrides: Iterable[str] = ()) -> Mission:
    """Read, override (``dotted.key=value`` strings) and validate a mission; raises :class:`MissionError`."""
    label, text = read_mission_text(name_or_path)
    try:
        raw = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer too long for int()
        raise MissionError(f"{label}: not valid TOML: {exc}") from None
    except RecursionError:
        raise MissionError(f"{label}: not valid TOML: arrays or tables nested too deeply") from None
    raw = apply_overrides(raw, [parse_override(o) for o in overrides])
    try:
        return mission_from_dict(raw)
    except MissionError as exc:
        raise MissionError(f"{label}: {exc}") from None


__all__ = [
    "Mission",
    "MissionError",
    "apply_overrides",
    "check_flyable",
    "differing_sections",
    "load_mission",
    "mission_from_dict",
    "parse_override",
    "section_fingerprints",
    "shipped_missions",
]
