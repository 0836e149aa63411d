"""A Gaussian-sum filter on the range pair: the ``gsf`` estimator's arithmetic, row by row in one compiled
loop (pure; beyond the paper).

Two ranges place Target 2 on a circle around the guardians' baseline (the intersection circle,
:func:`companion.core.geometry.intersection_circle`): varpi measures it along the baseline, the circle's
radius how far off it, and nothing says where on the circle. The ``kf`` uses varpi alone; it learns the
rest only as the baseline turns, slower than a weaving target moves across it (issue 16: in the take-down
its error was 0.17 m along the baseline, 1.3 m across, 1.5 m vertical, evasive 1 m/s). One Gaussian cannot
hold "somewhere on this circle": linearised at the circle's centre, where an orbit centred on the estimate
keeps it, the radius says nothing to first order.

So the ``gsf`` keeps ``COMPONENTS`` constant-velocity filters (the kf's prediction and varpi update, the
same Q), each with a weight (Alspach and Sorenson 1972; Bar-Shalom, Li and Kirubarajan 2001, sec. 11.6.6 for
the weights), and, near enough (both ranges in [``RING_MIN_RANGE_M``, ``RING_MAX_RANGE_M``]), spreads
them around the circle and updates each on the circle's radius (the ring update of
:mod:`companion.core.imm_filter`, linearised at that component, where it is linear enough):

- **Spread.** While the components are still one (bit-identical, as the kf's start leaves them) and the
  circle's radius is at least ``SPREAD_MIN_RADIUS_M``, the estimate is split: component j is the estimate
  conditioned on a position at the circle's point at the angle of the estimate plus 2 pi j / COMPONENTS
  (sigma ``SPREAD_SIGMA_M`` along the baseline and radially, ``SPREAD_TANGENT`` of the radius along the
  circle), and its weight is that point's likelihood under the estimate: what the kf knew is kept
  (placed on the circle without the estimate's cross-covariances, the Omega3 error of a straight 1 m/s
  target was 0.38/0.47 m across/vertical against the kf's 0.22/0.17 m).
- **Weights.** Each step a component's weight is multiplied by the likelihood of its innovations (varpi,
  then the radius) and the weights are normalised; a refused innovation costs its gate's likelihood.
- **Respawn.** A component whose weight fell below ``RESPAWN_WEIGHT`` is placed again on the circle
  (once per step and row), at the angle farthest from every other component's, with the best component's
  velocity and ``RESPAWN_WEIGHT`` as its weight: the circle stays covered, so a mirror point that was
  dropped can come back when the baseline's turn favours it.

The estimate's covariance is the mixture's (moment matched); its mean and velocity are the heaviest
component's once that weighs more than ``LEADING_WEIGHT``, the mixture's before (between two mirror points
the mean is on neither; realistic, evasive 1 m/s, 300 runs, 8 components: 88.3 % against 85.3 %). The
displacement fed forward is the velocity times t, clamped at v_check t like the kf's.

Measured (issue 16; ``guardian sim realistic --runs 300 --seed 43`` with the evasive overrides, PX4
vehicle model): 16 components against 8 raised evasive 1 m/s from 88 to 93 %; respawning at 1e-3 instead of
1e-4 cost a straight target's precision; spreading again whenever every component's innovations were
beyond 3-4 sigma (instead of the respawn) diverged (Omega3 vertical error 13 m).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion.core.cv_filter import _displacement_row, _predict_row, _varpi_update_row
from companion.core.imm_filter import _B1, _F2, _F3, _F4, _mixture_row, _ring_update_row

Array = np.ndarray
COMPONENTS = 16
# The ring update and the spread need both ranges in this interval: far off (tens of metres, around Target 1)
# the circle is large and its points far apart (the imm's RING_MAX_RANGE_M); the lower end keeps a guardian
# off the target (a range under it is a take-down's last metre, where the kf's varpi is enough)
RING_MIN_RANGE_M = 0.3
RING_MAX_RANGE_M = 12.0
# the ring update's bound on a component's tangential sigma, as an angle seen from the baseline
RING_MAX_ANGLE_RAD = 0.45
SPREAD_MIN_RADIUS_M = 0.3  # a smaller circle is within the kf's sigma anyway
SPREAD_SIGMA_M = 0.2  # a spread component's position sigma along the baseline and radially
SPREAD_TANGENT = 0.2  # ... and along the circle, as a fraction of its radius (16 components: 0.39 apart)
RESPAWN_WEIGHT = 1e-4
# the estimate is the heaviest component once its weight is above this, the mixture's mean before
LEADING_WEIGHT = 0.5



@numba.njit(inline="always")
def _still_one(position, velocity, cov, weight):
    """Whether a row's components (position (K,3), velocity (K,3), P (K,6,6), weight (K,)) are all the
    first one, bit for bit."""
    for j in range(1, position.shape[0]):
        if weight[j] != weight[0]:
            return False
        for a in range(3):
            if position[j, a] != position[0, a] or velocity[j, a] != velocity[0, a]:
                return False
        for r in range(6):
            for c in range(6):
                if cov[j, r, c] != cov[0, r, c]:
                    return False
    return True


@numba.njit(inline="always")
def _circle_row(pair, pair_range):
    """The intersection circle of row 0 of ``pair`` (1,2,3) with ``pair_range`` (1,2): (ok, centre (3,),
    radius, axis u (3,) from guardian 2 to guardian 1, e1, e2 (3,) an orthonormal basis square to u)."""
    centre, u, e1, e2 = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    q = pair[0, 0] - pair[0, 1]
    length = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    if length <= 1e-6:
        return False, centre, 0.0, u, e1, e2
    u[:] = q / length
    d1, d2 = pair_range[0, 0], pair_range[0, 1]
    along = (d2 * d2 - d1 * d1 + length * length) / (2.0 * length)
    rho_sq = d2 * d2 - along * along
    centre[:] = pair[0, 1] + along * u
    # e1 = down x u (horizontal when the baseline is), or north x u for a vertical baseline
    e1[0], e1[1], e1[2] = -u[1], u[0], 0.0
    n = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1])
    if n < 0.1:
        e1[0], e1[1], e1[2] = 0.0, -u[2], u[1]
        n = math.sqrt(e1[1] * e1[1] + e1[2] * e1[2])
    e1[:] = e1 / n
    e2[0] = u[1] * e1[2] - u[2] * e1[1]
    e2[1] = u[2] * e1[0] - u[0] * e1[2]
    e2[2] = u[0] * e1[1] - u[1] * e1[0]
    return True, centre, math.sqrt(max(rho_sq, 0.0)), u, e1, e2


@numba.njit(inline="always")
def _angle(point, centre, e1, e2):
    """The angle of ``point`` around the circle's axis, from e1 towards e2."""
    w = point - centre
    return math.atan2(w[0] * e2[0] + w[1] * e2[1] + w[2] * e2[2], w[0] * e1[0] + w[1] * e1[1] + w[2] * e1[2])


@numba.njit(inline="always")
def _place(j, angle, centre, radius, u, e1, e2, velocity, cov_velocity, pos_out, vel_out, cov_out):
    """Component j on the circle at ``angle``: position, the estimate's ``velocity`` (3,) and velocity
    block ``cov_velocity`` (3,3), a position covariance SPREAD_SIGMA_M along u and radially and
    SPREAD_TANGENT radius along the circle."""
    c, s = math.cos(angle), math.sin(angle)
    radial = c * e1 + s * e2
    tangent = -s * e1 + c * e2
    pos_out[j] = centre + radius * radial
    vel_out[j] = velocity
    var_n = SPREAD_SIGMA_M * SPREAD_SIGMA_M
    var_t = max((SPREAD_TANGENT * radius) ** 2, var_n)
    for a in range(6):
        for b in range(6):
            cov_out[j, a, b] = 0.0
    for a in range(3):
        for b in range(3):
            cov_out[j, a, b] = var_n * (u[a] * u[b] + radial[a] * radial[b]) + var_t * tangent[a] * tangent[b]
            cov_out[j, a + 3, b + 3] = cov_velocity[a, b]


@numba.njit(inline="always")
def _inverse3(cov, out):
    """out = cov^-1 for a symmetric 3x3 ``cov``; returns its determinant (<= 0: out untouched)."""
    a, b, c = cov[0, 0], cov[0, 1], cov[0, 2]
    d, e, f = cov[1, 1], cov[1, 2], cov[2, 2]
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    if det <= 0.0:
        return det
    out[0, 0], out[0, 1], out[0, 2] = (d * f - e * e) / det, (c * e - b * f) / det, (b * e - c * d) / det
    out[1, 1], out[1, 2], out[2, 2] = (a * f - c * c) / det, (b * c - a * e) / det, (a * d - b * b) / det
    out[1, 0], out[2, 0], out[2, 1] = out[0, 1], out[0, 2], out[1, 2]
    return det


@numba.njit(inline="always")
def _split(j, angle, centre, radius, u, e1, e2, mean_pos, mean_vel, prior_cov, pos_out, vel_out, cov_out):
    """Component j: the prior (mean_pos, mean_vel, prior_cov (6,6)) conditioned on a position at the circle's
    point at ``angle`` with the spread's covariance R (SPREAD_SIGMA_M along u and radially, SPREAD_TANGENT
    radius along the circle): a Kalman update with H = [I 0], which keeps the prior's cross-covariances.
    Returns log N(point; mean_pos, P_pos + R), the component's weight before normalisation."""
    c, s = math.cos(angle), math.sin(angle)
    radial = c * e1 + s * e2
    tangent = -s * e1 + c * e2
    point = centre + radius * radial
    var_n = SPREAD_SIGMA_M * SPREAD_SIGMA_M
    var_t = max((SPREAD_TANGENT * radius) ** 2, var_n)
    innov_cov = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            r_ab = var_n * (u[a] * u[b] + radial[a] * radial[b]) + var_t * tangent[a] * tangent[b]
            innov_cov[a, b] = prior_cov[a, b] + r_ab
    inv = np.empty((3, 3))
    det = _inverse3(innov_cov, inv)
    if det <= 0.0:
        pos_out[j] = point
        vel_out[j] = mean_vel
        cov_out[j] = prior_cov
        return -1e300
    gain = np.zeros((6, 3))  # P H^T S^-1
    for a in range(6):
        for b in range(3):
            for m in range(3):
                gain[a, b] += prior_cov[a, m] * inv[m, b]
    innovation = point - mean_pos
    for a in range(3):
        pos_out[j, a] = mean_pos[a] + (
            gain[a, 0] * innovation[0] + gain[a, 1] * innovation[1] + gain[a, 2] * innovation[2]
        )
        vel_out[j, a] = mean_vel[a] + (
            gain[a + 3, 0] * innovation[0] + gain[a + 3, 1] * innovation[1] + gain[a + 3, 2] * innovation[2]
        )
    for a in range(6):  # P - K H P
        for b in range(6):
            cov_out[j, a, b] = prior_cov[a, b] - (
                gain[a, 0] * prior_cov[0, b] + gain[a, 1] * prior_cov[1, b] + gain[a, 2] * prior_cov[2, b]
            )
    quad = 0.0
    for a in range(3):
        for b in range(3):
            quad += innovation[a] * inv[a, b] * innovation[b]
    return -0.5 * (quad + math.log(det))


@numba.njit(
    numba.types.Tuple((_F2, _F2, _F3, _F3, _F3, _F4, _F2, numba.int64[:], _F2))(
        _F2, _F2, _F3, _F3, _F3, _F4, _F2, _F2, _B1, _B1, _F3, _F2, _B1, *([numba.float64] * 6)
    ),
    cache=True,
    nogil=True,
    error_model="numpy",
)
def gsf_rows(
    position: Array,
    velocity: Array,
    cov: Array,
    model_position: Array,
    model_velocity: Array,
    model_cov: Array,
    model_weight: Array,
    process_noise: Array,
    live: Array,
    update: Array,
    guardians: Array,
    range_m: Array,
    initialised: Array,
    dt: float,
    sigma_sq: float,
    sigma_fourth_half: float,
    gate_sq: float,
    step_limit: float,
    step_limit_sq_inside: float,
) -> tuple[Array, Array, Array, Array, Array, Array, Array, Array, Array]:
    """One step for (B,) rows: the mixture (position (B,3), velocity (B,3), P (B,6,6)), the components'
    (position (B,K,3), velocity (B,K,3), P (B,K,6,6), weight (B,K)), refused (B,) (1 where the gate refused
    varpi in every component) and the displacement fed forward (B,3). ``process_noise`` (6,6) is the kf's
    Q; ``live``, ``update``, ``guardians``, ``range_m`` and ``initialised`` are as in
    :func:`companion.core.cv_filter.cv_rows`."""
    batch = position.shape[0]
    k_all = model_position.shape[1]
    out_position = position.copy()
    out_velocity = velocity.copy()
    out_cov = cov.copy()
    out_mpos = model_position.copy()
    out_mvel = model_velocity.copy()
    out_mcov = model_cov.copy()
    out_w = model_weight.copy()
    refused = np.zeros(batch, dtype=np.int64)
    displacement = np.empty((batch, 3))
    pred_pos, pred_cov = np.empty((k_all, 3)), np.empty((k_all, 6, 6))
    new_pos, new_vel, new_cov = np.empty((k_all, 3)), np.empty((k_all, 3)), np.empty((k_all, 6, 6))
    pair = np.empty((k_all, 2, 3))
    pair_range = np.empty((k_all, 2))
    every = np.ones(k_all, dtype=np.bool_)
    updating = np.empty(k_all, dtype=np.bool_)
    comp_refused = np.zeros(k_all, dtype=np.bool_)
    ph = np.empty(6)
    proj = np.empty((3, 3))
    log_like = np.empty(k_all)
    angles = np.empty(k_all)
    for b in range(batch):
        if initialised[b] and not live[b]:  # started this step: every component at the estimate
            for j in range(k_all):
                out_mpos[b, j] = position[b]
                out_mvel[b, j] = velocity[b]
                out_mcov[b, j] = cov[b]
                out_w[b, j] = 1.0 / k_all
        if not live[b]:
            _displacement_row(
                b, out_velocity, initialised, dt, step_limit, step_limit_sq_inside, displacement
            )
            continue
        # 1. each component: prediction and the varpi update; while the components are still one (the kf's
        # start, before a spread: far from Target 2 for most of a run) the first one's result is theirs
        all_refused = update[b]
        one = _still_one(model_position[b], model_velocity[b], model_cov[b], model_weight[b])
        for j in range(k_all):
            pair[j] = guardians[b]
            pair_range[j] = range_m[b]
            updating[j] = update[b]
            if one and j > 0:  # the same arithmetic on the same numbers: copied, bit for bit
                new_pos[j, :] = new_pos[0, :]
                new_vel[j, :] = new_vel[0, :]
                new_cov[j, :, :] = new_cov[0, :, :]
                comp_refused[j] = comp_refused[0]
                log_like[j] = log_like[0]
                continue
            _predict_row(j, every, model_position[b], model_velocity[b], model_cov[b], process_noise, dt,
                         pred_pos, pred_cov)  # fmt: skip
            innovation, s = _varpi_update_row(
                j, pred_pos, model_velocity[b], pred_cov, pair, pair_range, updating, sigma_sq,
                sigma_fourth_half, gate_sq, new_pos, new_vel, new_cov, comp_refused, ph,
            )  # fmt: skip
            log_like[j] = 0.0
            if update[b]:
                e_sq = innovation * innovation / s  # a refused innovation costs its gate's likelihood
                if gate_sq > 0.0:
                    e_sq = min(e_sq, gate_sq)
                log_like[j] = -0.5 * (e_sq + math.log(s))
                all_refused = all_refused and comp_refused[j]
        refused[b] = 1 if all_refused else 0
        near = False
        if update[b] and not all_refused:
            d_lo, d_hi = min(range_m[b, 0], range_m[b, 1]), max(range_m[b, 0], range_m[b, 1])
            near = d_lo >= RING_MIN_RANGE_M and d_hi <= RING_MAX_RANGE_M
        if near:
            ok, centre, radius, u, e1, e2 = _circle_row(guardians[b : b + 1], range_m[b : b + 1])
            near = ok
        if near:
            # 2. spread: the components are still one (the kf's start: `one` above, and so after step 1 as
            # well) and the circle is wide enough
            if one and radius >= SPREAD_MIN_RADIUS_M:
                mean_pos, mean_vel = new_pos[0].copy(), new_vel[0].copy()
                prior_cov = new_cov[0].copy()
                start = _angle(mean_pos, centre, e1, e2)
                for j in range(k_all):
                    log_like[j] = _split(
                        j, start + 2.0 * math.pi * j / k_all, centre, radius, u, e1, e2, mean_pos, mean_vel,
                        prior_cov, new_pos, new_vel, new_cov,
                    )  # fmt: skip
                    out_w[b, j] = 1.0 / k_all
            # 3. each component: the ring update (linearised where that component is)
            for j in range(k_all):
                taken, innovation, s = _ring_update_row(
                    j, new_pos, new_vel, new_cov, pair, pair_range, sigma_sq, gate_sq, ph, proj,
                    RING_MIN_RANGE_M, RING_MAX_RANGE_M, RING_MAX_ANGLE_RAD,
                )  # fmt: skip
                if taken or s != 1.0:  # taken, or refused by the gate: its likelihood either way
                    e_sq = innovation * innovation / s
                    if gate_sq > 0.0:
                        e_sq = min(e_sq, gate_sq)
                    log_like[j] += -0.5 * (e_sq + math.log(s))
        # 4. the weights
        top = -1e300
        for j in range(k_all):
            top = max(top, log_like[j] + math.log(max(out_w[b, j], 1e-300)))
        total = 0.0
        for j in range(k_all):
            out_w[b, j] = math.exp(log_like[j] + math.log(max(out_w[b, j], 1e-300)) - top)
            total += out_w[b, j]
        for j in range(k_all):
            out_w[b, j] = out_w[b, j] / total
        # 5. respawn one faded component on the circle, at the angle farthest from the others
        if near and radius >= SPREAD_MIN_RADIUS_M:
            faded, best = -1, 0
            for j in range(k_all):
                if out_w[b, j] > out_w[b, best]:
                    best = j
                if out_w[b, j] < RESPAWN_WEIGHT and (faded < 0 or out_w[b, j] < out_w[b, faded]):
                    faded = j
            if faded >= 0:
                for j in range(k_all):
                    angles[j] = _angle(new_pos[j], centre, e1, e2)
                chosen, widest = angles[best], -1.0
                for i in range(1, 2 * k_all):
                    candidate = angles[best] + math.pi * i / k_all
                    gap = 4.0
                    for j in range(k_all):
                        if j != faded:
                            d = abs((candidate - angles[j] + math.pi) % (2.0 * math.pi) - math.pi)
                            gap = min(gap, d)
                    if gap > widest:
                        widest, chosen = gap, candidate
                _place(faded, chosen, centre, radius, u, e1, e2, new_vel[best], new_cov[best, 3:, 3:],
                       new_pos, new_vel, new_cov)  # fmt: skip
                out_w[b, faded] = RESPAWN_WEIGHT
                total = 0.0
                for j in range(k_all):
                    total += out_w[b, j]
                for j in range(k_all):
                    out_w[b, j] = out_w[b, j] / total
        # 6. the mixture (moment matched)
        _mixture_row(b, out_w[b], new_pos, new_vel, new_cov, out_position, out_velocity, out_cov)
        for j in range(k_all):
            out_mpos[b, j] = new_pos[j]
            out_mvel[b, j] = new_vel[j]
            out_mcov[b, j] = new_cov[j]
        best = 0
        for j in range(k_all):
            if out_w[b, j] > out_w[b, best]:
                best = j
        if out_w[b, best] > LEADING_WEIGHT:
            out_position[b] = new_pos[best]
            out_velocity[b] = new_vel[best]
        _displacement_row(b, out_velocity, initialised, dt, step_limit, step_limit_sq_inside, displacement)
    return out_position, out_velocity, out_cov, out_mpos, out_mvel, out_mcov, out_w, refused, displacement
