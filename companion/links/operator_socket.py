"""Operator control: one Unix socket per service, newline-delimited JSON, `start|abort|engage|status`.

Socket: ``<dir>/guardian-<drone>.sock``. The service's ``<dir>`` (``service_socket_dir``): ``--socket-dir``,
else ``$GUARDIAN_SOCKET_DIR``, else ``$RUNTIME_DIRECTORY`` (set by systemd from the unit's
``RuntimeDirectory=guardian/%i``: ``/run/guardian/<drone>``), else the user's directory
``$XDG_RUNTIME_DIR/guardian``, else ``/tmp/guardian-<uid>``. The CLI (``find_sockets``) looks in
``--socket-dir`` or ``$GUARDIAN_SOCKET_DIR`` when given, else in ``/run/guardian/<drone>/`` (the unit's
location) and then in the user's directory. The directory is mode 0700 and the socket 0600; a connecting
process of another uid (``SO_PEERCRED``) is refused.

The client trusts a socket only after checking, before it sends anything: the directory is a real
directory (not a symlink) owned by the client's uid with no group/other access, the socket file is a
socket owned by that uid, and the process listening on it (``SO_PEERCRED``) runs as that uid. A socket
planted by another user (e.g. a ``/tmp/guardian-<uid>`` made first by someone else) is refused.

Protocol: one JSON object per line each way. Request ``{"command": "abort", "id": 7}`` (``id`` optional,
echoed). Response ``{"ok": true, "command": "abort", "id": 7, "result": {...}}`` or
``{"ok": false, "error": "..."}``. A malformed or oversized request gets an error response, never a
crash. ``abort`` is always delivered to the service, from any state; it is idempotent there.

Limits: a connection that sends no complete line within ``request_timeout_s`` (or does not read its
replies for that long) gets an error and is closed; beyond ``max_clients`` connections at once, a new
connection is still read for one request, served only if it is ``abort``, and otherwise told the service
is busy. The server never holds more than ``max_connections`` connections (``connection_cap``: well below
the process's file-descriptor limit): a connection arriving at the cap closes the oldest one that is not
being answered, so the process always has a descriptor to accept the next one with. Neither a stuck script
nor a pile of idle connections, however many, can keep an abort out.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import inspect
import json
import math
import os
import re
import socket
import stat
import struct
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

COMMANDS = ("start", "abort", "engage", "status")
MAX_REQUEST_BYTES = 4096
REQUEST_TIMEOUT_S = 10.0
MAX_CLIENTS = 16
MAX_CONNECTIONS = 64  # hard cap on connections held at once (fewer under a low descriptor limit)
FD_SHARE_FOR_CONNECTIONS = 4  # at most 1/4 of RLIMIT_NOFILE goes to operator connections
LISTEN_BACKLOG = 64
ACCEPT_BURST = 8  # connections accepted per readiness of the listening socket
ACCEPT_RETRY_S = 0.1  # after an accept() failure that dropping a connection did not cure
OUT_OF_DESCRIPTORS = frozenset({errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM})
SOCKET_NAME = re.compile(r"^guardian-(\d+)\.sock$")
SOCKET_DIR_ENV = "GUARDIAN_SOCKET_DIR"  # overrides every default location, for the service and the CLI
SYSTEM_RUNTIME_ROOT = Path("/run/guardian")  # the unit's RuntimeDirectory=guardian/%i is <this>/<drone>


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
    """The user's socket directory: ``$GUARDIAN_SOCKET_DIR``, ``$XDG_RUNTIME_DIR/guardian`` or
    ``/tmp/guardian-<uid>``."""
    override = os.environ.get(SOCKET_DIR_ENV)
    if override:
        return Path(override)
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime:
        return Path(runtime) / "guardian"
    return Path(f"/tmp/guardian-{os.geteuid()}")


def service_socket_dir(explicit: Path | None = None) -> Path:
    """Where a service puts its socket: ``explicit``, ``$GUARDIAN_SOCKET_DIR``, systemd's
    ``$RUNTIME_DIRECTORY`` (its first entry), else the user's directory."""
    if explicit is not None:
        return Path(explicit)
    if os.environ.get(SOCKET_DIR_ENV):
        return default_socket_dir()
    runtime_directory = os.environ.get("RUNTIME_DIRECTORY", "").split(":")[0]
    if runtime_directory:
        return Path(runtime_directory)
    return default_socket_dir()


def system_socket_dir(drone_id: int, root: Path | None = None) -> Path:
    """The unit's location for drone ``drone_id``: ``/run/guardian/<drone>``."""
    return (SYSTEM_RUNTIME_ROOT if root is None else Path(root)) / str(drone_id)


def client_socket_dirs(explicit: Path | None = None, *, system_root: Path | None = None) -> list[Path]:
    """The directories the CLI searches, in order: ``explicit`` or ``$GUARDIAN_SOCKET_DIR`` alone when
    given, else every ``/run/guardian/<N>`` then the user's directory."""
    if explicit is not None:
        return [Path(explicit)]
    if os.environ.get(SOCKET_DIR_ENV):
        return [default_socket_dir()]
    root = SYSTEM_RUNTIME_ROOT if system_root is None else Path(system_root)
    try:
        numbered = sorted((int(p.name), p) for p in root.iterdir() if p.name.isdigit())
    except OSError:
        numbered = []
    return [p for _, p in numbered] + [default_socket_dir()]


def find_sockets(
    explicit: Path | None = None, drone_id: int | None = None, *, system_root: Path | None = None
) -> list[tuple[int, Path]]:
    """(drone id, socket path) of the services the CLI can see, one per drone (the first directory in
    ``client_socket_dirs`` order wins); with ``drone_id``, that drone only (its first candidate path
    when none exists, so the caller can say where it looked)."""
    dirs = client_socket_dirs(explicit, system_root=system_root)
    found: dict[int, Path] = {}
    for directory in dirs:
        for number, path in running_services(directory):
            found.setdefault(number, path)
    if drone_id is not None:
        if drone_id in found:
            return [(drone_id, found[drone_id])]
        root = SYSTEM_RUNTIME_ROOT if system_root is None else Path(system_root)
        first = dirs[0] if explicit is not None or len(dirs) == 1 else system_socket_dir(drone_id, root)
        return [(drone_id, socket_path(first, drone_id))]
    return sorted(found.items())


def connection_cap(limit: int = MAX_CONNECTIONS) -> int:
    """Connections the server holds at once: ``limit``, or a quarter of the soft file-descriptor limit
    if that is lower (at least 4), so accepting one more never fails for want of a descriptor."""
    try:
        import resource

        soft, _hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    except (ImportError, OSError, ValueError):
        return limit
    if soft == resource.RLIM_INFINITY or soft <= 0:
        return limit
    return max(4, min(limit, soft // FD_SHARE_FOR_CONNECTIONS))


def socket_path(socket_dir: Path, drone_id: int) -> Path:
    return Path(socket_dir) / f"guardian-{drone_id}.sock"


def ensure_socket_dir(socket_dir: Path | None) -> Path:
    """Create (0700) or check the socket directory: ours, a directory, no group/other access."""
    path = service_socket_dir(socket_dir)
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


@dataclass(eq=False)
class _Connection:
    """One accepted connection: its socket, the task serving it, its stream once it has one."""

    sock: socket.socket
    task: asyncio.Task[None] | None = None
    writer: asyncio.StreamWriter | None = None

    def drop(self) -> None:
        """Release the descriptor now and stop serving."""
        transport = self.writer.transport if self.writer is not None else None
        if transport is not None:
            transport.abort()
        else:
            self.sock.close()
        if self.task is not None:
            self.task.cancel()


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
        max_connections: int | None = None,
    ) -> None:
        self.control = control
        self.drone_id = drone_id
        self.socket_dir = socket_dir
        self.allowed_uid = os.geteuid() if allowed_uid is None else allowed_uid
        self.request_timeout_s = request_timeout_s
        self.max_connections = connection_cap() if max_connections is None else max_connections
        if self.max_connections < 2:
            raise ValueError(f"max_connections must be at least 2, got {self.max_connections}")
        self.max_clients = min(max_clients, self.max_connections - 1)
        self.path: Path | None = None
        self.refused_peers = 0
        self.bad_requests = 0
        self.timed_out = 0  # connections closed for not completing a line (or not reading) in time
        self.busy_refusals = 0  # requests refused because max_clients were connected
        self.evicted = 0  # idle connections closed to make room at max_connections
        self.most_connections = 0  # the most connections held at once
        self.accept_errors = 0  # accept() failures other than "nothing waiting"
        self._listener: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop  # set by start()
        self._clients: dict[_Connection, None] = {}  # in arrival order
        self._answering: set[asyncio.Task[None]] = set()

    async def start(self) -> Path:
        directory = ensure_socket_dir(self.socket_dir)
        path = socket_path(directory, self.drone_id)
        if path.exists() or path.is_symlink():
            if is_listening(path):
                raise OperatorError(
                    f"a Guardian service for drone {self.drone_id} is already running at {path}"
                )
            path.unlink()  # stale socket of a service that died
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            listener.bind(str(path))
            os.chmod(path, 0o600)
            listener.listen(LISTEN_BACKLOG)
            listener.setblocking(False)
        except OSError:
            listener.close()
            raise
        self._listener = listener
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(listener.fileno(), self._accept)
        self.path = path
        return path

    async def close(self) -> None:
        if self._listener is not None:
            self._loop.remove_reader(self._listener.fileno())
            self._listener.close()
            self._listener = None
        records = list(self._clients)
        for record in records:
            record.drop()
        for record in records:
            if record.task is not None:
                with contextlib.suppress(asyncio.CancelledError):
                    await record.task
        if self.path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            self.path = None

    def _accept(self) -> None:
        """The listening socket is readable: accept a few connections, each counted (and room made at
        the cap) the moment it is accepted, not when its task first runs."""
        listener = self._listener
        if listener is None:
            return
        for _ in range(ACCEPT_BURST):
            try:
                conn, _address = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as err:
                if err.errno in OUT_OF_DESCRIPTORS and self._drop_oldest_idle():
                    continue  # a descriptor is free again: accept the connection still waiting
                self.accept_errors += 1
                self._loop.remove_reader(listener.fileno())  # retry shortly, do not spin
                self._loop.call_later(ACCEPT_RETRY_S, self._resume_accepting, listener)
                return
            self._make_room()
            record = _Connection(conn)
            self._clients[record] = None
            self.most_connections = max(self.most_connections, len(self._clients))
            record.task = self._loop.create_task(self._run(record))

    def _resume_accepting(self, listener: socket.socket) -> None:
        if self._listener is listener:
            self._loop.add_reader(listener.fileno(), self._accept)

    async def _run(self, record: _Connection) -> None:
        try:
            record.sock.setblocking(False)
            reader, writer = await asyncio.open_unix_connection(sock=record.sock, limit=MAX_REQUEST_BYTES)
        except (OSError, ValueError, asyncio.CancelledError):  # dropped before it got a transport
            record.sock.close()
            self._clients.pop(record, None)
            return
        record.writer = writer
        with contextlib.suppress(asyncio.CancelledError):  # cancelled: dropped at the cap or closing
            await self._serve(reader, writer, record)

    async def _serve(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, record: _Connection
    ) -> None:
        task = asyncio.current_task()
        assert task is not None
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
            self._clients.pop(record, None)
            self._answering.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    def _make_room(self) -> None:
        """At ``max_connections``: drop the oldest connections not being answered (idle, or waiting for a
        line) until there is room for one more."""
        while len(self._clients) >= self.max_connections and self._drop_oldest_idle():
            pass

    def _drop_oldest_idle(self) -> bool:
        for record in self._clients:
            if record.task is None or record.task not in self._answering:
                del self._clients[record]
                self.evicted += 1
                record.drop()
                return True
        return False

    async def _answer(self, writer: asyncio.StreamWriter, line: bytes, busy: bool = False) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._answering.add(task)
        try:
            await self._answer_line(writer, line, busy)
        finally:
            self._answering.discard(task)  # type: ignore[arg-type]

    async def _answer_line(self, writer: asyncio.StreamWriter, line: bytes, busy: bool) -> None:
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


def is_listening(path: Path) -> bool:
    """Something accepts connections on the Unix socket ``path``."""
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
def check_socket_trust(path: Path, drone_id: int, expected_uid: int | None = None) -> None:
    """Refuse a socket the client must not trust: its directory must be a real directory (``lstat``: not a
    symlink) owned by ``expected_uid`` (default: ours) with no group/other access, and the socket file a
    socket owned by that uid. Raises ``ServiceNotRunning`` (nothing there) or ``OperatorError``."""
    uid = os.geteuid() if expected_uid is None else expected_uid
    path = Path(path)
    directory = path.parent
    try:
        dst = os.lstat(directory)
    except FileNotFoundError:
        raise ServiceNotRunning(drone_id, path, "no socket directory") from None
    except OSError as err:
        raise OperatorError(f"drone {drone_id}: socket directory {directory}: {err.strerror}") from None
    refuse = f"drone {drone_id}: refusing the socket {path}:"
    if not stat.S_ISDIR(dst.st_mode):
        raise OperatorError(f"{refuse} {directory} is not a directory (a symlink?)")
    if dst.st_uid != uid:
        raise OperatorError(f"{refuse} its directory is owned by uid {dst.st_uid}, not uid {uid} (planted?)")
    mode = stat.S_IMODE(dst.st_mode)
    if mode & 0o077:
        raise OperatorError(f"{refuse} its directory has mode {mode:04o}; it must be 0700")
    try:
        sst = os.lstat(path)
    except FileNotFoundError:
        raise ServiceNotRunning(drone_id, path, "no socket") from None
    except OSError as err:
        raise OperatorError(f"drone {drone_id}: {path}: {err.strerror}") from None
    if not stat.S_ISSOCK(sst.st_mode):
        raise OperatorError(f"{refuse} it is not a socket")
    if sst.st_uid != uid:
        raise OperatorError(f"{refuse} it is owned by uid {sst.st_uid}, not uid {uid} (planted?)")


def _connect_waiting(sock: socket.socket, path: Path, timeout_s: float) -> None:
    """``connect``, trying again while the listening backlog is full (a Unix socket with a timeout answers
    EAGAIN at once then, rather than waiting), up to ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    delay_s = 0.005
    while True:
        try:
            sock.connect(str(path))
            return
        except BlockingIOError:
            if time.monotonic() + delay_s > deadline:
                raise TimeoutError from None
            time.sleep(delay_s)
            delay_s = min(2 * delay_s, 0.1)


def send_command(
    path: Path, command: str, drone_id: int, timeout_s: float = 3.0, *, expected_uid: int | None = None
) -> dict[str, Any]:
    """One request over a blocking socket; raises ``ServiceNotRunning`` or ``OperatorError``.

    Nothing is sent before ``check_socket_trust`` has passed and the listening process's uid
    (``SO_PEERCRED``) is ``expected_uid`` (default: ours)."""
    if command not in COMMANDS:
        raise OperatorError(f"unknown command {command!r}; one of {list(COMMANDS)}")
    uid = os.geteuid() if expected_uid is None else expected_uid
    check_socket_trust(path, drone_id, uid)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        try:
            _connect_waiting(sock, path, timeout_s)
        except (ConnectionRefusedError, FileNotFoundError):
            raise ServiceNotRunning(drone_id, path, "nothing listening on the socket") from None
        except PermissionError:
            raise OperatorError(f"no permission to use {path} (another user's service?)") from None
        server_uid = peer_uid(sock)
        if server_uid != uid:
            raise OperatorError(
                f"drone {drone_id}: refusing the socket {path}: it is served by uid {server_uid}, "
                f"not uid {uid} (planted?)"
            )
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
