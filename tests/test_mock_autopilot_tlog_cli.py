"""The .tlog recorder (read back by pymavlink and mavlogdump.py) and the ``guardian mock-autopilot`` CLI."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.commands import cli
from sitl.mock_autopilot import mavlink2 as m
from sitl.mock_autopilot.testing import FleetThread, PlainClient, free_udp_ports, loopback_configs, mavutil_v2

pytestmark = pytest.mark.timeout(60)


def test_tlog_records_both_directions_and_pymavlink_reads_it(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    (config, port), = loopback_configs(1, tlog_path=str(path))
    with FleetThread([config]) as fleet, PlainClient(port) as client:
        assert client.heartbeat() is not None
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
        time.sleep(0.2)
        recorded = fleet.vehicle(1).tlog.packets
    assert recorded > 20
    log = mavutil_v2().mavlink_connection(str(path))
    kinds: dict[str, set[int]] = {}
    stamps = []
    while (msg := log.recv_match()) is not None:
        kinds.setdefault(msg.get_type(), set()).add(msg.get_srcSystem())
        stamps.append(msg._timestamp)
    assert 1 in kinds["HEARTBEAT"] and 1 in kinds["COMMAND_ACK"] and 1 in kinds["ATTITUDE"]
    assert kinds["COMMAND_LONG"] == {245}  # what the client sent is recorded too
    assert abs(stamps[0] - time.time()) < 60 and stamps == sorted(stamps)

    script = Path(sys.executable).parent / "mavlogdump.py"
    dumped = subprocess.run(
        [sys.executable, str(script), "--types", "COMMAND_LONG,COMMAND_ACK", str(path)],
        capture_output=True, text=True, timeout=30, env={**os.environ, "MAVLINK20": "1"},
    )
    assert dumped.returncode == 0, dumped.stderr
    assert "COMMAND_LONG" in dumped.stdout and "COMMAND_ACK" in dumped.stdout


def test_cli_rejects_bad_options_with_a_message(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["mock-autopilot", "--drop", "2"]) == 2
    assert "drop_in_fraction" in capsys.readouterr().err
    assert cli.main(["mock-autopilot", "--home", "47.3,8.5"]) == 2
    assert "LAT,LON,ALT" in capsys.readouterr().err
    assert cli.main(["mock-autopilot", "--instance", "1", "--instance", "1"]) == 2
    assert "--instance" in capsys.readouterr().err
    assert cli.main(["mock-autopilot", "--param", "NOPE=1", "--bind-port-base", "0"]) == 2
    assert "NOPE" in capsys.readouterr().err


def consecutive_free_ports() -> int:
    """A port p with p and p+1 both free on 127.0.0.1 (bound here so nobody takes them meanwhile)."""
    for _ in range(50):
        p = free_udp_ports(1)[0]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, socket.socket(
            socket.AF_INET, socket.SOCK_DGRAM
        ) as b:
            try:
                a.bind(("127.0.0.1", p))
                b.bind(("127.0.0.1", p + 1))
            except OSError:
                continue
        return p
    raise RuntimeError("no two consecutive free UDP ports")


def test_cli_runs_two_instances_logs_mode_changes_and_stops_cleanly_on_sigterm() -> None:
    first = consecutive_free_ports()
    base = first - 3  # instance 3 -> client port base+3, instance 4 -> base+4
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "mock-autopilot", "--instance", "3", "--instance", "4",
         "--remote-port-base", str(base), "--bind-port-base", "0",
         "--home", "47.0,8.0,400", "--home", "47.001,8.0,410"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        with PlainClient(first, target_system=4) as one, PlainClient(first + 1, target_system=5) as two:
            assert one.heartbeat(timeout_s=15).get_srcSystem() == 4
            assert two.heartbeat(timeout_s=15).get_srcSystem() == 5
            pos = one.recv("GLOBAL_POSITION_INT")
            assert (pos.lat, pos.lon, pos.alt) == (470_000_000, 80_000_000, 400_000)
            pos = two.recv("GLOBAL_POSITION_INT")
            assert (pos.lat, pos.lon, pos.alt) == (470_010_000, 80_000_000, 410_000)
            assert two.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "sys 5 t=" in err and "armed [mode=HOLD armed=True]" in err
    assert "sys 4 t=" not in err  # only vehicle 5 changed state
    assert "mock autopilot stopped" in err
