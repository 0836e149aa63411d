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

import numpy as np

from companion.geometry import all_true, sq_norm

Array = np.ndarray


@dataclass(frozen=True)
class OrbitParams:
    alpha: float  # per-step contraction of the tracking error
    orbit_rate_rad_s: float  # nu pi / t
    vertical_rate_rad_s: float  # (pi / 8) / t for the paper's g(k)
    vertical_amplitude: float  # a in g(k) = a cos(...)
    formation_phase_rad: float  # phase of guardian 1 relative to guardian 2 (pi = AS)
    vertical_amplitude_target2: float | None = None  # a around Target 2 (Omega2/3); None = vertical_amplitude


def guardian_unit_offsets_ned_m(
    params: OrbitParams, times_s: tuple[float, ...], around_target2: bool = False
) -> Array:
    """Both guardians' shape vectors for a unit radius at each of ``times_s``, shape (len(times_s), 1, 2, 3):
    for each time a (1, 2, 3) block, which broadcasts over a batch (B, 2, 3) and has its shape at B = 1.

    zeta(1, nu, k) = [sin(theta + phi), cos(theta + phi), -a cos(psi + phi)] in NED (eq. (1), see
    :func:`companion.geometry.shape_unit_ned`) with the orbit angle ``theta = nu k pi`` and the vertical
    angle ``psi = k pi / 8`` from the per-second rates, advanced by each guardian's phase ``phi``
    (guardian 1: the formation phase, guardian 2: 0). The angles depend on the time alone, not on the
    batch: the control step computes them once per tick for its two times, in Python floats (the same
    IEEE operations numpy would do; math.sin/cos agree bit for bit with np.sin/np.cos here, which
    tests/test_encirclement.py checks against geometry.shape_unit_ned), and scales by each row's radius.
    ``around_target2`` selects the vertical amplitude of the Omega2/Omega3 orbit
    (``vertical_amplitude_target2``) when one is set.
    """
    amplitude = params.vertical_amplitude
    if around_target2 and params.vertical_amplitude_target2 is not None:
        amplitude = params.vertical_amplitude_target2
    down = -amplitude  # NED down = -up: the paper's g(k) = a cos(psi) enters negated
    phase = params.formation_phase_rad
    sin, cos = math.sin, math.cos
    values: list[float] = []
    for t in times_s:
        theta, psi = params.orbit_rate_rad_s * t, params.vertical_rate_rad_s * t
        theta1, psi1 = theta + phase, psi + phase  # guardian 1: the formation phase
        theta2, psi2 = theta + 0.0, psi + 0.0  # guardian 2: phase 0 (as an add: -0.0 + 0.0 is +0.0)
        values += (sin(theta1), cos(theta1), cos(psi1) * down, sin(theta2), cos(theta2), cos(psi2) * down)
    return np.array(values).reshape(len(times_s), 1, 2, 3)


def guardian_offsets_ned_m(params: OrbitParams, radius_m: Array, time_s: float) -> Array:
    """Both guardians' places on the orbit relative to its centre at ``time_s``, (B,2,3): row 0 = guardian 1.

    ``radius_m`` is (..., 2), one radius per guardian: ``r zeta(1, ...)`` (the shape vector scales with r).
    """
    return np.asarray(radius_m, dtype=float)[..., None] * guardian_unit_offsets_ned_m(params, (time_s,))[0]


def as_velocity_ned_m_s(
    alpha: float,
    dt_s: float,
    relative_position_m: Array,
    offset_now_m: Array,
    offset_next_m: Array,
    centre_displacement_m: Array,
) -> Array:
    """u_i = ((alpha-1) q_i - alpha o_i(k) + o_i(k+1) + d) / t  (eqs. (9)-(11), notes item 5), (B,2,3)."""
    return (
        (alpha - 1.0) * relative_position_m
        - alpha * offset_now_m
        + offset_next_m
        + centre_displacement_m[:, None, :]
    ) / dt_s


def braking_limited_velocity_ned_m_s(
    velocity_ned_m_s: Array,
    relative_position_m: Array,
    offset_now_m: Array,
    alpha: float,
    dt_s: float,
    accel_m_s2: float,
) -> Array:
    """Option beyond the paper (``control.braking_aware``): cap the feedback part of the AS law.

    The law's feedback ``(alpha - 1) e / t`` (``e = q - o``) asks for speeds a vehicle with an acceleration
    limit cannot stop from in time; behind the safety filter's acceleration limit that overshoots and
    rings. Capping its magnitude at ``sqrt(2 a |e|)`` (the speed from which ``a`` stops within ``|e|``)
    keeps the approach monotone. The feed-forward part (orbit motion and centre displacement) is kept.
    """
    error = relative_position_m - offset_now_m
    err_sq = sq_norm(error)
    feedback_gain = (alpha - 1.0) / dt_s
    # |gain| |e| <= sqrt(2 a |e|) exactly when |e| <= 2 a / gain^2: no cap anywhere (a guardian on its
    # orbit, the common case); a hair inside that bound, so the shortcut never skips a cap below 1
    uncapped_m = 2.0 * accel_m_s2 / (feedback_gain * feedback_gain) * (1.0 - 1e-9)
    if all_true(err_sq < uncapped_m * uncapped_m):
        return velocity_ned_m_s
    err_norm = np.sqrt(err_sq)
    feedback = error * feedback_gain
    cap = np.sqrt((2.0 * accel_m_s2) * err_norm)
    scale = np.minimum(1.0, cap / np.maximum(abs(feedback_gain) * err_norm, 1e-12))  # |feedback| = |gain| |e|
    return velocity_ned_m_s - feedback * (1.0 - scale)[..., None]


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
