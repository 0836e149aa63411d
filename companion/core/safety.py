"""Safety filter applied after the paper's law (pure, batched over (B, 2 guardians, 3)).

Order and guarantees (NED, z down; altitudes are heights, positive up):
0. separation braking (``separation_braking``; the core applies it where the flown zone is not Omega3,
   mission key ``safety.separation_braking = "outside_takedown"``): each guardian's approach to the other
   is braked in time (the stopping distance, with the acceleration limit and the vehicle's lag) so they
   stop ``min_separation_m`` apart (:func:`braked_approach_velocity_ned_m_s`); guard 4 is the one-step
   backstop. Guard 4 alone holds on the commands, not on lagging vehicles flying fast: in a dry run a
   guardian crossing to the monitor orbit at 5 m/s came within 0.45 m of its peer. In the take-down the
   guardians close in slowly and guard 0 cost captures (`guardian sim dryrun --runs 400`: 92.8 % -> 87.3 %
   with it everywhere: the two guardians end r_bar on either side of the estimate, and the two-range
   ambiguity lies across the baseline, so held apart neither comes within the capture radius);
1. acceleration: the change from the previous filtered command is limited to ``a_xy dt`` (horizontal norm)
   and ``a_z dt`` (vertical);
2. speed: horizontal norm <= ``max_speed_xy``, climb <= ``max_speed_up``, descent <= ``max_speed_down``
   (radial scaling / clipping: a projection, so it never undoes step 1);
F. geofence braking (``geofence_radius_m``, beyond the HOLD on a breach: the core sets it to
   ``failsafe.geofence_radius_m - GEOFENCE_MARGIN_M``): in the band where the fence is within the stopping
   distance at the horizontal speed limit, each guardian's horizontal command is scaled down to the speed
   from which it stops before the fence along its own direction, on the stopping curve of the Target-2
   clearance (acceleration limit, vehicle lag); a guardian sliding round the fence slows down, and one
   outside it heads back in at ``separation_recovery_m_s``
   (:func:`companion.core.safety_kernels.fence_brake_rows`). Capping only the speed away from the origin
   (as the clearance does) let a guardian flying along the fence at 10 m/s leave it by 5.4 m: the
   tangent leaves a circle, and the turn it needs takes most of the acceleration limit. Like step 3 it
   may override step 1. The fence's height is the altitude ceiling's job (step 3: flight missions keep
   the ceiling inside the fence);
3. altitude envelope: the vertical velocity keeps the next position inside [floor, ceiling], and a
   guardian nearing the floor (ceiling) descends (climbs) no faster than it can stop at it with the
   vertical acceleration limit when the vehicle follows its setpoint ``velocity_lag_s`` late (the stopping
   curve of :func:`stopping_speed_m_s`), and, in the last stretch, no faster than ``room / (4 lag + dt)``:
   a first-order-lag vehicle (time constant tau) led in by a speed proportional to the room, ``room / T``,
   obeys ``tau x'' + x' + x / T = 0``, which overshoots unless ``T >= 4 tau``. So the vehicle, not only the
   command, stays inside (on the mock PX4's airframe model: tests/test_safety.py); a guardian
   outside the envelope heads back at the fastest allowed vertical speed (slower only while step 4
   brakes, never away from the envelope);
4a. lag-predicted separation (beyond the paper, issue 18; only with the vehicles' measured velocities
   and a ``velocity_lag_s``): guard 4 keeps the *commands* apart one step ahead, and a vehicle that lags
   them does not fly them: on PX4's velocity loop (sitl.multicopter, up to 0.62 s behind) the Monte
   Carlo's guardians came within 0.35 m of each other in the take-down (guard 0 is off there), guard 4
   acting 0.94 m apart with the vehicles closing at 3.8 m/s. A vehicle following its setpoint with a
   first-order lag tau = ``velocity_lag_s`` has a lag-predicted position q = p + tau w (w its measured
   velocity: where it comes to rest if the setpoint stops now) that moves exactly with the setpoint, and
   the pair's relative position stays in the convex hull of where it is and where the relative q has
   been; so keeping that segment, and the next q, in a half-space clear of the ``min_separation_m`` ball
   keeps the vehicles apart. The next q approaches the half-space through a barrier of time constant tau;
   the closing is taken out as in step 4 (slide, then a common brake); a pair already unable to stop in
   time stops and is pushed apart (:func:`companion.core.safety_kernels.lagged_separation_rows`). Exact
   on a first-order lag; on PX4's PID the barrier absorbs the rest (tests/test_safety.py: 500 random
   encounters at up to 10 m/s). Without measured velocities (the simulator's ideal vehicles fly their
   commands, for which step 4 is exact) it is off;
4. guardian separation: when the two guardians would end the step closer than ``min_separation_m`` the
   excess closing is first taken out of the horizontal components of their velocities along the baseline
   (each guardian's own closing part; the motion across the baseline is kept, so they slide round each
   other: :func:`_slide_past`), and what is left by scaling both velocities by a common factor in [0, 1] (a
   brake); both keep steps 2-3. Guardians already too close are pushed apart horizontally at
   ``separation_recovery_m_s``.
Guards 0, 4a and 4 hold on the commands of *one* core, which assumes both guardians fly what it computed. On
the vehicles each guardian's service runs its own core on its own view (the peer's data stale under
packet loss) and flies only its own row, so the service adds a non-cooperative guard on its own setpoint
(:mod:`companion.core.peer_separation`: the peer where its last report puts it now, the stopping curve and
the last stretch of a lagging vehicle, a margin growing with the report's age): 12 packet-loss dry runs
(10 % and 30 %, seeds 0-5) kept the vehicles 1.10-4.02 m apart, where this filter alone let them come
within 0.55-0.83 m.
Steps 2-4 always hold. Step 1 holds whenever the previous command was inside the speed limits (as it is
when it came from this filter) and yields to steps 3-4 when they must act; the returned flags say which limit
shaped each command (``FLAG_*`` bits) and ``FLAG_ACCEL_OVERRIDDEN`` marks a step where the acceleration
limit had to give way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.core.geometry import all_true, any_true, dot3, sq_norm
from companion.core.safety_kernels import (
    accel_and_speed_rows,
    braked_approach_rows,
    fence_brake_rows,
    lagged_separation_rows,
    stopping_speed_m_s,
)

Array = np.ndarray

FLAG_ACCEL = 1
FLAG_SPEED = 2
FLAG_ALTITUDE = 4
FLAG_SEPARATION = 8
FLAG_ACCEL_OVERRIDDEN = 16
FLAG_TARGET2_CLEARANCE = 32  # braked_approach_velocity_ned_m_s capped the approach to Target 2
FLAG_GEOFENCE = 64  # guard F capped the speed away from the origin
# The core brakes to stop this far inside failsafe.geofence_radius_m: the vehicle lags its command, and a
# command cut by guard F faster than the vehicle can brake leaves it above the stopping curve. 6000 random
# GPS-glitch scenarios (an orbit round a Target 1 reported up to 500 m away, full command speed, the mock
# PX4's airframe: lag 0.25 s, 3 m/s^2) overshot the braking radius by p50 0.02-0.03 m, p99 0.17-0.23 m,
# at most 0.85-1.36 m (two seeds of 3000).
GEOFENCE_MARGIN_M = 2.0

_TOL = 1e-9


@dataclass(frozen=True)
class _StepConstants:
    """The limits of one (limits, dt) pair as 0-d arrays: a ufunc with a 0-d array operand costs about
    half of one with a Python float, and the filter runs every tick."""

    dt: Array
    dz_max: Array  # a_z dt
    neg_up: Array  # -max climb (NED)
    down: Array
    neg_ceiling: Array  # NED z of the ceiling
    neg_floor: Array  # NED z of the floor
    tol: Array
    flag_altitude: Array
    # step 3's stopping curve: a_z (lag + dt / 2) and 2 a_z; its last stretch: room / (4 lag + dt)
    late_z: Array
    two_accel_z: Array
    settle_z: Array
    # NED z band (a 1 um margin inside) where step 3 cannot act: every vertical speed step 2 allows can
    # stop at the envelope (lo = -max climb, hi = max descent exactly), as (1,2,3) bounds on positions
    # [-inf, -inf, top] <= p <= [inf, inf, bottom] (the shape of (B,2,3) at B = 1, as below)
    position_free_low: Array
    position_free_high: Array
    # separation (step 4): guardians farther apart than sqrt(clear_sq) need nothing, see _separation
    clear_sq: Array
    min_separation_margin: Array  # d_min + 1e-9
    # step 4a: the barrier's time constant (the vehicle's lag, at least dt) and its far-apart distance
    lagged_settle_s: float
    lagged_clear_m: float
    # guard F: guardians at most sqrt(fence_free_sq) from the origin (horizontally) need nothing
    fence_free_radius_m: float
    fence_free_sq: Array
    every_row: Array  # (1, 1) True: guard 0 in every row (read only)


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
    velocity_lag_s: float = 0.0  # how late the vehicle follows a setpoint: guard 0 brakes this much earlier
    separation_braking: bool = False  # guard 0 (where safety_filter's ``braking_rows`` says)
    geofence_radius_m: float = math.inf  # guard F stops the guardians this far from the origin (inf: off)
    _constants: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # dt -> constants

    def _separation_clear_m(self, dt_s: float) -> float:
        """Steps 2-3 bound each speed by |v|max, so the baseline cannot shrink faster than 2 |v|max:
        guardians farther apart than d_min + 2 |v|max dt (plus a rounding margin) need no step 4."""
        v_max = math.hypot(self.max_speed_xy_m_s, max(self.max_speed_up_m_s, self.max_speed_down_m_s))
        return self.min_separation_m + 2.0 * v_max * dt_s + 1e-6

    def altitude_braking_room_m(self, speed_m_s: float, dt_s: float) -> float:
        """The distance from the floor (ceiling) beyond which step 3 lets ``speed_m_s`` through: the
        stopping distance at that speed (the inverse of :func:`stopping_speed_m_s`) and the last stretch."""
        a, late_s = self.max_accel_z_m_s2, self.velocity_lag_s + 0.5 * dt_s
        stopping_m = speed_m_s * speed_m_s / (2.0 * a) + speed_m_s * late_s
        return max(stopping_m, speed_m_s * self._altitude_settle_s(dt_s))

    def fence_free_radius_m(self, dt_s: float) -> float:
        """Guard F acts beyond this distance from the origin: the fence minus the stopping distance at the
        horizontal speed limit (:func:`stopping_speed_m_s`'s inverse), a hair inside."""
        v, a = self.max_speed_xy_m_s, self.max_accel_xy_m_s2
        stopping_m = v * v / (2.0 * a) + v * (self.velocity_lag_s + 0.5 * dt_s)
        return self.geofence_radius_m - stopping_m - 1e-6

    def _altitude_settle_s(self, dt_s: float) -> float:
        """Step 3's last stretch closes at room / (4 lag + dt): critically damped for a first-order lag."""
        return 4.0 * self.velocity_lag_s + dt_s

    def step_constants(self, dt_s: float) -> _StepConstants:
        """The 0-d array constants for a step of ``dt_s`` (computed once per dt)."""
        found = self._constants.get(dt_s)
        if found is None:
            f = np.array
            up, down = self.max_speed_up_m_s, self.max_speed_down_m_s
            z_free_top = -self.altitude_ceiling_m + self.altitude_braking_room_m(up, dt_s) + 1e-6
            z_free_bottom = -self.altitude_floor_m - self.altitude_braking_room_m(down, dt_s) - 1e-6
            found = _StepConstants(
                dt=f(dt_s),
                dz_max=f(self.max_accel_z_m_s2 * dt_s),
                neg_up=f(-self.max_speed_up_m_s),
                down=f(self.max_speed_down_m_s),
                neg_ceiling=f(-self.altitude_ceiling_m),
                neg_floor=f(-self.altitude_floor_m),
                tol=f(_TOL),
                flag_altitude=f(FLAG_ALTITUDE),
                late_z=f(self.max_accel_z_m_s2 * (self.velocity_lag_s + 0.5 * dt_s)),
                two_accel_z=f(2.0 * self.max_accel_z_m_s2),
                settle_z=f(self._altitude_settle_s(dt_s)),
                position_free_low=f([[[-math.inf, -math.inf, z_free_top]] * 2]),
                position_free_high=f([[[math.inf, math.inf, z_free_bottom]] * 2]),
                clear_sq=f(self._separation_clear_m(dt_s) * self._separation_clear_m(dt_s)),
                min_separation_margin=f(self.min_separation_m + 1e-9),
                lagged_settle_s=max(dt_s, self.velocity_lag_s),
                lagged_clear_m=self._separation_clear_m(max(dt_s, self.velocity_lag_s)),
                fence_free_radius_m=self.fence_free_radius_m(dt_s),
                fence_free_sq=f(max(self.fence_free_radius_m(dt_s), 0.0) ** 2),
                every_row=np.ones((1, 1), dtype=bool),
            )
            self._constants[dt_s] = found
        return found


def _within_altitude_band(c: _StepConstants, position_ned_m: Array) -> bool:
    """Every guardian in the NED z band where step 3 cannot act (a NaN x or y fails the test too and takes
    the full path, which reads z alone and leaves the command as it is)."""
    return all_true((position_ned_m >= c.position_free_low) & (position_ned_m <= c.position_free_high))


def safety_filter(
    limits: SafetyLimits,
    dt_s: float,
    velocity_raw_ned_m_s: Array,
    velocity_prev_ned_m_s: Array,
    position_ned_m: Array,
    braking_rows: Array | None = None,
    velocity_flown_ned_m_s: Array | None = None,
) -> tuple[Array, Array]:
    """Filter both guardians' velocity commands; returns (velocity (B,2,3), flags (B,2) int).
    ``braking_rows`` (B,) bool: where guard 0 acts when ``limits.separation_braking`` (None: every row).
    ``velocity_flown_ned_m_s`` (B,2,3): the vehicles' measured velocities, for step 4a (None: vehicles that
    fly their commands, for which step 4 is exact and step 4a is skipped).

    Guard 0, steps 1-2 and the brake run per guardian in compiled loops (companion.core.safety_kernels); steps
    3-4 are written on (B,2) component arrays with 0-d array constants and shortcuts for the common tick
    (nothing to do), which is what a batch of one mostly sees.
    """
    c = limits.step_constants(dt_s)
    raw, prev = velocity_raw_ned_m_s, velocity_prev_ned_m_s
    separation_braked = None
    guarded = limits.min_separation_m > 0.0
    baseline = baseline_xy_sq = None
    if guarded:
        baseline = position_ned_m[:, 0] - position_ned_m[:, 1]  # (B,3) guardian 2 -> 1
        baseline_xy = baseline[:, :2]
        baseline_xy_sq = np.vecdot(baseline_xy, baseline_xy)  # (B,) horizontal distance squared
    if limits.separation_braking and guarded and (braking_rows is None or any_true(braking_rows)):
        rows = c.every_row if braking_rows is None else braking_rows[:, None]
        raw, separation_braked = _separation_braking(limits, dt_s, raw, prev, position_ned_m, rows)
    # 1. acceleration, 2. speed (compiled per guardian: companion.core.safety_kernels)
    v, flags = accel_and_speed_rows(
        raw,
        prev,
        limits.max_accel_xy_m_s2 * dt_s,
        limits.max_accel_z_m_s2 * dt_s,
        limits.max_speed_xy_m_s,
        limits.max_speed_up_m_s,
        limits.max_speed_down_m_s,
    )
    # F. geofence braking (after the limits: it may override the acceleration limit, as step 3 may)
    fence_braked = None
    if limits.geofence_radius_m < math.inf:
        v, fence_braked = _fence_braking(limits, dt_s, c, v, position_ned_m)
    # 3. altitude envelope: -ceiling <= z + vz dt <= -floor, and the speed towards either can stop there
    if _within_altitude_band(c, position_ned_m):  # the common case: nothing to do
        any_altitude = False
    else:
        z, vz = position_ned_m[..., 2], v[..., 2]
        below_ceiling_m, above_floor_m = z - c.neg_ceiling, c.neg_floor - z
        climb_stop = stopping_speed_m_s(np.maximum(below_ceiling_m, 0.0), c.late_z, c.two_accel_z)
        descent_stop = stopping_speed_m_s(np.maximum(above_floor_m, 0.0), c.late_z, c.two_accel_z)
        # room / dt outside the envelope (back in one step), room / (4 lag + dt) inside it
        climb_settle = np.maximum(-below_ceiling_m / c.dt, -below_ceiling_m / c.settle_z)
        descent_settle = np.minimum(above_floor_m / c.dt, above_floor_m / c.settle_z)
        lo = np.maximum(np.maximum(climb_settle, -climb_stop), c.neg_up)
        hi = np.minimum(np.minimum(descent_settle, descent_stop), c.down)
        inside = lo <= hi
        if all_true(inside):
            vz_new = np.minimum(np.maximum(vz, lo), hi)
        else:  # outside the envelope: head back at the fastest allowed vertical speed
            outside_fix = np.where(z > -limits.altitude_floor_m, c.neg_up, c.down)
            vz_new = np.where(inside, np.minimum(np.maximum(vz, lo), hi), outside_fix)
        altitude_acted = np.abs(vz_new - vz) > c.tol  # before the write: vz is a view of v
        v[..., 2] = vz_new
        any_altitude = any_true(altitude_acted)
        if any_altitude:
            flags |= altitude_acted * c.flag_altitude
    separation_acted = False
    # 4a. separation of the lag-predicted vehicles (their paths over the step, not only the commands)
    if guarded and limits.velocity_lag_s > 0.0 and velocity_flown_ned_m_s is not None:
        flown = velocity_flown_ned_m_s
        v, separation_acted = _lagged_separation(limits, dt_s, c, v, position_ned_m, flown, flags)
    # 4. separation between the two guardians (linear prediction over one step)
    if guarded:
        v, acted_now = _separation(limits, dt_s, c, v, baseline, baseline_xy_sq, flags)
        separation_acted = separation_acted or acted_now
    if separation_braked is not None and any_true(separation_braked):
        flags |= np.where(separation_braked, FLAG_SEPARATION, 0)
    if fence_braked is not None:
        flags |= np.where(fence_braked, FLAG_GEOFENCE, 0)
    if not (separation_acted or any_altitude or fence_braked is not None):
        return v, flags  # step 2 alone cannot undo step 1 (projections), so nothing was overridden
    change = v - prev
    over_xy = (
        np.sqrt(change[..., 0] ** 2 + change[..., 1] ** 2)
        > limits.max_accel_xy_m_s2 * dt_s * (1 + 1e-9) + _TOL
    )
    over_z = np.abs(change[..., 2]) > c.dz_max * (1 + 1e-9) + _TOL
    flags |= np.where(over_xy | over_z, FLAG_ACCEL_OVERRIDDEN, 0)
    return v, flags


def _separation_braking(
    limits: SafetyLimits,
    dt_s: float,
    raw: Array,
    prev: Array,
    position_ned_m: Array,
    rows: Array,
) -> tuple[Array, Array]:
    """Guard 0: each guardian brakes its approach to the other (at the other's previous command) in time
    to stop ``min_separation_m`` apart (horizontally), with the acceleration limit and the vehicle lag.

    Guard 4 alone looks one step ahead with the command, which a vehicle closing fast
    cannot follow: in a take-down the guardians crossed at 6 m/s and came within 0.5 m (mock lag 0.25 s,
    3 m/s^2). Returns (the braked command, acted (B,2)).
    """
    accel = limits.max_accel_xy_m_s2
    other = slice(None, None, -1)
    v, acted = braked_approach_velocity_ned_m_s(
        raw,
        prev,
        position_ned_m,
        position_ned_m[:, other],
        prev[:, other],
        rows,
        limits.min_separation_m,
        accel,
        limits.separation_recovery_m_s,
        dt_s,
        limits.velocity_lag_s,
    )
    return v, acted


def _fence_braking(
    limits: SafetyLimits, dt_s: float, c: _StepConstants, v: Array, position_ned_m: Array
) -> tuple[Array, Array | None]:
    """Guard F (module doc) on the limited command; (the braked command, acted (B,2), or None where it
    did not act: every guardian well inside the fence is the common tick)."""
    xy = position_ned_m[..., :2]
    if all_true(np.vecdot(xy, xy) <= c.fence_free_sq):
        return v, None
    v, acted = fence_brake_rows(
        v,
        position_ned_m,
        limits.geofence_radius_m,
        c.fence_free_radius_m,
        limits.max_accel_xy_m_s2,
        limits.separation_recovery_m_s,
        dt_s,
        limits.velocity_lag_s,
    )
    return v, (acted if any_true(acted) else None)


def _separation(
    limits: SafetyLimits,
    dt_s: float,
    c: _StepConstants,
    v: Array,
    delta: Array,
    delta_xy_sq: Array,
    flags: Array,
) -> tuple[Array, bool]:
    """Step 4; ``delta`` (B,3) is guardian 1's position minus guardian 2's, ``delta_xy_sq`` (B,) its
    horizontal part squared."""
    # Guardians farther apart than SafetyLimits._separation_clear_m need nothing (the common case); the
    # horizontal distance is the first test (a lower bound of the distance: the clearance's 1e-6 m margin
    # covers the rounding), the distance the second.
    if all_true(delta_xy_sq > c.clear_sq):
        return v, False
    dist_sq = sq_norm(delta)
    if all_true(dist_sq > c.clear_sq):
        return v, False
    dist = np.sqrt(dist_sq)
    dv = v[:, 0] - v[:, 1]
    # The baseline shrinks at most at |v1 - v2|: guardians that end the step beyond d_min even then need
    # nothing either (close guardians that are not closing in, e.g. during a take-down).
    if all_true(dist - np.sqrt(sq_norm(dv)) * c.dt > c.min_separation_margin):
        return v, False
    n = delta / np.maximum(dist, 1e-9)[:, None]
    rate = dot3(n, dv)  # d(dist)/dt along the baseline
    needed = (limits.min_separation_m - dist) / dt_s  # rate needed to end the step at d_min
    safe_now = dist >= limits.min_separation_m
    brake = safe_now & (rate < needed)
    all_safe = all_true(safe_now)
    if all_safe and not any_true(brake):  # nothing to do
        return v, False
    if any_true(brake):
        v, rate = _slide_past(v, n, rate, needed, brake)
    still_closing = brake & (rate < needed - 1e-12)  # what the slide could not take out
    mu = np.ones_like(rate)
    np.divide(needed, rate, out=mu, where=still_closing)  # rate < needed <= 0, so mu in [0, 1)
    mu = np.where(safe_now, np.minimum(np.maximum(mu, 0.0), 1.0), 0.0)
    v = v * mu[:, None, None]
    if all_safe:
        flags |= np.where(brake[:, None], FLAG_SEPARATION, 0)
        return v, True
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


def _lagged_separation(
    limits: SafetyLimits,
    dt_s: float,
    c: _StepConstants,
    v: Array,
    position_ned_m: Array,
    flown: Array,
    flags: Array,
) -> tuple[Array, bool]:
    """Step 4a (module doc; the kernel :func:`companion.core.safety_kernels.lagged_separation_rows`, whose
    first test, far apart for the lag-predicted positions, is the common tick)."""
    v, acted = lagged_separation_rows(
        v,
        position_ned_m,
        flown,
        limits.min_separation_m,
        limits.velocity_lag_s,
        dt_s,
        c.lagged_settle_s,
        limits.separation_recovery_m_s,
        limits.max_speed_xy_m_s,
        c.lagged_clear_m,
    )
    if not any_true(acted):
        return v, False
    flags |= np.where(acted, FLAG_SEPARATION, 0)
    return v, True


def _slide_past(v: Array, n: Array, rate: Array, needed: Array, brake: Array) -> tuple[Array, Array]:
    """Beyond the paper: take the excess closing rate out of the horizontal components of the two
    velocities along the baseline (each guardian's own closing part, in proportion), keeping everything
    across it, so the two slide round each other instead of both stopping. Shrinking a horizontal
    component keeps the speed limits and leaves vz (the altitude envelope) alone. Returns (velocity
    (B,2,3), the new rate along the baseline (B,)); what it cannot take out (vertical closing) is left to
    the common brake."""
    nxy = n[:, :2]
    nxy_norm = np.sqrt(nxy[:, 0] ** 2 + nxy[:, 1] ** 2)
    u = nxy / np.maximum(nxy_norm, 1e-12)[:, None]  # horizontal unit, guardian 2 -> guardian 1
    along1 = v[:, 0, 0] * u[:, 0] + v[:, 0, 1] * u[:, 1]  # > 0: guardian 1 moves away from guardian 2
    along2 = v[:, 1, 0] * u[:, 0] + v[:, 1, 1] * u[:, 1]  # > 0: guardian 2 moves towards guardian 1
    closing1, closing2 = np.maximum(-along1, 0.0), np.maximum(along2, 0.0)
    removable = nxy_norm * (closing1 + closing2)  # the rate gained by zeroing both closing parts
    share = np.minimum((needed - rate) / np.maximum(removable, 1e-300), 1.0)  # of the closing parts
    share = np.where(brake & (removable > 0.0), share, 0.0)
    v = v.copy()
    v[:, 0, :2] += (share * closing1)[:, None] * u
    v[:, 1, :2] -= (share * closing2)[:, None] * u
    return v, rate + share * removable


def braked_approach_velocity_ned_m_s(
    velocity_ned_m_s: Array,
    velocity_prev_ned_m_s: Array,
    position_ned_m: Array,
    obstacle_position_ned_m: Array,
    obstacle_velocity_ned_m_s: Array,
    active: Array,
    clearance_m: float,
    accel_m_s2: float,
    recovery_m_s: float,
    dt_s: float,
    lag_s: float = 0.0,
) -> tuple[Array, Array]:
    """Beyond the paper: keep each guardian ``clearance_m`` (horizontally) from an obstacle by braking its
    approach in time. Returns (velocity (B,2,3), acted (B,2) bool), both new arrays.

    Used for the clearance from Target 2 outside the take-down (``safety.target2_clearance_m``; the obstacle
    is the estimate of Target 2) and for the guardian separation (:func:`safety_filter`, guard 0; each
    guardian's obstacle is the other guardian at its previous command). ``obstacle_*`` broadcast against
    ``position_ned_m`` (B,2,3); ``active`` against (B,2).

    The clearance is a vertical cylinder (horizontal distance): the horizontal speed limit is the large
    one, so a guardian can always honour it (a sphere would ask for vertical escapes beyond the climb and
    descent limits). Where active, each guardian's horizontal speed towards the obstacle, relative to the
    obstacle's velocity, is capped at the speed from which steps of ``a dt_s`` stop it at the clearance
    when the vehicle follows its setpoint ``lag_s`` late (``v`` with ``v^2 / 2a + v (lag_s + dt_s / 2) =
    d - clearance``; ``sqrt(2 a (d - clearance))`` for small steps and no lag), so the acceleration limit
    that follows can honour it, and a guardian already inside recedes at ``recovery_m_s``. The part of the
    command across the line of sight is kept, so a guardian slides round the obstacle instead of stopping
    in front of it or flying through it. Where the change from ``velocity_prev_ned_m_s`` (the previous
    filtered command) exceeds the acceleration step ``a dt_s``, the brake gets the step first and the part
    across the line of sight what is left (the filter's acceleration limit scales the whole change, which
    would starve the brake). The guarantee is about the obstacle's given position: for Target 2 it holds
    about the true Target 2 up to the estimation error. The arithmetic runs per guardian in compiled code
    (:func:`companion.core.safety_kernels.braked_approach_rows`).
    """
    def three_d(array: Array) -> Array:  # (..., 3) as (R, C, 3): (1, 3) -> (1, 1, 3)
        return array if array.ndim == 3 else array.reshape(-1, 1, 3)

    active = np.asarray(active)
    velocity, acted = braked_approach_rows(
        three_d(velocity_ned_m_s),
        three_d(velocity_prev_ned_m_s),
        three_d(position_ned_m),
        three_d(obstacle_position_ned_m),
        three_d(obstacle_velocity_ned_m_s),
        active if active.ndim == 2 else active.reshape(-1, 1),
        clearance_m,
        accel_m_s2,
        recovery_m_s,
        dt_s,
        lag_s,
    )
    if velocity_ned_m_s.ndim == 3:
        return velocity, acted
    return velocity.reshape(velocity_ned_m_s.shape), acted.reshape(velocity_ned_m_s.shape[:-1])
