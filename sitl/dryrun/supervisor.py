"""The two ``guardian run`` processes: start each in its own process group, talk to it over its operator
socket, and stop it (and anything it started) for certain on success, failure and Ctrl-C.

Stopping: SIGINT to the process group (the service leaves the vehicle holding or landing, then exits),
SIGTERM after ``grace_s``, SIGKILL after ``kill_after_s`` more; then SIGKILL to whatever is left in the
group. The run's own Ctrl-C never reaches the services directly (own session): the supervisor decides.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.links.operator_socket import (
    OperatorError,
    default_socket_dir,
    ensure_socket_dir,
    is_listening,
    send_command,
    socket_path,
)

# -P: the services import the installed Guardian, never a source tree in the current directory (a dry run
# started from the repository root of a non-editable install would otherwise import ./companion).
DEFAULT_SERVICE_COMMAND: tuple[str, ...] = (sys.executable, "-P", "-m", "companion", "run")


def run_argv(
    base: Sequence[str],
    *,
    mission: str,
    drone: int,
    autopilot_url: str,
    key_path: Path,
    socket_dir: Path,
    log_path: Path,
    overrides: Sequence[str] = (),
    ground: tuple[int, Path] | None = None,
) -> list[str]:
    """The ``guardian run`` command line (companion.commands.run) for one dry-run service; ``ground``
    (port, operator key file) opens its ground link on loopback."""
    argv = [
        *base,
        "--mission", mission,
        "--drone", str(drone),
        "--autopilot", autopilot_url,
        "--key", str(key_path),
        "--socket-dir", str(socket_dir),
        "--log", str(log_path),
    ]
    if ground is not None:
        argv += ["--ground-listen", f"127.0.0.1:{ground[0]}", "--operator-key", str(ground[1])]
    for override in overrides:
        argv += ["--set", override]
    return argv


@dataclass
class ServiceProcess:
    """One service process; ``output_path`` receives its stdout and stderr."""

    drone: int
    argv: list[str]
    output_path: Path
    process: subprocess.Popen | None = None
    started_monotonic_s: float = 0.0
    stop_signals: list[str] = field(default_factory=list)  # what stop() had to send

    def start(self) -> None:
        with open(self.output_path, "ab") as output:
            self.process = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=output,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # own process group: our Ctrl-C does not reach it, killpg does
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        self.started_monotonic_s = time.monotonic()

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    @property
    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def last_output_line(self) -> str:
        """The last non-empty line the service printed (its one-line reason on failure)."""
        try:
            lines = self.output_path.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            return ""
        for line in reversed(lines):
            if line.strip():
                return line.strip()
        return ""

    async def wait(self, timeout_s: float) -> int | None:
        deadline = time.monotonic() + timeout_s
        while self.running() and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        return self.returncode

    def _signal_group(self, sig: signal.Signals) -> None:
        if self.process is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, sig)

    async def stop(self, grace_s: float = 8.0, kill_after_s: float = 3.0) -> int | None:
        """Stop the service and its process group; returns its exit status."""
        if self.process is None:
            return None
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, kill_after_s), (signal.SIGKILL, 2.0)):
            if not self.running():
                break
            self.stop_signals.append(sig.name)
            self._signal_group(sig)
            await self.wait(wait_s)
        self._signal_group(signal.SIGKILL)  # children left behind in the group, if any
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=2.0)
        # SIGKILL is delivered asynchronously: wait until the group's last member is really gone, so that
        # "stopped" means no process is left (a child could still be running for a few ms otherwise).
        deadline = time.monotonic() + 2.0
        while self.group_alive() and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        return self.returncode

    def group_alive(self) -> bool:
        """Is any process of this service's group still alive (zombies awaiting their reaper do not count)?"""
        if self.process is None:
            return False
        return bool(live_group_members(self.process.pid))


def live_group_members(pgid: int) -> list[int]:
    """Pids of the live (not zombie) processes in process group ``pgid``, from /proc (Linux)."""
    proc = Path("/proc")
    if not proc.is_dir():  # not Linux: signal 0 cannot tell zombies apart
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return []
        return [pgid]
    members = []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[-1].split()  # after "pid (comm)": state ppid pgrp ...
        if len(fields) >= 3 and int(fields[2]) == pgid and fields[0] != "Z":
            members.append(int(entry.name))
    return members


async def operator_command(
    socket_dir: Path, drone: int, command: str, timeout_s: float = 2.0
) -> dict[str, Any]:
    """Send an operator command without blocking the event loop; raises ``OperatorError``."""
    path = socket_path(socket_dir, drone)
    return await asyncio.to_thread(send_command, path, command, drone, timeout_s)


async def wait_for_operator(
    service: ServiceProcess, socket_dir: Path, timeout_s: float
) -> dict[str, Any]:
    """Poll `status` until the service answers; OperatorError if it exits or does not answer in time."""
    deadline = time.monotonic() + timeout_s
    last = "no reply"
    while time.monotonic() < deadline:
        if not service.running():
            raise OperatorError(
                f"guardian {service.drone} exited with status {service.returncode} before it answered: "
                f"{service.last_output_line() or 'no output'}"
            )
        try:
            reply = await operator_command(socket_dir, service.drone, "status", 1.0)
        except OperatorError as err:
            last = str(err)
        else:
            if reply.get("ok"):
                return reply
            last = str(reply.get("error"))
        await asyncio.sleep(0.1)
    raise OperatorError(f"guardian {service.drone} did not answer `status` within {timeout_s:.0f} s ({last})")


DRY_RUN_LOCK_NAME = "dry-run.lock"  # held in the operator socket directory while a dry run uses it


@dataclass
class SocketDirClaim:
    """The operator socket directory a dry run's services use: the operator's default one when it is
    free (so `guardian abort --all` from another terminal reaches them), else a private one."""

    path: Path
    private: bool
    why_private: str = ""
    lock_fd: int | None = None

    def release(self) -> None:
        if self.lock_fd is not None:
            os.close(self.lock_fd)  # releases the flock
            self.lock_fd = None
        if self.private:
            shutil.rmtree(self.path, ignore_errors=True)

    def operator_hint(self) -> str:
        """The command line to give the operator for another terminal."""
        where = f" --socket-dir {self.path}" if self.private else ""
        return f"guardian status|engage|abort --all{where}"


def claim_socket_dir(preferred: Path | None = None) -> SocketDirClaim:
    """``preferred`` (default: the operator's default socket directory, ``$GUARDIAN_SOCKET_DIR`` or
    ``$XDG_RUNTIME_DIR/guardian`` or ``/tmp/guardian-<uid>``) if it is safe to use and free: no other dry
    run holds its lock (``flock``, so two dry runs starting together cannot both take it) and no service
    of drone 1 or 2 listens there. Otherwise a fresh private directory (mode 0700), and why."""
    directory = Path(preferred) if preferred is not None else default_socket_dir()
    why = ""
    fd = None
    try:
        ensure_socket_dir(directory)
        fd = os.open(directory / DRY_RUN_LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        why = f"another dry run uses {directory}"
    except (OperatorError, OSError) as err:
        why = f"{directory} cannot be used: {err}"
    else:
        busy = [n for n in (1, 2) if is_listening(socket_path(directory, n))]
        if not busy:
            return SocketDirClaim(directory, private=False, lock_fd=fd)
        why = f"a guardian {busy[0]} service already listens in {directory}"
    if fd is not None:
        os.close(fd)
    return SocketDirClaim(Path(tempfile.mkdtemp(prefix="guardian-dryrun-")), private=True, why_private=why)

