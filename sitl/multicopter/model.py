"""A multicopter under PX4's velocity controller, vectorised over a batch of vehicles (pure numpy, no I/O).

What one :func:`step` does, for every vehicle of the batch at once (shapes ``S + (3,)``, ``S`` any batch
shape: ``(N,)`` for N vehicles, ``(B, 2)`` for B runs of two guardians):

1. The velocity setpoint is limited like ``PositionControl::_positionControl``
   (src/modules/mc_pos_control/PositionControl/PositionControl.cpp) does without a position setpoint:
   horizontal speed to MPC_XY_VEL_MAX (``ControlMath::constrainXY``), vertical to MPC_Z_VEL_MAX_UP/DN.
2. ``PositionControl::_velocityControl``: acceleration setpoint = P * error + integral - D * (derivative of
   the velocity, low-passed at MPC_VELD_LP: the ``BlockDerivative`` of ``MulticopterPositionControl::
   set_vehicle_states``); ``_accelerationControl`` turns it into a thrust vector whose tilt is limited to
   MPC_TILTMAX_AIR (``ControlMath::limitTilt``) and whose collective thrust assumes MPC_THR_HOVER hovers; the
   vertical thrust is saturated to MPC_THR_MIN/MAX keeping MPC_THR_XY_MARG for the horizontal, the
   horizontal to what is left; anti-windup: the vertical integrator stops at the thrust limits, the
   horizontal one is tracked back by 2 / MPC_XY_VEL_P_ACC times the part of the acceleration the saturation
   cut; the vertical integral is bounded by g. There is no MPC_ACC_HOR anywhere: in OFFBOARD the setpoint
   reaches this controller unshaped, so the tilt limit is the only acceleration limit.
3. The airframe: the thrust axis follows the setpoint's with the attitude loop's time constant
   1 / MC_ROLL_P (``AttitudeControl::update``, src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp,
   rate loop taken as fast); thrust -> acceleration by the true hover thrust (mass and maximum thrust, which
   may differ from MPC_THR_HOVER), gravity, linear drag on the airspeed (velocity minus wind and gust).
   Yaw follows the yaw setpoint at MC_YAW_P, its rate limited to MC_YAWRATE_MAX (``AttitudeControl::update``).
   Ground contact at z = 0 (NED, z down): on the ground with no climb asked the integrator is reset, as
   ``MulticopterPositionControl::Run`` does before take-off.

Integration: the controller and the airframe advance together with step ``dt_s`` (callers substep to at most
:data:`MAX_STEP_S`, PX4's position loop running at the estimator's 50 Hz or faster).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sitl.multicopter.params import MulticopterParams

GRAVITY_M_S2 = 9.80665  # CONSTANTS_ONE_G
MAX_STEP_S = 0.02  # the largest controller/airframe step callers should use (PX4: 50 Hz or faster)
_EZ = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Airframe:
    """The physical vehicle (not PX4 parameters): mass, all motors' thrust at full throttle, linear drag.

    The defaults: a 1.5 kg quadrotor that hovers at half thrust (PX4's MPC_THR_HOVER default) with a drag
    of 0.3 N per m/s of airspeed (0.2 /s)."""

    mass_kg: float = 1.5
    max_thrust_n: float = 2.0 * 1.5 * GRAVITY_M_S2
    drag_n_per_m_s: float = 0.3

    @property
    def hover_thrust(self) -> float:
        """The normalised thrust that really hovers."""
        return self.mass_kg * GRAVITY_M_S2 / self.max_thrust_n


DEFAULT_AIRFRAME = Airframe()


@dataclass(frozen=True)
class Wind:
    """Mean wind (NED velocity of the air) and gusts: a first-order Gauss-Markov velocity per axis."""

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0
    gust_correlation_s: float = 2.0


@dataclass(frozen=True)
class MulticopterState:
    """True state of a batch of vehicles (local NED about home, z down) and the controller's memory."""

    position_ned_m: np.ndarray  # S + (3,)
    velocity_ned_m_s: np.ndarray  # S + (3,)
    acceleration_ned_m_s2: np.ndarray  # S + (3,)
    thrust_ned: np.ndarray  # S + (3,) normalised thrust the motors produce (sign of PX4's thrust setpoint)
    velocity_integral_m_s2: np.ndarray  # S + (3,) PositionControl::_vel_int
    velocity_derivative_m_s2: np.ndarray  # S + (3,) PositionControl::_vel_dot (low-passed)
    previous_velocity_ned_m_s: np.ndarray  # S + (3,) the derivative's last input
    gust_ned_m_s: np.ndarray  # S + (3,)
    yaw_rad: np.ndarray  # S
    yaw_rate_rad_s: np.ndarray  # S
    on_ground: np.ndarray  # S, bool

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.yaw_rad.shape

    def row(self, index: int | tuple[int, ...]) -> MulticopterState:
        """The state of one vehicle as a batch of one."""
        return MulticopterState(
            **{f.name: np.asarray(getattr(self, f.name)[index])[None] for f in dataclasses.fields(self)}
        )


def make_state(
    position_ned_m: np.ndarray,
    params: MulticopterParams,
    airframe: Airframe = Airframe(),
    yaw_rad: np.ndarray | float = 0.0,
    on_ground: np.ndarray | bool | None = None,
) -> MulticopterState:
    """Vehicles at rest at ``position_ned_m`` (S + (3,)): hovering in equilibrium when airborne (the vertical
    integrator already holds the gap between MPC_THR_HOVER and the true hover thrust), idle on the ground.
    ``on_ground`` defaults to "z >= 0"."""
    p = np.array(position_ned_m, dtype=float)
    shape = p.shape[:-1]
    ground = (p[..., 2] >= 0.0) if on_ground is None else np.broadcast_to(np.asarray(on_ground), shape).copy()
    hover_belief = np.broadcast_to(params.MPC_THR_HOVER, shape)
    integral = np.zeros(p.shape)
    integral[..., 2] = np.where(ground, 0.0, GRAVITY_M_S2 * (1.0 - airframe.hover_thrust / hover_belief))
    thrust = np.zeros(p.shape)
    thrust[..., 2] = np.where(ground, 0.0, -airframe.hover_thrust)
    zeros = np.zeros(p.shape)
    return MulticopterState(
        position_ned_m=p,
        velocity_ned_m_s=zeros.copy(),
        acceleration_ned_m_s2=zeros.copy(),
        thrust_ned=thrust,
        velocity_integral_m_s2=integral,
        velocity_derivative_m_s2=zeros.copy(),
        previous_velocity_ned_m_s=zeros.copy(),
        gust_ned_m_s=zeros.copy(),
        yaw_rad=np.broadcast_to(np.asarray(yaw_rad, dtype=float), shape).copy(),
        yaw_rate_rad_s=np.zeros(shape),
        on_ground=np.asarray(ground, dtype=bool),
    )


def _col(a: np.ndarray) -> np.ndarray:
    return np.asarray(a)[..., None]


def _per_axis(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    xy, z = np.broadcast_arrays(np.asarray(xy, dtype=float), np.asarray(z, dtype=float))
    return np.stack([xy, xy, z], axis=-1)


def _norm_xy(v: np.ndarray) -> np.ndarray:
    return np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)


def limit_velocity_setpoint(velocity_sp_ned_m_s: np.ndarray, params: MulticopterParams) -> np.ndarray:
    """``PositionControl::_positionControl`` with a velocity setpoint only: the horizontal speed scaled to
    MPC_XY_VEL_MAX (``ControlMath::constrainXY`` with no position part), the vertical clamped to
    [-MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN]."""
    v = np.array(velocity_sp_ned_m_s, dtype=float)
    speed = _norm_xy(v)
    limit = params.MPC_XY_VEL_MAX
    scale = np.where(speed > limit, limit / np.maximum(speed, 1e-12), 1.0)
    v[..., :2] *= scale[..., None]
    v[..., 2] = np.clip(v[..., 2], -params.MPC_Z_VEL_MAX_UP, params.MPC_Z_VEL_MAX_DN)
    return v


def thrust_from_acceleration(accel_sp_ned_m_s2: np.ndarray, params: MulticopterParams) -> np.ndarray:
    """``PositionControl::_accelerationControl``: the thrust vector (normalised, z < 0 lifts) for an
    acceleration setpoint, its axis tilted at most MPC_TILTMAX_AIR (``ControlMath::limitTilt``), its
    collective thrust scaled by MPC_THR_HOVER and at least MPC_THR_MIN."""
    a = accel_sp_ned_m_s2
    body_z = np.stack([-a[..., 0], -a[..., 1], np.full(a.shape[:-1], GRAVITY_M_S2)], axis=-1)
    body_z /= np.linalg.norm(body_z, axis=-1, keepdims=True)
    # limitTilt: rotate body_z towards the vertical until its angle to it is at most the tilt limit
    tilt_max = np.radians(params.MPC_TILTMAX_AIR)
    cos_tilt = body_z[..., 2]
    too_steep = cos_tilt < np.cos(tilt_max)
    horizontal = _norm_xy(body_z)
    direction = body_z[..., :2] / np.maximum(horizontal, 1e-12)[..., None]
    vertical = np.broadcast_to(np.cos(tilt_max), cos_tilt.shape)[..., None]
    limited = np.concatenate([direction * np.sin(tilt_max)[..., None], vertical], axis=-1)
    body_z = np.where(too_steep[..., None], limited, body_z)
    hover = params.MPC_THR_HOVER
    collective = (a[..., 2] * (hover / GRAVITY_M_S2) - hover) / body_z[..., 2]
    collective = np.minimum(collective, -params.MPC_THR_MIN)
    return body_z * collective[..., None]


def velocity_control(
    state: MulticopterState, velocity_sp_ned_m_s: np.ndarray, params: MulticopterParams, dt_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ``PositionControl::_velocityControl`` (src/modules/mc_pos_control/PositionControl/
    PositionControl.cpp): returns (thrust setpoint, new integral, new filtered velocity derivative)."""
    v = state.velocity_ned_m_s
    # BlockDerivative (MPC_VELD_LP): d/dt of the velocity, then a first-order low-pass
    raw = (v - state.previous_velocity_ned_m_s) / dt_s
    b = 2.0 * math.pi * np.asarray(params.MPC_VELD_LP) * dt_s
    alpha = np.where(b > 0.0, b / (1.0 + b), 1.0)[..., None]
    vel_dot = alpha * raw + (1.0 - alpha) * state.velocity_derivative_m_s2
    kp = _per_axis(params.MPC_XY_VEL_P_ACC, params.MPC_Z_VEL_P_ACC)
    ki = _per_axis(params.MPC_XY_VEL_I_ACC, params.MPC_Z_VEL_I_ACC)
    kd = _per_axis(params.MPC_XY_VEL_D_ACC, params.MPC_Z_VEL_D_ACC)
    error = velocity_sp_ned_m_s - v
    acc_sp = kp * error + state.velocity_integral_m_s2 - kd * vel_dot
    thr = thrust_from_acceleration(acc_sp, params)
    # vertical anti-windup: no integration further into a thrust limit
    thr_min, thr_max = np.asarray(params.MPC_THR_MIN), np.asarray(params.MPC_THR_MAX)
    stuck = ((thr[..., 2] >= -thr_min) & (error[..., 2] >= 0.0)) | (
        (thr[..., 2] <= -thr_max) & (error[..., 2] <= 0.0)
    )
    error[..., 2] = np.where(stuck, 0.0, error[..., 2])
    # vertical priority keeping a horizontal margin, then the horizontal gets what is left
    thr_xy_norm = _norm_xy(thr)
    kept_xy = np.minimum(thr_xy_norm, params.MPC_THR_XY_MARG)
    thr[..., 2] = np.maximum(thr[..., 2], -np.sqrt(np.maximum(thr_max**2 - kept_xy**2, 0.0)))
    thr_xy_max = np.sqrt(np.maximum(thr_max**2 - thr[..., 2] ** 2, 0.0))
    scale = np.where(thr_xy_norm > thr_xy_max, thr_xy_max / np.maximum(thr_xy_norm, 1e-12), 1.0)
    thr[..., :2] *= scale[..., None]
    # horizontal tracking anti-windup (Rundqwist): feed back the acceleration the saturation removed
    acc_xy_limited = thr[..., :2] * (GRAVITY_M_S2 / np.asarray(params.MPC_THR_HOVER))[..., None]
    arw_gain = (2.0 / np.asarray(params.MPC_XY_VEL_P_ACC))[..., None]
    error[..., :2] -= arw_gain * (acc_sp[..., :2] - acc_xy_limited)
    integral = state.velocity_integral_m_s2 + ki * error * dt_s
    integral[..., 2] = np.clip(integral[..., 2], -GRAVITY_M_S2, GRAVITY_M_S2)
    return thr, integral, vel_dot


def step(
    state: MulticopterState,
    velocity_sp_ned_m_s: np.ndarray,
    params: MulticopterParams,
    dt_s: float,
    *,
    yaw_sp_rad: np.ndarray | float | None = None,
    yawspeed_sp_rad_s: np.ndarray | float | None = None,
    airframe: Airframe = Airframe(),
    wind: Wind | None = None,
    rng: np.random.Generator | None = None,
) -> MulticopterState:
    """Advance every vehicle ``dt_s`` (<= :data:`MAX_STEP_S`) flying ``velocity_sp_ned_m_s`` (S + (3,)) with
    motors running. ``yaw_sp_rad`` NaN or None holds the current yaw (PositionControl::update); a yaw-rate
    setpoint is a feed-forward. Gusts need ``rng``."""
    v_sp = limit_velocity_setpoint(np.broadcast_to(velocity_sp_ned_m_s, state.position_ned_m.shape), params)
    thr_sp, integral, vel_dot = velocity_control(state, v_sp, params, dt_s)
    # the thrust axis follows with the attitude loop's lag; the collective thrust at once
    follow = (1.0 - np.exp(-dt_s * np.asarray(params.MC_ROLL_P)))[..., None]
    thrust = thr_sp.copy()
    thrust[..., :2] = state.thrust_ned[..., :2] + follow * (thr_sp[..., :2] - state.thrust_ned[..., :2])
    gust = state.gust_ned_m_s
    air = state.velocity_ned_m_s
    if wind is not None:
        if wind.gust_sigma_m_s > 0.0:
            if rng is None:
                raise ValueError("gusts need a random generator (rng)")
            keep = math.exp(-dt_s / wind.gust_correlation_s)
            gust = keep * gust + wind.gust_sigma_m_s * math.sqrt(1.0 - keep * keep) * rng.standard_normal(
                gust.shape
            )
        air = air - np.asarray(wind.velocity_ned_m_s, dtype=float) - gust
    drag_per_s = airframe.drag_n_per_m_s / airframe.mass_kg
    accel = thrust * (GRAVITY_M_S2 / airframe.hover_thrust) - drag_per_s * air
    accel[..., 2] += GRAVITY_M_S2
    velocity = state.velocity_ned_m_s + accel * dt_s
    position = state.position_ned_m + velocity * dt_s
    # ground contact: nothing sinks below z = 0; resting there with no climb asked, the motors idle and the
    # integrator is reset (MulticopterPositionControl::Run before take-off)
    grounded = (position[..., 2] >= 0.0) & (velocity[..., 2] >= 0.0)
    idle = grounded & (v_sp[..., 2] >= 0.0)
    position[..., 2] = np.where(grounded, 0.0, position[..., 2])
    g3 = grounded[..., None]
    velocity = np.where(g3, 0.0, velocity)
    accel = np.where(g3, 0.0, accel)
    integral = np.where(idle[..., None], 0.0, integral)
    thrust = np.where(idle[..., None], 0.0, thrust)
    yaw, yaw_rate = _step_yaw(state, params, dt_s, yaw_sp_rad, yawspeed_sp_rad_s, grounded)
    return MulticopterState(
        position_ned_m=position,
        velocity_ned_m_s=velocity,
        acceleration_ned_m_s2=accel,
        thrust_ned=thrust,
        velocity_integral_m_s2=integral,
        velocity_derivative_m_s2=vel_dot,
        previous_velocity_ned_m_s=state.velocity_ned_m_s,
        gust_ned_m_s=gust,
        yaw_rad=yaw,
        yaw_rate_rad_s=yaw_rate,
        on_ground=grounded,
    )


def wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi


def _step_yaw(
    state: MulticopterState,
    params: MulticopterParams,
    dt_s: float,
    yaw_sp_rad: np.ndarray | float | None,
    yawspeed_sp_rad_s: np.ndarray | float | None,
    grounded: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``AttitudeControl::update``'s yaw: rate = MC_YAW_P * error + feed-forward, within MC_YAWRATE_MAX."""
    yaw = state.yaw_rad
    rate = np.zeros(yaw.shape) if yawspeed_sp_rad_s is None else np.broadcast_to(yawspeed_sp_rad_s, yaw.shape)
    if yaw_sp_rad is not None:
        target = np.broadcast_to(np.asarray(yaw_sp_rad, dtype=float), yaw.shape)
        error = np.where(np.isfinite(target), wrap_pi(target - yaw), 0.0)
        rate = rate + np.asarray(params.MC_YAW_P) * error
    limit = np.radians(params.MC_YAWRATE_MAX)
    rate = np.where(grounded, 0.0, np.clip(rate, -limit, limit))
    return wrap_pi(yaw + rate * dt_s), rate


def step_unpowered(state: MulticopterState, dt_s: float, airframe: Airframe = Airframe()) -> MulticopterState:
    """Motors stopped: free fall with the airframe's drag, at rest once on the ground; controller reset."""
    accel = -(airframe.drag_n_per_m_s / airframe.mass_kg) * state.velocity_ned_m_s
    accel[..., 2] += GRAVITY_M_S2
    accel = np.where(state.on_ground[..., None], 0.0, accel)
    velocity = state.velocity_ned_m_s + accel * dt_s
    position = state.position_ned_m + velocity * dt_s
    grounded = state.on_ground | (position[..., 2] >= 0.0)
    position[..., 2] = np.where(grounded, 0.0, position[..., 2])
    g3 = grounded[..., None]
    zeros = np.zeros(state.position_ned_m.shape)
    return dataclasses.replace(
        state,
        position_ned_m=position,
        velocity_ned_m_s=np.where(g3, 0.0, velocity),
        acceleration_ned_m_s2=np.where(g3, 0.0, accel),
        thrust_ned=zeros,
        velocity_integral_m_s2=zeros.copy(),
        velocity_derivative_m_s2=zeros.copy(),
        previous_velocity_ned_m_s=np.where(g3, 0.0, velocity),
        yaw_rate_rad_s=np.zeros(state.yaw_rad.shape),
        on_ground=grounded,
    )


def roll_pitch_rad(state: MulticopterState) -> tuple[np.ndarray, np.ndarray]:
    """(roll, pitch) whose body z axis is the thrust axis at the vehicle's yaw (ZYX Euler angles);
    level on the ground or with no thrust."""
    thr = state.thrust_ned
    up = -thr  # the body's -z axis points along the thrust
    norm = np.linalg.norm(up, axis=-1)
    level = norm < 1e-9
    zb = np.where(level[..., None], _EZ, up / np.where(level, 1.0, norm)[..., None])
    c, s = np.cos(state.yaw_rad), np.sin(state.yaw_rad)
    x_yaw = c * zb[..., 0] + s * zb[..., 1]
    y_yaw = -s * zb[..., 0] + c * zb[..., 1]
    # body z = Rz(yaw) Ry(pitch) Rx(roll) e3 = (cos r sin p, -sin r, cos r cos p) in the yaw frame
    roll = np.arcsin(np.clip(-y_yaw, -1.0, 1.0))
    pitch = np.arctan2(x_yaw, zb[..., 2])
    return roll, pitch


__all__ = [
    "DEFAULT_AIRFRAME",
    "GRAVITY_M_S2",
    "MAX_STEP_S",
    "Airframe",
    "MulticopterState",
    "Wind",
    "limit_velocity_setpoint",
    "make_state",
    "roll_pitch_rad",
    "step",
    "step_unpowered",
    "thrust_from_acceleration",
    "velocity_control",
    "wrap_pi",
]
