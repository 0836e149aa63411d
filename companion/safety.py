"""Safety filter applied after the paper's law (pure, batched over (B, 2 guardians, 3)).

Order and guarantees (NED, z down; altitudes are heights, positive up):
1. acceleration: the change from the previous filtered command is limited to ``a_xy dt`` (horizontal norm)
   and ``a_z dt`` (vertical);
2. speed: horizontal norm <= ``max_speed_xy``, climb <= ``max_speed_up``, descent <= ``max_speed_down``
   (radial scaling / clipping: a projection, so it never undoes step 1);
3. altitude envelope: the vertical velocity keeps the next position inside [floor, ceiling]; a guardian
   outside the envelope heads back at the fastest allowed vertical speed (slower only while step 4
   brakes, never away from the envelope);
4. guardian separation: when the two guardians would end the step closer than ``min_separation_m`` both
   velocities are scaled by a common factor in [0, 1] (a brake, which keeps steps 2-3), and guardians
   already too close are pushed apart horizontally at ``separation_recovery_m_s``.
Steps 2-4 always hold. Step 1 holds whenever the previous command was inside the speed limits (as it is
when it came from this filter) and yields to steps 3-4 when they must act; the returned flags say which limit
shaped each command (``FLAG_*`` bits) and ``FLAG_ACCEL_OVERRIDDEN`` marks a step where the acceleration
limit had to give way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.geometry import sq_norm

Array = np.ndarray

FLAG_ACCEL = 1
FLAG_SPEED = 2
FLAG_ALTITUDE = 4
FLAG_SEPARATION = 8
FLAG_ACCEL_OVERRIDDEN = 16

_TOL = 1e-9


@dataclass(frozen=True)
class SafetyLimits:
    max_speed_xy_m_s: float
    max_speed_up_m_s: float
    max_speed_down_m_s: float
    max_accel_xy_m_s2: float
    max_accel_z_m_s2: float
    altitude_floor_m: float
    altitude_ceiling_m: float
    min_separation_m: float
    separation_recovery_m_s: float


def _horizontal_scale(horizontal: Array, limit: float) -> Array:
    """Factor in (0, 1] that scales (...,2) horizontal vectors to a norm <= limit."""
    sq = horizontal * horizontal
    return np.minimum(1.0, limit / np.maximum(np.sqrt(sq[..., 0] + sq[..., 1]), 1e-300))


def safety_filter(
    limits: SafetyLimits,
    dt_s: float,
    velocity_raw_ned_m_s: Array,
    velocity_prev_ned_m_s: Array,
    position_ned_m: Array,
) -> tuple[Array, Array]:
    """Filter both guardians' velocity commands; returns (velocity (B,2,3), flags (B,2) int).

    Written on whole (B,2,2) horizontal / (B,2) vertical arrays: a batch of one costs about 40 numpy
    calls (the flight loop runs this every tick).
    """
    raw, prev = velocity_raw_ned_m_s, velocity_prev_ned_m_s
    up, down = limits.max_speed_up_m_s, limits.max_speed_down_m_s
    change = raw - prev
    # 1. acceleration
    change_xy = change[..., :2]
    scale_a = _horizontal_scale(change_xy, limits.max_accel_xy_m_s2 * dt_s)
    dz_max = limits.max_accel_z_m_s2 * dt_s
    dz = change[..., 2]
    dz_lim = np.minimum(np.maximum(dz, -dz_max), dz_max)
    flags = FLAG_ACCEL * ((scale_a < 1.0) | (dz_lim != dz))
    # 2. speed (NED: negative vz climbs)
    v = np.empty_like(raw)
    v_xy = v[..., :2]
    np.add(prev[..., :2], change_xy * scale_a[..., None], out=v_xy)
    scale_s = _horizontal_scale(v_xy, limits.max_speed_xy_m_s)
    v_xy *= scale_s[..., None]
    vz_acc = prev[..., 2] + dz_lim
    vz = np.minimum(np.maximum(vz_acc, -up), down)
    flags |= FLAG_SPEED * ((scale_s < 1.0) | (vz != vz_acc))
    # 3. altitude envelope: -ceiling <= z + vz dt <= -floor
    z = position_ned_m[..., 2]
    lo = np.maximum((-limits.altitude_ceiling_m - z) / dt_s, -up)
    hi = np.minimum((-limits.altitude_floor_m - z) / dt_s, down)
    inside = lo <= hi
    if inside.all():
        vz_new = np.minimum(np.maximum(vz, lo), hi)
    else:  # outside the envelope: head back at the fastest allowed vertical speed
        outside_fix = np.where(z > -limits.altitude_floor_m, -up, down)
        vz_new = np.where(inside, np.minimum(np.maximum(vz, lo), hi), outside_fix)
    v[..., 2] = vz_new
    altitude_acted = np.abs(vz_new - vz) > _TOL
    any_altitude = altitude_acted.any()
    if any_altitude:
        flags |= FLAG_ALTITUDE * altitude_acted
    # 4. separation between the two guardians (linear prediction over one step)
    separation_acted = False
    if limits.min_separation_m > 0.0:
        v, separation_acted = _separation(limits, dt_s, v, position_ned_m, flags)
    if not (separation_acted or any_altitude):
        return v, flags  # step 2 alone cannot undo step 1 (projections), so nothing was overridden
    change = v - prev
    over_xy = (
        np.sqrt(change[..., 0] ** 2 + change[..., 1] ** 2)
        > limits.max_accel_xy_m_s2 * dt_s * (1 + 1e-9) + _TOL
    )
    over_z = np.abs(change[..., 2]) > dz_max * (1 + 1e-9) + _TOL
    flags |= np.where(over_xy | over_z, FLAG_ACCEL_OVERRIDDEN, 0)
    return v, flags


def _separation(
    limits: SafetyLimits, dt_s: float, v: Array, position_ned_m: Array, flags: Array
) -> tuple[Array, bool]:
    delta = position_ned_m[:, 0] - position_ned_m[:, 1]  # (B,3) guardian 1 minus guardian 2
    dist_sq = sq_norm(delta)
    # Steps 2-3 bound each speed by |v|max, so the baseline cannot shrink faster than 2 |v|max: guardians
    # farther apart than d_min + 2 |v|max dt (plus a rounding margin) need nothing (the common case).
    v_max = math.hypot(limits.max_speed_xy_m_s, max(limits.max_speed_up_m_s, limits.max_speed_down_m_s))
    clear = limits.min_separation_m + 2.0 * v_max * dt_s + 1e-6
    if (dist_sq > clear * clear).all():
        return v, False
    dist = np.sqrt(dist_sq)
    n = delta / np.maximum(dist, 1e-9)[:, None]
    dv = v[:, 0] - v[:, 1]
    rate = n[:, 0] * dv[:, 0] + n[:, 1] * dv[:, 1] + n[:, 2] * dv[:, 2]  # d(dist)/dt along the baseline
    needed = (limits.min_separation_m - dist) / dt_s  # rate needed to end the step at d_min
    safe_now = dist >= limits.min_separation_m
    brake = safe_now & (rate < needed)
    if not brake.any() and safe_now.all():  # nothing to do
        return v, False
    mu = np.ones_like(rate)
    np.divide(needed, rate, out=mu, where=brake)  # rate < needed <= 0, so mu in [0, 1)
    mu = np.where(safe_now, np.minimum(np.maximum(mu, 0.0), 1.0), 0.0)
    v = v * mu[:, None, None]
    # Already too close: push apart horizontally (the brake above stopped any closing motion).
    nxy = n.copy()
    nxy[:, 2] = 0.0
    nxy_norm = np.sqrt(sq_norm(nxy))
    push_speed = min(limits.separation_recovery_m_s, limits.max_speed_xy_m_s)
    push = np.where(((~safe_now) & (nxy_norm > 0.1))[:, None], nxy / np.maximum(nxy_norm, 1e-9)[:, None], 0.0)
    v[:, 0] += push_speed * push
    v[:, 1] -= push_speed * push
    acted = brake | ~safe_now
    flags |= np.where(acted[:, None], FLAG_SEPARATION, 0)
    return v, True
