"""Flight log: one line per tick and per event, flushed at once, non-finite floats as null."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.core.statemachine import Decision, FailsafeReason, MissionState, VehicleCommand, Zone
from companion.flight.flightlog import FlightLog, read_log, to_jsonable


def tick_record(k: int) -> dict[str, object]:
    return {
        "t_s": k * 0.02,
        "inputs": {"range_m": 12.5, "range_age_s": 0.01, "peer_age_s": math.inf, "target1_age_s": 0.2},
        "estimate_ned_m": np.array([1.0, 2.0, math.nan]),
        "covariance_trace_m2": np.float64(3.5),
        "zone": Zone.MONITOR,
        "state": MissionState.MONITOR,
        "setpoint_raw_ned_m_s": (1.0, -math.inf, 0.0),
        "setpoint_ned_m_s": [1.0, 0.0, 0.0],
        "links": {"accepted": {"RANGE": k}, "rejected": {}},
    }


def test_ticks_and_events_round_trip_with_null_for_non_finite(tmp_path: Path) -> None:
    path = tmp_path / "logs" / "drone1.jsonl"
    with FlightLog(path, {"drone": 1, "mission": "paper"}) as log:
        for k in range(3):
            assert log.tick(tick_record(k))
        decision = Decision(
            MissionState.FAILSAFE,
            MissionState.FAILSAFE,
            Zone.NONE,
            VehicleCommand.RTL,
            "failsafe: peer lost -> rtl",
            FailsafeReason.PEER_LOST,
            False,
            True,
            MissionState.MONITOR,
        )
        assert log.state_change(decision)
    records = list(read_log(path))
    assert [r["type"] for r in records] == ["header", "tick", "tick", "tick", "event"]
    assert records[0]["metadata"] == {"drone": 1, "mission": "paper"}
    tick = records[3]
    assert tick["inputs"]["peer_age_s"] is None
    assert tick["estimate_ned_m"] == [1.0, 2.0, None]
    assert tick["setpoint_raw_ned_m_s"] == [1.0, None, 0.0]
    assert (tick["zone"], tick["state"], tick["covariance_trace_m2"]) == ("MONITOR", "MONITOR", 3.5)
    assert tick["links"]["accepted"]["RANGE"] == 2
    event = records[4]
    assert (event["event"], event["previous"], event["state"], event["failsafe"]) == (
        "state",
        "MONITOR",
        "FAILSAFE",
        "PEER_LOST",
    )
    for line in path.read_text().splitlines():  # strict JSON: no NaN/Infinity tokens
        json.loads(line, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))


def test_each_line_is_on_disk_before_the_next_tick(tmp_path: Path) -> None:
    path = tmp_path / "d.jsonl"
    log = FlightLog(path, fsync_period_s=None)
    for k in range(5):
        log.tick({"k": k})
        assert path.read_text().count("\n") == k + 2  # visible to another reader at once
    log.close()


def test_a_crash_loses_at_most_the_tick_being_written(tmp_path: Path) -> None:
    path = tmp_path / "crash.jsonl"
    code = (
        "import os, sys\n"
        "from companion.flight.flightlog import FlightLog\n"
        f"log = FlightLog({str(path)!r})\n"
        "for k in range(50):\n"
        "    log.tick({'k': k})\n"
        "os._exit(9)  # no close, no atexit, no buffer flush\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert done.returncode == 9, done.stderr
    ticks = [r["k"] for r in read_log(path) if r["type"] == "tick"]
    assert ticks == list(range(50))


def test_torn_last_line_is_skipped_by_the_reader(tmp_path: Path) -> None:
    path = tmp_path / "torn.jsonl"
    with FlightLog(path) as log:
        log.tick({"k": 1})
    with open(path, "a") as handle:
        handle.write('{"type": "tick", "k": 2')
    assert [r.get("k") for r in read_log(path)] == [None, 1]


def test_write_failures_are_counted_not_raised(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "x.jsonl")
    log.close()
    assert log.tick({"k": 1}) is False and log.event("abort") is False
    assert log.write_errors == 2 and log.first_error == "log is closed"


def test_to_jsonable_handles_odd_values() -> None:
    assert to_jsonable({MissionState.IDLE: {1, 2}, "b": np.bool_(True), "o": object}) == {
        "IDLE": [1, 2],
        "b": True,
        "o": repr(object),
    }
    assert to_jsonable(np.array([[np.inf]])) == [[None]]


def test_a_tick_line_kept_for_later_is_written_before_the_next_line_and_on_close(tmp_path: Path) -> None:
    path = tmp_path / "later.jsonl"
    log = FlightLog(path, fsync_period_s=None, clock_s=lambda: 7.0)
    log.tick_later({"k": 0, "v": np.array([1.0, math.nan])})
    assert path.read_text().count("\n") == 1  # only the header: the line is kept
    log.event("state", state=MissionState.PROTECT)  # writes the kept tick line first
    log.tick_later({"k": 1})
    log.tick_later({"k": 2})  # writes k=1 first
    assert log.write_pending() is True  # k=2
    assert log.write_pending() is False  # nothing kept
    log.tick_later({"k": 3})
    log.close()  # writes k=3
    records = list(read_log(path))
    assert [(r["type"], r.get("k")) for r in records] == [
        ("header", None),
        ("tick", 0),
        ("event", None),
        ("tick", 1),
        ("tick", 2),
        ("tick", 3),
    ]
    assert records[1]["v"] == [1.0, None] and records[1]["wall_time_s"] == 7.0
    assert log.ticks_written == 4
