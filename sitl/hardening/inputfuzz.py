"""Fuzzing the other inputs: mission files (random edits of the shipped ones) and the operator socket.

:func:`fuzz_missions` edits the shipped missions at random — a key deleted, renamed or given an odd value
(wrong type, out of range, non-finite, huge), or the TOML text itself garbled — and checks that the
loader either returns a ``Mission`` or raises ``MissionError`` naming the edited key (any other exception
is a violation). :func:`fuzz_operator` sends junk request lines to a running ``OperatorServer`` in front of
a real state machine and checks that every line got a JSON error, the server still serves, and the
state did not change. Both return counts for ``benchmarks/hardening_report.py``; the tests use the same
generators.
"""

from __future__ import annotations

import asyncio
import copy
import datetime
import json
import math
import random
import shutil
import tempfile
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from companion.core.statemachine import Facts, MissionState, MissionStateMachine
from companion.links.operator_socket import MAX_REQUEST_BYTES, LatchedCommands, OperatorServer
from companion.mission import Mission, MissionError, load_mission, mission_from_dict, shipped_missions

# A cross-key rule names the other key of the pair, not necessarily the edited one.
CONSISTENCY_MARKERS = (
    "must be greater than",
    "must be less than",
    "must be above",
    "shorter than one step",
    "must not exceed",
    "different ports",
)


def shipped_texts() -> dict[str, str]:
    root = resources.files("companion.missions")
    return {name: root.joinpath(f"{name}.toml").read_text() for name in shipped_missions()}


def key_paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path (table keys and array indices) in a raw mission table."""
    out = []
    if isinstance(node, dict):
        for key, value in node.items():
            out.append((*prefix, key))
            out += key_paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            out.append((*prefix, i))
            out += key_paths(value, (*prefix, i))
    return out


def path_text(path: tuple) -> str:
    """``("guardians", "start_ned_m", 1, 2)`` -> ``guardians.start_ned_m[1][2]``, as MissionError says it."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def _parent(raw: Any, path: tuple) -> Any:
    for part in path[:-1]:
        raw = raw[part]
    return raw


def odd_value(rng: random.Random) -> Any:
    return rng.choice(
        [
            lambda: "".join(rng.choice("abc_-. 9") for _ in range(rng.randint(0, 6))),
            lambda: rng.random() < 0.5,
            lambda: rng.randint(-(10**12), 10**12),
            lambda: rng.choice([10**400, -(10**400), 2**63, -1, 0]),
            lambda: rng.choice([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324]),
            lambda: rng.uniform(-1e6, 1e6),
            lambda: [rng.uniform(-10, 10) for _ in range(rng.randint(0, 4))],
            lambda: {"x": rng.randint(0, 9)},
            lambda: datetime.datetime(1979, 5, 27, 7, 32),
            lambda: [[1.0, 2.0, 3.0]],
        ]
    )()


def edit_mission(raw: dict[str, Any], rng: random.Random) -> tuple[dict[str, Any], str, str]:
    """(edited copy, the key path the error must name, the operation)."""
    path = rng.choice(key_paths(raw))
    edited = copy.deepcopy(raw)
    parent = _parent(edited, path)
    op = rng.choice(("delete", "rename", "replace"))
    if op == "delete" and isinstance(parent, dict):
        del parent[path[-1]]
        return edited, path_text(path), op
    if op == "rename" and isinstance(parent, dict):
        new = "".join(rng.choice("abcdefghijklmnopqrstuvwxyz_0123456789") for _ in range(rng.randint(1, 12)))
        if new not in parent:
            parent[new] = parent.pop(path[-1])
            return edited, path_text((*path[:-1], new)), op
    parent[path[-1]] = odd_value(rng)
    return edited, path_text(path), "replace"


def garble(text: str, rng: random.Random) -> bytes:
    """The TOML text with a few random deletions, insertions and overwrites."""
    data = bytearray(text.encode())
    for _ in range(rng.randint(1, 6)):
        at = rng.randrange(len(data) + 1)
        blob = rng.randbytes(rng.randint(0, 6))
        action = rng.randrange(4)
        if action == 0:
            del data[at : at + len(blob) + 1]
        elif action == 1:
            data[at:at] = blob
        elif action == 2:
            data[at : at + len(blob)] = blob
        else:
            data[at:at] = rng.choice([b'\n[x]\n"', b"= = =", b"[[", b"\n" + b"[" * 3000])
    return bytes(data)


def error_names_key(err: MissionError, path: str) -> bool:
    message = str(err)
    return path in message or any(marker in message for marker in CONSISTENCY_MARKERS)


@dataclass
class MissionFuzzReport:
    edits: int = 0
    garbled: int = 0
    loaded: int = 0
    refused: int = 0  # MissionError naming the key (or a garbled file's name)
    violations: list[str] = field(default_factory=list)  # another exception, or an error without the key

    @property
    def ok(self) -> bool:
        return not self.violations


def fuzz_missions(count: int, seed: int = 0) -> MissionFuzzReport:
    """``count`` random key edits and ``count // 4`` garbled files of the shipped missions."""
    rng = random.Random(seed)
    texts = shipped_texts()
    raws = {name: tomllib.loads(text) for name, text in texts.items()}
    report = MissionFuzzReport()
    for _ in range(count):
        name = rng.choice(sorted(raws))
        edited, path, op = edit_mission(raws[name], rng)
        report.edits += 1
        try:
            result = mission_from_dict(edited)
        except MissionError as err:
            if error_names_key(err, path):
                report.refused += 1
            else:
                report.violations.append(f"{op} {path}: {err}")
        except Exception as err:
            report.violations.append(f"{op} {path}: {type(err).__name__}: {err}")
        else:
            report.loaded += isinstance(result, Mission)
    tmp = Path(tempfile.mkdtemp(prefix="gmfz"))
    try:
        for i in range(count // 4):
            path = tmp / f"m{i}.toml"
            path.write_bytes(garble(texts[rng.choice(sorted(texts))], rng))
            report.garbled += 1
            try:
                load_mission(str(path))
                report.loaded += 1
            except MissionError as err:
                if str(path) in str(err):
                    report.refused += 1
                else:
                    report.violations.append(f"garbled {path.name}: {err}")
            except Exception as err:
                report.violations.append(f"garbled {path.name}: {type(err).__name__}: {err}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return report


# --- the operator socket --------------------------------------------------------------------------
def junk_request_lines(rng: random.Random, count: int) -> list[bytes]:
    """Request lines that are not a valid request (each under the size limit, newline-terminated)."""
    makers = [
        lambda: rng.randbytes(rng.randint(1, 200)).replace(b"\n", b""),
        lambda: b"[" * rng.randint(1000, MAX_REQUEST_BYTES - 2),
        lambda: b'{"command": "abort"' * rng.randint(1, 3),  # truncated JSON naming a command
        lambda: b'{"command": "ABORT"}',
        lambda: b'{"command": ["abort"]}',
        lambda: b'{"command": "abort", "id": {"x": 1}}',
        lambda: b'{"command": "start", "id": NaN, "x": 1}',
        lambda: b'{"command": "status", "id": 1e999}',  # an infinite id
        lambda: b'{"command": "status", "id": ' + b"9" * 4050 + b"x}",
        lambda: b'"abort"',
        lambda: b"\x00\x00\x00",
        lambda: b'{"command": "engage"\x00}',
        lambda: json.dumps({"command": rng.choice(["go", "", None, 1, True])}).encode(),
    ]
    lines: list[bytes] = []
    while len(lines) < count:
        line = rng.choice(makers)()
        if len(line) < MAX_REQUEST_BYTES and line.strip():
            lines.append(line + b"\n")
    return lines


@dataclass
class OperatorFuzzReport:
    junk_lines: int = 0
    error_replies: int = 0
    connections: int = 0
    oversized: int = 0
    slowloris: int = 0
    cut_off: int = 0  # oversized + slow connections the server closed with an error
    state_changes: int = 0  # must be 0
    served_after: bool = False  # a good status request answered at the end
    violations: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (
            not self.violations
            and self.state_changes == 0
            and self.served_after
            and self.error_replies == self.junk_lines
            and self.cut_off == self.oversized + self.slowloris
        )


async def exchange_raw(path: Path, payload: bytes) -> list[dict[str, Any]]:
    """Send raw bytes to an operator socket, close our side, return every JSON reply line."""
    reader, writer = await asyncio.open_unix_connection(str(path))
    writer.write(payload)
    await writer.drain()
    writer.write_eof()
    data = await reader.read()
    writer.close()
    await writer.wait_closed()
    return [json.loads(line) for line in data.splitlines() if line.strip()]


async def fuzz_operator(count: int, seed: int = 0, connections: int = 20) -> OperatorFuzzReport:
    """``count`` junk lines over ``connections`` concurrent connections, plus oversized and slow ones."""
    rng = random.Random(seed)
    machine = MissionStateMachine()
    control = LatchedCommands(lambda: {"state": machine.state.name}, engage_allowed=machine.engage_allowed)
    base = Path(tempfile.mkdtemp(prefix="gofz"))
    server = OperatorServer(control, 1, base / "run", request_timeout_s=0.5, max_clients=connections + 16)
    path = await server.start()
    report = OperatorFuzzReport()
    try:
        lines = junk_request_lines(rng, count)
        chunks = [lines[i::connections] for i in range(connections)]
        results = await asyncio.gather(*(exchange_raw(path, b"".join(chunk)) for chunk in chunks))
        report.junk_lines, report.connections = len(lines), connections
        for chunk, replies in zip(chunks, results, strict=True):
            if len(replies) != len(chunk):
                report.violations.append(f"{len(chunk)} lines, {len(replies)} replies")
            report.error_replies += sum(1 for r in replies if r.get("ok") is False and r.get("error"))
        oversized = [b'{"command": "' + b"a" * (2 * MAX_REQUEST_BYTES) + b'"}\n' for _ in range(5)]
        for payload in oversized:
            replies = await exchange_raw(path, payload)
            report.oversized += 1
            report.cut_off += bool(replies) and "longer than" in replies[0].get("error", "")
        slow = []
        for _ in range(5):
            reader, writer = await asyncio.open_unix_connection(str(path))
            writer.write(b'{"command": "abo')
            await writer.drain()
            slow.append((reader, writer))
        for reader, writer in slow:
            report.slowloris += 1
            line = await asyncio.wait_for(reader.readline(), 10.0)
            report.cut_off += b"no complete request line" in line
            writer.close()
        pending = control.take()
        report.state_changes = int(pending.start) + int(pending.abort) + int(pending.engage)
        machine.step(Facts(now_s=1.0, start=pending.start, abort=pending.abort, engage=pending.engage))
        if machine.state is not MissionState.IDLE:
            report.state_changes += 1
        (status,) = await exchange_raw(path, b'{"command": "status"}\n')
        report.served_after = status.get("ok") is True
    finally:
        await server.close()
        shutil.rmtree(base, ignore_errors=True)
    return report
