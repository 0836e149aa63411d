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

from sitl.multicopter.kernel import fly_vehicles, step_constants, step_vehicles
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


def _as_rows(a: np.ndarray | float, full: tuple[int, ...], last: tuple[int, ...]) -> np.ndarray:
    """An input as the compiled step takes it: float64, C order, writable, one row per vehicle (a view of
    ``a`` when it is one already)."""
    a = np.asarray(a, dtype=np.float64)
    if a.shape != full or not (a.flags.writeable and a.flags.c_contiguous):
        a = np.array(np.broadcast_to(a, full))
    return a.reshape((-1, *last))


def _column(a: np.ndarray | float | None, shape: tuple[int, ...], fill: float) -> np.ndarray:
    """A per-vehicle scalar input (yaw, yaw rate) as one float64 value per vehicle; None: ``fill``."""
    if a is None or isinstance(a, int | float):
        return np.full(math.prod(shape), fill if a is None else float(a))
    return _as_rows(a, shape, ())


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
    motors running (the module docstring; compiled in ``sitl.multicopter.kernel.step_vehicles``).
    ``yaw_sp_rad`` NaN or None holds the current yaw (PositionControl::update); a yaw-rate setpoint is a
    feed-forward. Gusts need ``rng``. ``attitude=False`` skips roll and pitch (left at 0)."""
    shape = state.yaw_rad.shape
    n = math.prod(shape)
    vec = (*shape, 3)

    def rows(a: np.ndarray) -> np.ndarray:  # the state's own arrays (this module makes them C-ordered)
        return np.ascontiguousarray(a, dtype=np.float64).reshape(n, 3)

    gust = state.gust_ned_m_s
    air_offset = np.zeros((n, 3))
    if wind is not None:
        gust = _next_gust(gust, wind, dt_s, rng)
        air_offset = _as_rows(np.asarray(wind.velocity_ned_m_s, dtype=float) + gust, vec, (3,))
    out = step_vehicles(
        rows(state.position_ned_m),
        rows(state.velocity_ned_m_s),
        rows(state.thrust_ned),
        rows(state.velocity_integral_m_s2),
        rows(state.velocity_derivative_m_s2),
        rows(state.previous_velocity_ned_m_s),
        air_offset,
        np.ascontiguousarray(state.yaw_rad, dtype=np.float64).reshape(n),
        _as_rows(velocity_sp_ned_m_s, vec, (3,)),
        _column(yaw_sp_rad, shape, math.nan),
        _column(yawspeed_sp_rad_s, shape, 0.0),
        params.packed(shape),
        params.derived(shape, float(dt_s), step_constants),
        airframe.hover_thrust,
        airframe.drag_n_per_m_s / airframe.mass_kg,
        float(dt_s),
        attitude,
    )
    position, velocity, accel, thrust, integral, vel_dot, yaw, yaw_rate, grounded, roll, pitch = out
    return MulticopterState(
        position_ned_m=position.reshape(vec),
        velocity_ned_m_s=velocity.reshape(vec),
        acceleration_ned_m_s2=accel.reshape(vec),
        thrust_ned=thrust.reshape(vec),
        velocity_integral_m_s2=integral.reshape(vec),
        velocity_derivative_m_s2=vel_dot.reshape(vec),
        previous_velocity_ned_m_s=state.velocity_ned_m_s,
        gust_ned_m_s=gust,
        yaw_rad=yaw.reshape(shape),
        yaw_rate_rad_s=yaw_rate.reshape(shape),
        on_ground=grounded.reshape(shape),
        roll_rad=roll.reshape(shape),
        pitch_rad=pitch.reshape(shape),
    )


@dataclass
class MulticopterFleet:
    """A batch of vehicles flown in place, for a loop that steps thousands of them (``guardian sim``).

    ``state`` holds this fleet's own C-ordered float64 copies of a :class:`MulticopterState`'s arrays;
    :meth:`fly` updates them without allocating (the scratch inputs are made once), so the arrays of
    ``state`` are the fleet's current state: copy what must outlive the next :meth:`fly`. The maths is
    :func:`step`'s (the same compiled row step, ``sitl.multicopter.kernel``): ``fly(v, params, dt, k)``
    leaves exactly the state ``k`` calls of ``step(state, v, params, dt)`` return."""

    state: MulticopterState
    _scratch: dict = field(default_factory=dict, init=False, repr=False)

    @staticmethod
    def of(state: MulticopterState) -> MulticopterFleet:
        """A fleet starting at ``state`` (copied: the fleet never writes into the caller's arrays)."""
        own = {
            f.name: np.array(
                getattr(state, f.name), dtype=bool if f.name == "on_ground" else np.float64, order="C"
            )
            for f in dataclasses.fields(state)
        }
        return MulticopterFleet(MulticopterState(**own))

    def _scratch_array(self, key: str, shape: tuple[int, ...], fill: float) -> np.ndarray:
        found = self._scratch.get(key)
        if found is None:
            found = self._scratch[key] = np.full(shape, fill)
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
        st = self.state
        shape = st.yaw_rad.shape
        n = math.prod(shape)
        vec = (*shape, 3)
        if pair_gap and (len(shape) != 2 or shape[1] != 2):
            raise ValueError(f"pair_gap needs a batch shape (B, 2), not {shape}")
        gap_sq = self._scratch_array(f"gap {pair_gap}", (shape[0] if pair_gap else 0,), math.inf)
        yaw_sp = (
            self._scratch_array("nan", (n,), math.nan) if yaw_sp_rad is None
            else _column(yaw_sp_rad, shape, math.nan)
        )
        yaw_ff = (
            self._scratch_array("zero", (n,), 0.0) if yawspeed_sp_rad_s is None
            else _column(yawspeed_sp_rad_s, shape, 0.0)
        )
        gusty = wind is not None and wind.gust_sigma_m_s > 0.0
        air_offset = self._scratch_array("still air", (n, 3), 0.0)
        if wind is not None and not gusty:
            air_offset = _as_rows(np.asarray(wind.velocity_ned_m_s, dtype=float) + st.gust_ned_m_s, vec, (3,))
        arrays = (
            *(a.reshape(n, 3) for a in (
                st.position_ned_m, st.velocity_ned_m_s, st.acceleration_ned_m_s2, st.thrust_ned,
                st.velocity_integral_m_s2, st.velocity_derivative_m_s2, st.previous_velocity_ned_m_s,
            )),
            *(a.reshape(n) for a in (st.yaw_rad, st.yaw_rate_rad_s, st.on_ground, st.roll_rad, st.pitch_rad)),
        )
        setpoints = (_as_rows(velocity_sp_ned_m_s, vec, (3,)), yaw_sp, yaw_ff)
        constants = (
            params.packed(shape),
            params.derived(shape, float(dt_s), step_constants),
            airframe.hover_thrust,
            airframe.drag_n_per_m_s / airframe.mass_kg,
            float(dt_s),
        )
        if not gusty:  # every substep in one compiled call
            fly_vehicles(*arrays, air_offset, *setpoints, *constants, int(substeps), attitude, gap_sq)
            return gap_sq.copy() if pair_gap else None
        least = np.full(shape[0] if pair_gap else 0, math.inf)
        for _ in range(substeps):  # the gust moves between substeps (drawn in Python, as step() does)
            st.gust_ned_m_s[...] = _next_gust(st.gust_ned_m_s, wind, dt_s, rng)
            air_offset = _as_rows(np.asarray(wind.velocity_ned_m_s, dtype=float) + st.gust_ned_m_s, vec, (3,))
            fly_vehicles(*arrays, air_offset, *setpoints, *constants, 1, attitude, gap_sq)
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
