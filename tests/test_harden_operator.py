"""Hardening of the operator endpoint: fuzzed, oversized, slow, silent and many clients get a JSON error or
a refusal, the server keeps serving, and no bad request changes the state (regressions: deeply nested JSON,
a status with NaN in it, a slowloris client, a client that never reads)."""

from __future__ import annotations

import asyncio
import json
import math
import random
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.statemachine import Facts, MissionState, MissionStateMachine
from companion.links.operator_socket import (
    COMMANDS,
    MAX_REQUEST_BYTES,
    LatchedCommands,
    OperatorServer,
    parse_request,
)
from sitl.hardening.inputfuzz import exchange_raw, fuzz_operator, junk_request_lines


@pytest.fixture
def sock_dir() -> Iterator[Path]:
    base = Path(tempfile.mkdtemp(prefix="gho"))
    try:
        yield base / "run"
    finally:
        shutil.rmtree(base, ignore_errors=True)


class Service:
    def __init__(self, status_extra: dict[str, Any] | None = None) -> None:
        self.machine = MissionStateMachine()
        self.extra = status_extra or {}
        self.control = LatchedCommands(self.status, engage_allowed=self.machine.engage_allowed)

    def status(self) -> dict[str, Any]:
        return {"state": self.machine.state.name, **self.extra}

    def tick_and_state(self) -> MissionState:
        p = self.control.take()
        self.machine.step(Facts(now_s=1.0, start=p.start, abort=p.abort, engage=p.engage))
        return self.machine.state


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=500, deadline=None)
@given(line=st.binary(max_size=MAX_REQUEST_BYTES))
def test_parse_request_never_raises_on_bytes(line: bytes) -> None:
    parsed = parse_request(line)
    assert (isinstance(parsed, dict) and parsed["ok"] is False) or parsed[0] in COMMANDS


@settings(max_examples=500, deadline=None)
@given(value=JSON, command=st.one_of(st.sampled_from(COMMANDS), JSON))
def test_parse_request_never_raises_on_json(value: Any, command: Any) -> None:
    for doc in (value, {"command": command, "id": value}, {"command": command}):
        parsed = parse_request(json.dumps(doc).encode())
        if isinstance(parsed, tuple):
            assert parsed[0] in COMMANDS and isinstance(doc, dict) and doc.get("command") == parsed[0]
        else:
            assert parsed["ok"] is False and parsed["error"]


def test_regression_deeply_nested_json_is_an_error_reply() -> None:
    reply = parse_request(b"[" * (MAX_REQUEST_BYTES - 1))
    assert isinstance(reply, dict) and "nested too deeply" in reply["error"]


async def test_junk_requests_get_json_errors_and_change_nothing(sock_dir: Path) -> None:
    svc = Service()
    server = OperatorServer(svc.control, 1, sock_dir)
    path = await server.start()
    lines = junk_request_lines(random.Random(3), 300)
    try:
        replies = await exchange_raw(path, b"".join(lines) + b'{"command": "status", "id": "end"}\n')
        assert len(replies) == len(lines) + 1
        assert all(r["ok"] is False and r["error"] for r in replies[:-1])
        assert replies[-1]["ok"] is True and replies[-1]["id"] == "end"
        assert server.bad_requests == len(lines)
        pending = svc.control.take()
        assert not (pending.start or pending.abort or pending.engage)  # no state change
        assert svc.tick_and_state() is MissionState.IDLE
    finally:
        await server.close()


async def test_regression_a_status_with_nan_is_answered_with_null(sock_dir: Path) -> None:
    svc = Service({"range_m": math.nan, "ages_s": [1.0, math.inf]})
    server = OperatorServer(svc.control, 1, sock_dir)
    path = await server.start()
    try:
        (reply,) = await exchange_raw(path, b'{"command": "status"}\n')
        assert reply["ok"] is True and reply["result"]["range_m"] is None
        assert reply["result"]["ages_s"] == [1.0, None]
    finally:
        await server.close()


async def test_regression_slowloris_clients_are_cut_off_and_others_served(sock_dir: Path) -> None:
    svc = Service()
    server = OperatorServer(svc.control, 1, sock_dir, request_timeout_s=0.3)
    path = await server.start()
    slow = []
    try:
        for _ in range(8):  # partial lines, never finished
            reader, writer = await asyncio.open_unix_connection(str(path))
            writer.write(b'{"command": "abo')
            await writer.drain()
            slow.append((reader, writer))
        (reply,) = await exchange_raw(path, b'{"command": "status"}\n')  # served while they hang
        assert reply["ok"] is True
        for reader, _writer in slow:
            line = await asyncio.wait_for(reader.readline(), 10.0)  # liveness bound
            assert "no complete request line" in json.loads(line)["error"]
            assert await reader.read() == b""  # and the server hung up
        assert server.timed_out == len(slow)
        assert not svc.control.take().abort  # half an abort is no abort
    finally:
        for _reader, writer in slow:
            writer.close()
        await server.close()


async def test_regression_a_client_that_never_reads_is_dropped(sock_dir: Path) -> None:
    svc = Service({"padding": "x" * 1000})
    server = OperatorServer(svc.control, 1, sock_dir, request_timeout_s=0.3)
    path = await server.start()
    client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        client.connect(str(path))
        client.setblocking(False)
        request = b'{"command": "status"}\n' * 1000
        sent = 0
        for _ in range(2000):  # write requests, read nothing, until the server stops reading
            try:
                sent += client.send(request)
            except BlockingIOError:
                await asyncio.sleep(0.01)
            except (BrokenPipeError, ConnectionResetError):
                break
            if server.timed_out:
                break
        deadline = asyncio.get_running_loop().time() + 10.0  # liveness bound
        while not server.timed_out and asyncio.get_running_loop().time() < deadline:
            await asyncio.sleep(0.02)
        assert server.timed_out == 1
        (reply,) = await exchange_raw(path, b'{"command": "status"}\n')
        assert reply["ok"] is True
    finally:
        client.close()
        await server.close()


async def test_many_clients_at_once_and_abort_gets_through_when_busy(sock_dir: Path) -> None:
    svc = Service()
    server = OperatorServer(svc.control, 1, sock_dir, max_clients=4, request_timeout_s=5.0)
    path = await server.start()
    idle = []
    try:
        results = await asyncio.gather(*[exchange_raw(path, b'{"command": "status"}\n') for _ in range(40)])
        flat = [r for replies in results for r in replies]
        assert len(flat) == 40
        assert all(r["ok"] or "busy" in r["error"] for r in flat)
        assert sum(not r["ok"] for r in flat) == server.busy_refusals
        for _ in range(10):  # connections that say nothing
            idle.append(await asyncio.open_unix_connection(str(path)))
        await asyncio.sleep(0.05)
        (refused,) = await exchange_raw(path, b'{"command": "start"}\n')
        assert refused["ok"] is False and "busy" in refused["error"]
        (abort,) = await exchange_raw(path, b'{"command": "abort", "id": 1}\n')
        assert abort["ok"] is True and abort["id"] == 1
        pending = svc.control.take()
        assert pending.abort and not pending.start
    finally:
        for _reader, writer in idle:
            writer.close()
        await server.close()


async def test_seeded_junk_over_many_connections_plus_oversized_and_slow_ones() -> None:
    report = await fuzz_operator(600, seed=2, connections=10)
    assert report.violations == [] and report.state_changes == 0 and report.served_after
    assert report.error_replies == report.junk_lines == 600
    assert report.cut_off == report.oversized + report.slowloris == 10
    assert report.ok
