"""Telemetry: which messages go out how often (pure scheduling), and how each is filled from the truth."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from sitl.mock_autopilot.commander import FlightMode, LandedState
from sitl.mock_autopilot.mavlink import mavlink2 as m

# PX4 'onboard' link rates, Hz.
DEFAULT_RATES_HZ: dict[int, float] = {
    m.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    m.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    m.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 30.0,
    m.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    m.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    m.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    m.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}

# Messages the vehicle can produce on request (REQUEST_MESSAGE) or on a SET_MESSAGE_INTERVAL.
PRODUCIBLE_IDS: frozenset[int] = frozenset(DEFAULT_RATES_HZ) | {m.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

SENSORS = (
    m.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | m.MAV_SYS_STATUS_SENSOR_3D_MAG
    | m.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | m.MAV_SYS_STATUS_SENSOR_GPS
    | m.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | m.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | m.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | m.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | m.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | m.MAV_SYS_STATUS_AHRS
    | m.MAV_SYS_STATUS_SENSOR_BATTERY
    | m.MAV_SYS_STATUS_PREARM_CHECK
)
POSITION_SENSORS = m.MAV_SYS_STATUS_SENSOR_GPS | m.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
PX4_VERSION_1_14 = (1 << 24) | (14 << 16) | (0 << 8) | 0xFF  # major.minor.patch, type FF = release
CAPABILITIES = (
    m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
BATTERY_FULL_V = 16.8
BATTERY_EMPTY_V = 13.6


@dataclass
class MessageSchedule:
    """Per-message interval on the vehicle clock; ``due`` returns the ids to send now."""

    default_rates_hz: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))

    def __post_init__(self) -> None:
        self.interval_s: dict[int, float] = {i: 1.0 / r for i, r in self.default_rates_hz.items()}
        self.next_due_s: dict[int, float] = dict.fromkeys(self.interval_s, 0.0)

    def set_interval(self, message_id: int, interval_s: float | None, now_s: float) -> None:
        """``None``: back to the default rate; ``0``: stop sending; otherwise the new interval."""
        if interval_s is None:
            rate = self.default_rates_hz.get(message_id)
            if rate is None:
                self.interval_s.pop(message_id, None)
                return
            interval_s = 1.0 / rate
        if interval_s <= 0.0:
            self.interval_s.pop(message_id, None)
            return
        self.interval_s[message_id] = interval_s
        self.next_due_s[message_id] = now_s

    def current_interval_s(self, message_id: int) -> float:
        """The interval in use, 0 when the message is not streamed."""
        return self.interval_s.get(message_id, 0.0)

    def due(self, now_s: float) -> list[int]:
        out = []
        for message_id, interval in self.interval_s.items():
            due = self.next_due_s.get(message_id, now_s)
            if now_s >= due:
                out.append(message_id)
                due += interval
                self.next_due_s[message_id] = due if due > now_s else now_s + interval
        return out


@dataclass(frozen=True)
class TelemetryInputs:
    """Everything a telemetry message is filled from (the vehicle assembles it every tick)."""

    time_s: float
    unix_time_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float
    home_latitude_deg: float
    home_longitude_deg: float
    home_altitude_amsl_m: float
    mode: FlightMode
    armed: bool
    landed_state: LandedState
    battery_fraction: float
    position_valid: bool
    prearm_ok: bool
    failed: bool
    system_id: int


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles -> (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def battery_voltage_v(fraction: float) -> float:
    return BATTERY_EMPTY_V + (BATTERY_FULL_V - BATTERY_EMPTY_V) * fraction


def _heartbeat(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if t.armed:
        base |= m.MAV_MODE_FLAG_SAFETY_ARMED
    if t.mode is FlightMode.OFFBOARD or t.mode.value[0] == 4:
        base |= m.MAV_MODE_FLAG_AUTO_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
    base |= m.MAV_MODE_FLAG_STABILIZE_ENABLED
    status = m.MAV_STATE_EMERGENCY if t.failed else (m.MAV_STATE_ACTIVE if t.armed else m.MAV_STATE_STANDBY)
    return mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, t.mode.custom_mode, status)


def _sys_status(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    health = SENSORS
    if not t.position_valid:
        health &= ~POSITION_SENSORS
    if not t.prearm_ok:
        health &= ~m.MAV_SYS_STATUS_PREARM_CHECK
    if t.failed:
        health &= ~m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    mv = int(battery_voltage_v(_known(t.battery_fraction)) * 1000)
    return mav.sys_status_encode(
        SENSORS, SENSORS, health, 300, mv, 1000 if t.armed else 50, _remaining_percent(t.battery_fraction),
        0, 0, 0, 0, 0, 0,
    )


def _attitude(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    return mav.attitude_encode(
        int(t.time_s * 1000), t.roll_rad, t.pitch_rad, t.yaw_rad,
        t.roll_rate_rad_s, t.pitch_rate_rad_s, t.yaw_rate_rad_s,
    )


def _attitude_quaternion(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    w, x, y, z = euler_to_quaternion(t.roll_rad, t.pitch_rad, t.yaw_rad)
    return mav.attitude_quaternion_encode(
        int(t.time_s * 1000), w, x, y, z, t.roll_rate_rad_s, t.pitch_rate_rad_s, t.yaw_rate_rad_s
    )


def _local_position(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message | None:
    if not t.position_valid:
        return None
    return mav.local_position_ned_encode(int(t.time_s * 1000), *t.position_ned_m, *t.velocity_ned_m_s)


def _global_position(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message | None:
    if not t.position_valid:
        return None
    heading_cdeg = round(math.degrees(t.yaw_rad) % 360.0 * 100) % 36000
    return mav.global_position_int_encode(
        int(t.time_s * 1000),
        round(t.latitude_deg * 1e7),
        round(t.longitude_deg * 1e7),
        round(t.altitude_amsl_m * 1000),
        round(-t.position_ned_m[2] * 1000),
        *(round(v * 100) for v in t.velocity_ned_m_s),
        heading_cdeg,
    )


def _gps_raw(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    fix = m.GPS_FIX_TYPE_3D_FIX if t.position_valid else m.GPS_FIX_TYPE_NO_FIX
    speed = math.hypot(t.velocity_ned_m_s[0], t.velocity_ned_m_s[1])
    course = math.degrees(math.atan2(t.velocity_ned_m_s[1], t.velocity_ned_m_s[0])) % 360.0
    return mav.gps_raw_int_encode(
        int(t.unix_time_s * 1e6), fix,
        round(t.latitude_deg * 1e7), round(t.longitude_deg * 1e7), round(t.altitude_amsl_m * 1000),
        70, 100, int(speed * 100), int(course * 100) % 36000, 12 if t.position_valid else 0,
    )


def _extended_sys_state(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    return mav.extended_sys_state_encode(m.MAV_VTOL_STATE_UNDEFINED, int(t.landed_state))


def _battery_status(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    mv = int(battery_voltage_v(_known(t.battery_fraction)) * 1000)
    cells = [mv] + [65535] * 9
    consumed_mah = int((1.0 - t.battery_fraction) * 5000) if math.isfinite(t.battery_fraction) else -1
    return mav.battery_status_encode(
        0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO, 32767, cells,
        1000 if t.armed else 50, consumed_mah, -1, _remaining_percent(t.battery_fraction),
    )


def _known(fraction: float) -> float:
    """The fraction the voltage is made from: a full pack's when the level is unknown."""
    return fraction if math.isfinite(fraction) else 1.0


def _remaining_percent(fraction: float) -> int:
    """MAVLink battery_remaining: 0..100, or -1 when unknown (NaN)."""
    return round(fraction * 100) if math.isfinite(fraction) else -1


def _home_position(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    return mav.home_position_encode(
        round(t.home_latitude_deg * 1e7), round(t.home_longitude_deg * 1e7),
        round(t.home_altitude_amsl_m * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
    )


def _system_time(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    return mav.system_time_encode(int(t.unix_time_s * 1e6), int(t.time_s * 1000))


def _autopilot_version(mav: m.MAVLink, t: TelemetryInputs) -> m.MAVLink_message:
    return mav.autopilot_version_encode(
        CAPABILITIES, PX4_VERSION_1_14, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
        0x4D4F434B0000 + t.system_id,
    )


ENCODERS: dict[int, Callable[[m.MAVLink, TelemetryInputs], m.MAVLink_message | None]] = {
    m.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    m.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    m.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    m.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw,
    m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    m.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    m.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    m.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
    m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
}


def encode(message_id: int, mav: m.MAVLink, inputs: TelemetryInputs) -> m.MAVLink_message | None:
    """The message ``message_id`` filled from ``inputs`` (None when the vehicle cannot produce it now)."""
    encoder = ENCODERS.get(message_id)
    return None if encoder is None else encoder(mav, inputs)
