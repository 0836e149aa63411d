"""Operator control endpoint over a real Unix socket in a temporary directory, and the CLI commands."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from companion.commands import cli
from companion.core.statemachine import Facts, MissionState, MissionStateMachine
from companion.links.operator_socket import (
    MAX_REQUEST_BYTES,
    LatchedCommands,
    OperatorError,
    OperatorServer,
    ensure_socket_dir,
    running_services,
    send_command,
)
from sitl.hardening.inputfuzz import exchange_raw


@pytest.fixture
def sock_dir() -> Iterator[Path]:
    base = Path(tempfile.mkdtemp(prefix="gop"))  # short: Unix socket paths are limited to 107 bytes
    try:
        yield base / "run"
    finally:
        shutil.rmtree(base, ignore_errors=True)


class FakeService:
    """A state machine ticked by hand behind ``LatchedCommands``, as the service loop will do."""

    def __init__(self) -> None:
        self.machine = MissionStateMachine()
        self.now = 0.0
        self.aborts_seen = 0
        self.control = LatchedCommands(
            self.status, engage_allowed=self.machine.engage_allowed, on_abort=self._abort_now
        )

    def _abort_now(self) -> None:
        self.aborts_seen += 1

    def status(self) -> dict[str, Any]:
        return {"state": self.machine.state.name, "reason": self.machine.reason}

    def tick(self) -> None:
        self.now += 0.02
        p = self.control.take()
        self.machine.step(Facts(now_s=self.now, start=p.start, abort=p.abort, engage=p.engage))


async def call(path: Path, command: str) -> dict[str, Any]:
    return await asyncio.to_thread(send_command, path, command, 1)


async def test_commands_over_the_socket_drive_the_state_machine(sock_dir: Path) -> None:
    svc = FakeService()
    server = OperatorServer(svc.control, 1, sock_dir)
    path = await server.start()
    try:
        assert stat.S_IMODE(os.stat(sock_dir).st_mode) == 0o700
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
        reply = await call(path, "status")
        assert reply == {"ok": True, "command": "status", "drone": 1, "result": svc.status()}
        assert (await call(path, "engage"))["result"]["accepted"] is False  # IDLE: not yet
        assert (await call(path, "start"))["result"]["accepted"] is True
        svc.tick()
        assert svc.machine.state is MissionState.PREFLIGHT
        assert (await call(path, "engage"))["result"]["accepted"] is True
        svc.tick()
        assert svc.machine.mem.engaged
        first = await call(path, "abort")
        svc.tick()
        second = await call(path, "abort")
        svc.tick()
        assert first["ok"] and second["ok"] and svc.aborts_seen == 2
        assert svc.machine.state is MissionState.ABORT and second["result"]["state"] == "ABORT"
    finally:
        await server.close()
    assert not path.exists()


async def test_abort_works_from_idle_and_when_other_handlers_fail(sock_dir: Path) -> None:
    class Broken(LatchedCommands):
        def status(self) -> dict[str, Any]:
            raise RuntimeError("status is broken")

    control = Broken(lambda: {"state": "IDLE"})
    server = OperatorServer(control, 1, sock_dir)
    path = await server.start()
    try:
        reply = await call(path, "status")
        assert reply["ok"] is False and "status is broken" in reply["error"]
        assert (await call(path, "abort"))["ok"] is True
        assert control.take().abort
    finally:
        await server.close()


@pytest.mark.parametrize(
    ("line", "match"),
    [
        (b"not json\n", "not JSON"),
        (b"[1, 2]\n", "JSON object"),
        (b'{"command": "explode"}\n', "'command' must be one of"),
        (b'{"cmd": "abort"}\n', "'command' must be one of"),
        (b'{"command": "status", "id": [1]}\n', "'id'"),
        (b"\xff\xfe\n", "not JSON"),
    ],
)
async def test_malformed_requests_get_a_json_error(sock_dir: Path, line: bytes, match: str) -> None:
    server = OperatorServer(FakeService().control, 1, sock_dir)
    path = await server.start()
    try:
        replies = await exchange_raw(path, line + b'{"command": "status", "id": "after"}\n')
        assert replies[0]["ok"] is False and match in replies[0]["error"]
        assert replies[1]["ok"] is True and replies[1]["id"] == "after"  # the connection keeps serving
        assert server.bad_requests == 1
    finally:
        await server.close()


async def test_oversized_request_is_refused_and_the_server_lives_on(sock_dir: Path) -> None:
    server = OperatorServer(FakeService().control, 1, sock_dir)
    path = await server.start()
    try:
        replies = await exchange_raw(path, b'{"command": "' + b"a" * (4 * MAX_REQUEST_BYTES) + b'"}\n')
        assert replies[0]["ok"] is False and "longer than" in replies[0]["error"]
        assert (await call(path, "status"))["ok"] is True
    finally:
        await server.close()


async def test_a_peer_of_another_uid_is_refused(sock_dir: Path) -> None:
    control = FakeService().control
    server = OperatorServer(control, 1, sock_dir, allowed_uid=os.geteuid() + 1)
    path = await server.start()
    try:
        reply = await call(path, "abort")
        assert reply["ok"] is False and f"peer uid {os.geteuid()}" in reply["error"]
        assert server.refused_peers == 1 and not control.take().abort
    finally:
        await server.close()


async def test_one_service_per_drone_and_stale_sockets_are_replaced(sock_dir: Path) -> None:
    first = OperatorServer(FakeService().control, 1, sock_dir)
    path = await first.start()
    try:
        with pytest.raises(OperatorError, match="already running"):
            await OperatorServer(FakeService().control, 1, sock_dir).start()
    finally:
        await first.close()
    path.touch()  # left behind by a crashed service
    second = OperatorServer(FakeService().control, 1, sock_dir)
    assert await second.start() == path
    await second.close()


def test_unsafe_socket_dir_is_refused(sock_dir: Path) -> None:
    sock_dir.mkdir(mode=0o755)
    sock_dir.chmod(0o755)
    with pytest.raises(OperatorError, match="mode 0755"):
        ensure_socket_dir(sock_dir)


def test_default_socket_dir_uses_xdg_runtime_dir(monkeypatch: pytest.MonkeyPatch, sock_dir: Path) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(sock_dir.parent))
    assert ensure_socket_dir(None) == sock_dir.parent / "guardian"


async def test_cli_talks_to_one_or_all_services(sock_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    services = {n: FakeService() for n in (1, 2)}
    servers = [OperatorServer(s.control, n, sock_dir) for n, s in services.items()]
    for server in servers:
        await server.start()
    try:
        assert [n for n, _ in running_services(sock_dir)] == [1, 2]
        rc = await asyncio.to_thread(cli.main, ["status", "--drone", "2", "--socket-dir", str(sock_dir)])
        out = capsys.readouterr().out
        assert rc == 0 and out.startswith("drone 2: status state IDLE")
        rc = await asyncio.to_thread(cli.main, ["start", "--all", "--json", "--socket-dir", str(sock_dir)])
        replies = json.loads(capsys.readouterr().out)
        assert rc == 0 and [r["drone"] for r in replies] == [1, 2] and all(r["ok"] for r in replies)
        assert all(s.control.take().start for s in services.values())
        rc = await asyncio.to_thread(cli.main, ["engage", "--all", "--socket-dir", str(sock_dir)])
        out = capsys.readouterr().out
        assert rc == 1 and out.count("REFUSED") == 2  # IDLE: engagement is refused, and said so
    finally:
        for server in servers:
            await server.close()


def test_cli_says_so_when_no_service_runs(sock_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["abort", "--drone", "3", "--socket-dir", str(sock_dir)]) == 1
    err = capsys.readouterr().err.strip()
    assert "no Guardian service running for drone 3" in err and "\n" not in err
    assert cli.main(["status", "--socket-dir", str(sock_dir)]) == 1
    assert "no Guardian service running" in capsys.readouterr().err


def test_cli_rejects_a_bad_drone_number(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        cli.main(["start", "--drone", "zero"])
    assert stop.value.code == 2 and "--drone must be a positive integer" in capsys.readouterr().err
