"""Estimators of Target 2 from the two guardian ranges, vectorised over a leading batch axis (pure).

Three estimators share one state layout and one step signature:

- ``tpe``: the paper's Target Position Estimator (eqs. (5)-(7)) with paper-notes' signs: RLS with
  forgetting factor gamma_1 on ``varpi = q12^T q_2``, prediction with the displacement compensator
  ``d = clamp(c - c_prev, v_check t)`` switched on once the guardians have spent k~ steps around
  Target 2. Kept faithful, including its closed-loop failure (paper-notes). Working in the absolute
  target position ``s = p2 - q_2`` with the guardian's measured displacement is the same recursion as the
  paper's ``q(k|k-1) = q(k-1) + t u(k-1) - d`` whenever the guardian flies its command.
  Its covariance is an honest stand-in: ``var(varpi) * eta_1`` for position (eta_1 is kept as its
  inverse, the form eq. (8) prints, which stays positive definite), ``v_check^2 / 3`` per axis for
  velocity (RLS with forgetting has no calibrated covariance).
- ``kf``: constant-velocity Kalman filter, state [s (3), v (3)], on the same ``varpi`` with its proper
  variance ``sigma^2 (d1^2 + d2^2) + sigma^4 / 2`` (paper-notes), white-acceleration process noise.
- ``ekf``: constant-velocity extended Kalman filter on the two raw ranges ``d_i = |p_i - s|``, started by the
  ``kf`` update until its position sigma falls below ``ekf_switch_sigma_m``.
- ``imm`` (beyond the paper, issue 16): an interacting-multiple-model filter of two ``kf`` models on varpi,
  a quiet one (``process_accel_m_s2``) and a manoeuvring one (``manoeuvre_accel_m_s2``), for a Target 2
  that weaves (:mod:`companion.core.imm_filter`). Its models live in ``EstimatorState.model_*``.

Every estimator starts at the intersection-circle centre of its first valid range pair, predicts only
when a range is missing, and returns :class:`Estimate` (position, velocity, 6x6 covariance and the
per-step displacement the controller feeds forward). ``kf``/``ekf`` can gate innovations at
``gate_sigma`` standard deviations (0 = off) against gross outliers; with the gate on, each range is also
screened against its sensor's previous readings and a gate lock-out restarts the row (see "gross
outliers" below).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from companion.core.cv_filter import cv_rows, screen_ranges_rows
from companion.core.geometry import (
    all_true,
    any_true,
    clamp_norm,
    dot3,
    intersection_circle,
    varpi,
    varpi_variance,
)
from companion.core.gsf_filter import COMPONENTS, gsf_rows
from companion.core.imm_filter import MODELS, imm_rows
from companion.core.records import build, rebuild

Array = np.ndarray

ESTIMATOR_KINDS: tuple[str, ...] = ("tpe", "kf", "ekf", "imm", "gsf")
FROZEN_READINGS = 3  # this many bit-identical range readings in a row: a frozen sensor (the range screen)
_RLS_INFO_FLOOR = 1e-9 * np.eye(3)


@dataclass(frozen=True)
class _FilterConstants:
    """The per-step numbers: as 0-d arrays for the numpy steps (a ufunc with a 0-d array operand costs about
    half of one with a Python float), as floats for the compiled kernels (companion.core.cv_filter)."""

    dt: Array  # t
    step_limit: Array  # v_check t
    forgetting_factor: Array  # gamma_1 (TPE)
    lockout_steps: Array  # gate_lockout_steps (int64)
    # floats, for the compiled kernels
    sigma_sq_m2: float
    sigma_fourth_half_m4: float
    gate_sq_m2: float
    range_step_m: float  # the range screen: how far a range may move per step (rate bound times t)
    range_noise_m: float  # and gate_sigma standard deviations of the difference of two readings
    step_limit_m: float
    step_limit_sq_inside_m2: float  # (v_check t)^2 a hair inside: a step below it is not clamped


@dataclass(frozen=True)
class EstimatorParams:
    kind: str
    dt_s: float
    range_sigma_m: float
    v_check_m_s: float
    forgetting_factor: float
    compensator_delay_steps: int
    rls_initial_gain: float
    process_accel_m_s2: float
    initial_position_sigma_m: float
    initial_velocity_sigma_m_s: float
    gate_sigma: float
    range_rate_bound_m_s: float = 0.0  # kf/ekf gate on: the range screen's |d range / dt| bound (0 = off)
    gate_lockout_steps: int = 0  # kf/ekf: restart after this many gate refusals in a row (0 = never)
    ekf_switch_sigma_m: float = 0.3  # ekf: range updates once the position sigma is below this
    manoeuvre_accel_m_s2: float = 2.0  # imm: the manoeuvring model's white acceleration
    manoeuvre_switch_s: float = 5.0  # imm: mean time in a model before switching (Markov chain)
    manoeuvre_prior: float = 0.5  # imm: the manoeuvring model's probability at the start
    imm_ring_update: bool = True  # imm: also update on the intersection circle's radius (imm_filter)
    cv_process_noise: Array = field(init=False, repr=False, compare=False)  # Q (1,6,6), derived once
    imm_process_noise: Array = field(init=False, repr=False, compare=False)  # Q of each model (2,6,6)
    tpe_velocity_covariance: Array = field(init=False, repr=False, compare=False)  # v_check^2 / 3 I
    constants: _FilterConstants = field(init=False, repr=False, compare=False)  # 0-d arrays, derived once

    def __post_init__(self) -> None:
        """Q of a piecewise-constant white acceleration (per axis): q [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]."""
        dt, q = self.dt_s, self.process_accel_m_s2**2
        unit = np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt * dt]])
        block = q * unit
        # (1,6,6): the shape of P at B = 1 (an add of operands of one shape, ~0.3 us against ~0.7 us)
        object.__setattr__(self, "cv_process_noise", np.kron(block, np.eye(3))[None])
        manoeuvring = np.kron(self.manoeuvre_accel_m_s2**2 * unit, np.eye(3))
        object.__setattr__(self, "imm_process_noise", np.stack([self.cv_process_noise[0], manoeuvring]))
        s2 = self.range_sigma_m * self.range_sigma_m
        object.__setattr__(
            self,
            "constants",
            _FilterConstants(
                dt=np.array(dt),
                step_limit=np.array(self.v_check_m_s * dt),
                forgetting_factor=np.array(self.forgetting_factor),
                lockout_steps=np.array(self.gate_lockout_steps, dtype=np.int64),
                sigma_sq_m2=s2,
                sigma_fourth_half_m4=0.5 * s2 * s2,
                gate_sq_m2=self.gate_sigma**2,
                range_step_m=self.range_rate_bound_m_s * dt,
                range_noise_m=self.gate_sigma * math.sqrt(2.0) * self.range_sigma_m,
                step_limit_m=self.v_check_m_s * dt,
                step_limit_sq_inside_m2=(self.v_check_m_s * dt) ** 2 * (1.0 - 1e-9),
            ),
        )
        object.__setattr__(self, "tpe_velocity_covariance", np.eye(3) * (self.v_check_m_s**2 / 3.0))


@dataclass(frozen=True)
class RangeHistory:
    """Each sensor's last two readings (used or not), kept across steps without one: the range screen."""

    last_m: Array  # (B,2) the last reading (NaN: none yet)
    last_age_steps: Array  # (B,2) steps from it to the previous step (float)
    before_m: Array  # (B,2) the reading before it
    before_age_steps: Array  # (B,2)
    last_confirmed: Array  # (B,2) bool: the last reading was within reach of one of the two before it
    before_confirmed: Array  # (B,2) bool
    jumped: Array  # (B,) bool: a sensor jumped (see _screen_ranges) since the last accepted update


@dataclass(frozen=True)
class EstimatorState:
    initialised: Array  # (B,) bool
    position_ned_m: Array  # (B,3)
    velocity_ned_m_s: Array  # (B,3)
    covariance: Array  # (B,6,6) kf/ekf filter covariance (tpe: unused)
    rls_info: Array  # (B,3,3) TPE eta_1^-1, the RLS information matrix (kf/ekf: unused)
    centre_prev_ned_m: Array  # (B,3) previous intersection-circle centre (TPE compensator)
    centre_gap_steps: Array  # (B,) steps since centre_prev was measured
    displacement_m: Array  # (B,3) per-step displacement used in the last prediction
    rejected_count: Array  # (B,) innovations refused by the gate so far
    ranges_seen: RangeHistory  # each sensor's last two readings (the range screen, kf/ekf with the gate)
    refused_in_row: Array  # (B,) gate refusals since the last accepted update (steps without one: kept)
    # imm: each model's state (tpe/kf/ekf: unused): position (B,2,3), velocity (B,2,3), P (B,2,6,6),
    # probability (B,2); model 0 quiet, 1 manoeuvring
    model_position_ned_m: Array
    model_velocity_ned_m_s: Array
    model_covariance: Array
    model_probability: Array


@dataclass(frozen=True)
class Observation:
    guardian_position_ned_m: Array  # (B,2,3)
    range_m: Array  # (B,2)
    range_valid: Array  # (B,2) bool
    compensator_on: Array | None  # (B,) bool, TPE only (None: kf/ekf): the guardians spent k~ steps round T2


@dataclass(frozen=True)
class Estimate:
    valid: Array  # (B,) bool: the estimator has been initialised
    position_ned_m: Array  # (B,3)
    velocity_ned_m_s: Array  # (B,3)
    covariance: Array  # (B,6,6) [position, velocity]
    displacement_m: Array  # (B,3) per-step displacement fed forward by the controller (clamped)
    # (B,2) bool: the ranges this step took, the valid ones behind the range screen (kf/ekf with the gate;
    # otherwise every valid one). What the rest of the step may trust of the raw ranges.
    ranges_used: Array


def make_estimator_state(params: EstimatorParams, batch: int) -> EstimatorState:
    if params.kind not in ESTIMATOR_KINDS:
        raise ValueError(f"unknown estimator kind {params.kind!r}")
    z3 = np.zeros((batch, 3))
    models = COMPONENTS if params.kind == "gsf" else MODELS
    return EstimatorState(
        initialised=np.zeros(batch, dtype=bool),
        position_ned_m=z3.copy(),
        velocity_ned_m_s=z3.copy(),
        covariance=np.zeros((batch, 6, 6)),
        rls_info=np.broadcast_to(np.eye(3), (batch, 3, 3)).copy(),
        centre_prev_ned_m=z3.copy(),
        centre_gap_steps=np.zeros(batch, dtype=np.int64),
        displacement_m=z3.copy(),
        rejected_count=np.zeros(batch, dtype=np.int64),
        ranges_seen=RangeHistory(
            np.full((batch, 2), np.nan),
            np.zeros((batch, 2)),
            np.full((batch, 2), np.nan),
            np.zeros((batch, 2)),
            np.zeros((batch, 2), dtype=bool),
            np.zeros((batch, 2), dtype=bool),
            np.zeros(batch, dtype=bool),
        ),
        refused_in_row=np.zeros(batch, dtype=np.int64),
        model_position_ned_m=np.zeros((batch, models, 3)),
        model_velocity_ned_m_s=np.zeros((batch, models, 3)),
        model_covariance=np.zeros((batch, models, 6, 6)),
        model_probability=np.full((batch, models), 1.0 / models),
    )


def _initial_covariance(params: EstimatorParams, batch: int) -> Array:
    diag = np.array([params.initial_position_sigma_m**2] * 3 + [params.initial_velocity_sigma_m_s**2] * 3)
    return np.broadcast_to(np.diag(diag), (batch, 6, 6)).copy()


def _initialise(
    params: EstimatorParams, state: EstimatorState, centre: Array, both_valid: Array
) -> tuple[EstimatorState, Array]:
    """Start uninitialised rows at the circle centre of their first valid pair; returns (state, fresh)."""
    fresh = both_valid & ~state.initialised
    if not any_true(fresh):
        return state, fresh
    b = fresh.shape[0]
    f3 = fresh[:, None]
    info0 = np.broadcast_to(np.eye(3) / params.rls_initial_gain, (b, 3, 3))
    state = replace(
        state,
        initialised=state.initialised | fresh,
        position_ned_m=np.where(f3, centre, state.position_ned_m),
        velocity_ned_m_s=np.where(f3, 0.0, state.velocity_ned_m_s),
        covariance=np.where(fresh[:, None, None], _initial_covariance(params, b), state.covariance),
        rls_info=np.where(fresh[:, None, None], info0, state.rls_info),
        centre_prev_ned_m=np.where(f3, centre, state.centre_prev_ned_m),
        centre_gap_steps=np.where(fresh, 0, state.centre_gap_steps),
    )
    return state, fresh


def _estimate(
    params: EstimatorParams, state: EstimatorState, covariance: Array, ranges_used: Array
) -> Estimate:
    return build(
        Estimate,
        valid=state.initialised,
        position_ned_m=state.position_ned_m,
        velocity_ned_m_s=state.velocity_ned_m_s,
        covariance=covariance,
        displacement_m=state.displacement_m,
        ranges_used=ranges_used,
    )


# --------------------------------------------------------------------------- TPE (paper)


def _tpe_step(
    params: EstimatorParams, state: EstimatorState, obs: Observation
) -> tuple[EstimatorState, Estimate]:
    c = params.constants
    p = obs.guardian_position_ned_m
    p1, p2 = p[:, 0], p[:, 1]
    if all_true(obs.range_valid):  # the common case: both ranges in every row
        both, d1, d2 = obs.range_valid[:, 0], obs.range_m[:, 0], obs.range_m[:, 1]
    else:
        both = obs.range_valid[:, 0] & obs.range_valid[:, 1]
        d1 = np.where(both, obs.range_m[:, 0], 0.0)
        d2 = np.where(both, obs.range_m[:, 1], 0.0)
    centre, _, _ = intersection_circle(p1, p2, d1, d2)
    state, fresh = _initialise(params, state, centre, both)
    live = state.initialised & ~fresh
    upd = live & both
    # Displacement compensator (eq. (6c), notes item 4): clamp(c - c_prev, v_check t) once k~ has elapsed.
    gap = state.centre_gap_steps + 1
    limit = c.step_limit * gap
    comp = clamp_norm(centre - state.centre_prev_ned_m, limit)
    disp = np.where((upd & obs.compensator_on)[:, None], comp, 0.0)
    s_pred = state.position_ned_m + disp  # eq. (6b) in absolute form: s(k|k-1) = s(k-1) + d
    q12 = p1 - p2
    # eq. (8) as printed, in information form (numerically stable): eta^-1 = gamma eta^-1(-) + q12 q12^T;
    # eq. (7) K = eta(-) q12 / (gamma + q12^T eta(-) q12) equals eta q12 by the inversion lemma.
    # A 1e-9 floor keeps eta^-1 invertible when q12 stops turning (e.g. parked guardians); it is
    # 10 orders of magnitude below the information one step brings (|q12|^2 ~ 1-100 m^2).
    info_new = c.forgetting_factor * state.rls_info + q12[:, :, None] * q12[:, None, :] + _RLS_INFO_FLOOR
    # LU with pivoting: eta^-1 is near rank-2 with gamma_1 = 0.45 (about two steps of memory), where a
    # closed-form adjugate loses digits and the paper's unstable loop amplifies them.
    gain = np.linalg.solve(info_new, q12[:, :, None])[:, :, 0]
    innovation = varpi(d1, d2, q12) - dot3(q12, p2 - s_pred)  # eq. (6a), (6d)
    s_new = s_pred - gain * innovation[:, None]  # q = q(k|k-1) + K e  <=>  s = s(k|k-1) - K e
    u3 = upd[:, None]
    all_upd = all_true(upd)
    rls_info = info_new if all_upd else np.where(upd[:, None, None], info_new, state.rls_info)
    disp_out = disp if all_upd else np.where(u3, disp, 0.0)
    state = build(
        EstimatorState,
        initialised=state.initialised,
        position_ned_m=s_new if all_upd else np.where(u3, s_new, state.position_ned_m),
        velocity_ned_m_s=(
            disp / c.dt
            if all_upd
            else np.where(u3, disp / c.dt, np.where(live[:, None], 0.0, state.velocity_ned_m_s))
        ),
        covariance=state.covariance,
        rls_info=rls_info,
        centre_prev_ned_m=centre if all_upd else np.where(u3, centre, state.centre_prev_ned_m),
        centre_gap_steps=gap * ~(upd | fresh),  # 0 where measured (or started), else one more
        displacement_m=disp_out,
        rejected_count=state.rejected_count,
        ranges_seen=state.ranges_seen,
        refused_in_row=state.refused_in_row,
        model_position_ned_m=state.model_position_ned_m,
        model_velocity_ned_m_s=state.model_velocity_ned_m_s,
        model_covariance=state.model_covariance,
        model_probability=state.model_probability,
    )
    var_w = varpi_variance(np.maximum(d1, 1.0), np.maximum(d2, 1.0), params.range_sigma_m)
    eta = np.linalg.inv(rls_info)
    cov = np.zeros((p.shape[0], 6, 6))
    cov[:, :3, :3] = var_w[:, None, None] * eta  # stand-in: var(varpi) eta_1
    cov[:, 3:, 3:] = params.tpe_velocity_covariance
    return state, _estimate(params, state, cov, obs.range_valid)


# --------------------------------------------------------------------------- constant-velocity filters
# Written for a batch of one as much as for thousands: whole-array operations, no einsum/stack/concatenate,
# and sums over the three axes added left to right (bit-identical to the explicit x0*y0 + x1*y1 + x2*y2).


def _start_cv_step(
    params: EstimatorParams, state: EstimatorState, obs: Observation
) -> tuple[Array, EstimatorState, Array, Array]:
    """Shared start of a kf/ekf step: the ranges with invalid ones zeroed, rows initialised from the
    intersection circle's centre on their first pair, the rows that were already live (they predict) and
    those of them with both ranges (they update: live & both)."""
    p = obs.guardian_position_ned_m
    valid = obs.range_valid
    if all_true(valid):  # the common case: both ranges in every row
        if all_true(state.initialised):  # ... and every row live: all rows update
            return obs.range_m, state, state.initialised, state.initialised
        both, rng = valid[:, 0], obs.range_m
    else:
        both = valid[:, 0] & valid[:, 1]
        rng = np.where(valid, obs.range_m, 0.0)
    if all_true(state.initialised):
        return rng, state, state.initialised, state.initialised & both
    centre, _, _ = intersection_circle(p[:, 0], p[:, 1], rng[:, 0], rng[:, 1])
    state, fresh = _initialise(params, state, centre, both)
    live = state.initialised & ~fresh
    return rng, state, live, live & both


def _cv_step(
    params: EstimatorParams, state: EstimatorState, obs: Observation
) -> tuple[EstimatorState, Estimate]:
    """A kf or ekf step: the start-up, then prediction, update and displacement in one compiled kernel.

    The ekf is a range EKF, and the linear varpi update stands in while the position sigma exceeds the
    switch. From a poor prior the range linearisation overshoots across the baseline (the ranges are flat
    to first order there) and can lock onto a wrong point; the varpi update is linear and cannot. A range
    whose guardian is within 3 sigma of the estimate (a take-down at r_bar) does not linearise either and
    is left out; when neither range linearises, the varpi update is used.
    """
    p = obs.guardian_position_ned_m
    rng, state, live, updating = _start_cv_step(params, state, obs)
    c = params.constants
    gate = params.gate_sigma > 0.0
    position, velocity, cov, rejected, displacement = cv_rows(
        params.kind == "ekf",
        state.position_ned_m,
        state.velocity_ned_m_s,
        state.covariance,
        params.cv_process_noise[0],
        live,
        updating,
        obs.range_valid,
        p,
        rng,
        state.initialised,
        params.dt_s,
        c.sigma_sq_m2,
        c.sigma_fourth_half_m4,
        c.gate_sq_m2 if gate else 0.0,
        params.ekf_switch_sigma_m**2,
        c.step_limit_m,
        c.step_limit_sq_inside_m2,
    )
    rejected_count = state.rejected_count  # the same numbers when the gate refused nothing
    if gate and any_true(rejected):
        rejected_count = rejected_count + rejected
    state = build(
        EstimatorState,
        initialised=state.initialised,
        position_ned_m=position,
        velocity_ned_m_s=velocity,
        covariance=cov,
        rls_info=state.rls_info,
        centre_prev_ned_m=state.centre_prev_ned_m,
        centre_gap_steps=state.centre_gap_steps,
        ranges_seen=state.ranges_seen,
        refused_in_row=state.refused_in_row,
        displacement_m=displacement,
        rejected_count=rejected_count,
        model_position_ned_m=state.model_position_ned_m,
        model_velocity_ned_m_s=state.model_velocity_ned_m_s,
        model_covariance=state.model_covariance,
        model_probability=state.model_probability,
    )
    return state, build(
        Estimate,
        valid=state.initialised,
        position_ned_m=position,
        velocity_ned_m_s=velocity,
        covariance=cov,
        displacement_m=displacement,
        ranges_used=obs.range_valid,
    )


def _components_result(
    params: EstimatorParams, state: EstimatorState, obs: Observation, gate: bool, kernel_out: tuple
) -> tuple[EstimatorState, Estimate]:
    """The state and estimate from an imm or gsf kernel's (position, velocity, P, the components' position,
    velocity, P and weight, refused, displacement), the gate's refusals counted."""
    position, velocity, cov, mpos, mvel, mcov, weight, rejected, displacement = kernel_out
    rejected_count = state.rejected_count
    if gate and any_true(rejected):
        rejected_count = rejected_count + rejected
    state = rebuild(
        state,
        position_ned_m=position,
        velocity_ned_m_s=velocity,
        covariance=cov,
        displacement_m=displacement,
        rejected_count=rejected_count,
        model_position_ned_m=mpos,
        model_velocity_ned_m_s=mvel,
        model_covariance=mcov,
        model_probability=weight,
    )
    return state, _estimate(params, state, cov, obs.range_valid)


def _imm_step(
    params: EstimatorParams, state: EstimatorState, obs: Observation
) -> tuple[EstimatorState, Estimate]:
    """An imm step: the kf's start-up, then the two models' mixing, prediction, varpi update and mixture in
    one compiled kernel (:func:`companion.core.imm_filter.imm_rows`). The switching probability per step is
    ``1 - exp(-dt / manoeuvre_switch_s)``: the chain's mean sojourn time stays the same at any rate."""
    rng, state, live, updating = _start_cv_step(params, state, obs)
    c = params.constants
    gate = params.gate_sigma > 0.0
    kernel_out = imm_rows(
        state.position_ned_m,
        state.velocity_ned_m_s,
        state.covariance,
        state.model_position_ned_m,
        state.model_velocity_ned_m_s,
        state.model_covariance,
        state.model_probability,
        params.imm_process_noise,
        live,
        updating,
        obs.guardian_position_ned_m,
        rng,
        state.initialised,
        params.imm_ring_update,
        params.dt_s,
        c.sigma_sq_m2,
        c.sigma_fourth_half_m4,
        c.gate_sq_m2 if gate else 0.0,
        -math.expm1(-params.dt_s / params.manoeuvre_switch_s),
        1.0 - params.manoeuvre_prior,
        c.step_limit_m,
        c.step_limit_sq_inside_m2,
    )
    return _components_result(params, state, obs, gate, kernel_out)


def _gsf_step(
    params: EstimatorParams, state: EstimatorState, obs: Observation
) -> tuple[EstimatorState, Estimate]:
    """A gsf step: the kf's start-up, then the components' prediction, varpi and ring updates, weights,
    spread and respawn, and the mixture in one compiled kernel
    (:func:`companion.core.gsf_filter.gsf_rows`)."""
    rng, state, live, updating = _start_cv_step(params, state, obs)
    c = params.constants
    gate = params.gate_sigma > 0.0
    kernel_out = gsf_rows(
        state.position_ned_m,
        state.velocity_ned_m_s,
        state.covariance,
        state.model_position_ned_m,
        state.model_velocity_ned_m_s,
        state.model_covariance,
        state.model_probability,
        params.cv_process_noise[0],
        live,
        updating,
        obs.guardian_position_ned_m,
        rng,
        state.initialised,
        params.dt_s,
        c.sigma_sq_m2,
        c.sigma_fourth_half_m4,
        c.gate_sq_m2 if gate else 0.0,
        c.step_limit_m,
        c.step_limit_sq_inside_m2,
    )
    return _components_result(params, state, obs, gate, kernel_out)


_STEPS = {"tpe": _tpe_step, "kf": _cv_step, "ekf": _cv_step, "imm": _imm_step, "gsf": _gsf_step}


# --------------------------------------------------------------------------- gross outliers (kf/ekf)
# Beyond the paper, with the innovation gate on: the gate alone lets gross outliers through while the
# covariance is large (from the start, or after a restart) and one of them can throw the estimate so far
# that the gate then refuses every good pair for good (a lock-out: 47 % of `guardian sim dryrun` runs
# with 25 % outliers of sigma 30 m missed). So a range is screened against its own sensor's previous raw
# readings first, and a lock-out restarts the row from the current pair (``gate_lockout_steps``) unless
# a sensor jumped (a fault the service's estimator-health failsafe is there for).


def _screen_ranges(
    params: EstimatorParams, seen: RangeHistory, obs: Observation
) -> tuple[Array, bool, RangeHistory]:
    """Which ranges to use (B,2), whether a sensor jumped this step, and the history with this step's
    readings (``jumped`` set where one did).

    A range is used when it is within reach of one of its sensor's two previous readings (used or not;
    at the range-rate bound over the steps since each: it is confirmed), or when its sensor has none
    (the first reading). Compared with raw readings, not with the last one used, the screen cannot lock
    out: of three good readings in a row the last is used. A jump is a confirmed reading next to one
    that was not, after one that was: a range that became suddenly and lastingly different (an outlier
    is not confirmed, and a good reading after one is confirmed by the reading before it). A frozen
    sensor is refused: a reading bit-identical to both of its sensor's previous ones (``FROZEN_READINGS``
    in a row) is neither confirmed nor used, since a sensor with noise never repeats a value exactly three
    times; a false constant range passed after two returns before."""
    c = params.constants
    used, any_jump, last_m, last_age, before_m, before_age, last_ok, before_ok, jumped = screen_ranges_rows(
        obs.range_m,
        obs.range_valid,
        seen.last_m,
        seen.last_age_steps,
        seen.before_m,
        seen.before_age_steps,
        seen.last_confirmed,
        seen.before_confirmed,
        seen.jumped,
        c.range_step_m,
        c.range_noise_m,
    )
    seen = build(
        RangeHistory,
        last_m=last_m,
        last_age_steps=last_age,
        before_m=before_m,
        before_age_steps=before_age,
        last_confirmed=last_ok,
        before_confirmed=before_ok,
        jumped=jumped,
    )
    return used, any_jump, seen


def _restart_locked_out(params: EstimatorParams, state: EstimatorState, both: Array | None) -> EstimatorState:
    """Rows whose gate refused ``gate_lockout_steps`` updates in a row (and each further multiple) start
    again from this step's pair (``both``: the rows with one; None: every row), as at the start, unless a
    sensor jumped since the last accepted update (a range suddenly and lastingly off is a fault, not a
    drifted prediction: the refusals then run on into the service's estimator-health failsafe). The
    restart counts as one more refusal."""
    count = state.refused_in_row
    k = params.constants.lockout_steps
    if not any_true(count >= k):
        return state
    locked = (count >= k) & (count % k == 0) & ~state.ranges_seen.jumped
    if both is not None:
        locked &= both
    if not any_true(locked):
        return state
    return rebuild(state, initialised=state.initialised & ~locked, refused_in_row=count + locked)


def _robust_cv_step(
    params: EstimatorParams, state: EstimatorState, obs: Observation
) -> tuple[EstimatorState, Estimate]:
    """A kf/ekf step with the gate on: behind the range screen (a range-rate bound given) and the lock-out
    restart (when asked for); counts the gate's refusals in a row (steps without a pair neither add nor
    reset: the service's estimator-health failsafe reads the count)."""
    seen = state.ranges_seen
    if params.range_rate_bound_m_s > 0.0:
        used, any_jump, seen = _screen_ranges(params, seen, obs)
        obs = build(Observation, **(obs.__dict__ | {"range_valid": used}))
        if any_jump:
            state = rebuild(state, ranges_seen=seen)
    valid = obs.range_valid
    both = None if all_true(valid) else valid[:, 0] & valid[:, 1]  # rows with a pair (None: every row)
    if params.gate_lockout_steps > 0:
        state = _restart_locked_out(params, state, both)
    new_state, est = _STEPS[params.kind](params, state, obs)
    attempted = state.initialised if both is None else both & state.initialised
    if new_state.rejected_count is state.rejected_count and all_true(attempted):
        refused = None  # the gate refused nothing and every row updated: none refused in a row
        in_row = state.refused_in_row  # 0 in every row as * 0 gives it (state arrays are never written to)
        count = in_row if not any_true(in_row) else in_row * 0
    else:
        refused = new_state.rejected_count > state.rejected_count
        count = np.where(refused, state.refused_in_row + 1, np.where(attempted, 0, state.refused_in_row))
    if any_true(seen.jumped):  # cleared by an accepted update
        accepted = attempted if refused is None else attempted & ~refused
        seen = rebuild(seen, jumped=seen.jumped & ~accepted)
    return rebuild(new_state, ranges_seen=seen, refused_in_row=count), est


def estimator_step(
    params: EstimatorParams, state: EstimatorState, obs: Observation
) -> tuple[EstimatorState, Estimate]:
    """One estimation step for the whole batch; returns the new state and the estimate."""
    if params.kind == "tpe" or params.gate_sigma <= 0.0:
        return _STEPS[params.kind](params, state, obs)
    return _robust_cv_step(params, state, obs)
