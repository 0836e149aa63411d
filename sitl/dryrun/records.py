"""Loading what a dry run wrote: the world's truth (JSON lines), flight logs, the mocks' tlogs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from companion.flight.flightlog import read_log


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """Every complete JSON-object line of ``path`` ([] if it does not exist); a torn last line is skipped."""
    path = Path(path)
    return list(read_log(path)) if path.exists() else []


def read_setpoint_receipts(tlog_path: str | Path) -> list[tuple[float, tuple[float, float, float]]]:
    """(receipt wall time, velocity) of every SET_POSITION_TARGET_LOCAL_NED recorded in a mock tlog."""
    path = Path(tlog_path)
    if not path.exists() or path.stat().st_size == 0:
        return []
    from pymavlink import mavutil

    from sitl.mock_autopilot.mavlink import mavlink2  # noqa: F401  (MAVLink 2 before pymavlink)

    link = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    out = []
    try:
        while True:
            msg = link.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
            if msg is None:
                break
            out.append((float(msg._timestamp), (float(msg.vx), float(msg.vy), float(msg.vz))))
    finally:
        link.close()
    return out
