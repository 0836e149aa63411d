"""Shared by the tests (not a test module): what a mock vehicle's tlog shows after a takeover by the pilot
or a GCS (tests/test_dryrun_e2e.py reads a dry run's tlogs, tests/test_service_fault_plans.py the in-process
mock's)."""

from __future__ import annotations

import math
from pathlib import Path

MODE_COMMANDS = frozenset({17, 20, 21, 22, 176})  # LOITER_UNLIM, RTL, LAND, TAKEOFF, DO_SET_MODE
TAKEOVER_SEEN_WITHIN_S = 2.0  # PX4's HEARTBEAT comes at 1 Hz; then a tick, and what was already on its way


def companion_messages_after_takeover(tlog: Path, system_id: int, mode: str) -> tuple[float, list[str]]:
    """From a mock's tlog: when the vehicle first reported ``mode`` (the pilot's switch or the GCS's
    command), and every mode command or setpoint the companion sent it more than TAKEOVER_SEEN_WITHIN_S
    after that."""
    from pymavlink import mavutil

    from sitl.mock_autopilot.commander import FlightMode
    from sitl.mock_autopilot.mavlink import mavlink2  # noqa: F401  (MAVLink 2 before pymavlink)

    wanted = FlightMode[mode]
    link = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    takeover_s, late = math.inf, []
    try:
        while (msg := link.recv_match(blocking=False)) is not None:
            kind, t = msg.get_type(), float(msg._timestamp)
            if msg.get_srcSystem() == system_id:
                if kind == "HEARTBEAT" and math.isinf(takeover_s):
                    main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
                    if FlightMode.from_main_sub(main, sub) is wanted:
                        takeover_s = t
                continue
            if t <= takeover_s + TAKEOVER_SEEN_WITHIN_S:
                continue
            if kind == "SET_POSITION_TARGET_LOCAL_NED" or kind == "SET_MODE" or (
                kind in ("COMMAND_LONG", "COMMAND_INT") and msg.command in MODE_COMMANDS
            ):
                late.append(f"{t - takeover_s:.2f} s: {kind} {getattr(msg, 'command', '')}")
    finally:
        link.close()
    return takeover_s, late
