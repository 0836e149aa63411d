"""Multicopter flight model (pure, no I/O): first-order velocity lag with PX4's speed and acceleration
limits, ground contact at z = 0 (NED, z down), and an attitude consistent with the acceleration and yaw.

The model: the commanded velocity v_sp is saturated to the vehicle limits, the acceleration
a = (v_sp - v) / tau is saturated to MPC_ACC_HOR (horizontal) and MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX
(vertical), then v += a dt and p += v dt. Thrust points along g - a, so roll and pitch follow from that
vector expressed in the yaw frame. With motors stopped the vehicle falls under gravity and drag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

GRAVITY_M_S2 = 9.80665
FALL_DRAG_PER_S = 0.3  # linear drag of a tumbling airframe, 1/s (terminal speed ~33 m/s)


@dataclass(frozen=True)
class FlightLimits:
    """PX4 limits (MPC_*) and the lag of the velocity loop."""

    xy_speed_max_m_s: float = 12.0
    z_speed_max_up_m_s: float = 3.0
    z_speed_max_down_m_s: float = 1.5
    xy_accel_max_m_s2: float = 3.0
    z_accel_max_up_m_s2: float = 4.0
    z_accel_max_down_m_s2: float = 3.0
    yaw_rate_max_rad_s: float = math.radians(45.0)
    velocity_time_constant_s: float = 0.25


@dataclass(frozen=True)
class VelocityCommand:
    """What the position/velocity controller asks of the airframe: NED velocity and a yaw (None: keep)."""

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class Wind:
    """Mean wind (disturbance acceleration, NED) and attitude noise, both optional."""

    accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_noise_rad: float = 0.0


@dataclass(frozen=True)
class AirframeState:
    """True kinematic state, local NED about home (z down, ground at z = 0)."""

    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration_ned_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    on_ground: bool = True


def saturate_velocity(velocity_ned_m_s: np.ndarray, limits: FlightLimits) -> np.ndarray:
    v = np.array(velocity_ned_m_s, dtype=float)
    xy = math.hypot(v[0], v[1])
    if xy > limits.xy_speed_max_m_s:
        v[:2] *= limits.xy_speed_max_m_s / xy
    v[2] = min(max(v[2], -limits.z_speed_max_up_m_s), limits.z_speed_max_down_m_s)
    return v


def saturate_acceleration(accel_ned_m_s2: np.ndarray, limits: FlightLimits) -> np.ndarray:
    a = np.array(accel_ned_m_s2, dtype=float)
    xy = math.hypot(a[0], a[1])
    if xy > limits.xy_accel_max_m_s2:
        a[:2] *= limits.xy_accel_max_m_s2 / xy
    a[2] = min(max(a[2], -limits.z_accel_max_up_m_s2), limits.z_accel_max_down_m_s2)
    return a


def tilt_from_acceleration(accel_ned_m_s2: np.ndarray, yaw_rad: float) -> tuple[float, float]:
    """(roll, pitch) whose thrust axis (body -z) produces ``accel`` against gravity at heading ``yaw``."""
    zb = np.array([-accel_ned_m_s2[0], -accel_ned_m_s2[1], GRAVITY_M_S2 - accel_ned_m_s2[2]])
    norm = float(np.linalg.norm(zb))
    if norm < 1e-6:
        return 0.0, 0.0
    zb /= norm
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x_yaw = c * zb[0] + s * zb[1]
    y_yaw = -s * zb[0] + c * zb[1]
    # body z axis = Rz(yaw) Ry(pitch) Rx(roll) e3 = (cos r sin p, -sin r, cos r cos p) in the yaw frame
    roll = math.asin(max(-1.0, min(1.0, -y_yaw)))
    pitch = math.atan2(x_yaw, zb[2])
    return roll, pitch


def wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def step_powered(
    state: AirframeState,
    command: VelocityCommand,
    limits: FlightLimits,
    dt_s: float,
    wind: Wind | None = None,
    rng: np.random.Generator | None = None,
) -> AirframeState:
    """Advance ``dt_s`` with motors running, tracking ``command``."""
    v_sp = saturate_velocity(np.asarray(command.velocity_ned_m_s, dtype=float), limits)
    v = state.velocity_ned_m_s
    accel = saturate_acceleration((v_sp - v) / limits.velocity_time_constant_s, limits)
    if wind is not None:
        accel = accel + np.asarray(wind.accel_ned_m_s2, dtype=float)
    new_v = v + accel * dt_s
    new_p = state.position_ned_m + new_v * dt_s
    on_ground = False
    if new_p[2] >= 0.0 and new_v[2] >= 0.0:  # ground contact: cannot sink below z = 0
        new_p[2] = 0.0
        new_v = np.zeros(3)
        accel = np.zeros(3)
        on_ground = True
    yaw, yaw_rate = _step_yaw(state.yaw_rad, command, limits, dt_s, on_ground)
    roll, pitch = (0.0, 0.0) if on_ground else tilt_from_acceleration(accel, yaw)
    if wind is not None and wind.attitude_noise_rad > 0.0 and rng is not None and not on_ground:
        roll += float(rng.normal(0.0, wind.attitude_noise_rad))
        pitch += float(rng.normal(0.0, wind.attitude_noise_rad))
    return AirframeState(
        position_ned_m=new_p,
        velocity_ned_m_s=new_v,
        acceleration_ned_m_s2=accel,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        roll_rate_rad_s=(roll - state.roll_rad) / dt_s,
        pitch_rate_rad_s=(pitch - state.pitch_rad) / dt_s,
        yaw_rate_rad_s=yaw_rate,
        on_ground=on_ground,
    )


def step_unpowered(state: AirframeState, dt_s: float) -> AirframeState:
    """Advance ``dt_s`` with motors stopped: free fall with drag, at rest once on the ground."""
    if state.on_ground:
        return replace(state, velocity_ned_m_s=np.zeros(3), acceleration_ned_m_s2=np.zeros(3))
    accel = np.array([0.0, 0.0, GRAVITY_M_S2]) - FALL_DRAG_PER_S * state.velocity_ned_m_s
    new_v = state.velocity_ned_m_s + accel * dt_s
    new_p = state.position_ned_m + new_v * dt_s
    on_ground = bool(new_p[2] >= 0.0)
    if on_ground:
        new_p[2] = 0.0
        new_v = np.zeros(3)
        accel = np.zeros(3)
    return replace(
        state,
        position_ned_m=new_p,
        velocity_ned_m_s=new_v,
        acceleration_ned_m_s2=accel,
        roll_rate_rad_s=0.0,
        pitch_rate_rad_s=0.0,
        yaw_rate_rad_s=0.0,
        on_ground=on_ground,
    )


def _step_yaw(
    yaw_rad: float, command: VelocityCommand, limits: FlightLimits, dt_s: float, on_ground: bool
) -> tuple[float, float]:
    if on_ground:
        return yaw_rad, 0.0
    max_step = limits.yaw_rate_max_rad_s * dt_s
    if command.yaw_rad is not None:
        error = wrap_pi(command.yaw_rad - yaw_rad)
        delta = min(max(error, -max_step), max_step)
    elif command.yaw_rate_rad_s is not None:
        delta = min(max(command.yaw_rate_rad_s * dt_s, -max_step), max_step)
    else:
        delta = 0.0
    return wrap_pi(yaw_rad + delta), delta / dt_s


def predicted_lag_s(limits: FlightLimits) -> float:
    """Steady-state delay of the position behind a smooth commanded path: the loop's time constant."""
    return limits.velocity_time_constant_s
