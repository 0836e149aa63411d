"""The mock vehicle's airframe: the shared multicopter model (``sitl.multicopter``) as a batch of one.

The mock's commander says what velocity (and yaw) to fly; :func:`step_powered` flies it through PX4's
velocity controller and the quadrotor airframe of ``sitl.multicopter.model`` (the same code ``guardian sim``
runs over thousands of vehicles), so the mock answers a velocity step as PX4 does: the PID of
``PositionControl::_velocityControl`` with MPC_XY_VEL_P/I/D_ACC, no MPC_ACC_HOR cap in OFFBOARD (the tilt
limit MPC_TILTMAX_AIR bounds the acceleration), the thrust axis lagging by 1 / MC_ROLL_P, yaw at MC_YAW_P
within MC_YAWRATE_MAX. :class:`AirframeState` is what the rest of the mock reads (position, velocity,
attitude, ground contact); it carries the model's state (controller memory) along in ``model``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sitl.multicopter import model as mc
from sitl.multicopter.params import PX4_MC_PARAMS, MulticopterParams

GRAVITY_M_S2 = mc.GRAVITY_M_S2


@functools.lru_cache(maxsize=64)
def _cached_params(items: tuple[tuple[str, float], ...]) -> MulticopterParams:
    return MulticopterParams.from_px4(dict(items))


@dataclass(frozen=True)
class FlightLimits:
    """The vehicle's PX4 velocity-controller parameters and its physical airframe."""

    px4: MulticopterParams = field(default_factory=MulticopterParams.from_px4)
    airframe: mc.Airframe = mc.DEFAULT_AIRFRAME

    @staticmethod
    def from_px4(values: Mapping[str, float], airframe: mc.Airframe = mc.DEFAULT_AIRFRAME) -> FlightLimits:
        """From a vehicle's parameter values: the names the model knows are taken, the rest ignored."""
        items = tuple(sorted((n, float(v)) for n, v in values.items() if n in PX4_MC_PARAMS))
        return FlightLimits(_cached_params(items), airframe)

    @property
    def xy_speed_max_m_s(self) -> float:
        return float(self.px4.MPC_XY_VEL_MAX)

    @property
    def z_speed_max_up_m_s(self) -> float:
        return float(self.px4.MPC_Z_VEL_MAX_UP)

    @property
    def z_speed_max_down_m_s(self) -> float:
        return float(self.px4.MPC_Z_VEL_MAX_DN)

    @property
    def yaw_rate_max_rad_s(self) -> float:
        return math.radians(float(self.px4.MC_YAWRATE_MAX))


@dataclass(frozen=True)
class VelocityCommand:
    """What the position/velocity controller asks of the airframe: NED velocity and a yaw (None: keep)."""

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class Wind:
    """Mean wind (NED velocity of the air), gusts (Gauss-Markov, per axis), attitude noise; all optional."""

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0
    gust_correlation_s: float = 2.0
    attitude_noise_rad: float = 0.0

    def air(self) -> mc.Wind:
        return mc.Wind(self.velocity_ned_m_s, self.gust_sigma_m_s, self.gust_correlation_s)


@dataclass(frozen=True)
class AirframeState:
    """True kinematic state, local NED about home (z down, ground at z = 0). ``model``: the multicopter
    model's state (None: at rest, hovering or idle on the ground, as the fields say)."""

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
    model: mc.MulticopterState | None = field(default=None, repr=False, compare=False)


def _model_state(state: AirframeState, limits: FlightLimits) -> mc.MulticopterState:
    if state.model is not None:
        return state.model
    fresh = mc.make_state(
        np.asarray(state.position_ned_m, dtype=float)[None], limits.px4, limits.airframe, state.yaw_rad,
        np.array([state.on_ground]),
    )
    velocity = np.asarray(state.velocity_ned_m_s, dtype=float)[None]
    return mc.MulticopterState(
        **{**fresh.__dict__, "velocity_ned_m_s": velocity.copy(), "previous_velocity_ned_m_s": velocity}
    )


def _airframe_state(
    before: AirframeState, after: mc.MulticopterState, dt_s: float, noise: tuple[float, float] = (0.0, 0.0)
) -> AirframeState:
    roll, pitch = float(after.roll_rad[0]), float(after.pitch_rad[0])
    on_ground = bool(after.on_ground[0])
    if not on_ground:
        roll, pitch = roll + noise[0], pitch + noise[1]
    return AirframeState(
        position_ned_m=after.position_ned_m[0].copy(),
        velocity_ned_m_s=after.velocity_ned_m_s[0].copy(),
        acceleration_ned_m_s2=after.acceleration_ned_m_s2[0].copy(),
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=float(after.yaw_rad[0]),
        roll_rate_rad_s=(roll - before.roll_rad) / dt_s,
        pitch_rate_rad_s=(pitch - before.pitch_rad) / dt_s,
        yaw_rate_rad_s=float(after.yaw_rate_rad_s[0]),
        on_ground=on_ground,
        model=after,
    )


def step_powered(
    state: AirframeState,
    command: VelocityCommand,
    limits: FlightLimits,
    dt_s: float,
    wind: Wind | None = None,
    rng: np.random.Generator | None = None,
) -> AirframeState:
    """Advance ``dt_s`` (<= ``sitl.multicopter.model.MAX_STEP_S``) with motors running, tracking ``command``
    through PX4's velocity controller (``sitl.multicopter.model.step``)."""
    before = _model_state(state, limits)
    after = mc.step(
        before,
        np.asarray(command.velocity_ned_m_s, dtype=float)[None],
        limits.px4,
        dt_s,
        yaw_sp_rad=command.yaw_rad,
        yawspeed_sp_rad_s=command.yaw_rate_rad_s,
        airframe=limits.airframe,
        wind=None if wind is None else wind.air(),
        rng=rng,
    )
    noise = (0.0, 0.0)
    if wind is not None and wind.attitude_noise_rad > 0.0 and rng is not None:
        sigma = wind.attitude_noise_rad
        noise = (float(rng.normal(0.0, sigma)), float(rng.normal(0.0, sigma)))
    return _airframe_state(state, after, dt_s, noise)


def step_unpowered(state: AirframeState, dt_s: float, limits: FlightLimits | None = None) -> AirframeState:
    """Advance ``dt_s`` with motors stopped: free fall with drag, at rest once on the ground."""
    limits = limits or FlightLimits()
    after = mc.step_unpowered(_model_state(state, limits), dt_s, limits.airframe)
    return _airframe_state(state, after, dt_s)
