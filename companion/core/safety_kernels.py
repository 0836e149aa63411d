"""The safety filter's per-guardian arithmetic in compiled loops (pure, no I/O).

:func:`accel_and_speed_rows` is steps 1-2 of ``companion.core.safety.safety_filter`` (acceleration and speed
limits), :func:`braked_approach_rows` the per-guardian loop behind
``companion.core.safety.braked_approach_velocity_ned_m_s`` (guard 0 and the Target 2 clearance),
:func:`fence_brake_rows` the geofence brake (guard F) on the same stopping curve, and
:func:`stopping_speed_m_s` a numpy ufunc (it broadcasts like one) that both the brake and step 3 use;
``companion/core/safety.py`` says what each limit does and why. At a batch of one their numpy form was some
sixty calls on arrays of two to six elements; compiled each is one call of 1-2 us. They compute each
element with the operations of the numpy form in the same order and gives the same results
(tests/test_safety.py compares steps 1-2 and the brake with it; the numpy form used no fused dot
products here). Compiled by numba when the module is imported, for the one signature each (any memory layout),
and cached on disk as :mod:`companion.core.cv_filter` is.
"""

from __future__ import annotations

import math

import numba
import numpy as np

Array = np.ndarray

_F2 = numba.float64[:, :]
_F3 = numba.float64[:, :, :]
_B2 = numba.boolean[:, :]


@numba.vectorize([numba.float64(numba.float64, numba.float64, numba.float64)], cache=True)
def stopping_speed_m_s(room_m: float, late_m_s: float, two_accel_m_s2: float) -> float:
    """Beyond the paper: the fastest approach speed ``v`` from which steps of ``a dt`` stop a vehicle that
    follows its setpoint ``lag`` late within ``room_m`` (>= 0): ``v^2 / 2a + v (lag + dt / 2) = room``,
    with ``late_m_s = a (lag + dt / 2)`` and ``two_accel_m_s2 = 2a``; written as
    ``2a room / (sqrt(late^2 + 2a room) + late)``, which does not cancel when ``a`` is huge."""
    reach = two_accel_m_s2 * room_m
    return reach / max(math.sqrt(late_m_s * late_m_s + reach) + late_m_s, 1e-300)


@numba.njit(inline="always")
def _at_least(value: float, floor: float) -> float:
    """np.maximum(value, floor) for a float: NaN stays NaN."""
    return value if value >= floor or value != value else floor


@numba.njit(inline="always")
def _at_most(value: float, ceiling: float) -> float:
    """np.minimum(value, ceiling) for a float: NaN stays NaN."""
    return value if value <= ceiling or value != value else ceiling


@numba.njit(inline="always")
def _horizontal_scale(vx: float, vy: float, limit: float) -> float:
    """The factor in (0, 1] that scales (vx, vy) to a norm <= limit."""
    return _at_most(limit / _at_least(math.sqrt(vx * vx + vy * vy), 1e-300), 1.0)


@numba.njit(
    numba.types.Tuple((_F3, numba.int64[:, :]))(_F3, _F3, *([numba.float64] * 5)),
    cache=True,
    nogil=True,
    error_model="numpy",
)
def accel_and_speed_rows(
    velocity_raw: Array,
    velocity_prev: Array,
    accel_xy_step_m_s: float,
    accel_z_step_m_s: float,
    max_speed_xy_m_s: float,
    max_speed_up_m_s: float,
    max_speed_down_m_s: float,
) -> tuple[Array, Array]:
    """Steps 1-2 for (B,2,3) commands: the change from the previous command limited to the acceleration
    steps (horizontal norm, vertical), then the speed limits (horizontal norm; NED z: climb is negative).
    Returns (velocity (B,2,3), flags (B,2): FLAG_ACCEL (1) and FLAG_SPEED (2) where each acted)."""
    rows, columns = velocity_raw.shape[0], velocity_raw.shape[1]
    out = np.empty((rows, columns, 3))
    flags = np.zeros((rows, columns), dtype=np.int64)
    for r in range(rows):
        for c in range(columns):
            dx = velocity_raw[r, c, 0] - velocity_prev[r, c, 0]
            dy = velocity_raw[r, c, 1] - velocity_prev[r, c, 1]
            dz = velocity_raw[r, c, 2] - velocity_prev[r, c, 2]
            scale_a = _horizontal_scale(dx, dy, accel_xy_step_m_s)
            dz_limited = _at_most(_at_least(dz, -accel_z_step_m_s), accel_z_step_m_s)
            vx = velocity_prev[r, c, 0] + dx * scale_a
            vy = velocity_prev[r, c, 1] + dy * scale_a
            scale_s = _horizontal_scale(vx, vy, max_speed_xy_m_s)
            out[r, c, 0] = vx * scale_s
            out[r, c, 1] = vy * scale_s
            vz_accel = velocity_prev[r, c, 2] + dz_limited
            vz = _at_most(_at_least(vz_accel, -max_speed_up_m_s), max_speed_down_m_s)
            out[r, c, 2] = vz
            accel_acted = scale_a < 1.0 or dz_limited != dz
            speed_acted = scale_s < 1.0 or vz != vz_accel
            flags[r, c] = 2 * speed_acted + accel_acted
    return out, flags


@numba.njit(
    numba.types.Tuple((_F3, _B2))(
        _F3, _F3, _F3, _F3, _F3, _B2, *([numba.float64] * 5)
    ),
    cache=True,
    nogil=True,
    error_model="numpy",
)
def braked_approach_rows(
    velocity: Array,
    velocity_prev: Array,
    position: Array,
    obstacle_position: Array,
    obstacle_velocity: Array,
    active: Array,
    clearance_m: float,
    accel_m_s2: float,
    recovery_m_s: float,
    dt_s: float,
    lag_s: float,
) -> tuple[Array, Array]:
    """(velocity (R,C,3), acted (R,C)) of ``braked_approach_velocity_ned_m_s`` for (R,C,3) guardians;
    ``obstacle_*`` (R or 1, C or 1, 3) and ``active`` (R or 1, C or 1) broadcast against them."""
    rows, columns = velocity.shape[0], velocity.shape[1]
    out = velocity.copy()
    acted = np.zeros((rows, columns), dtype=np.bool_)
    late_s = lag_s + 0.5 * dt_s
    late_m_s = accel_m_s2 * late_s
    step = accel_m_s2 * dt_s
    for r in range(rows):
        for c in range(columns):
            if not active[r % active.shape[0], c % active.shape[1]]:
                continue
            ro, co = r % obstacle_position.shape[0], c % obstacle_position.shape[1]
            out_x = position[r, c, 0] - obstacle_position[ro, co, 0]  # obstacle -> guardian
            out_y = position[r, c, 1] - obstacle_position[ro, co, 1]
            distance = math.sqrt(out_x * out_x + out_y * out_y)
            unit_x = out_x / _at_least(distance, 1e-9)
            unit_y = out_y / _at_least(distance, 1e-9)
            rv, cv = r % obstacle_velocity.shape[0], c % obstacle_velocity.shape[1]
            ob_vx, ob_vy = obstacle_velocity[rv, cv, 0], obstacle_velocity[rv, cv, 1]
            # > 0: approaching the obstacle
            closing = -((velocity[r, c, 0] - ob_vx) * unit_x + (velocity[r, c, 1] - ob_vy) * unit_y)
            prev_x, prev_y = velocity_prev[r, c, 0], velocity_prev[r, c, 1]
            closing_prev = -((prev_x - ob_vx) * unit_x + (prev_y - ob_vy) * unit_y)
            room = distance - clearance_m
            if room >= 0.0:
                allowed = stopping_speed_m_s(_at_least(room, 0.0), late_m_s, 2.0 * accel_m_s2)
            else:
                allowed = -recovery_m_s
            excess = _at_least(closing - allowed, 0.0)
            # Also when the command itself is calm but the previous one still closes too fast: the
            # acceleration limit would take the change at a slant and brake too late.
            if not (excess > 0.0 or closing_prev > allowed):
                continue
            acted[r, c] = True
            wanted_x = velocity[r, c, 0] + unit_x * excess
            wanted_y = velocity[r, c, 1] + unit_y * excess
            # The brake first: the change's component along the line of sight takes the acceleration step.
            change_x = wanted_x - velocity_prev[r, c, 0]
            change_y = wanted_y - velocity_prev[r, c, 1]
            if not change_x * change_x + change_y * change_y > step * step:
                out[r, c, 0], out[r, c, 1] = wanted_x, wanted_y
                continue
            change_radial = change_x * unit_x + change_y * unit_y
            across_x = change_x - unit_x * change_radial
            across_y = change_y - unit_y * change_radial
            radial = min(_at_least(change_radial, -step), step)
            across_room = math.sqrt(_at_least(step * step - radial * radial, 0.0))
            across_norm = math.sqrt(across_x * across_x + across_y * across_y)
            across_scale = min(1.0, across_room / _at_least(across_norm, 1e-12))
            out[r, c, 0] = velocity_prev[r, c, 0] + unit_x * radial + across_x * across_scale
            out[r, c, 1] = velocity_prev[r, c, 1] + unit_y * radial + across_y * across_scale
    return out, acted


@numba.njit(
    numba.types.Tuple((_F3, _B2))(_F3, _F3, *([numba.float64] * 6)),
    cache=True,
    nogil=True,
    error_model="numpy",
)
def fence_brake_rows(
    velocity: Array,
    position: Array,
    radius_m: float,
    free_radius_m: float,
    accel_m_s2: float,
    recovery_m_s: float,
    dt_s: float,
    lag_s: float,
) -> tuple[Array, Array]:
    """(velocity (R,C,3), acted (R,C)) of the geofence brake (``companion.core.safety``, guard F) for
    (R,C,3) guardians' commands (after the acceleration and speed limits) inside a vertical cylinder of
    ``radius_m`` about the origin. Inside it, each guardian's horizontal command is scaled down to the
    speed from which it stops before the fence along its own direction: the stopping curve of the
    Target-2 clearance (:func:`stopping_speed_m_s`, with the vehicle's lag) over the distance to the fence
    along that direction (radially ``radius_m - d``; along the fence it shrinks to 0, so a guardian
    sliding round it slows down; the fence is convex, so a braking path that ends inside it stays inside).
    Beyond the fence its speed away from the origin is capped at ``-recovery_m_s``: it heads back in.
    Guardians at most ``free_radius_m`` from the origin are left alone (every direction leaves them the
    stopping distance at the speed limit)."""
    rows, columns = velocity.shape[0], velocity.shape[1]
    out = velocity.copy()
    acted = np.zeros((rows, columns), dtype=np.bool_)
    late_m_s = accel_m_s2 * (lag_s + 0.5 * dt_s)
    for r in range(rows):
        for c in range(columns):
            px, py = position[r, c, 0], position[r, c, 1]
            distance = math.sqrt(px * px + py * py)
            if not (distance > free_radius_m and distance > 0.0):  # well inside (or NaN, or the origin)
                continue
            vx, vy = velocity[r, c, 0], velocity[r, c, 1]
            if distance > radius_m:  # outside: back in
                unit_x, unit_y = px / distance, py / distance  # outwards
                excess = _at_least(vx * unit_x + vy * unit_y + recovery_m_s, 0.0)
                if excess > 0.0:
                    acted[r, c] = True
                    wx, wy = vx - unit_x * excess, vy - unit_y * excess
                    # no faster than before (the speed limit) unless that is slower than the recovery
                    scale = _horizontal_scale(wx, wy, _at_least(math.sqrt(vx * vx + vy * vy), recovery_m_s))
                    out[r, c, 0], out[r, c, 1] = wx * scale, wy * scale
                continue
            speed = math.sqrt(vx * vx + vy * vy)
            if not speed > 0.0:
                continue
            # the distance to the fence along the command: |p + s u| = radius, s >= 0
            along = (px * vx + py * vy) / speed
            inside_sq = (radius_m - distance) * (radius_m + distance)
            exit_m = -along + math.sqrt(_at_least(along * along + inside_sq, 0.0))
            allowed = stopping_speed_m_s(_at_least(exit_m, 0.0), late_m_s, 2.0 * accel_m_s2)
            if speed <= allowed:
                continue
            acted[r, c] = True
            scale = allowed / speed
            out[r, c, 0], out[r, c, 1] = vx * scale, vy * scale
    return out, acted


@numba.njit(inline="always")
def _segment_closest(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> tuple[float, float, float]:
    """The point of the segment [a, b] closest to the origin."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    length_sq = ex * ex + ey * ey + ez * ez
    s = 0.0
    if length_sq > 1e-300:
        s = _at_most(_at_least(-(ax * ex + ay * ey + az * ez) / length_sq, 0.0), 1.0)
    return ax + s * ex, ay + s * ey, az + s * ez


@numba.njit(inline="always")
def _norm3(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


@numba.njit(
    numba.types.Tuple((_F3, _B2))(_F3, _F3, _F3, *([numba.float64] * 7)),
    cache=True,
    nogil=True,
    error_model="numpy",
)
def lagged_separation_rows(
    velocity: Array,
    position: Array,
    velocity_flown: Array,
    min_separation_m: float,
    lag_s: float,
    dt_s: float,
    settle_s: float,
    recovery_m_s: float,
    max_speed_xy_m_s: float,
    clear_m: float,
) -> tuple[Array, Array]:
    """(velocity (B,2,3), acted (B,2)) of step 4a (``companion.core.safety``): the two guardians' commands
    ``velocity`` changed so that vehicles which lag them stay ``min_separation_m`` (R) apart.

    A vehicle that follows its velocity setpoint u with a first-order lag tau flies p' = w, w' = (u - w) /
    tau, so its lag-predicted position q = p + tau w (where it comes to rest if the setpoint stops now)
    moves exactly with the setpoint, q' = u, and p chases q, p' = (q - p) / tau. Over a step of constant
    setpoints the relative position d = p1 - p2 is therefore a weighted mean of d(k) and the points q went
    through (it stays in the triangle d(k), q(k), q(k) + dt (u1 - u2)). Let n be the direction of the point
    of the segment [d(k), q(k)] nearest the origin: the half-space {n . x >= R} holds that segment, and
    while q(k+1) stays in it too the whole triangle does, so the vehicles (not only their commands) stay R
    apart. The commands keep q(k+1) there, approaching its boundary no faster than a barrier of time
    constant ``settle_s``: n . (u1 - u2) >= -(n . q(k) - R) / settle_s (``settle_s = dt`` is the bare
    condition; the core uses the lag itself, which also absorbs what PX4's PID, with a faster vertical loop
    and its I and D terms, adds to a first-order lag: on sitl.multicopter 990 random encounters at up to
    10 m/s each kept at least 0.901 m with it and came within 0.713 m with ``dt``, for R = 0.9 m). Where
    the rate is short, first the horizontal closing parts along n are taken out (each guardian's own, in
    proportion, the motion across kept: they slide round each other), then what is left by scaling both
    commands by a common factor in [0, 1]. Where the segment itself reaches into the ball (already too
    close, or closing faster than the vehicles can stop) both commands stop and the guardians are pushed
    apart horizontally at ``recovery_m_s``.

    Rows farther apart horizontally than ``clear_m`` plus the lag times their flown relative speed need
    nothing (every point of the segment and the next q is at least ``clear_m`` from the origin when
    ``clear_m`` is ``min_separation_m + 2 |v|max settle_s``): the common tick, which returns ``velocity``
    itself (``clear_m = inf``: every row takes the full test)."""
    rows = velocity.shape[0]
    acted = np.zeros((rows, 2), dtype=np.bool_)
    near = False
    for r in range(rows):
        dx = position[r, 0, 0] - position[r, 1, 0]
        dy = position[r, 0, 1] - position[r, 1, 1]
        wx = velocity_flown[r, 0, 0] - velocity_flown[r, 1, 0]
        wy = velocity_flown[r, 0, 1] - velocity_flown[r, 1, 1]
        wz = velocity_flown[r, 0, 2] - velocity_flown[r, 1, 2]
        if not math.sqrt(dx * dx + dy * dy) > clear_m + lag_s * _norm3(wx, wy, wz):
            near = True
            break
    if not near:
        return velocity, acted
    out = velocity.copy()
    d = np.empty(3)
    q = np.empty(3)
    u = np.empty(3)
    for r in range(rows):
        for i in range(3):
            d[i] = position[r, 0, i] - position[r, 1, i]
            q[i] = d[i] + lag_s * (velocity_flown[r, 0, i] - velocity_flown[r, 1, i])
            u[i] = velocity[r, 0, i] - velocity[r, 1, i]
        cx, cy, cz = _segment_closest(d[0], d[1], d[2], q[0], q[1], q[2])
        closest_m = _norm3(cx, cy, cz)
        if closest_m >= min_separation_m:
            nx, ny, nz = cx / closest_m, cy / closest_m, cz / closest_m
            rate = nx * u[0] + ny * u[1] + nz * u[2]  # how fast q moves along n
            needed = (min_separation_m - (nx * q[0] + ny * q[1] + nz * q[2])) / settle_s  # <= 0
            if not rate < needed:  # the common case (or NaN)
                continue
            acted[r, 0] = acted[r, 1] = True
            # the slide: each guardian's horizontal closing part along n, in proportion
            nxy = math.sqrt(nx * nx + ny * ny)
            if nxy > 1e-12:
                hx, hy = nx / nxy, ny / nxy
                along1 = out[r, 0, 0] * hx + out[r, 0, 1] * hy  # > 0: guardian 1 moves along n
                along2 = out[r, 1, 0] * hx + out[r, 1, 1] * hy
                closing1, closing2 = _at_least(-along1, 0.0), _at_least(along2, 0.0)
                removable = nxy * (closing1 + closing2)
                if removable > 0.0:
                    share = min((needed - rate) / removable, 1.0)
                    out[r, 0, 0] += share * closing1 * hx
                    out[r, 0, 1] += share * closing1 * hy
                    out[r, 1, 0] -= share * closing2 * hx
                    out[r, 1, 1] -= share * closing2 * hy
                    rate += share * removable
            if rate < needed - 1e-12:  # what the slide could not take out: a common brake
                mu = _at_most(_at_least(needed / rate, 0.0), 1.0)
                for g in range(2):
                    for i in range(3):
                        out[r, g, i] *= mu
            continue
        # too close already, or closing faster than the vehicles can stop: stop and push apart
        acted[r, 0] = acted[r, 1] = True
        px, py = cx, cy
        if not px * px + py * py > 1e-6:
            px, py = d[0], d[1]
        push_norm = math.sqrt(px * px + py * py)
        push = min(recovery_m_s, max_speed_xy_m_s)
        for i in range(3):
            out[r, 0, i] = 0.0
            out[r, 1, i] = 0.0
        if push_norm > 1e-9:
            out[r, 0, 0], out[r, 0, 1] = push * px / push_norm, push * py / push_norm
            out[r, 1, 0], out[r, 1, 1] = -push * px / push_norm, -push * py / push_norm
    return out, acted
