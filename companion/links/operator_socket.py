"""Operator control: one Unix socket per service, newline-delimited JSON, `start|abort|engage|status`.

Socket: ``<dir>/guardian-<drone>.sock``; ``<dir>`` is given by configuration or ``--socket-dir``, else
``$XDG_RUNTIME_DIR/guardian``, else ``/tmp/guardian-<uid>``. The directory is mode 0700 and the socket
0600; a connecting process of another uid (``SO_PEERCRED``) is refused.

Protocol: one JSON object per line each way. Request ``{"command": "abort", "id": 7}`` (``id`` optional,
echoed). Response ``{"ok": true, "command": "abort", "id": 7, "result": {...}}`` or
``{"ok": false, "error": "..."}``. A malformed or oversized request gets an error response, never a
crash. ``abort`` is always delivered to the service, from any state; it is idempotent there.

Limits: a connection that sends no complete line within ``request_timeout_s`` (or does not read its
replies for that long) gets an error and is closed; beyond ``max_clients`` connections at once, a new
connection is still read for one request, served only if it is ``abort``, and otherwise told the service
is busy — so neither a stuck script nor a pile of idle connections can keep an abort out.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import json
import math
import os
import re
import socket
import stat
import struct
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

COMMANDS = ("start", "abort", "engage", "status")
MAX_REQUEST_BYTES = 4096
REQUEST_TIMEOUT_S = 10.0
MAX_CLIENTS = 16
SOCKET_NAME = re.compile(r"^guardian-(\d+)\.sock$")


class OperatorError(RuntimeError):
    """A problem with the control socket (directory unsafe, service not running, bad reply); one line."""


class ServiceNotRunning(OperatorError):
    def __init__(self, drone_id: int, path: Path, why: str) -> None:
        super().__init__(f"no Guardian service running for drone {drone_id} ({why}: {path})")
        self.drone_id = drone_id
        self.path = path


class OperatorControl(Protocol):
    """What the service gives the endpoint. Each returns a JSON-ready dict (include ``state``; set
    ``accepted: false`` and a ``message`` when a command is refused). May be sync or async."""

    def start(self) -> dict[str, Any] | Awaitable[dict[str, Any]]: ...
    def abort(self) -> dict[str, Any] | Awaitable[dict[str, Any]]: ...
    def engage(self) -> dict[str, Any] | Awaitable[dict[str, Any]]: ...
    def status(self) -> dict[str, Any] | Awaitable[dict[str, Any]]: ...


# --- paths -------------------------------------------------------------------------------------------
def default_socket_dir() -> Path:
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime:
        return Path(runtime) / "guardian"
    return Path(f"/tmp/guardian-{os.geteuid()}")


def socket_path(socket_dir: Path, drone_id: int) -> Path:
    return Path(socket_dir) / f"guardian-{drone_id}.sock"


def ensure_socket_dir(socket_dir: Path | None) -> Path:
    """Create (0700) or check the socket directory: ours, a directory, no group/other access."""
    path = Path(socket_dir) if socket_dir is not None else default_socket_dir()
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.lstat()
    except OSError as err:
        raise OperatorError(f"socket directory {path}: {err.strerror}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise OperatorError(f"socket directory {path} is not a directory")
    if st.st_uid != os.geteuid():
        raise OperatorError(f"socket directory {path} is owned by uid {st.st_uid}, not by this user")
    mode = stat.S_IMODE(st.st_mode)
    if mode != 0o700:
        raise OperatorError(
            f"socket directory {path} has mode {mode:04o}; it must be 0700 (chmod 700 {path})"
        )
    return path


def running_services(socket_dir: Path) -> list[tuple[int, Path]]:
    """(drone id, socket path) for every socket file in the directory, by drone id."""
    try:
        names = sorted(os.listdir(socket_dir))
    except OSError:
        return []
    found = []
    for name in names:
        match = SOCKET_NAME.match(name)
        if match:
            found.append((int(match.group(1)), Path(socket_dir) / name))
    return sorted(found)


def peer_uid(sock: socket.socket) -> int:
    """The uid of the process at the other end of a Unix socket (Linux ``SO_PEERCRED``)."""
    creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    _pid, uid, _gid = struct.unpack("3i", creds)
    return uid


# --- server ------------------------------------------------------------------------------------------
def _error(message: str, request_id: object = None) -> dict[str, Any]:
    reply: dict[str, Any] = {"ok": False, "error": message}
    if request_id is not None:
        reply["id"] = request_id
    return reply


def parse_request(line: bytes) -> tuple[str, object] | dict[str, Any]:
    """``(command, id)`` for a good request line, else the error reply to send."""
    try:
        request = json.loads(line)
    except (ValueError, UnicodeDecodeError) as err:
        return _error(f"request is not JSON: {err}")
    except RecursionError:
        return _error("request is not JSON we accept: nested too deeply")
    if not isinstance(request, dict):
        return _error(f"request must be a JSON object, got {type(request).__name__}")
    request_id = request.get("id")
    if request_id is not None and not isinstance(request_id, (int, str)):
        return _error("request field 'id' must be a number or a string")
    command = request.get("command")
    if command not in COMMANDS:
        return _error(f"request field 'command' must be one of {list(COMMANDS)}, got {command!r}", request_id)
    return command, request_id


class OperatorServer:
    """The control endpoint of one service. ``await start()``, then ``await close()``."""

    def __init__(
        self,
        control: OperatorControl,
        drone_id: int,
        socket_dir: Path | None = None,
        *,
        allowed_uid: int | None = None,
        request_timeout_s: float = REQUEST_TIMEOUT_S,
        max_clients: int = MAX_CLIENTS,
    ) -> None:
        self.control = control
        self.drone_id = drone_id
        self.socket_dir = socket_dir
        self.allowed_uid = os.geteuid() if allowed_uid is None else allowed_uid
        self.request_timeout_s = request_timeout_s
        self.max_clients = max_clients
        self.path: Path | None = None
        self.refused_peers = 0
        self.bad_requests = 0
        self.timed_out = 0  # connections closed for not completing a line (or not reading) in time
        self.busy_refusals = 0  # requests refused because max_clients were connected
        self._server: asyncio.base_events.Server | None = None
        self._clients: set[asyncio.Task[None]] = set()

    async def start(self) -> Path:
        directory = ensure_socket_dir(self.socket_dir)
        path = socket_path(directory, self.drone_id)
        if path.exists() or path.is_symlink():
            if _is_listening(path):
                raise OperatorError(
                    f"a Guardian service for drone {self.drone_id} is already running at {path}"
                )
            path.unlink()  # stale socket of a service that died
        self._server = await asyncio.start_unix_server(self._serve, path=str(path), limit=MAX_REQUEST_BYTES)
        os.chmod(path, 0o600)
        self.path = path
        return path

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        for task in list(self._clients):
            task.cancel()
        for task in list(self._clients):
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self.path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            self.path = None

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._clients.add(task)
        try:
            sock = writer.get_extra_info("socket")
            try:
                uid = peer_uid(sock)
            except OSError:
                uid = -1
            if uid != self.allowed_uid:
                self.refused_peers += 1
                await self._send(writer, _error(f"refused: peer uid {uid} is not the service's uid"))
                return
            busy = len(self._clients) > self.max_clients
            while True:
                try:
                    line = await asyncio.wait_for(reader.readuntil(b"\n"), self.request_timeout_s)
                except asyncio.IncompleteReadError as err:
                    if err.partial.strip():
                        await self._answer(writer, err.partial, busy)
                    return
                except asyncio.LimitOverrunError:
                    self.bad_requests += 1
                    await self._send(writer, _error(f"request longer than {MAX_REQUEST_BYTES} bytes"))
                    return  # the rest of the line cannot be trusted: hang up
                except TimeoutError:
                    self.timed_out += 1
                    message = f"no complete request line within {self.request_timeout_s:g} s"
                    await self._send(writer, _error(message))
                    return
                if line.strip():
                    await self._answer(writer, line, busy)
                    if busy:
                        return  # one request only while over the limit
        except TimeoutError:  # the client does not read its replies
            self.timed_out += 1
        except (ConnectionError, OSError):
            pass
        finally:
            self._clients.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _answer(self, writer: asyncio.StreamWriter, line: bytes, busy: bool = False) -> None:
        parsed = parse_request(line)
        if isinstance(parsed, dict):
            self.bad_requests += 1
            await self._send(writer, parsed)
            return
        command, request_id = parsed
        if busy and command != "abort":
            self.busy_refusals += 1
            message = f"busy: more than {self.max_clients} connections; only abort is served"
            await self._send(writer, _error(message, request_id))
            return
        reply = await self.dispatch(command)
        if request_id is not None:
            reply["id"] = request_id
        await self._send(writer, reply)

    async def _send(self, writer: asyncio.StreamWriter, reply: dict[str, Any]) -> None:
        writer.write(_json_line(reply))
        await asyncio.wait_for(writer.drain(), self.request_timeout_s)

    async def dispatch(self, command: str) -> dict[str, Any]:
        """Call the service's handler; its failure becomes an error reply, never an exception here."""
        try:
            result = getattr(self.control, command)()
            if inspect.isawaitable(result):
                result = await result
            if not isinstance(result, dict):
                raise TypeError(f"{command}() returned {type(result).__name__}, not a dict")
            result = _json_ready(result)
            _json_line(result)  # fail here, not half-way through a write
        except Exception as err:
            return _error(f"{command} failed in the service: {type(err).__name__}: {err}")
        return {"ok": True, "command": command, "drone": self.drone_id, "result": result}


def _json_line(reply: dict[str, Any]) -> bytes:
    return json.dumps(reply, allow_nan=False, default=str).encode() + b"\n"


def _json_ready(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, inf: not JSON) replaced by None, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    return value


def _is_listening(path: Path) -> bool:
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(0.5)
    try:
        probe.connect(str(path))
    except OSError:
        return False
    finally:
        probe.close()
    return True


# --- client ------------------------------------------------------------------------------------------
def send_command(path: Path, command: str, drone_id: int, timeout_s: float = 3.0) -> dict[str, Any]:
    """One request over a blocking socket; raises ``ServiceNotRunning`` or ``OperatorError``."""
    if command not in COMMANDS:
        raise OperatorError(f"unknown command {command!r}; one of {list(COMMANDS)}")
    if not path.exists():
        raise ServiceNotRunning(drone_id, path, "no socket")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        try:
            sock.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            raise ServiceNotRunning(drone_id, path, "nothing listening on the socket") from None
        except PermissionError:
            raise OperatorError(f"no permission to use {path} (another user's service?)") from None
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # refused: its reply is waiting
            sock.sendall(json.dumps({"command": command}).encode() + b"\n")
        data = b""
        while not data.endswith(b"\n"):
            try:
                chunk = sock.recv(65536)
            except ConnectionResetError:
                break
            if not chunk:
                break
            data += chunk
    except TimeoutError:
        raise OperatorError(f"drone {drone_id}: no reply within {timeout_s} s on {path}") from None
    except OSError as err:
        raise OperatorError(f"drone {drone_id}: {err.strerror or err} on {path}") from None
    finally:
        sock.close()
    try:
        reply = json.loads(data)
    except ValueError:
        raise OperatorError(f"drone {drone_id}: unreadable reply {data[:80]!r}") from None
    if not isinstance(reply, dict):
        raise OperatorError(f"drone {drone_id}: reply is not a JSON object")
    return reply


# --- a ready-made OperatorControl for the service loop -------------------------------------------------
@dataclass
class PendingCommands:
    start: bool = False
    abort: bool = False
    engage: bool = False


class LatchedCommands:
    """Operator commands latched for the next control tick (read with ``take()`` into ``Facts``).

    ``status_provider`` returns the service's latest status dict (state, reason, ...). ``on_abort`` (if
    given) is called at once on `abort`, so the service can act before its next tick.
    """

    def __init__(
        self,
        status_provider: Callable[[], dict[str, Any]],
        *,
        engage_allowed: Callable[[], bool] | None = None,
        on_abort: Callable[[], None] | None = None,
    ) -> None:
        self._status = status_provider
        self._engage_allowed = engage_allowed
        self._on_abort = on_abort
        self._pending = PendingCommands()

    def take(self) -> PendingCommands:
        pending, self._pending = self._pending, PendingCommands()
        return pending

    def _reply(self, accepted: bool, message: str) -> dict[str, Any]:
        return {**self._status(), "accepted": accepted, "message": message}

    def start(self) -> dict[str, Any]:
        self._pending.start = True
        return self._reply(True, "start requested (applies at the next tick)")

    def abort(self) -> dict[str, Any]:
        self._pending.abort = True
        if self._on_abort is not None:
            with contextlib.suppress(Exception):  # abort must be acknowledged whatever the hook does
                self._on_abort()
        return self._reply(True, "abort requested")

    def engage(self) -> dict[str, Any]:
        if self._engage_allowed is not None and not self._engage_allowed():
            return self._reply(False, "engage refused: only between preflight and take-down")
        self._pending.engage = True
        return self._reply(True, "engagement authorised (applies at the next tick)")

    def status(self) -> dict[str, Any]:
        return self._status()
