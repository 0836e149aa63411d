"""An interacting-multiple-model (IMM) filter of two constant-velocity models, row by row (pure, compiled).

Beyond the paper, for a Target 2 that manoeuvres (issue 16): one constant-velocity Kalman filter on the
range pair's ``varpi`` (the ``kf`` of :mod:`companion.core.estimators`, same prediction and update, the row
helpers of :mod:`companion.core.cv_filter`) cannot be tuned for both a straight target (little process
noise: a smooth estimate) and a weaving one (much: an estimate that follows). The IMM (Blom and
Bar-Shalom 1988; Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to Tracking and Navigation",
sec. 11.6.6) runs both, model 0 with the quiet white acceleration and model 1 with the manoeuvring one,
switching between them as a Markov chain (probability ``switch_probability`` per step of leaving a model),
and weighs them by how well each predicted the range pair:

1. mixing: ``c_j = sum_i pi_ij mu_i``, ``mu_i|j = pi_ij mu_i / c_j``; each model starts the step from
   ``x0_j = sum_i mu_i|j x_i`` and ``P0_j = sum_i mu_i|j (P_i + (x_i - x0_j)(x_i - x0_j)^T)``;
2. each model predicts with its own Q and updates on varpi (innovation ``e_j``, variance ``S_j``);
3. ``mu_j ~ c_j N(e_j; 0, S_j)`` (a model whose update the gate refused, or a step without a pair:
   likelihood 1, so ``mu_j = c_j``);
4. the output is the moment-matched mixture ``x = sum_j mu_j x_j``, ``P = sum_j mu_j (P_j + dx dx^T)``.

A row that was started this step (initialised, not live) starts both models at its estimate with the
prior probabilities ``prior_quiet`` / ``1 - prior_quiet``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion.core.cv_filter import _displacement_row, _predict_row, _varpi_update_row

Array = np.ndarray
MODELS = 2  # 0 quiet, 1 manoeuvring
# The ring update (see _ring_update_row) needs the estimate's bearing off the baseline known this well ...
RING_MAX_ANGLE_RAD = 0.3
# ... and both ranges at least this long: in a take-down's short pairs it raised the Omega3 error (realistic,
# evasive 1 m/s: median 2.33 -> 1.86 m with this floor, 200 runs) ...
RING_MIN_RANGE_M = 2.0
# ... and neither longer than this: far off (Target 2 tens of metres out, around Target 1) the circle is large
# and the estimate's bearing on it poor, and the ring update held it on a mirror point of the circle
# (`realistic` straight 3 m/s: Omega1 error 43 -> 56 m, success 80.5 -> 57 %, 200 runs)
RING_MAX_RANGE_M = 12.0

_F1 = numba.float64[:]
_F2 = numba.float64[:, :]
_F3 = numba.float64[:, :, :]
_F4 = numba.float64[:, :, :, :]
_B1 = numba.boolean[:]


@numba.njit(inline="always")
def _ring_update_row(
    j, position, velocity, cov, pair, pair_range, sigma_sq, gate_sq, ph, proj,
    min_range_m, max_range_m, max_angle_rad,
):  # fmt: skip
    """Beyond varpi: the range pair also says how far Target 2 is from the guardians' baseline, the radius
    rho of their intersection circle, ``rho^2 = d2^2 - a^2`` with ``a = (d2^2 - d1^2 + L^2) / (2 L)``
    (companion.core.geometry.intersection_circle). Row ``j``'s state (updated in place) takes ``rho^2`` as
    the measurement ``h(s) = |w|^2``, ``w = (s - p2)_perp`` the estimate's offset across the baseline
    (quadratic: H = [2 w, 0], defined on the baseline too), in a second-order filter: the prediction is
    ``|w|^2 + tr(P_perp)`` and its variance gains ``2 tr(P_perp^2)`` (the moments of a Gaussian's quadratic
    form; P_perp = Pi P Pi, Pi = I - u u^T). Varpi observes Target 2 along the baseline only; rho^2
    observes it across, to first order wherever Target 2 is off the baseline (a formation phase away
    from 180 deg), and a negative ``rho^2`` (noise, Target 2 on the baseline) is a measurement as well.

    Var(rho^2) = 4 sigma^2 (d2^2 (1 - a/L)^2 + d1^2 (a/L)^2) (first order in the ranges). Skipped (returns
    False) for a degenerate baseline, ranges outside [min_range_m, max_range_m], a tangential sigma beyond
    max_angle_rad of the estimate's distance from the baseline, or when the gate refuses (the imm passes
    RING_MIN_RANGE_M, RING_MAX_RANGE_M and RING_MAX_ANGLE_RAD; companion.core.gsf_filter its own).
    Returns (taken, innovation, S).
    ``ph`` (6,) and ``proj`` (3,3) are scratch arrays."""
    q0 = pair[j, 0, 0] - pair[j, 1, 0]  # q12 = p1 - p2
    q1 = pair[j, 0, 1] - pair[j, 1, 1]
    q2 = pair[j, 0, 2] - pair[j, 1, 2]
    length_sq = q0 * q0 + q1 * q1 + q2 * q2
    if length_sq <= 1e-12:
        return False, 0.0, 1.0
    length = math.sqrt(length_sq)
    u0, u1, u2 = q0 / length, q1 / length, q2 / length
    d1, d2 = pair_range[j, 0], pair_range[j, 1]
    if min(d1, d2) < min_range_m or max(d1, d2) > max_range_m:
        return False, 0.0, 1.0
    along = (d2 * d2 - d1 * d1 + length_sq) / (2.0 * length)
    rho_sq = d2 * d2 - along * along
    w0 = position[j, 0] - pair[j, 1, 0]  # s - p2, its part across the baseline
    w1 = position[j, 1] - pair[j, 1, 1]
    w2 = position[j, 2] - pair[j, 1, 2]
    wu = w0 * u0 + w1 * u1 + w2 * u2
    w0, w1, w2 = w0 - wu * u0, w1 - wu * u1, w2 - wu * u2
    h0, h1, h2 = 2.0 * w0, 2.0 * w1, 2.0 * w2
    # P_perp = Pi P Pi: first P Pi (columns), then Pi (P Pi) (rows)
    for k in range(3):
        pu = cov[j, k, 0] * u0 + cov[j, k, 1] * u1 + cov[j, k, 2] * u2
        proj[k, 0] = cov[j, k, 0] - pu * u0
        proj[k, 1] = cov[j, k, 1] - pu * u1
        proj[k, 2] = cov[j, k, 2] - pu * u2
    for m in range(3):
        up = u0 * proj[0, m] + u1 * proj[1, m] + u2 * proj[2, m]
        proj[0, m] -= u0 * up
        proj[1, m] -= u1 * up
        proj[2, m] -= u2 * up
    trace_perp = proj[0, 0] + proj[1, 1] + proj[2, 2]
    trace_perp_sq = 0.0
    for k in range(3):
        for m in range(3):
            trace_perp_sq += proj[k, m] * proj[k, m]
    # the estimate's direction off the baseline must be known: a tangential sigma under 0.3 rad of it
    # (P_t = tr(P_perp) - n^T P n, n the radial unit); otherwise the circle's mirror points look alike
    radial_sq = w0 * w0 + w1 * w1 + w2 * w2
    p_nn = 0.0
    if radial_sq > 0.0:
        p_nn = (
            w0 * (proj[0, 0] * w0 + proj[0, 1] * w1 + proj[0, 2] * w2)
            + w1 * (proj[1, 0] * w0 + proj[1, 1] * w1 + proj[1, 2] * w2)
            + w2 * (proj[2, 0] * w0 + proj[2, 1] * w1 + proj[2, 2] * w2)
        ) / radial_sq
    if trace_perp - p_nn > max_angle_rad * max_angle_rad * radial_sq:
        return False, 0.0, 1.0
    f = along / length
    noise = 4.0 * sigma_sq * (d2 * d2 * (1.0 - f) * (1.0 - f) + d1 * d1 * f * f)
    innovation = rho_sq - ((w0 * w0 + w1 * w1 + w2 * w2) + trace_perp)
    for k in range(6):  # P H^T
        ph[k] = cov[j, k, 0] * h0 + cov[j, k, 1] * h1 + cov[j, k, 2] * h2
    s = (h0 * ph[0] + h1 * ph[1] + h2 * ph[2]) + noise + 2.0 * trace_perp_sq
    if gate_sq > 0.0 and innovation * innovation > gate_sq * s:
        return False, innovation, s
    for k in range(3):
        position[j, k] = position[j, k] + (ph[k] / s) * innovation
        velocity[j, k] = velocity[j, k] + (ph[k + 3] / s) * innovation
    for k in range(6):
        for m in range(6):
            cov[j, k, m] = cov[j, k, m] - (ph[k] * ph[m]) / s
    return True, innovation, s


@numba.njit(inline="always")
def _mixture_row(b, weight, pos, vel, cov, out_position, out_velocity, out_cov):
    """Row b of a mixture of components ``pos`` (K,3), ``vel`` (K,3), ``cov`` (K,6,6) with ``weight`` (K,):
    its mean into ``out_position[b]``, ``out_velocity[b]`` and its covariance, the components' spread
    included, into ``out_cov[b]`` (moment matching; the IMM's and the Gaussian sum's output)."""
    models = pos.shape[0]
    for k in range(3):
        out_position[b, k] = 0.0
        out_velocity[b, k] = 0.0
        for j in range(models):
            out_position[b, k] += weight[j] * pos[j, k]
            out_velocity[b, k] += weight[j] * vel[j, k]
    for k in range(6):
        for m in range(6):
            out_cov[b, k, m] = 0.0
    for j in range(models):
        w = weight[j]
        for k in range(6):
            dk = (pos[j, k] - out_position[b, k]) if k < 3 else (vel[j, k - 3] - out_velocity[b, k - 3])
            for m in range(6):
                dm = (pos[j, m] - out_position[b, m]) if m < 3 else (vel[j, m - 3] - out_velocity[b, m - 3])
                out_cov[b, k, m] += w * (cov[j, k, m] + dk * dm)


@numba.njit(
    numba.types.Tuple((_F2, _F2, _F3, _F3, _F3, _F4, _F2, numba.int64[:], _F2))(
        _F2, _F2, _F3, _F3, _F3, _F4, _F2, _F3, _B1, _B1, _F3, _F2, _B1, numba.boolean, *([numba.float64] * 8)
    ),
    cache=True,
    nogil=True,
    error_model="numpy",
)
def imm_rows(
    position: Array,
    velocity: Array,
    cov: Array,
    model_position: Array,
    model_velocity: Array,
    model_cov: Array,
    model_probability: Array,
    process_noise: Array,
    live: Array,
    update: Array,
    guardians: Array,
    range_m: Array,
    initialised: Array,
    ring_update: bool,
    dt: float,
    sigma_sq: float,
    sigma_fourth_half: float,
    gate_sq: float,
    switch_probability: float,
    prior_quiet: float,
    step_limit: float,
    step_limit_sq_inside: float,
) -> tuple[Array, Array, Array, Array, Array, Array, Array, Array, Array]:
    """One IMM step for (B,) rows: combined (position (B,3), velocity (B,3), P (B,6,6)), the models'
    (position (B,2,3), velocity (B,2,3), P (B,2,6,6), probability (B,2)), refused (B,) (1 where the gate
    refused the pair in every model) and the displacement fed forward (B,3).

    ``process_noise`` (2,6,6) is each model's Q; ``live``, ``update``, ``guardians``, ``range_m`` and
    ``initialised`` are as in :func:`companion.core.cv_filter.cv_rows`."""
    batch = position.shape[0]
    out_position = position.copy()
    out_velocity = velocity.copy()
    out_cov = cov.copy()
    out_mpos = model_position.copy()
    out_mvel = model_velocity.copy()
    out_mcov = model_cov.copy()
    out_prob = model_probability.copy()
    refused = np.zeros(batch, dtype=np.int64)
    displacement = np.empty((batch, 3))
    # per-row scratch: the models' mixed start (row j = model j), prediction, update
    mix_pos, mix_vel, mix_cov = np.empty((MODELS, 3)), np.empty((MODELS, 3)), np.empty((MODELS, 6, 6))
    pred_pos, pred_cov = np.empty((MODELS, 3)), np.empty((MODELS, 6, 6))
    new_pos, new_vel, new_cov = np.empty((MODELS, 3)), np.empty((MODELS, 3)), np.empty((MODELS, 6, 6))
    pair = np.empty((MODELS, 2, 3))
    pair_range = np.empty((MODELS, 2))
    every = np.ones(MODELS, dtype=np.bool_)
    updating = np.empty(MODELS, dtype=np.bool_)
    model_refused = np.zeros(MODELS, dtype=np.bool_)
    ph = np.empty(6)
    proj = np.empty((3, 3))
    weights = np.empty((MODELS, MODELS))  # mu_i|j
    predicted_prob = np.empty(MODELS)  # c_j
    log_like = np.empty(MODELS)
    stay = 1.0 - switch_probability
    for b in range(batch):
        if initialised[b] and not live[b]:  # started this step: both models at the estimate
            for j in range(MODELS):
                out_mpos[b, j] = position[b]
                out_mvel[b, j] = velocity[b]
                out_mcov[b, j] = cov[b]
            out_prob[b, 0], out_prob[b, 1] = prior_quiet, 1.0 - prior_quiet
        if not live[b]:
            _displacement_row(
                b, out_velocity, initialised, dt, step_limit, step_limit_sq_inside, displacement
            )
            continue
        # 1. mixing
        for j in range(MODELS):
            total = 0.0
            for i in range(MODELS):
                weights[i, j] = (stay if i == j else switch_probability) * model_probability[b, i]
                total += weights[i, j]
            predicted_prob[j] = total
            for i in range(MODELS):
                weights[i, j] = weights[i, j] / total if total > 0.0 else (1.0 if i == j else 0.0)
        for j in range(MODELS):
            for k in range(3):
                mix_pos[j, k] = 0.0
                mix_vel[j, k] = 0.0
                for i in range(MODELS):
                    mix_pos[j, k] += weights[i, j] * model_position[b, i, k]
                    mix_vel[j, k] += weights[i, j] * model_velocity[b, i, k]
            for k in range(6):
                for m in range(6):
                    mix_cov[j, k, m] = 0.0
            for i in range(MODELS):
                w = weights[i, j]
                if w == 0.0:
                    continue
                for k in range(6):
                    dk = (model_position[b, i, k] - mix_pos[j, k]) if k < 3 else (
                        model_velocity[b, i, k - 3] - mix_vel[j, k - 3]
                    )
                    for m in range(6):
                        dm = (model_position[b, i, m] - mix_pos[j, m]) if m < 3 else (
                            model_velocity[b, i, m - 3] - mix_vel[j, m - 3]
                        )
                        mix_cov[j, k, m] += w * (model_cov[b, i, k, m] + dk * dm)
        # 2. each model: prediction and the varpi update
        for j in range(MODELS):
            pair[j] = guardians[b]
            pair_range[j] = range_m[b]
            updating[j] = update[b]
            _predict_row(j, every, mix_pos, mix_vel, mix_cov, process_noise[j], dt, pred_pos, pred_cov)
            innovation, s = _varpi_update_row(
                j, pred_pos, mix_vel, pred_cov, pair, pair_range, updating, sigma_sq, sigma_fourth_half,
                gate_sq, new_pos, new_vel, new_cov, model_refused, ph,
            )  # fmt: skip
            taken = update[b] and not model_refused[j]
            log_like[j] = -0.5 * (innovation * innovation / s + math.log(s)) if taken else 0.0
            if taken and ring_update:
                ring, innovation, s = _ring_update_row(
                    j, new_pos, new_vel, new_cov, pair, pair_range, sigma_sq, gate_sq, ph, proj,
                    RING_MIN_RANGE_M, RING_MAX_RANGE_M, RING_MAX_ANGLE_RAD,
                )
                if ring:
                    log_like[j] += -0.5 * (innovation * innovation / s + math.log(s))
        refused[b] = 1 if (update[b] and model_refused[0] and model_refused[1]) else 0
        if update[b] and (model_refused[0] != model_refused[1]):  # one refused: no likelihood for either
            log_like[0] = log_like[1] = 0.0
        # 3. the models' probabilities
        top = max(log_like[0], log_like[1])
        total = 0.0
        for j in range(MODELS):
            out_prob[b, j] = predicted_prob[j] * math.exp(log_like[j] - top)
            total += out_prob[b, j]
        for j in range(MODELS):
            out_prob[b, j] = out_prob[b, j] / total
        # 4. the mixture
        _mixture_row(b, out_prob[b], new_pos, new_vel, new_cov, out_position, out_velocity, out_cov)
        for j in range(MODELS):
            out_mpos[b, j] = new_pos[j]
            out_mvel[b, j] = new_vel[j]
            out_mcov[b, j] = new_cov[j]
        _displacement_row(b, out_velocity, initialised, dt, step_limit, step_limit_sq_inside, displacement)
    return out_position, out_velocity, out_cov, out_mpos, out_mvel, out_mcov, out_prob, refused, displacement
