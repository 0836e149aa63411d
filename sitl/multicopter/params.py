"""PX4 multicopter parameters the flight model follows: names, PX4 defaults and ranges (pure).

Defaults and ranges are PX4's, read from its parameter definitions:
``src/modules/mc_pos_control/multicopter_position_control_gain_params.yaml`` (MPC_*_VEL_*_ACC),
``multicopter_position_control_limits_params.yaml`` (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN, MPC_TILTMAX_AIR,
MPC_THR_MIN/MAX), ``multicopter_position_control_params.yaml`` (MPC_THR_HOVER, MPC_THR_XY_MARG, MPC_VELD_LP)
and ``src/modules/mc_att_control/mc_att_control_params.c`` (MC_ROLL_P, MC_YAW_P, MC_YAWRATE_MAX).

MPC_ACC_HOR is deliberately absent: in OFFBOARD the trajectory setpoint goes to ``PositionControl`` as it is
(``MulticopterPositionControl::Run`` copies ``trajectory_setpoint``; MPC_ACC_HOR only shapes the flight
tasks' setpoints in the position and auto modes), so the acceleration is bounded by the tilt limit alone.

A value set by name is checked here: an unknown name is refused with the nearest known names, a value out of
range with the parameter's range. :class:`MulticopterParams` holds one array per parameter, so one batch can
carry a different value per vehicle (:func:`stack_params`).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np


class ParamError(ValueError):
    """A PX4 parameter name or value the model refuses; the message names both."""


@dataclass(frozen=True)
class Px4Param:
    """One PX4 parameter: default, closed range, unit (PX4's own)."""

    default: float
    minimum: float
    maximum: float
    unit: str
    meaning: str


PX4_MC_PARAMS: dict[str, Px4Param] = {
    # velocity PID, acceleration per velocity error (multicopter_position_control_gain_params.yaml)
    "MPC_XY_VEL_P_ACC": Px4Param(1.8, 1.2, 5.0, "(m/s^2)/(m/s)", "horizontal velocity P"),
    "MPC_XY_VEL_I_ACC": Px4Param(0.4, 0.0, 60.0, "(m/s^2)/m", "horizontal velocity I"),
    "MPC_XY_VEL_D_ACC": Px4Param(0.2, 0.1, 2.0, "(m/s^2)/(m/s^2)", "horizontal velocity D"),
    "MPC_Z_VEL_P_ACC": Px4Param(4.0, 2.0, 15.0, "(m/s^2)/(m/s)", "vertical velocity P"),
    "MPC_Z_VEL_I_ACC": Px4Param(2.0, 0.2, 3.0, "(m/s^2)/m", "vertical velocity I"),
    "MPC_Z_VEL_D_ACC": Px4Param(0.0, 0.0, 2.0, "(m/s^2)/(m/s^2)", "vertical velocity D"),
    # speed, tilt and thrust limits (multicopter_position_control_limits_params.yaml)
    "MPC_XY_VEL_MAX": Px4Param(12.0, 0.0, 20.0, "m/s", "horizontal speed limit"),
    "MPC_Z_VEL_MAX_UP": Px4Param(3.0, 0.5, 8.0, "m/s", "climb speed limit"),
    "MPC_Z_VEL_MAX_DN": Px4Param(1.5, 0.5, 4.0, "m/s", "descent speed limit"),
    "MPC_TILTMAX_AIR": Px4Param(45.0, 20.0, 89.0, "deg", "tilt limit in the air"),
    "MPC_THR_MIN": Px4Param(0.12, 0.05, 0.5, "norm", "least collective thrust"),
    "MPC_THR_MAX": Px4Param(1.0, 0.0, 1.0, "norm", "largest collective thrust"),
    # hover thrust, thrust margin, D-term filter (multicopter_position_control_params.yaml)
    "MPC_THR_HOVER": Px4Param(0.5, 0.1, 0.8, "norm", "thrust that hovers (the controller's belief)"),
    "MPC_THR_XY_MARG": Px4Param(0.3, 0.0, 0.5, "norm", "horizontal thrust kept when vertical saturates"),
    "MPC_VELD_LP": Px4Param(5.0, 0.0, 50.0, "Hz", "low-pass of the velocity derivative (D term); 0 = off"),
    # attitude loop (mc_att_control_params.c)
    "MC_ROLL_P": Px4Param(6.5, 0.0, 12.0, "1/s", "attitude P: the thrust axis follows in 1/MC_ROLL_P"),
    "MC_YAW_P": Px4Param(2.8, 0.0, 5.0, "1/s", "yaw P"),
    "MC_YAWRATE_MAX": Px4Param(200.0, 0.0, 1800.0, "deg/s", "yaw rate limit"),
}


@dataclass(frozen=True)
class MulticopterParams:
    """PX4's parameters by their names, one array each (0-d: the same for every vehicle, or per vehicle).

    ``from_px4`` builds it from name -> value overrides on top of PX4's defaults; ``stack_params`` joins one
    per vehicle into a batch."""

    MPC_XY_VEL_P_ACC: np.ndarray
    MPC_XY_VEL_I_ACC: np.ndarray
    MPC_XY_VEL_D_ACC: np.ndarray
    MPC_Z_VEL_P_ACC: np.ndarray
    MPC_Z_VEL_I_ACC: np.ndarray
    MPC_Z_VEL_D_ACC: np.ndarray
    MPC_XY_VEL_MAX: np.ndarray
    MPC_Z_VEL_MAX_UP: np.ndarray
    MPC_Z_VEL_MAX_DN: np.ndarray
    MPC_TILTMAX_AIR: np.ndarray
    MPC_THR_MIN: np.ndarray
    MPC_THR_MAX: np.ndarray
    MPC_THR_HOVER: np.ndarray
    MPC_THR_XY_MARG: np.ndarray
    MPC_VELD_LP: np.ndarray
    MC_ROLL_P: np.ndarray
    MC_YAW_P: np.ndarray
    MC_YAWRATE_MAX: np.ndarray
    _packed: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # computed once

    @staticmethod
    def from_px4(overrides: Mapping[str, float] | None = None, where: str = "") -> MulticopterParams:
        """PX4's defaults with ``overrides`` (checked by :func:`check_px4_param`); ``where`` prefixes errors
        (e.g. ``"sim.px4."``)."""
        values = {name: spec.default for name, spec in PX4_MC_PARAMS.items()}
        for name, value in (overrides or {}).items():
            values[name] = check_px4_param(name, value, where)
        return MulticopterParams(**{name: np.asarray(v, dtype=float) for name, v in values.items()})

    def packed(self, batch_shape: tuple[int, ...]) -> np.ndarray:
        """The parameters as one (prod(batch_shape), len(PX4_MC_PARAMS)) matrix, in PX4_MC_PARAMS order
        (computed once per batch shape)."""
        found = self._packed.get(batch_shape)
        if found is None:
            columns = [np.broadcast_to(getattr(self, name), batch_shape) for name in PX4_MC_PARAMS]
            found = np.ascontiguousarray(np.stack(columns, axis=-1).reshape(-1, len(PX4_MC_PARAMS)))
            self._packed[batch_shape] = found
        return found

    def derived(
        self, batch_shape: tuple[int, ...], dt_s: float, make: Callable[[np.ndarray, float], np.ndarray]
    ) -> np.ndarray:
        """``make(packed, dt_s)`` for this batch shape and step, computed once (per-step constants)."""
        key = (batch_shape, dt_s, make)
        found = self._packed.get(key)
        if found is None:
            found = make(self.packed(batch_shape), dt_s)
            self._packed[key] = found
        return found

    def value(self, name: str) -> np.ndarray:
        """The array of the parameter ``name`` (checked like an override)."""
        check_px4_name(name)
        return getattr(self, name)


def check_px4_name(name: str, where: str = "") -> None:
    """Raise :class:`ParamError` for a name the model does not know, with the nearest known names."""
    if name in PX4_MC_PARAMS:
        return
    near = difflib.get_close_matches(str(name).upper(), list(PX4_MC_PARAMS), n=3, cutoff=0.5)
    hint = f"; nearest: {', '.join(near)}" if near else f"; known: {', '.join(PX4_MC_PARAMS)}"
    raise ParamError(f"{where}{name}: unknown PX4 parameter{hint}")


def check_px4_param(name: str, value: object, where: str = "") -> float:
    """The value of ``name`` as a float, or :class:`ParamError` naming the parameter and its range."""
    check_px4_name(name, where)
    spec = PX4_MC_PARAMS[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParamError(f"{where}{name} = {value!r}: expected a number in {spec.unit}")
    number = float(value)
    if not math.isfinite(number) or not spec.minimum <= number <= spec.maximum:
        raise ParamError(
            f"{where}{name} = {value!r}: out of range [{spec.minimum:g}, {spec.maximum:g}] {spec.unit} "
            f"(PX4 default {spec.default:g})"
        )
    return number


def stack_params(per_vehicle: Sequence[MulticopterParams]) -> MulticopterParams:
    """One batch of N vehicles (arrays of shape (N,)) from N single-vehicle parameter sets."""
    names = [f.name for f in dataclasses.fields(MulticopterParams) if f.init]
    return MulticopterParams(**{n: np.array([np.asarray(getattr(p, n)) for p in per_vehicle]) for n in names})


__all__ = [
    "PX4_MC_PARAMS",
    "MulticopterParams",
    "ParamError",
    "Px4Param",
    "check_px4_name",
    "check_px4_param",
    "stack_params",
]
