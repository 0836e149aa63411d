"""The control step: estimator -> zone -> AS encirclement law -> safety filter (pure, batched).

Public API (a batch of B scenarios; the flight service uses B = 1, the Monte Carlo thousands)::

    params = make_core_params(mission)            # derived, per-step numbers (frozen)
    state = make_initial_state(params, batch)     # CoreState
    state, out = core_step(params, state, inputs) # CoreInputs -> CoreOutputs

Both guardians run the same step on the same shared inputs (their two positions, their two ranges) and
each flies its own row of ``out.velocity_setpoint_ned_m_s``; the result is identical on both, so they
agree on the zone and on the orbit phase (which is a function of the shared step counter).
Everything is in the mission frame NED (m, m/s, z down). Time enters only through ``inputs.step``
(k, counted from mission start) and the mission's rate.

Beyond the paper, below the floor: the orbit around Target 2 (Omega2, Omega3) is centred no lower than
``safety.shadow_height_m`` above ``safety.altitude_floor_m``, so a Target 2 under the floor is shadowed
from above instead of pressed against the floor (``_shadowed_centre``).

Engagement: when the zone says Omega3 but ``inputs.engagement_authorised`` is false the guardians keep
the Omega2 orbit (radius r2) and ``out.engagement_held`` is true; the r3 countdown starts only when
authorisation arrives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.core.encirclement import (
    OrbitParams,
    as_velocity_ned_m_s,
    guardian1_unit_offsets_ned_m,
    guardian_unit_offsets_ned_m,
    r3_decrement_m,
    r3_next_m,
    separation_phase_floor_rad,
    uncertainty_phase_rad,
)
from companion.core.estimators import (
    Estimate,
    EstimatorParams,
    EstimatorState,
    Observation,
    estimator_step,
    make_estimator_state,
)
from companion.core.geometry import all_true, any_true, sq_norm
from companion.core.records import build
from companion.core.safety import (
    FLAG_TARGET2_CLEARANCE,
    GEOFENCE_MARGIN_M,
    SafetyLimits,
    braked_approach_velocity_ned_m_s,
    safety_filter,
)
from companion.core.zones import MONITOR, PROTECT, TAKEDOWN, ZoneParams, decide_zone
from companion.mission import Mission

Array = np.ndarray
# Beyond the paper, a Target 2 out of reach (its estimate more than r_bar under the altitude floor): after
# SHADOW_DWELL_S of it around Target 2 the take-down radius widens from r_bar to r_bar + d_min / 2 over
# SHADOW_WIDEN_S (the guardians 2 r_bar + d_min apart instead of 2 r_bar, the take-down formation an abort's
# RTL starts from); back in reach it closes in at the r3 rate. The dwell: the vertical estimate is poor in
# the take-down (sigma ~1 m; a passing low estimate cost hits when the widening came at once).
SHADOW_DWELL_S = 5.0
SHADOW_WIDEN_S = 2.0


@dataclass(frozen=True)
class _CoreConstants:
    """Numbers the step compares and combines with arrays, as 0-d arrays: a ufunc with a 0-d array operand
    costs about half of one with a Python scalar (same values, same dtypes)."""

    protect: Array
    monitor: Array
    takedown: Array
    one_step: Array
    zero_step: Array
    compensator_delay_steps: Array
    r2_m: Array
    r_bar_m: Array
    shadow_z_ned_m: Array  # the lowest orbit centre around Target 2: -(floor + shadow_height_m)
    reach_z_ned_m: Array  # a Target 2 estimated below this (NED z > it) is out of reach: -(floor - r_bar)
    reach_back_z_ned_m: Array  # ... and back within reach above this: -(floor - r_bar / 2)
    shadow_dwell_steps: Array
    range_margin_m: Array  # the zone's range lower bound's margin (0 when the bound is off)


@dataclass(frozen=True)
class CoreParams:
    dt_s: float
    estimator: EstimatorParams
    orbit: OrbitParams
    zones: ZoneParams
    safety: SafetyLimits
    r1_m: float
    r2_m: float
    r_bar_m: float
    iota_m: float  # per step
    height_above_target1_m: float
    face_target: bool
    braking_aware: bool
    striker: bool
    target2_clearance_m: float  # 0 = off
    zone_range_margin_m: float | None  # the range lower bound's margin for the zone; None = bound off
    zone_closing_speed_m_s: float  # zones on time to go at this reference closing speed; 0 = off
    takedown_lead_s: float  # the take-down's centre this far ahead on the estimate's velocity; 0 = off
    takedown_level_m: float  # the last metres of the r3 countdown fly level (no height offset); 0 = off
    separation_braking_outside_takedown: bool  # guard 0 only where the flown zone is not Omega3
    shadow_height_m: float  # the orbit around Target 2 is centred at least this above the floor
    # the formation-phase law around Target 2 (beyond the paper): None = fixed (the paper's), else
    # (min phase rad, across-baseline sigma m at which it is reached, turn rate rad/s)
    phase_law: tuple[float, float, float] | None = None
    # derived once (not constructor arguments)
    # The derived arrays have the shapes of the per-step arrays they meet at B = 1 (a leading 1), which
    # broadcast over any batch and at B = 1 take numpy's loop for operands of one shape (~0.3 us, against
    # ~0.7 us for a broadcast).
    height_offset_ned_m: Array = field(init=False, repr=False, compare=False)  # (1,3) h as NED [0, 0, h]
    zone_radius_m: Array = field(init=False, repr=False, compare=False)  # (4,2,3) [flown zone, guardian, xyz]
    takedown_columns: Array = field(init=False, repr=False, compare=False)  # (2,3) guardians closing in on r3
    down_axis: Array = field(init=False, repr=False, compare=False)  # (1,1,3) [False, False, True]
    constants: _CoreConstants = field(init=False, repr=False, compare=False)  # 0-d arrays of the step

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "height_offset_ned_m", np.array([[0.0, 0.0, self.height_above_target1_m]]))
        # row = flown zone (1 protect r1, 2 monitor r2; row 3 is overwritten by r3); row 0 unused; each
        # guardian's radius repeated for x, y, z: it scales the guardian's unit offset (1,2,3) as it is
        radii = [[np.nan, np.nan], [self.r1_m] * 2, [self.r2_m] * 2, [self.r2_m] * 2]
        set_(self, "zone_radius_m", np.repeat(np.array(radii)[..., None], 3, axis=-1))
        # striker: guardian 2 keeps the r2 orbit in Omega3
        set_(self, "takedown_columns", np.array([[True] * 3, [not self.striker] * 3]))
        set_(self, "down_axis", np.array([[[False, False, True]]]))
        def zone(value: int) -> Array:
            return np.array(value, dtype=np.int64)

        set_(
            self,
            "constants",
            _CoreConstants(
                protect=zone(PROTECT),
                monitor=zone(MONITOR),
                takedown=zone(TAKEDOWN),
                one_step=zone(1),
                zero_step=zone(0),
                compensator_delay_steps=zone(self.estimator.compensator_delay_steps),
                r2_m=np.array(self.r2_m),
                r_bar_m=np.array(self.r_bar_m),
                shadow_z_ned_m=np.array(-(self.safety.altitude_floor_m + self.shadow_height_m)),
                reach_z_ned_m=np.array(-(self.safety.altitude_floor_m - self.r_bar_m)),
                reach_back_z_ned_m=np.array(-(self.safety.altitude_floor_m - 0.5 * self.r_bar_m)),
                shadow_dwell_steps=zone(round(SHADOW_DWELL_S / self.dt_s)),
                range_margin_m=np.array(self.zone_range_margin_m or 0.0),
            ),
        )


@dataclass(frozen=True)
class CoreState:
    estimator: EstimatorState
    zone: Array  # (B,) decided zone (1, 2, 3)
    flown_zone: Array  # (B,) zone whose law is flown (3 only when engagement is authorised)
    steps_in_zone: Array  # (B,)
    steps_around_target2: Array  # (B,) consecutive steps flown in Omega2/Omega3 (for k~)
    steps_out_of_reach: Array  # (B,) consecutive steps around Target 2 with it out of reach under the floor
    r3_m: Array  # (B,)
    r3_decrement_m: Array  # (B,) per-step decrement fixed at Omega3 entry
    target1_prev_ned_m: Array  # (B,3)
    has_target1_prev: Array  # (B,) bool
    velocity_cmd_ned_m_s: Array  # (B,2,3) previous filtered command
    formation_phase_rad: Array  # (B,) guardian 1's phase relative to guardian 2 (the phase law's state)


@dataclass(frozen=True)
class CoreInputs:
    step: int  # k, steps since mission start (shared by both guardians)
    guardian_position_ned_m: Array  # (B,2,3): row 0 guardian 1, row 1 guardian 2
    range_m: Array  # (B,2) measured ranges to Target 2
    range_valid: Array  # (B,2) bool; a missing range -> the estimator predicts only
    target1_position_ned_m: Array  # (B,3) Target 1 (the vehicle itself; h is added here)
    engagement_authorised: Array  # (B,) bool
    # (B,2,3) the vehicles' measured velocities, for the safety filter's lag-predicted separation (step 4a);
    # None: vehicles that fly their commands (the simulator's ideal ones): step 4a is skipped
    guardian_velocity_ned_m_s: Array | None = None


@dataclass(frozen=True)
class CoreOutputs:
    velocity_setpoint_ned_m_s: Array  # (B,2,3) after the safety filter: what to send
    velocity_raw_ned_m_s: Array  # (B,2,3) the law (with braking and the Target-2 clearance) before the filter
    safety_flags: Array  # (B,2) companion.core.safety FLAG_* bits
    yaw_deg: Array  # (B,2) yaw setpoint, degrees from north
    zone: Array  # (B,) decided zone 1 protect / 2 monitor / 3 takedown
    flown_zone: Array  # (B,) zone whose law was flown
    engagement_held: Array  # (B,) bool: Omega3 decided but not authorised, holding the Omega2 orbit
    target2: Estimate  # position (B,3), velocity (B,3), covariance (B,6,6), displacement, valid
    target_distance_m: Array  # (B,) estimated |s2_hat - (s1 + h)|
    orbit_centre_ned_m: Array  # (B,3) centre the guardians circle this step
    orbit_radius_m: Array  # (B,) guardian 1's radius for o(k+1) (guardian 2 keeps r2 in striker mode)
    orbit_phase_rad: float  # nu k pi (mod 2 pi) at this step
    offset_next_ned_m: Array  # (B,2,3) o_i(k+1): where each guardian should be relative to the centre


def _range_lower_bound_m(
    params: CoreParams, p: Array, virtual_t1: Array, range_m: Array, used: Array
) -> Array:
    """Beyond the paper: |s2 - v| >= rho_i - |p_i - v| for each guardian i (triangle inequality), less a
    noise margin; (B,), -inf where neither range is ``used`` (the estimator's ``ranges_used``: behind the
    range screen, so a gross outlier cannot throw the zone out for a tick: the raw ranges of a dry run
    with 25 % outliers of sigma 30 m made 5.7 zone switches a run against 2.0 without the bound).

    The estimate of a new Target 2 starts at the centre of the first range pair's circle, on the line
    between the guardians: with them on either side of Target 1 that is next to Target 1 however far the
    target is, and escalation is immediate (Omega3 latched: guardians left Target 1 to meet a target 60 m
    out in the soak). The ranges themselves say how far it is at least, whatever the estimate."""
    to_virtual_m = np.sqrt(sq_norm(p - virtual_t1[:, None, :]))  # (B,2)
    bound = range_m - to_virtual_m
    if not all_true(used):
        bound = np.where(used, bound, -np.inf)
    return np.maximum(bound[:, 0], bound[:, 1]) - params.constants.range_margin_m


def _time_to_go_distance_m(
    params: CoreParams, state: CoreState, est: Estimate, virtual_t1: Array, t1: Array, distance_m: Array
) -> Array:
    """Beyond the paper, zones on time to go: the distance (B,) at which a Target 2 closing at the reference
    speed V would be as long from z1 as this one is, ``z1 + (d - z1) V / max(closing, V)``, the closing
    speed from the estimate's velocity relative to Target 1's (capped at v_check); d at or inside z1 is
    kept. Without a previous Target 1 position its velocity counts as 0."""
    z1 = params.zones.z1_m
    reference = params.zone_closing_speed_m_s
    t1_step = np.where(state.has_target1_prev[:, None], t1 - state.target1_prev_ned_m, 0.0)
    t1_velocity = t1_step / params.dt_s
    rel = est.position_ned_m - virtual_t1
    rel_velocity = est.velocity_ned_m_s - t1_velocity
    closing = -np.sum(rel * rel_velocity, axis=-1) / np.maximum(np.sqrt(sq_norm(rel)), 1e-9)
    closing = np.clip(closing, reference, max(reference, params.estimator.v_check_m_s))
    return np.where(distance_m > z1, z1 + (distance_m - z1) * (reference / closing), distance_m)


def _levelled_radii_m(
    params: CoreParams, closing: Array, r3_now: Array, r3_next: Array, r_now: Array, r_next: Array
) -> tuple[Array, Array]:
    """Beyond the paper, the take-down's last metres level (``control.takedown_level_m``): the per-axis
    radii (B,2,3) of the closing guardians with their down axis scaled by
    ``clip((r3 - r_bar) / takedown_level_m, 0, 1)``, so the height offset of the shape (the elevation
    and the vertical term, o_z = r zeta_z) fades to 0 as r3 reaches r_bar, and the r_bar orbit is level
    with the estimate, r_bar from it (``closing`` (B,2,3) as the radii, ``r3_*`` (B,))."""
    scale = 1.0 / params.takedown_level_m
    down_now = r3_now * np.clip((r3_now - params.r_bar_m) * scale, 0.0, 1.0)
    down_next = r3_next * np.clip((r3_next - params.r_bar_m) * scale, 0.0, 1.0)
    down = closing & params.down_axis
    return (
        np.where(down, down_now[:, None, None], r_now),
        np.where(down, down_next[:, None, None], r_next),
    )


def _flown_zone(c: _CoreConstants, zone: Array, authorised: Array) -> tuple[Array, Array, Array, bool]:
    """(held, flown zone, in the take-down, any row in it) for the decided zone (B,): Omega3 decided but not
    authorised is held, flying the Omega2 orbit (flown = zone - held)."""
    takedown_decided = zone == c.takedown
    if not any_true(takedown_decided):  # none decided Omega3: none held, every row flies its decided zone
        return takedown_decided, zone, takedown_decided, False
    held = takedown_decided & ~np.asarray(authorised, dtype=bool)
    flown = zone - held
    in_takedown = flown == c.takedown
    return held, flown, in_takedown, any_true(in_takedown)


def _within_reach(c: _CoreConstants, z_ned_m: Array) -> bool:
    """Every estimate above floor - r_bar / 2 (NED z <= -(floor - r_bar / 2)): no row out of reach, whatever
    its count (out of reach below floor - r_bar is lower still, as r_bar >= 0); NaN fails the test."""
    return all_true(z_ned_m <= c.reach_back_z_ned_m)


def _steps_out_of_reach(c: _CoreConstants, previous: Array, est: Estimate, protect: Array) -> Array:
    """Beyond the paper: consecutive steps (B,) around Target 2 with it out of reach under the floor. Out of
    reach below floor - r_bar; back within reach above floor - r_bar / 2 (hysteresis: the estimate of a
    Target 2 parked 1 m under the floor hovered 0.4-0.5 m high of it, across the line)."""
    if all_true(protect):  # no row around Target 2: none
        return previous * c.zero_step
    z = est.position_ned_m[:, 2]
    if _within_reach(c, z):  # the common case: every estimate within reach, none (as below gives)
        return previous * c.zero_step
    staying = (previous > c.zero_step) & (z > c.reach_back_z_ned_m)
    below = (z > c.reach_z_ned_m) | staying
    out_of_reach = below & est.valid & ~protect
    return (previous + c.one_step) * out_of_reach  # +1, or 0


def _shadowed_centre(
    params: CoreParams, centre: Array, centre_disp: Array, protect: Array | None
) -> tuple[Array, Array]:
    """Beyond the paper: the orbit centre around Target 2 (rows not in ``protect``; None: every row) no
    lower than ``shadow_height_m`` above the floor (NED: z at most -(floor + shadow)); a held height does
    not move (its displacement's z is 0)."""
    lowest_z = params.constants.shadow_z_ned_m
    held = centre[:, 2] > lowest_z
    if protect is not None:
        held &= ~protect
    if not any_true(held):
        return centre, centre_disp
    centre = centre.copy()
    centre[:, 2] = np.where(held, lowest_z, centre[:, 2])
    centre_disp = np.where(held[:, None], centre_disp * np.array([1.0, 1.0, 0.0]), centre_disp)
    return centre, centre_disp


def _phase_law_units(
    params: CoreParams,
    state: CoreState,
    est: Estimate,
    p: Array,
    protect: Array,
    in_takedown: Array | None,
    r_next: Array,
    times: tuple[float, float],
    unit_now: Array,
    unit_next: Array,
) -> tuple[Array, Array, Array]:
    """Beyond the paper, the formation phase from the estimate's uncertainty (``control.formation_phase_law
    = "uncertainty"``): each row's phase turns at most the rate towards
    :func:`companion.core.encirclement.uncertainty_phase_rad` around Target 2 (towards the fixed phase
    around Target 1), floored in a take-down with both guardians closing in by the phase that keeps them
    1.5 d_min apart on r3; guardian 1's shape vectors of both times are replaced with the phases now and
    next (the law feeds the turn forward). Returns (unit_now, unit_next (B,2,3), the next phase (B,))."""
    fixed = params.orbit.formation_phase_rad
    min_rad, sigma_m, rate = params.phase_law
    wanted = uncertainty_phase_rad(est.covariance[:, :3, :3], p, fixed, min_rad, sigma_m)
    wanted = np.where(protect | ~est.valid, fixed, wanted)
    if in_takedown is not None and not params.striker:
        floor = separation_phase_floor_rad(r_next[:, 0, 0], 1.5 * params.safety.min_separation_m)
        wanted = np.where(in_takedown, np.maximum(wanted, np.minimum(floor, fixed)), wanted)
    phase_now = state.formation_phase_rad
    step = rate * params.dt_s
    phase_next = phase_now + np.clip(wanted - phase_now, -step, step)
    o = params.orbit
    base = o.vertical_amplitude
    amplitude_t2 = base if o.vertical_amplitude_target2 is None else o.vertical_amplitude_target2
    amplitude_td = amplitude_t2 if o.vertical_amplitude_takedown is None else o.vertical_amplitude_takedown
    amplitude = np.where(protect, base, amplitude_t2)
    elevation = np.where(protect, 0.0, o.elevation_target2)
    if in_takedown is not None:
        amplitude = np.where(in_takedown, amplitude_td, amplitude)
    batch = p.shape[0]
    unit_now = np.broadcast_to(unit_now, (batch, 2, 3)).copy()
    unit_next = np.broadcast_to(unit_next, (batch, 2, 3)).copy()
    unit_now[:, 0] = guardian1_unit_offsets_ned_m(o, times[0], phase_now, amplitude, elevation)
    unit_next[:, 0] = guardian1_unit_offsets_ned_m(o, times[1], phase_next, amplitude, elevation)
    return unit_now, unit_next, phase_next


def make_core_params(mission: Mission) -> CoreParams:
    dt = 1.0 / mission.mission.rate_hz
    e, c, z, s = mission.estimator, mission.control, mission.zones, mission.safety
    return CoreParams(
        dt_s=dt,
        estimator=EstimatorParams(
            kind=e.kind,
            dt_s=dt,
            range_sigma_m=e.range_sigma_m,
            v_check_m_s=e.v_check_m_s,
            forgetting_factor=e.forgetting_factor,
            compensator_delay_steps=round(e.compensator_delay_s / dt),
            rls_initial_gain=e.rls_initial_gain,
            process_accel_m_s2=e.process_accel_m_s2,
            initial_position_sigma_m=e.initial_position_sigma_m,
            initial_velocity_sigma_m_s=e.initial_velocity_sigma_m_s,
            gate_sigma=e.gate_sigma,
            ekf_switch_sigma_m=e.ekf_switch_sigma_m,
            manoeuvre_accel_m_s2=e.manoeuvre_accel_m_s2,
            manoeuvre_switch_s=e.manoeuvre_switch_s,
            manoeuvre_prior=e.manoeuvre_prior,
            imm_ring_update=e.imm_ring_update,
            # the range screen's rate bound: Target 2's speed bound plus the guardian's speed limit
            range_rate_bound_m_s=e.v_check_m_s
            + math.hypot(s.max_speed_xy_m_s, max(s.max_speed_up_m_s, s.max_speed_down_m_s)),
            gate_lockout_steps=e.gate_lockout_ticks,
        ),
        orbit=OrbitParams(
            alpha=c.alpha,
            orbit_rate_rad_s=2.0 * math.pi / c.orbit_period_s,
            vertical_rate_rad_s=2.0 * math.pi / c.vertical_period_s,
            vertical_amplitude=c.vertical_amplitude,
            formation_phase_rad=math.radians(c.formation_phase_deg),
            vertical_amplitude_target2=(
                None if c.vertical_amplitude_target2 < 0.0 else c.vertical_amplitude_target2
            ),
            vertical_amplitude_takedown=(
                None if c.vertical_amplitude_takedown < 0.0 else c.vertical_amplitude_takedown
            ),
            elevation_target2=c.elevation_target2,
        ),
        zones=ZoneParams(
            z1_m=z.z1_m,
            z2_m=z.z2_m,
            z3_m=z.z3_m,
            hysteresis_m=z.hysteresis_m,
            min_dwell_steps=round(z.min_dwell_s / dt),
            latch_takedown=z.latch_takedown,
        ),
        safety=SafetyLimits(
            max_speed_xy_m_s=s.max_speed_xy_m_s,
            max_speed_up_m_s=s.max_speed_up_m_s,
            max_speed_down_m_s=s.max_speed_down_m_s,
            max_accel_xy_m_s2=s.max_accel_xy_m_s2,
            max_accel_z_m_s2=s.max_accel_z_m_s2,
            altitude_floor_m=s.altitude_floor_m,
            altitude_ceiling_m=s.altitude_ceiling_m,
            min_separation_m=s.min_separation_m,
            separation_recovery_m_s=s.separation_recovery_m_s,
            velocity_lag_s=s.velocity_lag_s,
            separation_braking=s.separation_braking != "off",
            geofence_radius_m=max(mission.failsafe.geofence_radius_m - GEOFENCE_MARGIN_M, 0.0),
        ),
        r1_m=c.r1_m,
        r2_m=c.r2_m,
        r_bar_m=c.r_bar_m,
        iota_m=c.iota_m_s * dt,
        height_above_target1_m=c.height_above_target1_m,
        face_target=c.yaw_mode == "face_target",
        braking_aware=c.braking_aware,
        striker=c.takedown_mode == "striker",
        target2_clearance_m=s.target2_clearance_m,
        zone_range_margin_m=3.0 * e.range_sigma_m if z.range_lower_bound else None,
        zone_closing_speed_m_s=z.closing_speed_m_s,
        takedown_lead_s=c.takedown_lead_s,
        takedown_level_m=c.takedown_level_m,
        separation_braking_outside_takedown=s.separation_braking == "outside_takedown",
        shadow_height_m=s.shadow_height_m,
        phase_law=(
            None
            if c.formation_phase_law == "fixed"
            else (
                math.radians(c.formation_phase_min_deg),
                c.formation_phase_sigma_m,
                math.radians(c.formation_phase_rate_deg_s),
            )
        ),
    )


def make_initial_state(params: CoreParams, batch: int) -> CoreState:
    ones = np.ones(batch, dtype=np.int64)
    return CoreState(
        estimator=make_estimator_state(params.estimator, batch),
        zone=ones * PROTECT,
        flown_zone=ones * PROTECT,
        steps_in_zone=np.zeros(batch, dtype=np.int64),
        steps_around_target2=np.zeros(batch, dtype=np.int64),
        steps_out_of_reach=np.zeros(batch, dtype=np.int64),
        r3_m=np.full(batch, params.r2_m),
        r3_decrement_m=np.zeros(batch),
        target1_prev_ned_m=np.zeros((batch, 3)),
        has_target1_prev=np.zeros(batch, dtype=bool),
        velocity_cmd_ned_m_s=np.zeros((batch, 2, 3)),
        formation_phase_rad=np.full(batch, params.orbit.formation_phase_rad),
    )


def core_step(params: CoreParams, state: CoreState, inputs: CoreInputs) -> tuple[CoreState, CoreOutputs]:
    """One control tick for the whole batch: returns the next state and the outputs.

    A batch of one runs every tick of the flight loop, so the step is written in whole-array operations
    with fast paths for the common case (all rows in the same situation); a batch of thousands takes the
    same code.
    """
    dt = params.dt_s
    c = params.constants
    p = inputs.guardian_position_ned_m
    compensator_on = None  # the TPE's compensator switch (k~ steps around Target 2); kf/ekf have none
    if params.estimator.kind == "tpe":
        compensator_on = state.steps_around_target2 >= c.compensator_delay_steps
    est_state, est = estimator_step(
        params.estimator,
        state.estimator,
        build(
            Observation,
            guardian_position_ned_m=p,
            range_m=inputs.range_m,
            range_valid=inputs.range_valid,
            compensator_on=compensator_on,
        ),
    )
    # Target 1's virtual point h above the vehicle (paper Sec. II); NED: up is -z.
    t1 = inputs.target1_position_ned_m
    virtual_t1 = t1 - params.height_offset_ned_m
    distance = np.sqrt(sq_norm(est.position_ned_m - virtual_t1))
    zone_distance = distance
    if params.zone_range_margin_m is not None and any_true(est.ranges_used):
        bound = _range_lower_bound_m(params, p, virtual_t1, inputs.range_m, est.ranges_used)
        zone_distance = np.maximum(distance, bound)
    if params.zone_closing_speed_m_s > 0.0:
        zone_distance = _time_to_go_distance_m(params, state, est, virtual_t1, t1, zone_distance)
    zone, steps_in_zone = decide_zone(params.zones, state.zone, state.steps_in_zone, zone_distance, est.valid)
    held, flown, in_takedown, takedown_rows = _flown_zone(c, zone, inputs.engagement_authorised)
    protect = flown == c.protect
    every_row_protects = all_true(protect)
    no_row_protects = not every_row_protects and not any_true(protect)
    steps_out_of_reach = _steps_out_of_reach(c, state.steps_out_of_reach, est, protect)
    # Radii per guardian (B,2,3) now and for o(k+1): r1 / r2 by zone, r3 for the guardians closing in.
    r_now = params.zone_radius_m.take(flown, axis=0)
    if takedown_rows:
        # r3 law: r3 = r2 and the decrement fixed at the entry into Omega3.
        entering = in_takedown & (state.flown_zone != c.takedown)
        if any_true(entering):
            entry_disp = np.sqrt(sq_norm(est.displacement_m))
            if params.zone_closing_speed_m_s > 0.0:  # time-to-go zones: the countdown at the reference speed
                entry_disp = np.minimum(entry_disp, params.zone_closing_speed_m_s * dt)
            z = params.zones
            decrement = np.where(
                entering,
                r3_decrement_m(params.r2_m, params.r_bar_m, z.z1_m, z.z2_m, entry_disp, params.iota_m),
                state.r3_decrement_m,
            )
            r3_now = np.where(entering, params.r2_m, state.r3_m)
        else:
            decrement, r3_now = state.r3_decrement_m, state.r3_m
        # Beyond the paper: a tick without a return from Target 2 (both ranges missing: a dropout, or it
        # was hit and fell) is flown at r2 with the r3 countdown held, instead of closing in on a
        # prediction; after a hit the guardians closed in on the phantom and came within 0.6-0.8 m of
        # each other (minimum 0.9 m) before the interception was confirmed.
        blind = ~inputs.range_valid.any(axis=-1)
        r3_next = np.where(blind, r3_now, r3_next_m(r3_now, decrement, c.r_bar_m))
        shadowing = in_takedown & (steps_out_of_reach >= c.shadow_dwell_steps)
        if any_true(shadowing):  # out of reach for SHADOW_DWELL_S: widen to r_bar + d_min / 2
            r_shadow = params.r_bar_m + 0.5 * params.safety.min_separation_m
            widen_m = (r_shadow - params.r_bar_m) * dt / SHADOW_WIDEN_S
            widened = np.maximum(r3_next, np.minimum(r3_now + widen_m, r_shadow))
            r3_next = np.where(shadowing, widened, r3_next)
        closing = (in_takedown & ~blind)[:, None, None] & params.takedown_columns
        r_next = np.where(closing, r3_next[:, None, None], r_now)
        r_now = np.where(closing, r3_now[:, None, None], r_now)
        if params.takedown_level_m > 0.0:
            r_now, r_next = _levelled_radii_m(params, closing, r3_now, r3_next, r_now, r_next)
        r3_state = np.where(in_takedown, r3_next, c.r2_m)
    else:
        decrement, r_next = state.r3_decrement_m, r_now
        r3_state = state.r3_m  # r2 in every row outside Omega3
    # Centre and its per-step displacement: Target 1 (known) in Omega1, the estimate of Target 2 otherwise.
    has_t1_prev = state.has_target1_prev
    t1_all_known = all_true(has_t1_prev)
    if not t1_all_known:
        has_t1_prev = np.ones_like(has_t1_prev)
    target2_centre = est.position_ned_m
    if params.takedown_lead_s > 0.0 and takedown_rows:  # beyond the paper: close in where it will be
        # the lead fades with the radius, from takedown_lead_s at r2 to 0 at r_bar (on the target at the end)
        fade = np.clip((r3_state - params.r_bar_m) / (params.r2_m - params.r_bar_m), 0.0, 1.0)
        lead_s = np.where(in_takedown, params.takedown_lead_s * fade, 0.0)
        lead = lead_s[:, None] * est.velocity_ned_m_s
        target2_centre = target2_centre + lead
    if no_row_protects:  # every row around Target 2 (Target 1's displacement unused)
        centre, centre_disp = _shadowed_centre(params, target2_centre, est.displacement_m, None)
    else:
        t1_disp = t1 - state.target1_prev_ned_m
        if not t1_all_known:
            t1_disp = np.where(state.has_target1_prev[:, None], t1_disp, 0.0)
        if every_row_protects:
            centre, centre_disp = virtual_t1, t1_disp
        else:
            centre = np.where(protect[:, None], virtual_t1, target2_centre)
            centre_disp = np.where(protect[:, None], t1_disp, est.displacement_m)
            centre, centre_disp = _shadowed_centre(params, centre, centre_disp, protect)
    t_now = inputs.step * dt
    # o_i(k) and o_i(k+1): the unit shape vectors of both times (1,2,3) each are shared by the batch.
    times = (t_now, t_now + dt)
    own_target2_shape = (
        params.orbit.vertical_amplitude_target2 is not None or params.orbit.elevation_target2 != 0.0
    )
    if not own_target2_shape or every_row_protects:
        unit_now, unit_next = guardian_unit_offsets_ned_m(params.orbit, times)
    else:  # Omega2/Omega3 rows fly their own vertical amplitude and elevation
        unit_now, unit_next = guardian_unit_offsets_ned_m(params.orbit, times, around_target2=True)
        if not no_row_protects:
            unit_t1 = guardian_unit_offsets_ned_m(params.orbit, times)
            rows = protect[:, None, None]
            unit_now = np.where(rows, unit_t1[0], unit_now)
            unit_next = np.where(rows, unit_t1[1], unit_next)
    if params.orbit.vertical_amplitude_takedown is not None and takedown_rows:  # Omega3 rows: their own a
        unit_takedown = guardian_unit_offsets_ned_m(params.orbit, times, takedown=True)
        rows = in_takedown[:, None, None]
        unit_now = np.where(rows, unit_takedown[0], unit_now)
        unit_next = np.where(rows, unit_takedown[1], unit_next)
    phase_next = state.formation_phase_rad
    if params.phase_law is not None:
        unit_now, unit_next, phase_next = _phase_law_units(
            params, state, est, p, protect, in_takedown if takedown_rows else None, r_next, times,
            unit_now, unit_next,
        )  # fmt: skip
    braking_accel = params.safety.max_accel_xy_m_s2 if params.braking_aware else 0.0
    v_raw, relative, offset_next = as_velocity_ned_m_s(
        p, centre, centre_disp, r_now, r_next, unit_now, unit_next, params.orbit.alpha, dt, braking_accel,
        params.safety.velocity_lag_s if params.braking_aware else 0.0,
    )
    clear_of_target2 = None
    if params.target2_clearance_m > 0.0:
        # in Omega1 Target 2 is beyond z3; Omega3 closes in
        monitoring = est.valid if no_row_protects and not takedown_rows else (flown == c.monitor) & est.valid
        if any_true(monitoring):
            v_raw, clear_of_target2 = braked_approach_velocity_ned_m_s(
                v_raw,
                state.velocity_cmd_ned_m_s,
                p,
                est.position_ned_m[:, None, :],
                est.velocity_ned_m_s[:, None, :],
                monitoring[:, None],
                params.target2_clearance_m,
                params.safety.max_accel_xy_m_s2,
                params.safety.separation_recovery_m_s,
                dt,
                params.safety.velocity_lag_s,
            )
    braking_rows = None  # guard 0 in every row, or (outside_takedown) in the rows not flying Omega3
    if params.separation_braking_outside_takedown and takedown_rows:
        braking_rows = flown != c.takedown
    flown_velocity = inputs.guardian_velocity_ned_m_s
    v_cmd, flags = safety_filter(
        params.safety, dt, v_raw, state.velocity_cmd_ned_m_s, p, braking_rows, flown_velocity
    )
    if clear_of_target2 is not None and any_true(clear_of_target2):
        flags |= np.where(clear_of_target2, FLAG_TARGET2_CLEARANCE, 0)
    if params.face_target:
        to_centre = -relative  # centre - p, exactly
        yaw = np.degrees(np.arctan2(to_centre[..., 1], to_centre[..., 0]))
    else:
        # The attitude law u_bar = -Log(R)/t (geometry.attitude_rate_command_rad_s) drives R to I:
        # body axes aligned with the mission frame, i.e. yaw 0 (north). PX4 flies roll and pitch itself.
        yaw = np.zeros(p.shape[:2])
    if no_row_protects:  # every row around Target 2: one more step each
        steps_around_target2 = state.steps_around_target2 + c.one_step
    else:
        steps_around_target2 = (state.steps_around_target2 + c.one_step) * (flown >= c.monitor)  # +1, or 0
    new_state = build(
        CoreState,
        estimator=est_state,
        zone=zone,
        flown_zone=flown,
        steps_in_zone=steps_in_zone,
        steps_around_target2=steps_around_target2,
        steps_out_of_reach=steps_out_of_reach,
        r3_m=r3_state,
        r3_decrement_m=decrement,
        target1_prev_ned_m=t1.copy(),
        has_target1_prev=has_t1_prev,
        velocity_cmd_ned_m_s=v_cmd,
        formation_phase_rad=phase_next,
    )
    theta = (params.orbit.orbit_rate_rad_s * t_now) % (2.0 * math.pi)
    return new_state, build(
        CoreOutputs,
        velocity_setpoint_ned_m_s=v_cmd,
        velocity_raw_ned_m_s=v_raw,
        safety_flags=flags,
        yaw_deg=yaw,
        zone=zone,
        flown_zone=flown,
        engagement_held=held,
        target2=est,
        target_distance_m=distance,
        orbit_centre_ned_m=centre,
        orbit_radius_m=r_next[:, 0, 0],
        orbit_phase_rad=theta,
        offset_next_ned_m=offset_next,
    )
