"""The world the guardians fly in, shared by the Monte Carlo simulator and the dry run (batched).

- Target 1: a ground vehicle at constant speed on a constant-curvature path (a straight line when the
  turn rate is 0), positions in the mission frame NED, at ground level (z = start z).
- Target 2: pursues a point ``aim_height_m`` above Target 1 at constant speed (``straight``), or evades
  (``evasive``): the pursuit velocity plus a lateral weave and a random-acceleration velocity
  perturbation, capped at ``max_speed_m_s``. The perturbation ``u`` (per axis) is a continuous-time
  Ornstein-Uhlenbeck process ``du = -u / tau dt + sigma_a dW`` (``tau = accel_correlation_s``): a velocity
  driven by a white acceleration of diffusion ``sigma_a = accel_sigma_m_s2`` (the white acceleration's mean
  over any 1 s has standard deviation sigma_a in m/s^2) and leaking with time constant tau. It is stepped
  with its exact discretisation (:func:`ou_step`), so its statistics are the same at every loop rate:
  stationary standard deviation ``sigma_a sqrt(tau / 2)`` (m/s, tau in s), autocorrelation
  ``exp(-lag / tau)``.
- Range sensor: true range + Gaussian noise, dropouts (reported as invalid) and gross outliers.
All randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.core.geometry import sq_norm
from companion.mission import SensorSection, Target1Section, Target2Section

Array = np.ndarray


def target1_position_ned_m(cfg: Target1Section, time_s: float, batch: int) -> Array:
    """Target 1 at ``time_s`` on its arc (heading from north; negative turn rate = left turn), (B,3)."""
    psi0 = math.radians(cfg.heading_deg)
    omega = math.radians(cfg.turn_rate_deg_s)
    v = cfg.speed_m_s
    if abs(omega) < 1e-12:
        dn, de = v * time_s * math.cos(psi0), v * time_s * math.sin(psi0)
    else:
        psi = psi0 + omega * time_s
        dn = (v / omega) * (math.sin(psi) - math.sin(psi0))
        de = -(v / omega) * (math.cos(psi) - math.cos(psi0))
    pos = np.array([cfg.start_ned_m[0] + dn, cfg.start_ned_m[1] + de, cfg.start_ned_m[2]])
    return np.broadcast_to(pos, (batch, 3)).copy()


@dataclass(frozen=True)
class Target2State:
    position_ned_m: Array  # (B,3)
    velocity_ned_m_s: Array  # (B,3)
    perturbation_m_s: Array  # (B,3) random-acceleration part of the velocity (evasive)
    weave_phase_rad: Array  # (B,) random start phase of the weave


def make_target2(cfg: Target2Section, batch: int, rng: np.random.Generator) -> Target2State:
    start = np.broadcast_to(np.asarray(cfg.start_ned_m, dtype=float), (batch, 3)).copy()
    if cfg.start_jitter_m > 0.0:
        start += rng.normal(0.0, cfg.start_jitter_m, size=(batch, 3))
    return Target2State(
        position_ned_m=start,
        velocity_ned_m_s=np.zeros((batch, 3)),
        perturbation_m_s=np.zeros((batch, 3)),
        weave_phase_rad=rng.uniform(0.0, 2.0 * math.pi, size=batch),
    )


def ou_stationary_sigma_m_s(accel_sigma_m_s2: float, correlation_s: float) -> float:
    """Stationary standard deviation of the OU perturbation per axis: sigma_a sqrt(tau / 2)."""
    return accel_sigma_m_s2 * math.sqrt(correlation_s / 2.0)


def ou_step(
    perturbation_m_s: Array,
    accel_sigma_m_s2: float,
    correlation_s: float,
    dt_s: float,
    rng: np.random.Generator,
) -> Array:
    """The OU perturbation ``dt_s`` later, exactly (not Euler): u+ = phi u + sqrt(s^2 (1 - phi^2)) xi with
    phi = exp(-dt / tau), s the stationary sigma and xi standard normal, so the step size does not change
    the process (the sum of two half steps has the law of one whole step)."""
    phi = math.exp(-dt_s / correlation_s)
    stationary_m_s = ou_stationary_sigma_m_s(accel_sigma_m_s2, correlation_s)
    noise_m_s = stationary_m_s * math.sqrt(-math.expm1(-2.0 * dt_s / correlation_s))  # sqrt(1 - phi^2)
    return phi * perturbation_m_s + noise_m_s * rng.standard_normal(perturbation_m_s.shape)


def step_target2(
    cfg: Target2Section,
    state: Target2State,
    target1_ned_m: Array,
    time_s: float,
    dt_s: float,
    rng: np.random.Generator,
) -> Target2State:
    """Advance Target 2 by one step towards the point above Target 1."""
    aim = target1_ned_m.copy()
    aim[:, 2] -= cfg.aim_height_m
    to_aim = aim - state.position_ned_m
    dist = np.sqrt(sq_norm(to_aim))
    direction = to_aim / np.maximum(dist, 1e-9)[:, None]
    speed = np.minimum(cfg.speed_m_s, dist / dt_s)  # do not overshoot the aim point
    velocity = speed[:, None] * direction
    perturbation = state.perturbation_m_s
    if cfg.mode == "evasive":
        lateral = np.stack([-direction[:, 1], direction[:, 0], np.zeros_like(dist)], axis=-1)
        lateral /= np.maximum(np.sqrt(sq_norm(lateral)), 1e-9)[:, None]
        w = 2.0 * math.pi / cfg.weave_period_s
        weave = cfg.weave_amplitude_m * w * np.cos(w * time_s + state.weave_phase_rad)
        perturbation = ou_step(perturbation, cfg.accel_sigma_m_s2, cfg.accel_correlation_s, dt_s, rng)
        velocity = velocity + weave[:, None] * lateral + perturbation
    norm = np.sqrt(sq_norm(velocity))
    velocity = velocity * (np.minimum(1.0, cfg.max_speed_m_s / np.maximum(norm, 1e-9)))[:, None]
    return replace(
        state,
        position_ned_m=state.position_ned_m + dt_s * velocity,
        velocity_ned_m_s=velocity,
        perturbation_m_s=perturbation,
    )


def measure_ranges(
    cfg: SensorSection, guardian_ned_m: Array, target2_ned_m: Array, rng: np.random.Generator
) -> tuple[Array, Array]:
    """Both guardians' ranges to Target 2: (range_m (B,2), valid (B,2) bool)."""
    rel = guardian_ned_m - target2_ned_m[:, None, :]
    true_range = np.sqrt(sq_norm(rel))
    shape = true_range.shape
    measured = true_range + cfg.range_sigma_m * rng.standard_normal(shape)
    if cfg.outlier_probability > 0.0:
        outlier = rng.random(shape) < cfg.outlier_probability
        measured = measured + np.where(outlier, rng.normal(0.0, cfg.outlier_sigma_m, size=shape), 0.0)
    measured = np.abs(measured)
    if cfg.dropout_probability > 0.0:
        valid = rng.random(shape) >= cfg.dropout_probability
    else:
        valid = np.ones(shape, dtype=bool)
    return np.where(valid, measured, np.nan), valid
