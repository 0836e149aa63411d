"""The Monte Carlo's per-step bookkeeping of its run metrics, compiled (numba), one pass over the runs.

``sitl.sim.montecarlo.simulate_batch`` did this with some forty numpy operations a step on arrays of a
thousand runs; profiled on this 2-core machine they cost about a third of a full run with ideal vehicles
(0.35 s CPU of 1.0 s per 1000 runs of 1000 steps). Each kernel does what those operations did, in the same
floating-point order (``np.vecdot`` of a 3-vector is ``(x x + y y) + z z``; ``np.maximum`` and
``np.minimum`` keep a NaN; a flag times a value is ``1.0 * v`` or ``0.0 * v``), so the metrics are the same
bit for bit; ``tests/test_run_metrics.py`` checks them against those numpy operations.

Compiled when the module is imported, for one signature each, and cached on disk (``NUMBA_CACHE_DIR`` or
beside this file), like ``companion.core.cv_filter``.
"""

from __future__ import annotations

import math

import numba

_F1 = numba.float64[:]
_F2 = numba.float64[:, :]
_F3 = numba.float64[:, :, :]
_I1 = numba.int64[:]
_I2 = numba.int64[:, :]
_B1 = numba.boolean[:]


@numba.njit(inline="always")
def _sq3(x: float, y: float, z: float) -> float:
    return (x * x + y * y) + z * z  # np.vecdot's order


@numba.njit(inline="always")
def _maximum(a: float, b: float) -> float:  # np.maximum: a NaN wins
    return a if (a >= b or a != a) else b


@numba.njit(inline="always")
def _minimum(a: float, b: float) -> float:  # np.minimum: a NaN wins
    return a if (a <= b or a != a) else b


@numba.njit(
    numba.void(numba.int64, _I1, _I1, _I1, _B1, _F2, _F2, _F2, _I2, _I1, _F3, _F1),
    cache=True,
    error_model="numpy",
)
def account_estimate(
    step, zone, prev_zone, first_takedown, active, estimate_ned_m, target2_ned_m, est_sq_sum, est_count,
    zone_switches, velocity_sp_ned_m_s, max_speed_m_s,
):
    """Before the guardians move, for every run: the step of the first TAKEDOWN decision; the squared Target 2
    estimation error into the column of the decided zone (1, 2, 3) while the run is active; zone switches
    (``prev_zone`` becomes ``zone``); the faster guardian's commanded speed into its maximum."""
    for b in range(zone.shape[0]):
        if first_takedown[b] < 0 and zone[b] == 3:
            first_takedown[b] = step
        ex = estimate_ned_m[b, 0] - target2_ned_m[b, 0]
        ey = estimate_ned_m[b, 1] - target2_ned_m[b, 1]
        ez = estimate_ned_m[b, 2] - target2_ned_m[b, 2]
        err_sq = _sq3(ex, ey, ez)
        for j in range(3):
            in_phase = zone[b] == j + 1 and active[b]
            est_sq_sum[b, j] += (1.0 if in_phase else 0.0) * err_sq
            est_count[b, j] += 1 if in_phase else 0
        zone_switches[b] += 1 if (active[b] and zone[b] != prev_zone[b]) else 0
        prev_zone[b] = zone[b]
        v = velocity_sp_ned_m_s
        speed = math.sqrt(
            _maximum(_sq3(v[b, 0, 0], v[b, 0, 1], v[b, 0, 2]), _sq3(v[b, 1, 0], v[b, 1, 1], v[b, 1, 2]))
        )
        if active[b]:
            max_speed_m_s[b] = _maximum(max_speed_m_s[b], speed)


@numba.njit(
    numba.void(
        numba.int64, numba.float64, numba.int64, numba.float64, numba.float64, numba.float64, _I1, _I1, _I1,
        _B1, _F3, _F1, _F2, _F2, _F3, _F1, _F2, _I2, _B1, _B1, _F1, _F1,
    ),
    cache=True,
    error_model="numpy",
)
def account_flight(
    step, dt_s, settle_steps, height_above_target1_m, z1_m, capture_radius_m, flown_zone, prev_flown,
    since_flown_change, active, guardians_ned_m, gap_sq, target1_ned_m, target2_ned_m, offset_next_ned_m,
    min_separation_m, trk_sq_sum, trk_count, captured, success, capture_time_s, t2_to_t1_at_capture_m,
):
    """After the guardians moved and the targets stepped, for every run: the least guardian separation (from
    the squared gap ``gap_sq``) while active; the steps since the flown zone changed (``prev_flown`` becomes
    ``flown_zone``); the squared tracking error ``|p_i - centre - o_i|^2`` (mean of the two guardians)
    against Target 1's virtual point in Omega1, Target 2 else, into column 0 or 1 once settled; capture (a
    guardian within ``capture_radius_m`` of Target 2), its time, success (Target 2 at least ``z1_m`` from
    the virtual point) and the end of the run (``active`` False)."""
    h = height_above_target1_m
    for b in range(flown_zone.shape[0]):
        if active[b]:
            min_separation_m[b] = _minimum(min_separation_m[b], math.sqrt(gap_sq[b]))
        since_flown_change[b] = since_flown_change[b] + 1 if flown_zone[b] == prev_flown[b] else 0
        prev_flown[b] = flown_zone[b]
        vx, vy, vz = target1_ned_m[b, 0], target1_ned_m[b, 1], target1_ned_m[b, 2] - h
        around_t1 = flown_zone[b] == 1
        if around_t1:
            cx, cy, cz = vx, vy, vz
        else:
            cx, cy, cz = target2_ned_m[b, 0], target2_ned_m[b, 1], target2_ned_m[b, 2]
        p, o = guardians_ned_m, offset_next_ned_m
        trk0 = _sq3(p[b, 0, 0] - cx - o[b, 0, 0], p[b, 0, 1] - cy - o[b, 0, 1], p[b, 0, 2] - cz - o[b, 0, 2])
        trk1 = _sq3(p[b, 1, 0] - cx - o[b, 1, 0], p[b, 1, 1] - cy - o[b, 1, 1], p[b, 1, 2] - cz - o[b, 1, 2])
        trk_sq = (trk0 + trk1) / 2.0
        counted = active[b] and since_flown_change[b] >= settle_steps
        for j in range(2):
            around = counted and (around_t1 == (j == 0))
            trk_sq_sum[b, j] += (1.0 if around else 0.0) * trk_sq
            trk_count[b, j] += 1 if around else 0
        tx, ty, tz = target2_ned_m[b, 0], target2_ned_m[b, 1], target2_ned_m[b, 2]
        miss0 = _sq3(p[b, 0, 0] - tx, p[b, 0, 1] - ty, p[b, 0, 2] - tz)
        miss1 = _sq3(p[b, 1, 0] - tx, p[b, 1, 1] - ty, p[b, 1, 2] - tz)
        if active[b] and math.sqrt(_minimum(miss0, miss1)) <= capture_radius_m:
            d12 = math.sqrt(_sq3(tx - vx, ty - vy, tz - vz))
            captured[b] = True
            success[b] = success[b] or d12 >= z1_m
            capture_time_s[b] = (step + 1) * dt_s
            t2_to_t1_at_capture_m[b] = d12
            active[b] = False
