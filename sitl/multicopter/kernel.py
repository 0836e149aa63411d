"""The compiled step of the multicopter model: PX4's velocity controller and the airframe for a batch of
vehicles (numba; the maths of ``sitl.multicopter.model``, whose docstring gives the PX4 sources).

Layout: one column per vehicle. A vehicle's state is a column of a state block ``(STATE_ROWS, n)`` (rows
``S_*``), its setpoints a column of a setpoint block ``(SETPOINT_ROWS, n)`` (rows ``U_*``), its PX4
parameters and the per-step constants derived from them a column of ``(CONSTANT_ROWS, n)`` (rows: the
parameters in ``PARAM_ORDER``, then ``COS_TILT`` ..). :func:`advance_blocks` is the one step: the mock's one
vehicle (``model.step``) and ``guardian sim``'s thousands (``model.MulticopterFleet``, through
:func:`fly_blocks`) both run it.

Why so: the step runs in ten short passes over the vehicles, each reading some rows and writing others,
few enough per pass that the compiler turns most of them into SIMD loops over contiguous rows (the square
roots and divisions of several vehicles at once). One pass per vehicle over (n, 3) arrays, profiled on this
2-core machine, was bound by the latency of its chain of square roots and divisions (and a row slice is a
new, reference-counted array: rows are indexed, never sliced); this layout steps 2000 vehicles about three
times faster (CPU time, same process: 0.37 ms against 1.1 ms for 5 substeps).
benchmarks/bench_multicopter.py prints what it costs.
Every operation is the one of the scalar step, in the same order (no fast-math, no fused multiply-add): the
results are the same bit for bit whatever the batch and the layout.

Compiled when the module is imported, for its signatures, and cached on disk (``NUMBA_CACHE_DIR`` or beside
this file), like ``companion.core.cv_filter``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from sitl.multicopter.params import PX4_MC_PARAMS

GRAVITY_M_S2 = 9.80665  # CONSTANTS_ONE_G
PARAM_ORDER = tuple(PX4_MC_PARAMS)  # the first rows of the constant block
(
    XY_P, XY_I, XY_D, Z_P, Z_I, Z_D, XY_VEL_MAX, Z_VEL_UP, Z_VEL_DN, TILT_DEG, THR_MIN, THR_MAX, THR_HOVER,
    THR_XY_MARG, VELD_LP, ROLL_P, YAW_P, YAWRATE_MAX_DEG,
) = range(len(PARAM_ORDER))
assert PARAM_ORDER[YAWRATE_MAX_DEG] == "MC_YAWRATE_MAX" and PARAM_ORDER[XY_P] == "MPC_XY_VEL_P_ACC"
# then the per-step constants (derived from the parameters and dt once, not per vehicle and step)
_P = len(PARAM_ORDER)
COS_TILT, SIN_TILT, FOLLOW, ALPHA_D, YAWRATE_MAX_RAD, ANTI_WINDUP = range(_P, _P + 6)
CONSTANT_ROWS = ANTI_WINDUP + 1
# rows of the state block: NED vectors (x, y, z rows) and per-vehicle scalars (on ground: 1.0 or 0.0)
S_POS, S_VEL, S_ACC, S_THR, S_INT, S_VD, S_PREV = 0, 3, 6, 9, 12, 15, 18
S_YAW, S_RATE, S_GROUND, S_ROLL, S_PITCH = 21, 22, 23, 24, 25
STATE_ROWS = 26
# rows of the setpoint block: velocity setpoint, yaw setpoint (NaN: hold), yaw-rate feed-forward, air
# velocity offset (wind + gust)
U_SP, U_YAW_SP, U_YAW_FF, U_AIR = 0, 3, 4, 5
SETPOINT_ROWS = 8
# rows of the scratch block, per pass: each pass writes rows after the ones it reads
W_DX, W_DY, W_DZ = range(3)  # _derivative
W_EX, W_EY, W_EZ, W_SZ = range(3, 7)  # _velocity_error: velocity error, vertical setpoint
W_AX, W_AY, W_AZ = range(7, 10)  # _pid: acceleration setpoint
W_TX, W_TY, W_TZ = range(10, 13)  # _thrust: tilt-limited thrust
W_UX, W_UY, W_UZ, W_IX, W_IY, W_IZ = range(13, 19)  # _saturation: saturated thrust, integral
W_FX, W_FY, W_CX, W_CY, W_CZ = range(19, 24)  # _acceleration: thrust axis, acceleration
WORK_ROWS = 24


def constant_rows(packed: np.ndarray, dt_s: float) -> np.ndarray:
    """The constant block (CONSTANT_ROWS, n) of a packed parameter matrix (n, len(PARAM_ORDER)): the
    parameters, then cos and sin of MPC_TILTMAX_AIR, the thrust axis' share of its way per step
    (1 - exp(-dt MC_ROLL_P)), the D filter's coefficient (BlockLowPass: b / (1 + b), b = 2 pi f dt; 1 when
    off), MC_YAWRATE_MAX in rad/s and the horizontal anti-windup gain 2 / MPC_XY_VEL_P_ACC."""
    prm = packed.T
    tilt = np.radians(prm[TILT_DEG])
    b = 2.0 * math.pi * prm[VELD_LP] * dt_s
    alpha = np.where(b > 0.0, b / (1.0 + b), 1.0)
    follow = 1.0 - np.exp(-dt_s * prm[ROLL_P])
    derived = [np.cos(tilt), np.sin(tilt), follow, alpha, np.radians(prm[YAWRATE_MAX_DEG]), 2.0 / prm[XY_P]]
    return np.ascontiguousarray(np.concatenate([prm, np.stack(derived)]))


@numba.njit(inline="always")
def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(error_model="numpy")
def _derivative(state, const, dt, work):
    """The D term's input: MulticopterPositionControl::set_vehicle_states' BlockDerivative of the velocity,
    low-passed at MPC_VELD_LP."""
    for i in range(state.shape[1]):
        alpha = const[ALPHA_D, i]
        work[W_DX, i] = alpha * (state[S_VEL, i] - state[S_PREV, i]) / dt + (1.0 - alpha) * state[S_VD, i]
        work[W_DY, i] = (
            alpha * (state[S_VEL + 1, i] - state[S_PREV + 1, i]) / dt + (1.0 - alpha) * state[S_VD + 1, i]
        )
        work[W_DZ, i] = (
            alpha * (state[S_VEL + 2, i] - state[S_PREV + 2, i]) / dt + (1.0 - alpha) * state[S_VD + 2, i]
        )


@numba.njit(error_model="numpy")
def _velocity_error(state, setpoint, const, work):
    """PositionControl::_positionControl with a velocity setpoint only: ControlMath::constrainXY to
    MPC_XY_VEL_MAX, the vertical to MPC_Z_VEL_MAX_UP/DN; the velocity error."""
    for i in range(state.shape[1]):
        sx, sy, sz = setpoint[U_SP, i], setpoint[U_SP + 1, i], setpoint[U_SP + 2, i]
        speed = math.sqrt(sx * sx + sy * sy)
        if speed > const[XY_VEL_MAX, i]:
            scale = const[XY_VEL_MAX, i] / speed
            sx *= scale
            sy *= scale
        sz = min(max(sz, -const[Z_VEL_UP, i]), const[Z_VEL_DN, i])
        work[W_EX, i] = sx - state[S_VEL, i]
        work[W_EY, i] = sy - state[S_VEL + 1, i]
        work[W_EZ, i] = sz - state[S_VEL + 2, i]
        work[W_SZ, i] = sz


@numba.njit(error_model="numpy")
def _pid(state, const, work):
    """PositionControl::_velocityControl: PID on the velocity error, acceleration setpoint out."""
    for i in range(state.shape[1]):
        work[W_AX, i] = const[XY_P, i] * work[W_EX, i] + state[S_INT, i] - const[XY_D, i] * work[W_DX, i]
        work[W_AY, i] = const[XY_P, i] * work[W_EY, i] + state[S_INT + 1, i] - const[XY_D, i] * work[W_DY, i]
        work[W_AZ, i] = const[Z_P, i] * work[W_EZ, i] + state[S_INT + 2, i] - const[Z_D, i] * work[W_DZ, i]


@numba.njit(error_model="numpy")
def _thrust(const, work):
    """PositionControl::_accelerationControl: body z from (-ax, -ay, g), ControlMath::limitTilt, the
    collective thrust for MPC_THR_HOVER."""
    g = GRAVITY_M_S2
    for i in range(work.shape[1]):
        bx, by, bz = -work[W_AX, i], -work[W_AY, i], g
        norm = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / norm, by / norm, bz / norm
        if bz < const[COS_TILT, i]:
            horizontal = math.sqrt(bx * bx + by * by)
            sin_tilt = const[SIN_TILT, i]
            bx, by, bz = bx / horizontal * sin_tilt, by / horizontal * sin_tilt, const[COS_TILT, i]
        hover = const[THR_HOVER, i]
        collective = min((work[W_AZ, i] * hover / g - hover) / bz, -const[THR_MIN, i])
        work[W_TX, i], work[W_TY, i], work[W_TZ, i] = bx * collective, by * collective, bz * collective


@numba.njit(error_model="numpy")
def _saturation(state, const, dt, work):
    """The thrust limits with their anti-windup: the vertical integrator stops at MPC_THR_MIN/MAX, vertical
    priority keeps MPC_THR_XY_MARG for the horizontal, which gets what is left; the horizontal integrator is
    tracked back by 2 / MPC_XY_VEL_P_ACC times the acceleration the saturation removed."""
    g = GRAVITY_M_S2
    for i in range(work.shape[1]):
        tx, ty, tz, ez = work[W_TX, i], work[W_TY, i], work[W_TZ, i], work[W_EZ, i]
        if (tz >= -const[THR_MIN, i] and ez >= 0.0) or (tz <= -const[THR_MAX, i] and ez <= 0.0):
            ez = 0.0
        txy = math.sqrt(tx * tx + ty * ty)
        kept = min(txy, const[THR_XY_MARG, i])
        tz = max(tz, -math.sqrt(max(const[THR_MAX, i] * const[THR_MAX, i] - kept * kept, 0.0)))
        txy_max = math.sqrt(max(const[THR_MAX, i] * const[THR_MAX, i] - tz * tz, 0.0))
        if txy > txy_max:
            shrink = txy_max / txy
            tx *= shrink
            ty *= shrink
        work[W_UX, i], work[W_UY, i], work[W_UZ, i] = tx, ty, tz
        hover = const[THR_HOVER, i]
        ex = work[W_EX, i] - const[ANTI_WINDUP, i] * (work[W_AX, i] - tx * g / hover)
        ey = work[W_EY, i] - const[ANTI_WINDUP, i] * (work[W_AY, i] - ty * g / hover)
        work[W_IX, i] = state[S_INT, i] + const[XY_I, i] * ex * dt
        work[W_IY, i] = state[S_INT + 1, i] + const[XY_I, i] * ey * dt
        work[W_IZ, i] = min(max(state[S_INT + 2, i] + const[Z_I, i] * ez * dt, -g), g)


@numba.njit(error_model="numpy")
def _acceleration(state, setpoint, const, hover_true, drag_per_s, work):
    """The airframe's acceleration: the thrust axis follows in 1 / MC_ROLL_P, the collective at once;
    thrust -> acceleration by the true hover thrust, gravity, linear drag on the airspeed."""
    g = GRAVITY_M_S2
    lift = g / hover_true
    for i in range(state.shape[1]):
        follow = const[FOLLOW, i]
        fx = state[S_THR, i] + follow * (work[W_UX, i] - state[S_THR, i])
        fy = state[S_THR + 1, i] + follow * (work[W_UY, i] - state[S_THR + 1, i])
        work[W_FX, i], work[W_FY, i] = fx, fy
        work[W_CX, i] = fx * lift - drag_per_s * (state[S_VEL, i] - setpoint[U_AIR, i])
        work[W_CY, i] = fy * lift - drag_per_s * (state[S_VEL + 1, i] - setpoint[U_AIR + 1, i])
        work[W_CZ, i] = work[W_UZ, i] * lift - drag_per_s * (state[S_VEL + 2, i] - setpoint[U_AIR + 2, i]) + g


@numba.njit(error_model="numpy")
def _motion(state, work, dt, out):
    """Velocity and position after the step; ground contact at z = 0: nothing sinks below it."""
    for i in range(state.shape[1]):
        nvx = state[S_VEL, i] + work[W_CX, i] * dt
        nvy = state[S_VEL + 1, i] + work[W_CY, i] * dt
        nvz = state[S_VEL + 2, i] + work[W_CZ, i] * dt
        px = state[S_POS, i] + nvx * dt
        py = state[S_POS + 1, i] + nvy * dt
        pz = state[S_POS + 2, i] + nvz * dt
        grounded = pz >= 0.0 and nvz >= 0.0
        if grounded:
            pz = 0.0
            nvx = nvy = nvz = 0.0
        out[S_POS, i], out[S_POS + 1, i], out[S_POS + 2, i] = px, py, pz
        out[S_VEL, i], out[S_VEL + 1, i], out[S_VEL + 2, i] = nvx, nvy, nvz
        out[S_GROUND, i] = 1.0 if grounded else 0.0


@numba.njit(error_model="numpy")
def _on_ground(state, work, out):
    """What the ground contact changes: no acceleration; with no climb asked, idle motors and the
    integrator reset (MulticopterPositionControl::Run before take-off)."""
    for i in range(state.shape[1]):
        grounded = out[S_GROUND, i] != 0.0
        out[S_ACC, i] = 0.0 if grounded else work[W_CX, i]
        out[S_ACC + 1, i] = 0.0 if grounded else work[W_CY, i]
        out[S_ACC + 2, i] = 0.0 if grounded else work[W_CZ, i]
    for i in range(state.shape[1]):  # (two loops: one is too many arrays for the compiler to vectorise)
        idle = out[S_GROUND, i] != 0.0 and work[W_SZ, i] >= 0.0
        out[S_THR, i] = 0.0 if idle else work[W_FX, i]
        out[S_THR + 1, i] = 0.0 if idle else work[W_FY, i]
        out[S_THR + 2, i] = 0.0 if idle else work[W_UZ, i]
        out[S_INT, i] = 0.0 if idle else work[W_IX, i]
        out[S_INT + 1, i] = 0.0 if idle else work[W_IY, i]
        out[S_INT + 2, i] = 0.0 if idle else work[W_IZ, i]


@numba.njit(error_model="numpy")
def _memory(state, work, out):
    """The controller's memory for the next step: the filtered derivative and its input."""
    for i in range(state.shape[1]):
        out[S_VD, i], out[S_VD + 1, i], out[S_VD + 2, i] = work[W_DX, i], work[W_DY, i], work[W_DZ, i]
        out[S_PREV, i], out[S_PREV + 1, i] = state[S_VEL, i], state[S_VEL + 1, i]
        out[S_PREV + 2, i] = state[S_VEL + 2, i]


@numba.njit(error_model="numpy")
def _yaw_attitude(state, setpoint, const, dt, attitude, out):
    """AttitudeControl::update's yaw: MC_YAW_P on the error plus the feed-forward, within MC_YAWRATE_MAX
    (none on the ground); with ``attitude``, roll and pitch (ZYX Euler angles) that put the body z axis
    along the thrust at the new yaw (level with no thrust), else 0."""
    for i in range(state.shape[1]):
        yaw = state[S_YAW, i]
        rate = setpoint[U_YAW_FF, i]
        if math.isfinite(setpoint[U_YAW_SP, i]):
            rate += const[YAW_P, i] * _wrap_pi(setpoint[U_YAW_SP, i] - yaw)
        limit = const[YAWRATE_MAX_RAD, i]
        rate = 0.0 if out[S_GROUND, i] != 0.0 else min(max(rate, -limit), limit)
        new_yaw = yaw if rate == 0.0 else _wrap_pi(yaw + rate * dt)
        out[S_YAW, i] = new_yaw
        out[S_RATE, i] = rate
        out[S_ROLL, i] = 0.0
        out[S_PITCH, i] = 0.0
        if not attitude:
            continue
        # body z = Rz(yaw) Ry(pitch) Rx(roll) e3 = (cos r sin p, -sin r, cos r cos p) in the yaw frame
        fx, fy, fz = out[S_THR, i], out[S_THR + 1, i], out[S_THR + 2, i]
        magnitude = math.sqrt(fx * fx + fy * fy + fz * fz)
        if magnitude >= 1e-9:
            ux, uy, uz = -fx / magnitude, -fy / magnitude, -fz / magnitude
            c, s = math.cos(new_yaw), math.sin(new_yaw)
            out[S_ROLL, i] = math.asin(min(max(s * ux - c * uy, -1.0), 1.0))
            out[S_PITCH, i] = math.atan2(c * ux + s * uy, uz)


_C2 = numba.float64[:, ::1]


@numba.njit(
    numba.void(_C2, _C2, _C2, numba.float64, numba.float64, numba.float64, numba.boolean, _C2, _C2),
    cache=True,
    error_model="numpy",
)
def advance_blocks(state, setpoint, const, hover_true, drag_per_s, dt, attitude, out, work):
    """One step of ``dt`` for every vehicle (column): ``out`` (a block distinct from ``state``) gets the
    state after it. ``work`` (WORK_ROWS, n) is scratch; ``attitude`` False leaves roll and pitch at 0 (the
    simulator does not read them)."""
    _derivative(state, const, dt, work)
    _velocity_error(state, setpoint, const, work)
    _pid(state, const, work)
    _thrust(const, work)
    _saturation(state, const, dt, work)
    _acceleration(state, setpoint, const, hover_true, drag_per_s, work)
    _motion(state, work, dt, out)
    _on_ground(state, work, out)
    _memory(state, work, out)
    _yaw_attitude(state, setpoint, const, dt, attitude, out)


@numba.njit(
    numba.int64(
        _C2, _C2, _C2, _C2, numba.float64, numba.float64, numba.float64, numba.int64, numba.boolean, _C2,
        numba.float64[::1],
    ),
    cache=True,
    error_model="numpy",
)
def fly_blocks(
    state, spare, setpoint, const, hover_true, drag_per_s, dt, substeps, attitude, work, pair_gap_sq
):
    """``substeps`` steps of ``dt`` holding the setpoints, alternating between the blocks ``state`` (the
    state now) and ``spare``; returns 0 when the state after is in ``state``, 1 when in ``spare``. With
    ``pair_gap_sq`` of length n / 2 the columns are pairs (2 j, 2 j + 1) and ``pair_gap_sq[j]`` gets the
    least squared distance between the pair after each step (NaN propagates, as ``np.minimum`` does)."""
    pairs = pair_gap_sq.shape[0]
    pair_gap_sq[:] = math.inf
    blocks = (state, spare)
    now = 0
    for _ in range(substeps):
        before, after = blocks[now], blocks[1 - now]
        advance_blocks(before, setpoint, const, hover_true, drag_per_s, dt, attitude, after, work)
        now = 1 - now
        for j in range(pairs):
            dx = after[S_POS, 2 * j] - after[S_POS, 2 * j + 1]
            dy = after[S_POS + 1, 2 * j] - after[S_POS + 1, 2 * j + 1]
            dz = after[S_POS + 2, 2 * j] - after[S_POS + 2, 2 * j + 1]
            gap_sq = dx * dx + dy * dy + dz * dz
            if gap_sq < pair_gap_sq[j] or math.isnan(gap_sq):
                pair_gap_sq[j] = gap_sq
    return now
