"""Beyond the paper: the non-cooperative separation guard each guardian's service applies to its own setpoint.

The core's safety filter (``companion.core.safety``, guards 0, 4a and 4) keeps the guardians apart on
the commands *its* core computes for both of them (4a on the vehicles' lag-predicted positions, from the
velocities the service passes it). On the vehicles each guardian's service runs its own
core on its own view (its fresh position, the peer's last PEER_STATE), and flies only its own row: under
packet loss the two views differ, so neither core's cooperative guard describes what the other vehicle
does (10 % loss in a dry run: 0.55 m against 0.9 m). This guard assumes nothing of the peer's core. It
takes the peer where its last report puts it now (position + velocity x age), keeps this guardian's
horizontal approach to that point on the stopping curve of the lagging vehicle (as guard 0 does:
``safety.braked_approach_velocity_ned_m_s``, the peer's reported velocity as the obstacle's), at the
minimum separation plus a margin that grows with the report's age (the peer may have changed its velocity
since by at most its acceleration limit: ``a age^2 / 2``). Each guardian takes the whole closing on
itself, so it holds whatever the other does, as long as the other keeps its reported velocity or
brakes; both running it brake twice as much as needed, which only shows once they are this close.

Pure; the service calls :func:`peer_separation_velocity_ned_m_s` on the core's setpoint for its row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.safety import SafetyLimits, braked_approach_velocity_ned_m_s

Array = np.ndarray

# the guard changed this guardian's setpoint: its own safety-flag bit in the log (safety.FLAG_GEOFENCE is 64)
FLAG_PEER_SEPARATION = 128


@dataclass(frozen=True)
class PeerReport:
    """What this guardian last heard of the other one, in the mission frame, on the local clock."""

    position_ned_m: Array  # (3,) the peer's position at ``age_s`` ago
    velocity_ned_m_s: Array  # (3,) its velocity then
    age_s: float  # how old that position is now (>= 0)


def peer_margin_m(limits: SafetyLimits, age_s: float, base_margin_m: float) -> float:
    """How much farther than ``min_separation_m`` to keep from the extrapolated peer: ``base_margin_m``
    (position noise, the peer's telemetry age) plus the farthest the peer can have left its reported
    velocity's line in ``age_s`` at the horizontal acceleration limit, ``a age^2 / 2``."""
    age = max(age_s, 0.0)
    return base_margin_m + 0.5 * limits.max_accel_xy_m_s2 * age * age


def peer_separation_velocity_ned_m_s(
    limits: SafetyLimits,
    dt_s: float,
    velocity_ned_m_s: Array,
    velocity_prev_ned_m_s: Array,
    own_position_ned_m: Array,
    peer: PeerReport,
    *,
    base_margin_m: float = 0.05,
    max_age_s: float = 0.5,
) -> tuple[Array, bool]:
    """This guardian's setpoint (3,) with its horizontal approach to the peer braked in time; returns
    (velocity (3,), acted). ``velocity_prev_ned_m_s`` is the setpoint flown last tick (the acceleration
    step starts there); ``own_position_ned_m`` this guardian's position now. The peer is extrapolated
    by at most ``max_age_s`` (an older report is the failsafe's business) and the clearance is a vertical
    cylinder, so the true (3-D) distance is at least the horizontal one. Off when
    ``limits.min_separation_m`` is 0 (the paper)."""
    v = np.asarray(velocity_ned_m_s, dtype=float)
    if limits.min_separation_m <= 0.0:
        return v.copy(), False
    age = min(max(float(peer.age_s), 0.0), max_age_s)
    peer_p = np.asarray(peer.position_ned_m, dtype=float)
    peer_v = np.asarray(peer.velocity_ned_m_s, dtype=float)
    clearance = limits.min_separation_m + peer_margin_m(limits, age, base_margin_m)
    # Farther than the stopping distance (and the last stretch) at the fastest closing this command, the
    # last one and the peer's velocity allow: nothing to do (the common case, away from the take-down).
    # On floats (the same operations as on the arrays, without numpy's cost per call on 2 values).
    vn, ve, _ = v.tolist()
    prev = np.asarray(velocity_prev_ned_m_s, dtype=float)
    prev_n, prev_e, _ = prev.tolist()
    (peer_n, peer_e, _), (peer_vn, peer_ve, _) = peer_p.tolist(), peer_v.tolist()
    own_n, own_e = float(own_position_ned_m[0]), float(own_position_ned_m[1])
    own_speed = max(math.hypot(vn, ve), math.hypot(prev_n, prev_e))
    closing_bound = own_speed + math.hypot(peer_vn, peer_ve)
    lag = limits.velocity_lag_s
    reach = max(
        closing_bound * closing_bound / (2.0 * limits.max_accel_xy_m_s2) + closing_bound * (lag + dt_s),
        closing_bound * (4.0 * lag + dt_s),
    )
    gap_n, gap_e = own_n - (peer_n + age * peer_vn), own_e - (peer_e + age * peer_ve)
    if math.hypot(gap_n, gap_e) > clearance + reach + 1e-6:
        return v.copy(), False
    peer_now = peer_p + age * peer_v
    braked, acted = braked_approach_velocity_ned_m_s(
        v[None, :],
        prev[None, :],
        np.asarray(own_position_ned_m, dtype=float)[None, :],
        peer_now[None, :],
        peer_v[None, :],
        np.ones(1, dtype=bool),
        clearance,
        limits.max_accel_xy_m_s2,
        limits.separation_recovery_m_s,
        dt_s,
        limits.velocity_lag_s,
    )
    out = _settle(limits, dt_s, braked[0], own_position_ned_m, peer_now, peer.velocity_ned_m_s, clearance)
    speed_xy = math.hypot(float(out[0]), float(out[1]))
    if speed_xy > limits.max_speed_xy_m_s:  # the recession may add to a command at the limit
        out[:2] *= limits.max_speed_xy_m_s / speed_xy
    return out, bool(acted[0]) or out.tolist() != braked[0].tolist()  # np.array_equal, without its cost


def _settle(
    limits: SafetyLimits,
    dt_s: float,
    velocity_ned_m_s: Array,
    own_position_ned_m: Array,
    peer_now_ned_m: Array,
    peer_velocity_ned_m_s: Array,
    clearance_m: float,
) -> Array:
    """The last stretch, as the altitude envelope's (``companion.core.safety`` step 3): a vehicle lagging its
    setpoint by tau, led in at a closing speed proportional to the room, ``room / T``, overshoots unless
    ``T >= 4 tau``; the stopping curve alone (``room / (lag + dt / 2)`` near the clearance) let a
    lagging vehicle through it by 0.06 m. So the closing speed is also capped at ``room / (4 lag + dt)``
    (the excess taken out along the line of sight, before the acceleration limit: separation first)."""
    outward = np.asarray(own_position_ned_m, dtype=float)[:2] - peer_now_ned_m[:2]
    distance = math.hypot(float(outward[0]), float(outward[1]))
    room = distance - clearance_m
    if room < 0.0 or distance < 1e-9:
        return velocity_ned_m_s  # inside: braked_approach_velocity_ned_m_s already recedes
    unit = outward / distance
    relative = velocity_ned_m_s[:2] - np.asarray(peer_velocity_ned_m_s, dtype=float)[:2]
    closing = -float(relative @ unit)
    allowed = room / (4.0 * limits.velocity_lag_s + dt_s)
    if closing <= allowed:
        return velocity_ned_m_s
    out = velocity_ned_m_s.copy()
    out[:2] += unit * (closing - allowed)
    return out
