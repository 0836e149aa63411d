"""PX4 parameters the mock honours: names, types, PX4 defaults and the MAVLink value encoding (pure).

PX4 sends INT32 parameters *byte-wise*: the four bytes of the int32 travel in PARAM_VALUE's float field.
MAVSDK knows this for PX4 autopilots, so the mock must do the same.
"""

from __future__ import annotations

import difflib
import math
import struct
from dataclasses import dataclass, field

from sitl.multicopter.params import PX4_MC_PARAMS

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 default, type, and the closed range a set must fall in."""

    default: float
    is_int: bool = False
    minimum: float = -math.inf
    maximum: float = math.inf


# name -> spec; PX4 multicopter defaults (v1.14/1.15).
PX4_PARAMS: dict[str, ParamSpec] = {
    "MPC_XY_VEL_MAX": ParamSpec(12.0, minimum=0.0, maximum=20.0),
    "MPC_Z_VEL_MAX_UP": ParamSpec(3.0, minimum=0.5, maximum=8.0),
    "MPC_Z_VEL_MAX_DN": ParamSpec(1.5, minimum=0.5, maximum=4.0),
    "MPC_ACC_HOR": ParamSpec(3.0, minimum=2.0, maximum=15.0),
    "MPC_ACC_UP_MAX": ParamSpec(4.0, minimum=1.0, maximum=15.0),
    "MPC_ACC_DOWN_MAX": ParamSpec(3.0, minimum=1.0, maximum=15.0),
    "MPC_XY_CRUISE": ParamSpec(5.0, minimum=3.0, maximum=20.0),
    "MPC_TKO_SPEED": ParamSpec(1.5, minimum=1.0, maximum=5.0),
    "MPC_TKO_RAMP_T": ParamSpec(3.0, minimum=0.0, maximum=5.0),  # the smooth take-off's ramp
    "MPC_LAND_SPEED": ParamSpec(0.7, minimum=0.6, maximum=4.0),
    "MPC_YAWRAUTO_MAX": ParamSpec(45.0, minimum=0.0, maximum=360.0),
    "MIS_TAKEOFF_ALT": ParamSpec(2.5, minimum=0.0, maximum=80.0),
    "RTL_RETURN_ALT": ParamSpec(60.0, minimum=0.0, maximum=150.0),
    "COM_OF_LOSS_T": ParamSpec(1.0, minimum=0.0, maximum=60.0),
    # 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm
    "COM_OBL_RC_ACT": ParamSpec(0, is_int=True, minimum=0, maximum=7),
    # RC-loss exceptions, a bitmask: 1 Mission, 2 Auto modes, 4 Offboard, 8 External, 16 Altitude Cruise
    "COM_RCL_EXCEPT": ParamSpec(0, is_int=True, minimum=0, maximum=31),
    "COM_DISARM_LAND": ParamSpec(2.0, minimum=-1.0, maximum=20.0),
    "COM_DISARM_PRFLT": ParamSpec(10.0, minimum=-1.0, maximum=30.0),
    "COM_SPOOLUP_TIME": ParamSpec(1.0, minimum=0.0, maximum=30.0),  # armed this long before a take-off
    # 0 Warning, 2 Land mode, 3 Return at critical level, land at emergency level
    "COM_LOW_BAT_ACT": ParamSpec(0, is_int=True, minimum=0, maximum=3),
    "BAT_LOW_THR": ParamSpec(0.15, minimum=0.12, maximum=0.5),
    "BAT_CRIT_THR": ParamSpec(0.07, minimum=0.05, maximum=0.5),
    "BAT_EMERGEN_THR": ParamSpec(0.05, minimum=0.03, maximum=0.5),
    "MAV_SYS_ID": ParamSpec(1, is_int=True, minimum=1, maximum=250),
    # --- modes and failsafes (issue 18): PX4 v1.15 defaults, as in the PX4 SITL log's parameters where
    # those are PX4's own defaults (docs/px4-fidelity.md) ---
    "COM_FAIL_ACT_T": ParamSpec(5.0, minimum=0.0, maximum=25.0),  # Hold this long before a failsafe action
    # 0 Disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm (7 Hold, not as a failsafe)
    "NAV_RCL_ACT": ParamSpec(2, is_int=True, minimum=0, maximum=7),
    "NAV_DLL_ACT": ParamSpec(0, is_int=True, minimum=0, maximum=6),  # > 0: arming needs a GCS link
    "COM_RC_LOSS_T": ParamSpec(0.5, minimum=0.0, maximum=35.0),
    "COM_RC_IN_MODE": ParamSpec(3, is_int=True, minimum=0, maximum=8),  # 4: manual control disabled
    "COM_DL_LOSS_T": ParamSpec(10.0, minimum=5.0, maximum=300.0),
    # 0 None, 1 Warning, 2 Hold, 3 Return, 4 Terminate, 5 Land
    "GF_ACTION": ParamSpec(2, is_int=True, minimum=0, maximum=5),
    "GF_MAX_HOR_DIST": ParamSpec(0.0, minimum=0.0, maximum=10000.0),  # 0: no limit
    "GF_MAX_VER_DIST": ParamSpec(0.0, minimum=0.0, maximum=10000.0),  # 0: no limit
    "RTL_DESCEND_ALT": ParamSpec(30.0, minimum=2.0, maximum=100.0),
    "RTL_CONE_ANG": ParamSpec(45, is_int=True, minimum=0, maximum=90),
    "RTL_MIN_DIST": ParamSpec(10.0, minimum=0.5, maximum=100.0),
    "RTL_LAND_DELAY": ParamSpec(0.0, minimum=-1.0, maximum=300.0),
    "NAV_ACC_RAD": ParamSpec(2.0, minimum=0.05, maximum=200.0),
    "MPC_LAND_ALT1": ParamSpec(10.0, minimum=0.0, maximum=122.0),
    "MPC_LAND_ALT2": ParamSpec(5.0, minimum=0.0, maximum=122.0),
    "MPC_Z_V_AUTO_UP": ParamSpec(3.0, minimum=0.5, maximum=8.0),
    "MPC_Z_V_AUTO_DN": ParamSpec(1.5, minimum=0.5, maximum=4.0),
    "MPC_JERK_AUTO": ParamSpec(4.0, minimum=1.0, maximum=80.0),
    "LNDMC_TRIG_TIME": ParamSpec(1.0, minimum=0.1, maximum=10.0),
    "LNDMC_Z_VEL_MAX": ParamSpec(0.25, minimum=0.1, maximum=10.0),
    "MC_YAWRATE_MAX": ParamSpec(200.0, minimum=0.0, maximum=1800.0),
    # not PX4's: the mock says it is the mock (the guardian service allows engagement = "auto" on it)
    "GDN_MOCK": ParamSpec(1, is_int=True, minimum=1, maximum=1),
    # the flight model's own (sitl.multicopter: velocity PID gains, tilt and thrust limits, MC_*), with
    # PX4's defaults and ranges, so PARAM_SET and `--param` reach the airframe's controller too
    **{
        name: ParamSpec(spec.default, minimum=spec.minimum, maximum=spec.maximum)
        for name, spec in PX4_MC_PARAMS.items()
    },
}


class ParamError(ValueError):
    """A parameter name or value the vehicle refuses."""


def unknown_parameter(name: str) -> str:
    """The refusal of an unknown name, with the nearest known names."""
    near = difflib.get_close_matches(str(name), list(PX4_PARAMS), n=3, cutoff=0.6)
    hint = f"; nearest: {', '.join(near)}" if near else ""
    return f"unknown parameter {name!r}{hint}"


@dataclass
class ParameterStore:
    """The vehicle's parameter values, in PX4_PARAMS order (that order is the MAVLink index)."""

    values: dict[str, float] = field(default_factory=lambda: {n: s.default for n, s in PX4_PARAMS.items()})

    def __post_init__(self) -> None:
        self.names: list[str] = list(PX4_PARAMS)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def get(self, name: str) -> float:
        if name not in self.values:
            raise ParamError(unknown_parameter(name))
        return self.values[name]

    def set(self, name: str, value: float) -> float:
        """Set ``name`` to ``value`` (checked against type and range); return the stored value."""
        spec = PX4_PARAMS.get(name)
        if spec is None:
            raise ParamError(unknown_parameter(name))
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"parameter {name}: value {value!r} is not finite")
        if spec.is_int:
            if value != int(value):
                raise ParamError(f"parameter {name}: value {value!r} is not an integer")
            value = int(value)
        if not spec.minimum <= value <= spec.maximum:
            raise ParamError(f"parameter {name}: value {value!r} outside [{spec.minimum}, {spec.maximum}]")
        self.values[name] = value
        return value

    def update(self, overrides: dict[str, float]) -> None:
        for name, value in overrides.items():
            self.set(name, value)

    def index_of(self, name: str) -> int:
        return self.names.index(name)

    def wire_value(self, name: str) -> tuple[float, int]:
        """(float field, MAV_PARAM_TYPE) as PX4 puts them in PARAM_VALUE."""
        if PX4_PARAMS[name].is_int:
            return encode_int32_bytewise(int(self.values[name])), MAV_PARAM_TYPE_INT32
        return float(self.values[name]), MAV_PARAM_TYPE_REAL32

    def set_from_wire(self, name: str, wire_value: float, param_type: int) -> float:
        """Apply a PARAM_SET: decode byte-wise int32 when the parameter (or the message) is INT32."""
        spec = PX4_PARAMS.get(name)
        if spec is None:
            raise ParamError(unknown_parameter(name))
        if spec.is_int and param_type != MAV_PARAM_TYPE_REAL32:
            return self.set(name, decode_int32_bytewise(wire_value))
        return self.set(name, wire_value)


def encode_int32_bytewise(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def decode_int32_bytewise(wire_value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", wire_value))[0]
