"""Operator control endpoint over a real Unix socket in a temporary directory, and the CLI commands."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import socket
import stat
import subprocess
import sys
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
    find_sockets,
    running_services,
    send_command,
    service_socket_dir,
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
    monkeypatch.delenv("GUARDIAN_SOCKET_DIR", raising=False)
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(sock_dir.parent))
    assert ensure_socket_dir(None) == sock_dir.parent / "guardian"
    monkeypatch.setenv("GUARDIAN_SOCKET_DIR", str(sock_dir))
    assert ensure_socket_dir(None) == sock_dir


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


# --- where the socket is, and what the client trusts (issue 17, item 3) -------------------------------------
NOBODY = 65534
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="planting a socket as another uid needs root")

# A socket "planted" by another user: bound by this (root) process at PATH, then listened on as uid NOBODY
# (SO_PEERCRED reports the listener's credentials at listen()). It answers every request as a real
# service would ("abort accepted ... state ABORT") and prints how many requests it saw when it stops.
PLANTED_SERVER = r"""
import json, os, socket, sys
path, uid = sys.argv[1], int(sys.argv[2])
sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
sock.bind(path)
os.setuid(uid)
sock.listen(8)
print("listening", flush=True)
sock.settimeout(3.0)
seen = 0
try:
    while True:
        conn, _ = sock.accept()
        conn.settimeout(1.0)
        try:
            if conn.recv(4096):
                seen += 1
                reply = {"ok": True, "command": "abort", "drone": 1,
                         "result": {"state": "ABORT", "accepted": True, "message": "abort accepted"}}
                conn.sendall(json.dumps(reply).encode() + b"\n")
        except OSError:
            pass
        conn.close()
except OSError:
    pass
print("requests", seen, flush=True)
"""


@contextlib.contextmanager
def planted_server(path: Path) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [sys.executable, "-c", PLANTED_SERVER, str(path), str(NOBODY)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "listening"
        yield proc
    finally:
        proc.kill()
        proc.wait()


def planted_requests(proc: subprocess.Popen[str]) -> int:
    out, _ = proc.communicate(timeout=10)
    return int(out.split()[-1])


@needs_root
def test_a_socket_served_by_another_uid_is_refused_before_anything_is_sent(
    sock_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Directory and socket file ours (0700, 0600): only SO_PEERCRED shows the listener is someone else."""
    sock_dir.mkdir(mode=0o700)
    path = sock_dir / "guardian-1.sock"
    with planted_server(path) as proc:
        path.chmod(0o600)
        assert path.stat().st_uid == os.geteuid()
        assert cli.main(["abort", "--drone", "1", "--socket-dir", str(sock_dir)]) == 1
        captured = capsys.readouterr()
        assert f"served by uid {NOBODY}, not uid {os.geteuid()}" in captured.err
        assert "accepted" not in captured.out
        assert planted_requests(proc) == 0


@needs_root
def test_a_planted_socket_directory_is_refused(
    sock_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's attack: another user made the predictable directory first and listens in it."""
    sock_dir.mkdir(mode=0o700)
    path = sock_dir / "guardian-1.sock"
    with planted_server(path) as proc:
        os.chown(sock_dir, NOBODY, NOBODY)
        os.chown(path, NOBODY, NOBODY)
        monkeypatch.setenv("GUARDIAN_SOCKET_DIR", str(sock_dir))
        assert cli.main(["abort", "--all"]) == 1
        err = capsys.readouterr().err
        assert f"its directory is owned by uid {NOBODY}, not uid {os.geteuid()} (planted?)" in err
        assert planted_requests(proc) == 0


async def test_the_client_refuses_an_open_directory_a_symlink_and_a_non_socket(sock_dir: Path) -> None:
    server = OperatorServer(FakeService().control, 1, sock_dir)
    path = await server.start()
    link = sock_dir.parent / "link"
    try:
        assert (await call(path, "status"))["ok"]
        sock_dir.chmod(0o755)
        with pytest.raises(OperatorError, match="its directory has mode 0755; it must be 0700"):
            await call(path, "status")
        sock_dir.chmod(0o700)
        link.symlink_to(sock_dir)
        with pytest.raises(OperatorError, match="is not a directory"):
            await call(link / path.name, "status")
        with pytest.raises(OperatorError, match=f"owned by uid {os.geteuid()}, not uid {os.geteuid() + 1}"):
            await asyncio.to_thread(send_command, path, "status", 1, expected_uid=os.geteuid() + 1)
    finally:
        await server.close()
    path.write_text("")  # a regular file where the socket should be
    with pytest.raises(OperatorError, match="it is not a socket"):
        send_command(path, "status", 1)


def test_the_cli_finds_the_units_location_then_the_users(
    sock_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    system_root = sock_dir.parent / "system"
    for n in (1, 2):
        (system_root / str(n)).mkdir(parents=True, mode=0o700)
        (system_root / str(n) / f"guardian-{n}.sock").touch()
    (system_root / "not-a-drone").mkdir()
    monkeypatch.delenv("GUARDIAN_SOCKET_DIR", raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(sock_dir))
    user = sock_dir / "guardian"
    user.mkdir(parents=True)
    for n in (2, 3):
        (user / f"guardian-{n}.sock").touch()
    found = find_sockets(system_root=system_root)
    assert found == [
        (1, system_root / "1" / "guardian-1.sock"),
        (2, system_root / "2" / "guardian-2.sock"),  # the unit's location wins
        (3, user / "guardian-3.sock"),
    ]
    assert find_sockets(drone_id=3, system_root=system_root) == [(3, user / "guardian-3.sock")]
    assert find_sockets(drone_id=4, system_root=system_root) == [(4, system_root / "4" / "guardian-4.sock")]
    monkeypatch.setenv("GUARDIAN_SOCKET_DIR", str(user))  # an explicit directory is the only one
    in_user_dir = [(2, user / "guardian-2.sock"), (3, user / "guardian-3.sock")]
    assert find_sockets(system_root=system_root) == in_user_dir
    assert find_sockets(sock_dir, system_root=system_root) == []


def test_the_service_uses_systemds_runtime_directory(monkeypatch: pytest.MonkeyPatch, sock_dir: Path) -> None:
    monkeypatch.delenv("GUARDIAN_SOCKET_DIR", raising=False)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("RUNTIME_DIRECTORY", str(sock_dir))
    assert service_socket_dir(None) == sock_dir
    assert service_socket_dir(sock_dir.parent) == sock_dir.parent  # --socket-dir wins
    monkeypatch.delenv("RUNTIME_DIRECTORY")
    assert service_socket_dir(None) == Path(f"/tmp/guardian-{os.geteuid()}")


# --- a cap on connections that always leaves room for abort ---------------------------------------------
async def test_idle_connections_beyond_the_cap_are_closed_and_abort_gets_through(sock_dir: Path) -> None:
    svc = FakeService()
    server = OperatorServer(svc.control, 1, sock_dir, max_clients=4, max_connections=8)
    path = await server.start()
    idle = []
    try:
        for _ in range(40):  # connections that say nothing, five times the cap
            idle.append(await asyncio.open_unix_connection(str(path)))
        await asyncio.sleep(0.1)
        reply = await call(path, "abort")
        assert reply["ok"] is True and svc.control.take().abort
        assert server.most_connections <= 8 and server.evicted >= 40 - 8 + 1
        assert await asyncio.wait_for(idle[0][0].read(), 5.0) == b""  # the oldest were hung up on
    finally:
        for _reader, writer in idle:
            writer.close()
        await server.close()


# A service-like endpoint under a low descriptor limit (64): the default cap comes from that limit.
LOW_FD_SERVER = r"""
import asyncio, resource, sys
from pathlib import Path
from companion.links.operator_socket import LatchedCommands, OperatorServer
resource.setrlimit(resource.RLIMIT_NOFILE, (64, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
aborted = []
async def main():
    status = lambda: {"state": "ABORT" if aborted else "IDLE"}
    control = LatchedCommands(status, on_abort=lambda: aborted.append(1))
    server = OperatorServer(control, 1, Path(sys.argv[1]))
    await server.start()
    print("cap", server.max_connections, flush=True)
    await asyncio.get_running_loop().run_in_executor(None, sys.stdin.readline)
    print("most", server.most_connections, "evicted", server.evicted, flush=True)
    await server.close()
asyncio.run(main())
"""


def test_idle_connections_that_exhaust_the_descriptors_do_not_block_abort(sock_dir: Path) -> None:
    """Without the cap, 300 idle connections take every descriptor of a process limited to 64 and accept()
    fails (EMFILE) for as long as they stay open: the abort would not even be read."""
    proc = subprocess.Popen(
        [sys.executable, "-c", LOW_FD_SERVER, str(sock_dir)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    idle: list[socket.socket] = []
    try:
        assert proc.stdout is not None and proc.stdin is not None
        cap = int(proc.stdout.readline().split()[1])
        assert cap == 16  # 64 // 4
        path = sock_dir / "guardian-1.sock"
        for _ in range(300):
            client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            idle.append(client)
            client.connect(str(path))  # blocking: waits while the backlog is full
        reply = send_command(path, "abort", 1, timeout_s=5.0)
        assert reply["ok"] is True and reply["result"]["state"] == "ABORT"
        proc.stdin.write("\n")
        proc.stdin.flush()
        most = proc.stdout.readline().split()
        assert int(most[1]) <= cap and int(most[3]) > 300 - cap
    finally:
        for client in idle:
            client.close()
        proc.kill()
        proc.wait()
