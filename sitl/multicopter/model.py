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
from dataclasses import dataclass, field

import numpy as np

from sitl.multicopter.kernel import (
    S_ACC,
    S_GROUND,
    S_INT,
    S_PITCH,
    S_POS,
    S_PREV,
    S_RATE,
    S_ROLL,
    S_THR,
    S_VD,
    S_VEL,
    S_YAW,
    SETPOINT_ROWS,
    STATE_ROWS,
    U_AIR,
    U_SP,
    U_YAW_FF,
    U_YAW_SP,
    WORK_ROWS,
    advance_blocks,
    constant_rows,
    fly_blocks,
)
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
    roll_rad: np.ndarray  # S: roll and pitch (ZYX Euler) of the thrust axis at the yaw; level with no thrust
    pitch_rad: np.ndarray  # S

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
    airframe: Airframe = DEFAULT_AIRFRAME,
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
        roll_rad=np.zeros(shape),
        pitch_rad=np.zeros(shape),
    )


# the fields of MulticopterState in the kernel's state block (one column per vehicle; the gust stays out)
_VECTOR_ROWS = (
    ("position_ned_m", S_POS),
    ("velocity_ned_m_s", S_VEL),
    ("acceleration_ned_m_s2", S_ACC),
    ("thrust_ned", S_THR),
    ("velocity_integral_m_s2", S_INT),
    ("velocity_derivative_m_s2", S_VD),
    ("previous_velocity_ned_m_s", S_PREV),
)
_SCALAR_ROWS = (
    ("yaw_rad", S_YAW), ("yaw_rate_rad_s", S_RATE), ("on_ground", S_GROUND), ("roll_rad", S_ROLL),
    ("pitch_rad", S_PITCH),
)


def _state_block(state: MulticopterState) -> np.ndarray:
    """The state as the kernel's block (STATE_ROWS, n), one column per vehicle (a copy)."""
    shape = state.batch_shape
    n = math.prod(shape)
    block = np.empty((STATE_ROWS, n))
    by_vehicle = block.T  # (n, STATE_ROWS), a view
    flat = len(shape) == 1  # (per-call cost matters: the mock steps one vehicle at a time)
    for name, row in _VECTOR_ROWS:
        values = getattr(state, name)
        by_vehicle[:, row : row + 3] = values if flat else values.reshape(n, 3)
    for name, row in _SCALAR_ROWS:
        values = getattr(state, name)
        block[row] = values if flat else values.reshape(n)
    return block


def _block_state(block: np.ndarray, shape: tuple[int, ...], gust_ned_m_s: np.ndarray) -> MulticopterState:
    """The state in a kernel block as a :class:`MulticopterState` of batch shape ``shape``: views of the
    block (but ``on_ground``, a bool copy) and ``gust_ned_m_s``."""
    by_vehicle = block.T
    if len(shape) == 1:
        fields = {name: by_vehicle[:, row : row + 3] for name, row in _VECTOR_ROWS}
        fields.update({name: block[row] for name, row in _SCALAR_ROWS})
    else:
        vec = (*shape, 3)
        fields = {name: by_vehicle[:, row : row + 3].reshape(vec) for name, row in _VECTOR_ROWS}
        fields.update({name: block[row].reshape(shape) for name, row in _SCALAR_ROWS})
    fields["on_ground"] = fields["on_ground"] != 0.0
    return MulticopterState(**fields, gust_ned_m_s=gust_ned_m_s)


def _fill_setpoints(
    block: np.ndarray,
    shape: tuple[int, ...],
    velocity_sp_ned_m_s: np.ndarray,
    yaw_sp_rad: np.ndarray | float | None,
    yawspeed_sp_rad_s: np.ndarray | float | None,
) -> None:
    """The kernel's setpoint rows of ``block`` (SETPOINT_ROWS, n), broadcast to the batch; a yaw setpoint
    None or NaN holds the yaw, a yaw-rate None is 0 (the air rows are the caller's)."""
    n = math.prod(shape)
    velocity = np.asarray(velocity_sp_ned_m_s, dtype=np.float64)
    if velocity.shape != (*shape, 3):
        velocity = np.broadcast_to(velocity, (*shape, 3))
    block.T[:, U_SP : U_SP + 3] = velocity.reshape(n, 3)
    for row, value, fill in ((U_YAW_SP, yaw_sp_rad, math.nan), (U_YAW_FF, yawspeed_sp_rad_s, 0.0)):
        if value is None:
            block[row] = fill
        elif isinstance(value, int | float):
            block[row] = value
        else:
            block[row] = np.broadcast_to(np.asarray(value, dtype=np.float64), shape).reshape(n)


def _next_gust(
    gust_ned_m_s: np.ndarray, wind: Wind, dt_s: float, rng: np.random.Generator | None
) -> np.ndarray:
    """The gust velocity ``dt_s`` later (first-order Gauss-Markov; unchanged without gusts)."""
    if wind.gust_sigma_m_s <= 0.0:
        return gust_ned_m_s
    if rng is None:
        raise ValueError("gusts need a random generator (rng)")
    keep = math.exp(-dt_s / wind.gust_correlation_s)
    noise = rng.standard_normal(gust_ned_m_s.shape)
    return keep * gust_ned_m_s + wind.gust_sigma_m_s * math.sqrt(1.0 - keep * keep) * noise


def _air_rows(block: np.ndarray, n: int, wind: Wind | None, gust_ned_m_s: np.ndarray) -> None:
    """The air velocity offset (wind + gust) into the setpoint block's air rows."""
    if wind is None:
        block[U_AIR : U_AIR + 3] = 0.0
    else:
        air = np.asarray(wind.velocity_ned_m_s, dtype=np.float64) + gust_ned_m_s
        block[U_AIR : U_AIR + 3] = np.broadcast_to(air, gust_ned_m_s.shape).reshape(n, 3).T


def step(
    state: MulticopterState,
    velocity_sp_ned_m_s: np.ndarray,
    params: MulticopterParams,
    dt_s: float,
    *,
    yaw_sp_rad: np.ndarray | float | None = None,
    yawspeed_sp_rad_s: np.ndarray | float | None = None,
    airframe: Airframe = DEFAULT_AIRFRAME,
    wind: Wind | None = None,
    rng: np.random.Generator | None = None,
    attitude: bool = True,
) -> MulticopterState:
    """Advance every vehicle ``dt_s`` (<= :data:`MAX_STEP_S`) flying ``velocity_sp_ned_m_s`` (S + (3,)) with
    motors running (the module docstring; compiled in ``sitl.multicopter.kernel.advance_blocks``).
    ``yaw_sp_rad`` NaN or None holds the current yaw (PositionControl::update); a yaw-rate setpoint is a
    feed-forward. Gusts need ``rng``. ``attitude=False`` skips roll and pitch (left at 0). The arrays of
    the state returned are views of one new block."""
    shape = state.yaw_rad.shape
    n = math.prod(shape)
    gust = state.gust_ned_m_s if wind is None else _next_gust(state.gust_ned_m_s, wind, dt_s, rng)
    setpoint = np.empty((SETPOINT_ROWS, n))
    _fill_setpoints(setpoint, shape, velocity_sp_ned_m_s, yaw_sp_rad, yawspeed_sp_rad_s)
    _air_rows(setpoint, n, wind, gust)
    out = np.empty((STATE_ROWS, n))
    advance_blocks(
        _state_block(state),
        setpoint,
        params.derived(shape, float(dt_s), constant_rows),
        airframe.hover_thrust,
        airframe.drag_n_per_m_s / airframe.mass_kg,
        float(dt_s),
        attitude,
        out,
        np.empty((WORK_ROWS, n)),
    )
    return _block_state(out, shape, gust)


@dataclass
class MulticopterFleet:
    """A batch of vehicles flown in place, for a loop that steps thousands of them (``guardian sim``).

    The fleet keeps its state in two preallocated kernel blocks (``sitl.multicopter.kernel``) and steps
    from one into the other, so :meth:`fly` allocates nothing per substep. The maths is :func:`step`'s (the
    same compiled ``advance_blocks``): ``fly(v, params, dt, k)`` leaves exactly the state ``k`` calls of
    ``step(state, v, params, dt)`` return, bit for bit."""

    blocks: tuple[np.ndarray, np.ndarray]  # the state block and a spare, (STATE_ROWS, n) each
    batch_shape: tuple[int, ...]
    gust_ned_m_s: np.ndarray  # S + (3,), owned
    current: int = 0  # which of ``blocks`` holds the state now
    _scratch: dict = field(default_factory=dict, init=False, repr=False)

    @staticmethod
    def of(state: MulticopterState) -> MulticopterFleet:
        """A fleet starting at ``state`` (copied: the fleet never writes into the caller's arrays)."""
        block = _state_block(state)
        gust = np.array(np.broadcast_to(state.gust_ned_m_s, (*state.batch_shape, 3)), dtype=np.float64)
        return MulticopterFleet((block, np.empty_like(block)), state.batch_shape, gust)

    @property
    def state(self) -> MulticopterState:
        """The state now: views of the fleet's block, valid until the next :meth:`fly` (copy to keep)."""
        return _block_state(self.blocks[self.current], self.batch_shape, self.gust_ned_m_s)

    @property
    def position_ned_m(self) -> np.ndarray:
        """S + (3,): a view, valid until the next :meth:`fly`."""
        block = self.blocks[self.current]
        return block[S_POS : S_POS + 3].T.reshape((*self.batch_shape, 3))

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        """S + (3,): the flown velocity (what the safety filter's step 4a is given); a view, valid until
        the next :meth:`fly`."""
        block = self.blocks[self.current]
        return block[S_VEL : S_VEL + 3].T.reshape((*self.batch_shape, 3))

    def _scratch_array(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        found = self._scratch.get(key)
        if found is None:
            found = self._scratch[key] = np.empty(shape)
        return found

    def fly(
        self,
        velocity_sp_ned_m_s: np.ndarray,
        params: MulticopterParams,
        dt_s: float,
        substeps: int = 1,
        *,
        yaw_sp_rad: np.ndarray | float | None = None,
        yawspeed_sp_rad_s: np.ndarray | float | None = None,
        airframe: Airframe = DEFAULT_AIRFRAME,
        wind: Wind | None = None,
        rng: np.random.Generator | None = None,
        attitude: bool = True,
        pair_gap: bool = False,
    ) -> np.ndarray | None:
        """``substeps`` calls of :func:`step` with these arguments (the setpoints held), in place. With
        ``pair_gap`` (batch shape ``(B, 2)``: two vehicles a run) returns the least squared distance
        between the two vehicles of each run after each substep, shape ``(B,)``; else None. Gusts draw
        from ``rng`` once a substep, as :func:`step` does."""
        shape = self.batch_shape
        n = math.prod(shape)
        if pair_gap and (len(shape) != 2 or shape[1] != 2):
            raise ValueError(f"pair_gap needs a batch shape (B, 2), not {shape}")
        gap_sq = self._scratch_array(f"gap {pair_gap}", (shape[0] if pair_gap else 0,))
        setpoint = self._scratch_array("setpoint", (SETPOINT_ROWS, n))
        work = self._scratch_array("work", (WORK_ROWS, n))
        _fill_setpoints(setpoint, shape, velocity_sp_ned_m_s, yaw_sp_rad, yawspeed_sp_rad_s)
        constants = (
            params.derived(shape, float(dt_s), constant_rows),
            airframe.hover_thrust,
            airframe.drag_n_per_m_s / airframe.mass_kg,
            float(dt_s),
        )
        state, spare = self.blocks[self.current], self.blocks[1 - self.current]
        if wind is None or wind.gust_sigma_m_s <= 0.0:  # every substep in one compiled call
            _air_rows(setpoint, n, wind, self.gust_ned_m_s)
            if fly_blocks(state, spare, setpoint, *constants, int(substeps), attitude, work, gap_sq) == 1:
                self.current = 1 - self.current
            return gap_sq.copy() if pair_gap else None
        least = np.full(gap_sq.shape, math.inf)
        for _ in range(int(substeps)):  # the gust moves between substeps (drawn in Python, as step() does)
            self.gust_ned_m_s[...] = _next_gust(self.gust_ned_m_s, wind, dt_s, rng)
            _air_rows(setpoint, n, wind, self.gust_ned_m_s)
            state, spare = self.blocks[self.current], self.blocks[1 - self.current]
            if fly_blocks(state, spare, setpoint, *constants, 1, attitude, work, gap_sq) == 1:
                self.current = 1 - self.current
            least = np.minimum(least, gap_sq)
        return least if pair_gap else None


def step_unpowered(
    state: MulticopterState, dt_s: float, airframe: Airframe = DEFAULT_AIRFRAME
) -> MulticopterState:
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


def velocity_step_lag_s(
    params: MulticopterParams,
    airframe: Airframe = DEFAULT_AIRFRAME,
    dt_s: float = 0.005,
    horizon_s: float = 15.0,
) -> float:
    """How late the vehicle follows a velocity setpoint, in seconds: after a small horizontal velocity step
    (no saturation) the most its position falls behind an ideal vehicle's, per m/s of the step,
    ``max_t integral_0^t (1 - v / v_step)``. A first-order lag of time constant tau gives tau; PX4's PID
    with its overshoot gives the lag at the moment the position deficit peaks. What
    ``safety.velocity_lag_s`` stands for (companion.core.safety)."""
    step_m_s = 0.1
    state = make_state(np.array([[0.0, 0.0, -100.0]]), params, airframe, on_ground=False)
    command = np.array([[step_m_s, 0.0, 0.0]])
    deficit_s, worst_s = 0.0, 0.0
    for _ in range(round(horizon_s / dt_s)):
        state = step(state, command, params, dt_s, airframe=airframe)
        deficit_s += (1.0 - float(state.velocity_ned_m_s[0, 0]) / step_m_s) * dt_s
        worst_s = max(worst_s, deficit_s)
    return worst_s


__all__ = [
    "DEFAULT_AIRFRAME",
    "GRAVITY_M_S2",
    "MAX_STEP_S",
    "Airframe",
    "MulticopterFleet",
    "MulticopterState",
    "Wind",
    "make_state",
    "step",
    "step_unpowered",
    "velocity_step_lag_s",
]
