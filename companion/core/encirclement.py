"""The paper's anti-synchronised (AS) encirclement law and its radius schedule (pure, batched).

Case 1/2/3 of the paper (eqs. (9)-(11)) are one law with a different centre, radius and feed-forward:

    t u_i = (alpha - 1) q_i - alpha o_i(k) + o_i(k+1) + d          (notes item 5)

where ``q_i = p_i - centre`` (drone minus target), ``d`` is the centre's displacement per step and
``o_i`` the guardian's place on the orbit: ``o_2 = +zeta`` and, for the default formation phase pi,
``o_1 = -zeta`` (diametrically opposite; other phases are allowed). With ``q_i^+ = q_i + t u_i - d_true``
the tracking error ``e_i = q_i - o_i`` obeys ``e_i^+ = alpha e_i + (d - d_true)`` (Appendix B).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

Array = np.ndarray


@dataclass(frozen=True)
class OrbitParams:
    alpha: float  # per-step contraction of the tracking error
    orbit_rate_rad_s: float  # nu pi / t
    vertical_rate_rad_s: float  # (pi / 8) / t for the paper's g(k)
    vertical_amplitude: float  # a in g(k) = a cos(...)
    formation_phase_rad: float  # phase of guardian 1 relative to guardian 2 (pi = AS)
    vertical_amplitude_target2: float | None = None  # a around Target 2 (Omega2/3); None = vertical_amplitude
    vertical_amplitude_takedown: float | None = None  # a in the take-down (Omega3); None = the one around T2
    elevation_target2: float = 0.0  # both guardians' height above Target 2 (Omega2/3), a fraction of r


def guardian_unit_offsets_ned_m(
    params: OrbitParams, times_s: tuple[float, ...], around_target2: bool = False, takedown: bool = False
) -> Array:
    """Both guardians' shape vectors for a unit radius at each of ``times_s``, shape (len(times_s), 1, 2, 3):
    for each time a (1, 2, 3) block, which broadcasts over a batch (B, 2, 3) and has its shape at B = 1.

    zeta(1, nu, k) = [sin(theta + phi), cos(theta + phi), -a cos(psi + phi)] in NED (eq. (1), see
    :func:`companion.core.geometry.shape_unit_ned`) with the orbit angle ``theta = nu k pi`` and the vertical
    angle ``psi = k pi / 8`` from the per-second rates, advanced by each guardian's phase ``phi``
    (guardian 1: the formation phase, guardian 2: 0). The angles depend on the time alone, not on the
    batch: the control step computes them once per tick for its two times, in Python floats (the same
    IEEE operations numpy would do; math.sin/cos agree bit for bit with np.sin/np.cos here, which
    tests/test_encirclement.py checks against geometry.shape_unit_ned), and scales by each row's radius.
    ``around_target2`` selects the vertical amplitude of the Omega2/Omega3 orbit
    (``vertical_amplitude_target2``) when one is set, ``takedown`` the take-down's
    (``vertical_amplitude_takedown``, else the one around Target 2).
    """
    amplitude = params.vertical_amplitude
    if (around_target2 or takedown) and params.vertical_amplitude_target2 is not None:
        amplitude = params.vertical_amplitude_target2
    if takedown and params.vertical_amplitude_takedown is not None:
        amplitude = params.vertical_amplitude_takedown
    lift = orbit_elevation(params, around_target2 or takedown)
    down = -amplitude  # NED down = -up: the paper's g(k) = a cos(psi) enters negated
    phase = params.formation_phase_rad
    sin, cos = math.sin, math.cos
    values: list[float] = []
    for t in times_s:
        theta, psi = params.orbit_rate_rad_s * t, params.vertical_rate_rad_s * t
        theta1, psi1 = theta + phase, psi + phase  # guardian 1: the formation phase
        theta2, psi2 = theta + 0.0, psi + 0.0  # guardian 2: phase 0 (as an add: -0.0 + 0.0 is +0.0)
        values += (sin(theta1), cos(theta1), cos(psi1) * down - lift)
        values += (sin(theta2), cos(theta2), cos(psi2) * down - lift)
    return np.array(values).reshape(len(times_s), 1, 2, 3)


def orbit_elevation(params: OrbitParams, around_target2: bool) -> float:
    """Both guardians' common height above the orbit centre, a fraction of r (beyond the paper):
    ``elevation_target2`` around Target 2 (Omega2 and the take-down), 0 around Target 1; negative is below.

    Two guardians opposite each other on a level orbit see Target 2 along one line, their baseline: their
    lines of sight are antiparallel, so d1^2 - d2^2 = -4 o_1 . e (o_1 guardian 1's offset, e the
    estimate's error) observes e along the baseline only, and d1^2 + d2^2 = 2 |o|^2 + 2 |e|^2 sees the rest
    to second order, the mirror image through the guardians' plane giving the same ranges. Lifted (or
    lowered) by h = lambda r, both lines of sight lean by atan(lambda): their sum observes the height to
    first order, and the level baseline still observes the horizontal as it turns."""
    return params.elevation_target2 if around_target2 else 0.0


def guardian1_unit_offsets_ned_m(
    params: OrbitParams, time_s: float, phase_rad: Array, amplitude: Array, elevation: Array | float = 0.0
) -> Array:
    """Guardian 1's shape vector for a unit radius at ``time_s`` with a phase, vertical amplitude and
    elevation (:func:`orbit_elevation`) per row (B,) each (the formation-phase law, beyond the paper):
    zeta = [sin(theta + phi), cos(theta + phi), -a cos(psi + phi) - lambda] (eq. (1)) as in
    :func:`guardian_unit_offsets_ned_m`, shape (B,3)."""
    theta = params.orbit_rate_rad_s * time_s + phase_rad
    psi = params.vertical_rate_rad_s * time_s + phase_rad
    return np.stack([np.sin(theta), np.cos(theta), -amplitude * np.cos(psi) - elevation], axis=-1)


def uncertainty_phase_rad(
    position_covariance: Array,
    guardian_position_ned_m: Array,
    fixed_rad: float,
    min_rad: float,
    sigma_m: float,
) -> Array:
    """The formation phase (B,) from the estimate's uncertainty (beyond the paper): ``fixed`` at no
    uncertainty, moving linearly to ``min`` as the position sigma across the guardians' baseline (the
    horizontal direction square to p1 - p2) grows to ``sigma_m``. ``position_covariance`` (B,3,3),
    ``guardian_position_ned_m`` (B,2,3). Two ranges from opposite sides of Target 2 (180 deg) observe it
    across their baseline only to second order; two square lines of sight (90 deg at the target) observe
    the horizontal plane to first order (the geometric dilution of precision of two ranges is least there).
    """
    baseline = guardian_position_ned_m[:, 0] - guardian_position_ned_m[:, 1]
    norm = np.maximum(np.hypot(baseline[:, 0], baseline[:, 1]), 1e-9)
    ax, ay = -baseline[:, 1] / norm, baseline[:, 0] / norm  # horizontal, square to the baseline
    var = (
        ax * ax * position_covariance[:, 0, 0]
        + 2.0 * ax * ay * position_covariance[:, 0, 1]
        + ay * ay * position_covariance[:, 1, 1]
    )
    weight = np.clip(np.sqrt(np.maximum(var, 0.0)) / sigma_m, 0.0, 1.0)
    return fixed_rad + (min_rad - fixed_rad) * weight


def separation_phase_floor_rad(radius_m: Array, separation_m: float) -> Array:
    """The least phase (B,) between two guardians on one orbit of radius ``radius_m`` (B,) that keeps their
    chord ``2 r sin(phi / 2)`` at ``separation_m`` or more (pi when the orbit is too small for it)."""
    ratio = separation_m / (2.0 * np.maximum(radius_m, 1e-9))
    return 2.0 * np.arcsin(np.minimum(ratio, 1.0))


def guardian_offsets_ned_m(params: OrbitParams, radius_m: Array, time_s: float) -> Array:
    """Both guardians' places on the orbit relative to its centre at ``time_s``, (B,2,3): row 0 = guardian 1.

    ``radius_m`` is (..., 2), one radius per guardian: ``r zeta(1, ...)`` (the shape vector scales with r).
    """
    return np.asarray(radius_m, dtype=float)[..., None] * guardian_unit_offsets_ned_m(params, (time_s,))[0]


_F3 = numba.float64[:, :, :]
_F2 = numba.float64[:, :]


@numba.njit(
    numba.types.Tuple((_F3, _F3, _F3))(_F3, _F2, _F2, _F3, _F3, _F3, _F3, *([numba.float64] * 4)),
    cache=True,
    nogil=True,
    error_model="numpy",
)
def as_velocity_ned_m_s(
    position_ned_m: Array,
    centre_ned_m: Array,
    centre_displacement_m: Array,
    radius_now_m: Array,
    radius_next_m: Array,
    unit_now: Array,
    unit_next: Array,
    alpha: float,
    dt_s: float,
    braking_accel_m_s2: float,
    braking_lag_s: float,
) -> tuple[Array, Array, Array]:
    """The AS law for (B,2,3) guardians around (B,3) centres, per guardian in a compiled loop:
    ``u_i = ((alpha-1) q_i - alpha o_i(k) + o_i(k+1) + d) / t`` (eqs. (9)-(11), notes item 5) with
    ``q_i = p_i - centre``, ``o_i = r_i * unit_i`` (``unit_*`` (B or 1, 2, 3) from
    :func:`guardian_unit_offsets_ned_m`, ``radius_*_m`` (B,2,3) each guardian's radius repeated per axis)
    and ``d`` the centre's displacement per step (B,3). Returns (u (B,2,3), q (B,2,3), o(k+1) (B,2,3)).

    ``braking_accel_m_s2`` > 0 (``control.braking_aware``, beyond the paper) caps the law's feedback part
    ``(alpha - 1) e / t`` (``e = q - o``), which asks for speeds a vehicle with an acceleration limit
    cannot stop from in time (behind the safety filter's acceleration limit that overshoots and rings),
    at ``sqrt(2 a |e|)``, the speed from which ``a`` stops within ``|e|``: the approach stays monotone.
    A vehicle following its setpoint ``braking_lag_s`` late (``safety.velocity_lag_s``) needs ``v L`` more
    room, so the cap is the speed with ``v L + v^2 / (2 a) = |e|``: ``sqrt((a L)^2 + 2 a |e|) - a L``.
    The feed-forward part (orbit motion and centre displacement) is kept. 0: the paper's law as it is.
    """
    rows = position_ned_m.shape[0]
    velocity = np.empty((rows, 2, 3))
    relative = np.empty((rows, 2, 3))
    offset_next = np.empty((rows, 2, 3))
    gain = (alpha - 1.0) / dt_s
    # |gain| |e| <= sqrt((a L)^2 + 2 a |e|) - a L exactly when |e| <= 2 a (1 - |gain| L) / gain^2: no cap
    # (a guardian on its orbit)
    late_m_s = braking_accel_m_s2 * braking_lag_s  # a L
    uncapped_m = max(0.0, 2.0 * braking_accel_m_s2 * (1.0 - abs(gain) * braking_lag_s)) / (gain * gain)
    uncapped_m *= 1.0 - 1e-9
    error = np.empty(3)
    for r in range(rows):
        ru = r % unit_now.shape[0]
        for i in range(2):
            for axis in range(3):
                q = position_ned_m[r, i, axis] - centre_ned_m[r, axis]
                o_now = radius_now_m[r, i, axis] * unit_now[ru, i, axis]
                o_next = radius_next_m[r, i, axis] * unit_next[ru, i, axis]
                relative[r, i, axis] = q
                offset_next[r, i, axis] = o_next
                d = centre_displacement_m[r, axis]
                velocity[r, i, axis] = ((alpha - 1.0) * q - alpha * o_now + o_next + d) / dt_s
                error[axis] = q - o_now
            if braking_accel_m_s2 <= 0.0:
                continue
            err_sq = error[0] * error[0] + error[1] * error[1] + error[2] * error[2]
            if err_sq < uncapped_m * uncapped_m:
                continue
            err_norm = math.sqrt(err_sq)
            cap = math.sqrt(late_m_s * late_m_s + (2.0 * braking_accel_m_s2) * err_norm) - late_m_s
            scale = min(1.0, cap / max(abs(gain) * err_norm, 1e-12))  # |feedback| = |gain| |e|
            for axis in range(3):
                velocity[r, i, axis] = velocity[r, i, axis] - (error[axis] * gain) * (1.0 - scale)
    return velocity, relative, offset_next


def r3_decrement_m(
    r2_m: float, r_bar_m: float, z1_m: float, z2_m: float, entry_displacement_m: Array, iota_m: float
) -> Array:
    """Per-step radius decrement (r2 - r_bar)(|v_hat(Omega3(0))| + iota)/(z2 - z1) (the r3 law, notes item 6).

    ``entry_displacement_m`` is |d| in metres per step at the entry into Omega3; ``iota_m`` is in m/step.
    """
    return (r2_m - r_bar_m) * (entry_displacement_m + iota_m) / (z2_m - z1_m)


def r3_next_m(r3_m: Array, decrement_m: Array, r_bar_m: float) -> Array:
    """r3^+ = max(r3 - decrement, r_bar): the radius falls from r2 to r_bar and stays there."""
    return np.maximum(r3_m - decrement_m, r_bar_m)
