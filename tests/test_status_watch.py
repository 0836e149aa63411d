"""`guardian status --watch`: the rows it shows for a status reply, the refresh loop and its JSON lines,
against services on real control sockets."""

from __future__ import annotations

import asyncio
import io
import json
import shutil
import tempfile
from pathlib import Path

import pytest

from companion.commands import cli
from companion.commands.status_watch import format_row, watch
from companion.links.operator_socket import LatchedCommands, OperatorServer, find_sockets, send_command

FULL = {
    "drone": 1,
    "state": "MONITOR",
    "zone": "MONITOR",
    "estimate_ned_m": [12.34, -5.0, -20.0],
    "estimate_sigma_m": 1.25,
    "input_ages_s": {"position": 0.02, "peer": 0.11, "range": 0.05, "target1": None},
    "battery_fraction": 0.83,
}


def test_a_row_shows_state_zone_estimate_ages_and_battery() -> None:
    row = format_row({"ok": True, "drone": 1, "result": FULL})
    assert row == (
        "drone 1: MONITOR     zone MONITOR  T2 (12.3, -5.0, -20.0) m ±1.2 m "
        "| pos 0.0s peer 0.1s range 0.1s T1 - | batt 83%"
    )
    bare = format_row({"ok": True, "drone": 2, "result": {"state": "IDLE", "zone": "NONE"}})  # ground link
    assert bare == "drone 2: IDLE        zone NONE     T2 - | pos - peer - range - T1 - | batt -"
    assert format_row({"ok": False, "drone": 3, "error": "no socket"}) == "drone 3: no socket"


@pytest.fixture
def sock_dir():
    base = Path(tempfile.mkdtemp(prefix="gsw"))
    try:
        yield base / "run"
    finally:
        shutil.rmtree(base, ignore_errors=True)


async def test_watch_refreshes_from_the_services_and_prints_json_lines(sock_dir: Path) -> None:
    servers = [OperatorServer(LatchedCommands(lambda n=n: {**FULL, "drone": n}), n, sock_dir) for n in (1, 2)]
    for server in servers:
        await server.start()
    try:

        def fetch():
            return [send_command(path, "status", n) for n, path in find_sockets(sock_dir)]

        out = io.StringIO()
        assert await asyncio.to_thread(watch, fetch, interval_s=0.05, as_json=True, out=out, count=3) == 0
        lines = [json.loads(line) for line in out.getvalue().splitlines()]
        assert len(lines) == 3 and all([d["drone"] for d in line["drones"]] == [1, 2] for line in lines)
        assert lines[0]["drones"][1]["result"]["battery_fraction"] == 0.83
        out = io.StringIO()
        await asyncio.to_thread(watch, fetch, interval_s=0.05, as_json=False, out=out, count=2)
        text = out.getvalue()
        assert text.count("guardian status --watch") == 2 and text.count("drone 2: MONITOR") == 2
        assert "\x1b[2J" not in text  # not a terminal: appended, not redrawn
    finally:
        for server in servers:
            await server.close()


def test_watch_rejects_a_bad_interval(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        cli.main(["status", "--watch", "--interval", "0"])
    assert stop.value.code == 2
    assert "--interval must be a number of seconds in [0.05, 3600]" in capsys.readouterr().err
