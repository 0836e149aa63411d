"""The compiled step of the multicopter model: PX4's velocity controller and the airframe, one vehicle per
loop pass (numba; the maths of ``sitl.multicopter.model``, whose docstring gives the PX4 sources).

Compiled when the module is imported, for its one signature, and cached on disk (``NUMBA_CACHE_DIR`` or
beside this file), like ``companion.core.cv_filter``. Why compiled: the numpy version of this step, profiled
on this 2-core machine under the other sessions' load, cost 0.8 ms per call for 1000 vehicles and 0.4-1.6 ms
for the mock's one (against a 10 ms tick at x4 speed: the mock's OFFBOARD tests missed their setpoint
stream); benchmarks/bench_multicopter.py prints what this one costs.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from sitl.multicopter.params import PX4_MC_PARAMS

GRAVITY_M_S2 = 9.80665  # CONSTANTS_ONE_G
PARAM_ORDER = tuple(PX4_MC_PARAMS)  # the columns of the packed parameter matrix
(
    XY_P, XY_I, XY_D, Z_P, Z_I, Z_D, XY_VEL_MAX, Z_VEL_UP, Z_VEL_DN, TILT_DEG, THR_MIN, THR_MAX, THR_HOVER,
    THR_XY_MARG, VELD_LP, ROLL_P, YAW_P, YAWRATE_MAX_DEG,
) = range(len(PARAM_ORDER))
assert PARAM_ORDER[YAWRATE_MAX_DEG] == "MC_YAWRATE_MAX" and PARAM_ORDER[XY_P] == "MPC_XY_VEL_P_ACC"
# columns of the per-step constants (derived from the parameters and dt once, not per vehicle and step)
COS_TILT, SIN_TILT, FOLLOW, ALPHA_D, YAWRATE_MAX_RAD, ANTI_WINDUP = range(6)
# columns of the step's scratch rows (acceleration setpoint, velocity error, vertical setpoint, thrust)
W_AX, W_AY, W_AZ, W_EX, W_EY, W_EZ, W_SZ, W_TX, W_TY, W_TZ = range(10)
WORK_COLUMNS = 10


def step_constants(prm: np.ndarray, dt_s: float) -> np.ndarray:
    """(n, 6): cos and sin of MPC_TILTMAX_AIR, the thrust axis' share of its way per step
    (1 - exp(-dt MC_ROLL_P)), the D filter's coefficient (BlockLowPass: b / (1 + b), b = 2 pi f dt; 1 when
    off), MC_YAWRATE_MAX in rad/s and the horizontal anti-windup gain 2 / MPC_XY_VEL_P_ACC."""
    tilt = np.radians(prm[:, TILT_DEG])
    b = 2.0 * math.pi * prm[:, VELD_LP] * dt_s
    alpha = np.where(b > 0.0, b / (1.0 + b), 1.0)
    follow = 1.0 - np.exp(-dt_s * prm[:, ROLL_P])
    yawrate_max = np.radians(prm[:, YAWRATE_MAX_DEG])
    columns = [np.cos(tilt), np.sin(tilt), follow, alpha, yawrate_max, 2.0 / prm[:, XY_P]]
    return np.ascontiguousarray(np.stack(columns, axis=-1))


_F1 = numba.float64[:]
_F2 = numba.float64[:, :]
_B1 = numba.boolean[:]


@numba.njit(inline="always")
def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(error_model="numpy")
def _advance_rows(
    position, velocity, thrust_prev, integral, vel_dot_prev, vel_prev, air_offset, yaw, vel_sp, yaw_sp,
    yaw_ff, prm, const, hover_true, drag_per_s, dt, attitude,
    pos_o, vel_o, acc_o, thr_o, int_o, vd_o, yaw_o, rate_o, ground_o, roll_o, pitch_o, prev_o, work,
):
    """One step of every row: the arguments of :func:`step_vehicles`, then its outputs, ``prev_o`` (the
    derivative's next input: the velocity before the step) and ``work`` (n, WORK_COLUMNS) scratch.

    Each row's inputs are read before its outputs are written, so an output may be its input's own array
    (in place). The step runs in four passes over the rows, each short enough that the core overlaps
    consecutive rows (one long pass was bound by the latency of its chain of square roots and divisions);
    rows are indexed directly, never sliced (a slice is a new, reference-counted array on every row)."""
    g = GRAVITY_M_S2
    n = position.shape[0]
    for i in range(n):
        # PositionControl::_positionControl, velocity setpoint only: constrainXY, then the vertical limits
        sx, sy, sz = vel_sp[i, 0], vel_sp[i, 1], vel_sp[i, 2]
        speed = math.sqrt(sx * sx + sy * sy)
        if speed > prm[i, XY_VEL_MAX]:
            scale = prm[i, XY_VEL_MAX] / speed
            sx *= scale
            sy *= scale
        sz = min(max(sz, -prm[i, Z_VEL_UP]), prm[i, Z_VEL_DN])
        # MulticopterPositionControl::set_vehicle_states: BlockDerivative (MPC_VELD_LP low-pass)
        alpha = const[i, ALPHA_D]
        vx, vy, vz = velocity[i, 0], velocity[i, 1], velocity[i, 2]
        dx = alpha * (vx - vel_prev[i, 0]) / dt + (1.0 - alpha) * vel_dot_prev[i, 0]
        dy = alpha * (vy - vel_prev[i, 1]) / dt + (1.0 - alpha) * vel_dot_prev[i, 1]
        dz = alpha * (vz - vel_prev[i, 2]) / dt + (1.0 - alpha) * vel_dot_prev[i, 2]
        vd_o[i, 0], vd_o[i, 1], vd_o[i, 2] = dx, dy, dz
        # PositionControl::_velocityControl: PID on the velocity error, acceleration out
        ex, ey, ez = sx - vx, sy - vy, sz - vz
        work[i, W_AX] = prm[i, XY_P] * ex + integral[i, 0] - prm[i, XY_D] * dx
        work[i, W_AY] = prm[i, XY_P] * ey + integral[i, 1] - prm[i, XY_D] * dy
        work[i, W_AZ] = prm[i, Z_P] * ez + integral[i, 2] - prm[i, Z_D] * dz
        work[i, W_EX], work[i, W_EY], work[i, W_EZ], work[i, W_SZ] = ex, ey, ez, sz
    for i in range(n):
        # PositionControl::_accelerationControl: body z from (-ax, -ay, g), ControlMath::limitTilt
        bx, by, bz = -work[i, W_AX], -work[i, W_AY], g
        norm = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / norm, by / norm, bz / norm
        if bz < const[i, COS_TILT]:
            horizontal = math.sqrt(bx * bx + by * by)
            sin_tilt = const[i, SIN_TILT]
            bx, by, bz = bx / horizontal * sin_tilt, by / horizontal * sin_tilt, const[i, COS_TILT]
        hover = prm[i, THR_HOVER]
        collective = min((work[i, W_AZ] * hover / g - hover) / bz, -prm[i, THR_MIN])
        work[i, W_TX], work[i, W_TY], work[i, W_TZ] = bx * collective, by * collective, bz * collective
    for i in range(n):
        tx, ty, tz, ez = work[i, W_TX], work[i, W_TY], work[i, W_TZ], work[i, W_EZ]
        # vertical anti-windup at the thrust limits
        if (tz >= -prm[i, THR_MIN] and ez >= 0.0) or (tz <= -prm[i, THR_MAX] and ez <= 0.0):
            ez = 0.0
        # vertical priority keeping MPC_THR_XY_MARG, the horizontal gets what is left
        txy = math.sqrt(tx * tx + ty * ty)
        kept = min(txy, prm[i, THR_XY_MARG])
        tz = max(tz, -math.sqrt(max(prm[i, THR_MAX] * prm[i, THR_MAX] - kept * kept, 0.0)))
        txy_max = math.sqrt(max(prm[i, THR_MAX] * prm[i, THR_MAX] - tz * tz, 0.0))
        if txy > txy_max:
            shrink = txy_max / txy
            tx *= shrink
            ty *= shrink
        work[i, W_TX], work[i, W_TY], work[i, W_TZ] = tx, ty, tz
        # horizontal tracking anti-windup: 2 / P times the acceleration the saturation removed
        hover = prm[i, THR_HOVER]
        ex = work[i, W_EX] - const[i, ANTI_WINDUP] * (work[i, W_AX] - tx * g / hover)
        ey = work[i, W_EY] - const[i, ANTI_WINDUP] * (work[i, W_AY] - ty * g / hover)
        int_o[i, 0] = integral[i, 0] + prm[i, XY_I] * ex * dt
        int_o[i, 1] = integral[i, 1] + prm[i, XY_I] * ey * dt
        int_o[i, 2] = min(max(integral[i, 2] + prm[i, Z_I] * ez * dt, -g), g)
    lift = g / hover_true
    for i in range(n):
        # the airframe: the thrust axis follows in 1 / MC_ROLL_P, the collective at once
        follow = const[i, FOLLOW]
        fx = thrust_prev[i, 0] + follow * (work[i, W_TX] - thrust_prev[i, 0])
        fy = thrust_prev[i, 1] + follow * (work[i, W_TY] - thrust_prev[i, 1])
        fz = work[i, W_TZ]
        vx, vy, vz = velocity[i, 0], velocity[i, 1], velocity[i, 2]
        accx = fx * lift - drag_per_s * (vx - air_offset[i, 0])
        accy = fy * lift - drag_per_s * (vy - air_offset[i, 1])
        accz = fz * lift - drag_per_s * (vz - air_offset[i, 2]) + g
        nvx, nvy, nvz = vx + accx * dt, vy + accy * dt, vz + accz * dt
        px, py, pz = position[i, 0] + nvx * dt, position[i, 1] + nvy * dt, position[i, 2] + nvz * dt
        grounded = pz >= 0.0 and nvz >= 0.0
        if grounded:  # nothing sinks below z = 0
            pz = 0.0
            nvx = nvy = nvz = 0.0
            accx = accy = accz = 0.0
            # no climb asked: idle, integrator reset (MulticopterPositionControl::Run)
            if work[i, W_SZ] >= 0.0:
                int_o[i, 0] = int_o[i, 1] = int_o[i, 2] = 0.0
                fx = fy = fz = 0.0
        # AttitudeControl::update's yaw: MC_YAW_P on the error plus the feed-forward, within MC_YAWRATE_MAX
        rate = yaw_ff[i]
        if math.isfinite(yaw_sp[i]):
            rate += prm[i, YAW_P] * _wrap_pi(yaw_sp[i] - yaw[i])
        limit = const[i, YAWRATE_MAX_RAD]
        rate = 0.0 if grounded else min(max(rate, -limit), limit)
        pos_o[i, 0], pos_o[i, 1], pos_o[i, 2] = px, py, pz
        vel_o[i, 0], vel_o[i, 1], vel_o[i, 2] = nvx, nvy, nvz
        acc_o[i, 0], acc_o[i, 1], acc_o[i, 2] = accx, accy, accz
        thr_o[i, 0], thr_o[i, 1], thr_o[i, 2] = fx, fy, fz
        prev_o[i, 0], prev_o[i, 1], prev_o[i, 2] = vx, vy, vz
        new_yaw = yaw[i] if rate == 0.0 else _wrap_pi(yaw[i] + rate * dt)
        yaw_o[i] = new_yaw
        rate_o[i] = rate
        ground_o[i] = grounded
        # attitude: the body's -z axis along the thrust, in the yaw frame
        # body z = Rz(yaw) Ry(pitch) Rx(roll) e3 = (cos r sin p, -sin r, cos r cos p) in the yaw frame
        magnitude = math.sqrt(fx * fx + fy * fy + fz * fz) if attitude else 0.0
        if magnitude < 1e-9:
            roll_o[i] = 0.0
            pitch_o[i] = 0.0
        else:
            ux, uy, uz = -fx / magnitude, -fy / magnitude, -fz / magnitude
            c, s = math.cos(new_yaw), math.sin(new_yaw)
            roll_o[i] = math.asin(min(max(s * ux - c * uy, -1.0), 1.0))
            pitch_o[i] = math.atan2(c * ux + s * uy, uz)


@numba.njit(
    numba.types.Tuple((_F2, _F2, _F2, _F2, _F2, _F2, _F1, _F1, _B1, _F1, _F1))(
        _F2, _F2, _F2, _F2, _F2, _F2, _F2, _F1, _F2, _F1, _F1, _F2, _F2, *([numba.float64] * 3),
        numba.boolean,
    ),
    cache=True,
    error_model="numpy",
)
def step_vehicles(
    position, velocity, thrust_prev, integral, vel_dot_prev, vel_prev, air_offset, yaw, vel_sp, yaw_sp,
    yaw_ff, prm, const, hover_true, drag_per_s, dt, attitude,
):
    """One step of ``dt`` for n vehicles (rows). ``air_offset`` = wind + gust velocity; ``yaw_sp`` NaN holds
    the yaw; ``prm`` (n, len(PARAM_ORDER)); ``const`` (n, 6) from :func:`step_constants`; ``attitude``
    False leaves roll and pitch at 0 (the simulator does not read them). Returns (position, velocity,
    acceleration, thrust, integral, velocity derivative, yaw, yaw rate, on ground, roll, pitch). Roll and
    pitch (ZYX Euler angles) put the body z axis along the thrust at the new yaw; level with no thrust."""
    n = position.shape[0]
    pos_o = np.empty((n, 3))
    vel_o = np.empty((n, 3))
    acc_o = np.empty((n, 3))
    thr_o = np.empty((n, 3))
    int_o = np.empty((n, 3))
    vd_o = np.empty((n, 3))
    yaw_o = np.empty(n)
    rate_o = np.empty(n)
    ground_o = np.empty(n, dtype=np.bool_)
    roll_o = np.empty(n)
    pitch_o = np.empty(n)
    _advance_rows(
        position, velocity, thrust_prev, integral, vel_dot_prev, vel_prev, air_offset, yaw, vel_sp, yaw_sp,
        yaw_ff, prm, const, hover_true, drag_per_s, dt, attitude,
        pos_o, vel_o, acc_o, thr_o, int_o, vd_o, yaw_o, rate_o, ground_o, roll_o, pitch_o, np.empty((n, 3)),
        np.empty((n, WORK_COLUMNS)),
    )
    return pos_o, vel_o, acc_o, thr_o, int_o, vd_o, yaw_o, rate_o, ground_o, roll_o, pitch_o


_C2 = numba.float64[:, ::1]
_C1 = numba.float64[::1]


@numba.njit(
    numba.void(
        *([_C2] * 7), _C1, _C1, numba.boolean[::1], _C1, _C1, _C2, _C2, _C1, _C1, _C2, _C2,
        *([numba.float64] * 3), numba.int64, numba.boolean, _C1,
    ),
    cache=True,
    error_model="numpy",
)
def fly_vehicles(
    position, velocity, acceleration, thrust, integral, vel_dot, vel_prev, yaw, yaw_rate, on_ground, roll,
    pitch, air_offset, vel_sp, yaw_sp, yaw_ff, prm, const, hover_true, drag_per_s, dt, substeps, attitude,
    pair_gap_sq,
):
    """``substeps`` steps of ``dt`` for n vehicles holding the setpoints, in place: the state arrays
    (position .. pitch, the fields of ``sitl.multicopter.model.MulticopterState`` but the gust, one row per
    vehicle) are updated as :func:`step_vehicles` called ``substeps`` times would return them, with the
    derivative's input ``vel_prev`` set to the velocity before the last step. With ``pair_gap_sq`` of
    length n / 2 the rows are pairs (2 j, 2 j + 1) and ``pair_gap_sq[j]`` gets the least squared distance
    between the pair after each step (NaN propagates, as ``np.minimum`` does); of length 0 nothing."""
    pairs = pair_gap_sq.shape[0]
    pair_gap_sq[:] = math.inf
    work = np.empty((position.shape[0], WORK_COLUMNS))
    for _ in range(substeps):
        _advance_rows(
            position, velocity, thrust, integral, vel_dot, vel_prev, air_offset, yaw, vel_sp, yaw_sp, yaw_ff,
            prm, const, hover_true, drag_per_s, dt, attitude,
            position, velocity, acceleration, thrust, integral, vel_dot, yaw, yaw_rate, on_ground, roll,
            pitch, vel_prev, work,
        )
        for j in range(pairs):
            dx = position[2 * j, 0] - position[2 * j + 1, 0]
            dy = position[2 * j, 1] - position[2 * j + 1, 1]
            dz = position[2 * j, 2] - position[2 * j + 1, 2]
            gap_sq = dx * dx + dy * dy + dz * dz
            if gap_sq < pair_gap_sq[j] or math.isnan(gap_sq):
                pair_gap_sq[j] = gap_sq
