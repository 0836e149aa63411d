"""The constant-velocity filter's arithmetic and the range screen, row by row in compiled loops (pure).

The ``kf`` and ``ekf`` estimators (:mod:`companion.core.estimators`) keep their logic (start-up, lock-out
restarts, refusal counts) in numpy and run each step's arithmetic here: :func:`screen_ranges_rows` (the
range screen) and :func:`cv_rows` (prediction, the varpi or range update, the displacement fed forward),
which composes the per-row helpers that :func:`predict_rows`, :func:`varpi_update_rows` and
:func:`displacement_rows` expose one by one (tests/test_cv_filter.py checks them against the matrix
formulas). In numpy that arithmetic was about 110 calls on arrays of a few elements at a batch of one,
each with a fixed cost of 0.3-1 us; a compiled call costs 1-4 us whatever the batch (most of it boxing
the arrays it returns, ~0.4 us each).

Each element is computed with the operations of the numpy form in the same order. numpy's dot products
(``np.vecdot``, ``np.matvec``) fuse multiply-adds on this CPU and these loops do not, so results differ in
the last bits: ``benchmarks/core_equivalence.py --tolerance 1e-9`` (486,000 fields, 3 missions x 3
estimators) found every estimator field within 1e-9 and every zone identical.

Compiled by numba when the module is imported, for the one signature each (any memory layout), and
cached on disk beside this file or in ``NUMBA_CACHE_DIR`` (the deployed unit sets one): an array of
another dtype is refused with a TypeError instead of starting a compilation in flight.
"""

from __future__ import annotations

import math

import numba
import numpy as np

Array = np.ndarray

_F2 = numba.float64[:, :]
_F3 = numba.float64[:, :, :]
_B1 = numba.boolean[:]
_B2 = numba.boolean[:, :]


def _compile(signature: numba.core.typing.Signature):  # -> a decorator
    """Compiled now, for this one signature only, and cached on disk."""
    return numba.njit(signature, cache=True, nogil=True, error_model="numpy")


_row = numba.njit(inline="always")  # a per-row helper, compiled into the kernels that call it


@_row
def _predict_row(b, live, position, velocity, cov, process_noise, dt, position_pred, cov_pred):
    """Row b of :func:`predict_rows`: predicted when ``live[b]``, else x and P kept."""
    if not live[b]:
        position_pred[b] = position[b]
        cov_pred[b] = cov[b]
        return
    for i in range(3):
        position_pred[b, i] = position[b, i] + dt * velocity[b, i]
    for i in range(6):  # F P: the position rows gain dt times the velocity rows
        for j in range(6):
            cov_pred[b, i, j] = cov[b, i, j] + dt * cov[b, i + 3, j] if i < 3 else cov[b, i, j]
    for i in range(6):  # (F P) F^T: the position columns gain dt times the velocity columns
        for j in range(3):
            cov_pred[b, i, j] = cov_pred[b, i, j] + dt * cov_pred[b, i, j + 3]
    for i in range(6):
        for j in range(6):
            cov_pred[b, i, j] = cov_pred[b, i, j] + process_noise[i, j]


@_row
def _varpi_update_row(
    b, position, velocity, cov, guardians, range_m, update, sigma_sq, sigma_fourth_half, gate_sq,
    position_new, velocity_new, cov_new, refused, ph,
):
    """Row b of :func:`varpi_update_rows`; ``ph`` is a (6,) scratch array. Returns the innovation and its
    variance S (the IMM's model likelihood, companion.core.imm_filter)."""
    # q21 = p2 - p1 = -q12, so H^T = [q21, 0] and "- q12 . x" is "+ q21 . x" (negation is exact)
    q0 = guardians[b, 1, 0] - guardians[b, 0, 0]
    q1 = guardians[b, 1, 1] - guardians[b, 0, 1]
    q2 = guardians[b, 1, 2] - guardians[b, 0, 2]
    d1_sq = range_m[b, 0] * range_m[b, 0]
    d2_sq = range_m[b, 1] * range_m[b, 1]
    # varpi (eq. (4), notes item 2) minus its prediction q12^T (p2 - s)
    predicted = (
        q0 * (guardians[b, 1, 0] - position[b, 0])
        + q1 * (guardians[b, 1, 1] - position[b, 1])
        + q2 * (guardians[b, 1, 2] - position[b, 2])
    )
    innovation = 0.5 * ((d1_sq - d2_sq) - (q0 * q0 + q1 * q1 + q2 * q2)) + predicted
    for i in range(6):  # P H^T
        ph[i] = cov[b, i, 0] * q0 + cov[b, i, 1] * q1 + cov[b, i, 2] * q2
    # S = H P H^T + var(varpi), var(varpi) = sigma^2 (d1^2 + d2^2) + sigma^4 / 2 (paper-notes)
    s = (sigma_sq * (d1_sq + d2_sq) + sigma_fourth_half) + (q0 * ph[0] + q1 * ph[1] + q2 * ph[2])
    refused[b] = update[b] and gate_sq > 0.0 and innovation * innovation > gate_sq * s
    if not update[b] or refused[b]:
        position_new[b] = position[b]
        velocity_new[b] = velocity[b]
        cov_new[b] = cov[b]
        return innovation, s
    for i in range(3):  # x + K e, K = P H^T / S
        position_new[b, i] = position[b, i] + (ph[i] / s) * innovation
        velocity_new[b, i] = velocity[b, i] + (ph[i + 3] / s) * innovation
    for i in range(6):  # P - K S K^T = P - (P H^T)(P H^T)^T / S: exactly symmetric
        for j in range(6):
            cov_new[b, i, j] = cov[b, i, j] - (ph[i] * ph[j]) / s
    return innovation, s


@_row
def _displacement_row(b, velocity, initialised, dt, step_limit, step_limit_sq_inside, out):
    """Row b of :func:`displacement_rows`."""
    if not initialised[b]:
        out[b] = 0.0
        return
    x, y, z = velocity[b, 0] * dt, velocity[b, 1] * dt, velocity[b, 2] * dt
    norm_sq = x * x + y * y + z * z
    scale = 1.0
    if not norm_sq < step_limit_sq_inside:  # NaN too: clamp_norm's result
        scale = step_limit / max(math.sqrt(norm_sq), step_limit)
    out[b, 0], out[b, 1], out[b, 2] = x * scale, y * scale, z * scale


@_compile(numba.types.Tuple((_F2, _F3))(_F2, _F2, _F3, _F2, _B1, numba.float64))
def predict_rows(
    position: Array, velocity: Array, cov: Array, process_noise: Array, live: Array, dt: float
) -> tuple[Array, Array]:
    """x(k|k-1) = F x, P(k|k-1) = F P F^T + Q for a constant-velocity target, in the rows ``live``
    (the others keep x and P): (position (B,3), P (B,6,6)); the velocity does not change."""
    batch = position.shape[0]
    position_pred = np.empty((batch, 3))
    cov_pred = np.empty((batch, 6, 6))
    for b in range(batch):
        _predict_row(b, live, position, velocity, cov, process_noise, dt, position_pred, cov_pred)
    return position_pred, cov_pred


@_compile(
    numba.types.Tuple((_F2, _F2, _F3, _B1))(
        _F2, _F2, _F3, _F3, _F2, _B1, numba.float64, numba.float64, numba.float64
    )
)
def varpi_update_rows(
    position: Array,
    velocity: Array,
    cov: Array,
    guardians: Array,
    range_m: Array,
    update: Array,
    sigma_sq: float,
    sigma_fourth_half: float,
    gate_sq: float,
) -> tuple[Array, Array, Array, Array]:
    """Kalman update on varpi = q12^T (p2 - s) + noise (linear: H = [-q12^T, 0]) in the rows ``update``,
    an innovation beyond ``gate_sq`` times its variance refused (``gate_sq`` 0: no gate):
    (position, velocity, P, refused (B,) bool); refused and other rows keep x and P.

    ``guardians`` (B,2,3) are p1, p2; ``range_m`` (B,2) d1, d2 (any finite value where not updating).
    """
    batch = position.shape[0]
    position_new = np.empty((batch, 3))
    velocity_new = np.empty((batch, 3))
    cov_new = np.empty((batch, 6, 6))
    refused = np.zeros(batch, dtype=np.bool_)
    ph = np.empty(6)
    for b in range(batch):
        _varpi_update_row(
            b, position, velocity, cov, guardians, range_m, update, sigma_sq, sigma_fourth_half, gate_sq,
            position_new, velocity_new, cov_new, refused, ph,
        )  # fmt: skip
    return position_new, velocity_new, cov_new, refused


@_compile(_F2(_F2, _B1, *([numba.float64] * 3)))
def displacement_rows(
    velocity: Array, initialised: Array, dt: float, step_limit: float, step_limit_sq_inside: float
) -> Array:
    """The displacement per step fed forward, v t clamped to v_check t (``step_limit``; eq. (6c)'s
    saturation), 0 in rows not initialised, (B,3). A step under ``step_limit_sq_inside`` (the limit
    squared a hair inside) is not scaled: (v_check t) / (v_check t) would be 1."""
    out = np.empty((velocity.shape[0], 3))
    for b in range(velocity.shape[0]):
        _displacement_row(b, velocity, initialised, dt, step_limit, step_limit_sq_inside, out)
    return out


@_row
def _linearises(b, i, position, guardians, valid, position_var, switch_sigma_sq, live):
    """Row b's range i takes the EKF update: valid, the row live with its position variance below the
    switch, and guardian i beyond 3 sigma of the estimate."""
    rx = position[b, 0] - guardians[b, i, 0]
    ry = position[b, 1] - guardians[b, i, 1]
    rz = position[b, 2] - guardians[b, i, 2]
    far = rx * rx + ry * ry + rz * rz >= 9.0 * position_var
    return valid[b, i] and far and position_var <= switch_sigma_sq and live[b]


@_row
def _range_update_row(
    b, position, velocity, cov, guardians, range_m, use0, use1, range_sigma_sq, gate_sq,
    position_new, velocity_new, cov_new, h, ph, gain, innovation,
):
    """EKF update of row b on the two raw ranges d_i = |p_i - s| (the ranges ``use0``, ``use1``; an unused
    range's row of H is zero), an innovation beyond ``gate_sq`` times its variance refused: returns how
    many were refused. ``h`` (2,3), ``ph`` (6,2), ``gain`` (6,2), ``innovation`` (2,) are scratch arrays."""
    refused = 0
    for i in range(2):
        rx = position[b, 0] - guardians[b, i, 0]  # s - p_i
        ry = position[b, 1] - guardians[b, i, 1]
        rz = position[b, 2] - guardians[b, i, 2]
        predicted = math.sqrt(rx * rx + ry * ry + rz * rz)
        scale = max(predicted, 1e-6)
        h[i, 0], h[i, 1], h[i, 2] = rx / scale, ry / scale, rz / scale  # d|p_i - s| / ds; H = [h, 0]
        innovation[i] = range_m[b, i] - predicted
    for k in range(6):  # P H^T
        for i in range(2):
            ph[k, i] = cov[b, k, 0] * h[i, 0] + cov[b, k, 1] * h[i, 1] + cov[b, k, 2] * h[i, 2]
    hph00 = h[0, 0] * ph[0, 0] + h[0, 1] * ph[1, 0] + h[0, 2] * ph[2, 0]  # H P H^T
    hph01 = h[0, 0] * ph[0, 1] + h[0, 1] * ph[1, 1] + h[0, 2] * ph[2, 1]
    hph10 = h[1, 0] * ph[0, 0] + h[1, 1] * ph[1, 0] + h[1, 2] * ph[2, 0]
    hph11 = h[1, 0] * ph[0, 1] + h[1, 1] * ph[1, 1] + h[1, 2] * ph[2, 1]
    u0, u1 = use0, use1
    if gate_sq > 0.0:
        if u0 and innovation[0] * innovation[0] > gate_sq * (hph00 + range_sigma_sq):
            u0, refused = False, refused + 1
        if u1 and innovation[1] * innovation[1] > gate_sq * (hph11 + range_sigma_sq):
            u1, refused = False, refused + 1
    m0, m1 = (1.0 if u0 else 0.0), (1.0 if u1 else 0.0)
    for k in range(6):
        ph[k, 0], ph[k, 1] = ph[k, 0] * m0, ph[k, 1] * m1
    innovation[0], innovation[1] = innovation[0] * m0, innovation[1] * m1
    # S = H P H^T + sigma^2 I and its closed-form inverse adj(S) / det(S)
    s00, s01 = hph00 * (m0 * m0) + range_sigma_sq, hph01 * (m0 * m1)
    s10, s11 = hph10 * (m1 * m0), hph11 * (m1 * m1) + range_sigma_sq
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    for k in range(6):  # K = P H^T S^-1
        gain[k, 0] = ph[k, 0] * i00 + ph[k, 1] * i10
        gain[k, 1] = ph[k, 0] * i01 + ph[k, 1] * i11
    for k in range(3):
        position_new[b, k] = position[b, k] + (gain[k, 0] * innovation[0] + gain[k, 1] * innovation[1])
        step_v = gain[k + 3, 0] * innovation[0] + gain[k + 3, 1] * innovation[1]
        velocity_new[b, k] = velocity[b, k] + step_v
    for k in range(6):  # P - K S K^T
        ks0 = gain[k, 0] * s00 + gain[k, 1] * s10
        ks1 = gain[k, 0] * s01 + gain[k, 1] * s11
        for j in range(6):
            cov_new[b, k, j] = cov[b, k, j] - (ks0 * gain[j, 0] + ks1 * gain[j, 1])
    return refused


@_compile(
    numba.types.Tuple((_F2, _F2, _F3, numba.int64[:], _F2))(
        numba.boolean, _F2, _F2, _F3, _F2, _B1, _B1, _B2, _F3, _F2, _B1, *([numba.float64] * 7)
    )
)
def cv_rows(
    range_update: bool,
    position: Array,
    velocity: Array,
    cov: Array,
    process_noise: Array,
    live: Array,
    update: Array,
    valid: Array,
    guardians: Array,
    range_m: Array,
    initialised: Array,
    dt: float,
    sigma_sq: float,
    sigma_fourth_half: float,
    gate_sq: float,
    switch_sigma_sq: float,
    step_limit: float,
    step_limit_sq_inside: float,
) -> tuple[Array, Array, Array, Array, Array]:
    """One ``kf`` or ``ekf`` step after the start-up: the prediction in the rows ``live``, the update, the
    displacement. Returns (position, velocity, P, refused count (B,), displacement).

    ``kf`` (``range_update`` false): the varpi update in the rows ``update``. ``ekf``
    (``companion.core.estimators._cv_step`` says why it is so): in a live row whose position variance is below
    ``switch_sigma_sq`` the range update on its ``valid`` ranges whose guardian is beyond 3 sigma of the
    estimate, and where no range is usable the varpi update; then P symmetrised."""
    batch = position.shape[0]
    position_pred = np.empty((batch, 3))
    cov_pred = np.empty((batch, 6, 6))
    position_new = np.empty((batch, 3))
    velocity_new = np.empty((batch, 3))
    cov_new = np.empty((batch, 6, 6))
    refused = np.zeros(batch, dtype=np.int64)
    refused_varpi = np.zeros(batch, dtype=np.bool_)
    displacement = np.empty((batch, 3))
    h, ph2, gain = np.empty((2, 3)), np.empty((6, 2)), np.empty((6, 2))  # scratch
    ph, innovation = np.empty(6), np.empty(2)
    for b in range(batch):
        _predict_row(b, live, position, velocity, cov, process_noise, dt, position_pred, cov_pred)
        usable0 = usable1 = False
        if range_update:
            position_var = cov_pred[b, 0, 0] + cov_pred[b, 1, 1] + cov_pred[b, 2, 2]
            usable0 = _linearises(b, 0, position_pred, guardians, valid, position_var, switch_sigma_sq, live)
            usable1 = _linearises(b, 1, position_pred, guardians, valid, position_var, switch_sigma_sq, live)
        if usable0 or usable1:
            refused[b] = _range_update_row(
                b, position_pred, velocity, cov_pred, guardians, range_m, usable0, usable1,
                sigma_sq, gate_sq, position_new, velocity_new, cov_new, h, ph2, gain, innovation,
            )  # fmt: skip
        else:
            _varpi_update_row(
                b, position_pred, velocity, cov_pred, guardians, range_m, update, sigma_sq, sigma_fourth_half,
                gate_sq, position_new, velocity_new, cov_new, refused_varpi, ph,
            )  # fmt: skip
            refused[b] = 1 if refused_varpi[b] else 0
        if range_update:
            for i in range(6):  # P symmetrised: (P + P^T) / 2
                for j in range(i, 6):
                    mean = 0.5 * (cov_new[b, i, j] + cov_new[b, j, i])
                    cov_new[b, i, j], cov_new[b, j, i] = mean, mean
        _displacement_row(b, velocity_new, initialised, dt, step_limit, step_limit_sq_inside, displacement)
    return position_new, velocity_new, cov_new, refused, displacement



@_compile(
    numba.types.Tuple((_B2, numba.boolean, _F2, _F2, _F2, _F2, _B2, _B2, _B1))(
        _F2, _B2, _F2, _F2, _F2, _F2, _B2, _B2, _B1, numba.float64, numba.float64
    )
)
def screen_ranges_rows(
    range_m: Array,
    valid: Array,
    last_m: Array,
    last_age_steps: Array,
    before_m: Array,
    before_age_steps: Array,
    last_confirmed: Array,
    before_confirmed: Array,
    jumped: Array,
    range_step_m: float,
    range_noise_m: float,
) -> tuple[Array, bool, Array, Array, Array, Array, Array, Array, Array]:
    """The range screen of ``companion.core.estimators._screen_ranges`` (which says what it does) for (B,2)
    ranges and each sensor's last two readings: (used (B,2), whether a sensor jumped this step, and the
    history with this step's readings: last_m, last_age_steps, before_m, before_age_steps,
    last_confirmed, before_confirmed, jumped (B,)). A reading is within reach of an earlier one ``age``
    steps before it when they differ by at most ``age * range_step_m + range_noise_m``."""
    batch = range_m.shape[0]
    used = np.zeros((batch, 2), dtype=np.bool_)
    new_last_m, new_last_age = last_m.copy(), np.empty((batch, 2))
    new_before_m, new_before_age = before_m.copy(), np.empty((batch, 2))
    new_last_confirmed, new_before_confirmed = last_confirmed.copy(), before_confirmed.copy()
    new_jumped = jumped.copy()
    any_jump = False
    for b in range(batch):
        for i in range(2):
            last_age = last_age_steps[b, i] + 1.0
            before_age = before_age_steps[b, i] + 1.0
            if not valid[b, i]:  # no reading: the history ages by a step
                new_last_age[b, i] = last_age
                new_before_age[b, i] = before_age
                continue
            reading = range_m[b, i]
            near_last = abs(reading - last_m[b, i]) <= last_age * range_step_m + range_noise_m
            near_before = abs(reading - before_m[b, i]) <= before_age * range_step_m + range_noise_m
            # frozen: the third bit-identical reading in a row, which a sensor with noise does not give
            frozen = reading == last_m[b, i] and reading == before_m[b, i]
            confirmed = (near_last or near_before) and not frozen
            # used when confirmed, or with nothing to compare with (the first reading)
            used[b, i] = confirmed or last_m[b, i] != last_m[b, i]
            if near_last and not frozen and not last_confirmed[b, i] and before_confirmed[b, i]:  # a jump
                new_jumped[b] = True
                any_jump = True
            new_last_m[b, i], new_last_age[b, i] = reading, 0.0
            new_before_m[b, i], new_before_age[b, i] = last_m[b, i], last_age
            new_last_confirmed[b, i], new_before_confirmed[b, i] = confirmed, last_confirmed[b, i]
    return (
        used,
        any_jump,
        new_last_m,
        new_last_age,
        new_before_m,
        new_before_age,
        new_last_confirmed,
        new_before_confirmed,
        new_jumped,
    )
