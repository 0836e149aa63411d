"""HEARTBEAT flags and status, refused commands, stream rates and what is missing at boot.

PX4: src/modules/mavlink/streams/HEARTBEAT.hpp (base_mode from ``mode_util::getVehicleControlMode``,
src/modules/commander/ModeUtil/control_mode.cpp; system_status CRITICAL while armed in a failsafe),
Commander::handle_command (a refused arm / mode change answers TEMPORARILY_REJECTED), the onboard stream
set of ``Mavlink::configure_streams_to_default`` and ``Mavlink::update_rate_mult`` (rates scaled to
baud / 20 bytes/s on a serial link; src/modules/mavlink/mavlink_main.cpp).
"""

from __future__ import annotations

import math

import pytest

from sitl.mock_autopilot import Faults, FlightMode
from sitl.mock_autopilot import mavlink2 as m
from sitl.mock_autopilot.telemetry import DEFAULT_RATES_HZ, base_mode_flags, encode, link_rates_hz
from sitl.mock_autopilot.testing import FleetThread, PlainClient, loopback_configs, manual_vehicle

CUSTOM, ARMED, MANUAL_INPUT = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, m.MAV_MODE_FLAG_SAFETY_ARMED, 64
STABILIZE, GUIDED, AUTO = m.MAV_MODE_FLAG_STABILIZE_ENABLED, m.MAV_MODE_FLAG_GUIDED_ENABLED, 4


@pytest.mark.parametrize(("mode", "flags"), [
    (FlightMode.OFFBOARD, CUSTOM | STABILIZE),
    (FlightMode.HOLD, CUSTOM | STABILIZE | AUTO | GUIDED),
    (FlightMode.RTL, CUSTOM | STABILIZE | AUTO | GUIDED),
    (FlightMode.POSCTL, CUSTOM | STABILIZE | MANUAL_INPUT),
    (FlightMode.ALTCTL, CUSTOM | STABILIZE | MANUAL_INPUT),
])  # fmt: skip
def test_base_mode_flags_per_mode(mode: FlightMode, flags: int) -> None:
    assert AUTO == m.MAV_MODE_FLAG_AUTO_ENABLED and MANUAL_INPUT == m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    assert base_mode_flags(mode, armed=False) == flags
    assert base_mode_flags(mode, armed=True) == flags | ARMED


async def test_system_status_is_critical_in_a_failsafe() -> None:
    async with manual_vehicle(params={"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5}) as pilot:
        v = pilot.vehicle

        def status() -> int:
            inputs = v._telemetry_inputs(pilot.now_s, v.conditions(pilot.now_s))
            return encode(m.MAVLINK_MSG_ID_HEARTBEAT, v.endpoint.mav, inputs).system_status

        assert status() == m.MAV_STATE_STANDBY
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.5, 0.0, 0.0), 1.0)
        assert status() == m.MAV_STATE_ACTIVE
        pilot.setpoint = None
        pilot.step(1.0)
        assert v.commander.mode is FlightMode.HOLD and status() == m.MAV_STATE_CRITICAL
        assert pilot.set_mode(FlightMode.HOLD)[0].name == "ACCEPTED"  # the user takes Hold: no failsafe
        pilot.step(0.05)
        assert status() == m.MAV_STATE_ACTIVE


def test_refusals_are_temporarily_rejected_as_commander_answers_them() -> None:
    (config, port), = loopback_configs(1, refusals_temporarily_rejected=True, faults=Faults(deny_arming=True))
    with FleetThread([config], speed=4.0), PlainClient(port) as client:
        assert client.heartbeat() is not None
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_TEMPORARILY_REJECTED
        assert client.set_mode(6) == m.MAV_RESULT_TEMPORARILY_REJECTED  # OFFBOARD without setpoints
        assert client.command(m.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == m.MAV_RESULT_TEMPORARILY_REJECTED
        assert client.command(31999) == m.MAV_RESULT_UNSUPPORTED  # not a refusal: unchanged


async def _counts(seconds: float, **config: object) -> dict[int, int]:
    async with manual_vehicle(**config) as pilot:
        sent = pilot.vehicle.endpoint.stats.sent
        before = dict(sent)
        pilot.fleet.step(seconds)
        return {i: sent.get(i, 0) - before.get(i, 0) for i in DEFAULT_RATES_HZ}


def _frame_bytes(message_id: int) -> int:
    return m.mavlink_map[message_id].unpacker.size + 12  # payload with extensions + header + CRC


@pytest.mark.parametrize("baud", [None, 921600, 57600])
async def test_stream_rates_of_the_onboard_mode_scaled_to_the_link(baud: int | None) -> None:
    seconds = 20.0
    counts = await _counts(seconds, serial_baud=baud)
    # the expected multiplier, computed here from PX4's rule: datarate = baud / 20 bytes/s, HEARTBEAT fixed
    hb_id = m.MAVLINK_MSG_ID_HEARTBEAT
    scalable = sum(_frame_bytes(i) * r for i, r in DEFAULT_RATES_HZ.items() if i != hb_id)
    heartbeat = _frame_bytes(m.MAVLINK_MSG_ID_HEARTBEAT) * 1.0
    mult = 1.0 if baud is None else min(1.0, (baud / 20 - heartbeat) / scalable)
    if baud == 921600:
        assert mult == 1.0  # 46 kB/s: the mock's streams fit
    if baud == 57600:
        assert 0.25 < mult < 0.4  # 2880 B/s: every stream but HEARTBEAT at about a third
    rates = link_rates_hz(baud)
    for message_id, rate in DEFAULT_RATES_HZ.items():
        want = rate if message_id == m.MAVLINK_MSG_ID_HEARTBEAT else rate * mult
        assert rates[message_id] == pytest.approx(want)
        assert counts[message_id] == pytest.approx(want * seconds, rel=0.05, abs=1.0), m.mavlink_map[
            message_id
        ].msgname
    assert DEFAULT_RATES_HZ[m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == 50.0
    assert DEFAULT_RATES_HZ[m.MAVLINK_MSG_ID_BATTERY_STATUS] == 0.5


async def test_no_global_position_and_no_home_until_the_estimator_converges() -> None:
    async with manual_vehicle(estimator_converge_s=3.0) as pilot:
        sent = pilot.vehicle.endpoint.stats.sent
        pilot.fleet.step(2.9)
        assert sent.get(m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0) == 0
        assert sent.get(m.MAVLINK_MSG_ID_HOME_POSITION, 0) == 0
        assert sent[m.MAVLINK_MSG_ID_LOCAL_POSITION_NED] > 80
        assert pilot.arm()[0].name == "ACCEPTED"  # the local position is enough to arm in Hold
        pilot.fleet.step(2.2)
        assert sent[m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] > 90
        assert sent[m.MAVLINK_MSG_ID_HOME_POSITION] >= 1
