"""The ground link: the operator's commands from the ground station to each service over UDP, and the
services' acknowledgements back, on the authenticated datagram framework (codec, validate, endpoint).

Keys: the ground link is signed with the **operator key**, a key of its own, and its validators accept
only that key; the peer link, the range feed and the Target 1 broadcast accept only the link key. So a
drone's (link) key cannot forge an operator command, and the operator key cannot forge a drone's
datagrams. The ground station is sender ``GROUND_SENDER_ID`` (250); each service acknowledges as its
drone id.

Outcomes at a service's ground port (``GroundServer``), each counted:

===================================  =====================================================================
datagram                             outcome
===================================  =====================================================================
good command for this drone          applied once per ``command_id`` (idempotent), acknowledged each time
the same command re-sent             (a new datagram, the same ``command_id``) not applied again; acked
                                     with the state now
a copy replayed (same datagram)      ``replayed`` (validator), not applied, not acknowledged
forged, or signed with another key   ``bad_mac`` (validator), not applied, not acknowledged
  (a wrong key, the drones' link key)
a command for another drone          ``wrong_drone`` (``GroundServer.wrong_drone``), not applied, not acked
===================================  =====================================================================

Every acknowledgement carries ``accepted`` and the mission state and zone the service is in when it
answers. The ground station (``send_ground_command``) sends one ``command_id`` to every drone and re-sends
it every ``resend_s`` until each drone has acknowledged it, and for ``abort`` until each acknowledgement
says ABORT (the state the abort led to), or ``timeout_s`` passes. The ground link carries only operator
commands, so an abort waits behind nothing; a flood of junk on the port costs the validator microseconds
per datagram and the re-sends get an abort through it (``tests/test_links_ground.py``).

The ground config (``load_ground_config``), one TOML file::

    key_file = "operator.key"   # the operator key (relative to this file), 0600
    timeout_s = 3.0             # optional: give up on a drone after this
    resend_s = 0.1              # optional: re-send period
    [[drones]]
    id = 1
    address = "10.0.0.11"
    port = 15631
    [[drones]]
    id = 2
    address = "10.0.0.12"
    port = 15632
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import secrets
import socket
import tomllib
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.core.statemachine import MissionState, Zone
from companion.links.codec import (
    OPERATOR_COMMAND_CODES,
    OPERATOR_COMMAND_NAMES,
    OperatorAck,
    OperatorCommand,
)
from companion.links.endpoint import Address, Clocks, LinkEndpoint, Received, Signer, open_endpoint
from companion.links.keys import KeyFileError, LinkKeys, load_keys
from companion.links.validate import GROUND_SENDER_ID, ground_ack_config, ground_link_config

DEFAULT_TIMEOUT_S = 3.0
DEFAULT_RESEND_S = 0.1
REMEMBERED_COMMANDS = 256  # command ids a service remembers (re-sends of older ones are applied again)
GROUND_RECEIVE_BUFFER_BYTES = 1 << 20  # room for a burst of junk in front of an abort
DEFAULT_GROUND_CONFIG = Path("~/.config/guardian/ground.toml")
GROUND_CONFIG_ENV = "GUARDIAN_GROUND"


class GroundConfigError(ValueError):
    """A ground config that is missing or malformed; the message names the file, the field and the value."""


@dataclass(frozen=True)
class GroundDrone:
    drone_id: int
    address: Address


@dataclass(frozen=True)
class GroundConfig:
    keys: LinkKeys
    drones: tuple[GroundDrone, ...]
    timeout_s: float = DEFAULT_TIMEOUT_S
    resend_s: float = DEFAULT_RESEND_S
    path: Path | None = None


def default_ground_config_path() -> Path:
    """``$GUARDIAN_GROUND``, else ``~/.config/guardian/ground.toml``."""
    return Path(os.environ.get(GROUND_CONFIG_ENV) or DEFAULT_GROUND_CONFIG).expanduser()


def load_ground_config(path: str | os.PathLike[str]) -> GroundConfig:
    """Read and check a ground config; ``GroundConfigError`` names the field and the value."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise GroundConfigError(f"ground config {path}: cannot read it ({err.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise GroundConfigError(f"ground config {path}: not TOML: {err}") from None

    def bad(name: str, value: object, why: str) -> GroundConfigError:
        return GroundConfigError(f"ground config {path}: {name} = {value!r}: {why}")

    known = {"key_file", "timeout_s", "resend_s", "drones"}
    for name in data:
        if name not in known:
            raise bad(name, data[name], f"unknown key (known: {', '.join(sorted(known))})")
    key_file = data.get("key_file")
    if not isinstance(key_file, str) or not key_file:
        raise bad("key_file", key_file, "must be the path of the operator key file")
    try:
        keys = load_keys((path.parent / key_file).expanduser())
    except KeyFileError as err:
        raise GroundConfigError(f"ground config {path}: {err}") from None
    times = {}
    for name, default in (("timeout_s", DEFAULT_TIMEOUT_S), ("resend_s", DEFAULT_RESEND_S)):
        value = data.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not (0 < value <= 600):
            raise bad(name, value, "must be a number of seconds in (0, 600]")
        times[name] = float(value)
    drones_raw = data.get("drones")
    if not isinstance(drones_raw, list) or not drones_raw:
        raise bad("drones", drones_raw, "must be one [[drones]] table per drone")
    drones = []
    for i, entry in enumerate(drones_raw):
        where = f"drones[{i}]"
        if not isinstance(entry, dict):
            raise bad(where, entry, "must be a table with id, address and port")
        unknown = set(entry) - {"id", "address", "port"}
        if unknown:
            raise bad(f"{where}.{sorted(unknown)[0]}", entry[sorted(unknown)[0]], "unknown key")
        drone_id, address, port = entry.get("id"), entry.get("address"), entry.get("port")
        if not isinstance(drone_id, int) or isinstance(drone_id, bool) or not 0 < drone_id < GROUND_SENDER_ID:
            raise bad(f"{where}.id", drone_id, f"must be a drone number in 1..{GROUND_SENDER_ID - 1}")
        if not isinstance(address, str) or not address:
            raise bad(f"{where}.address", address, "must be the drone's IP address or host name")
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise bad(f"{where}.port", port, "must be a UDP port in 1..65535")
        if any(d.drone_id == drone_id for d in drones):
            raise bad(f"{where}.id", drone_id, "given twice")
        drones.append(GroundDrone(drone_id, (address, port)))
    return GroundConfig(keys, tuple(drones), times["timeout_s"], times["resend_s"], path)


# --- the service's side ---------------------------------------------------------------------------------
def state_codes(status: dict[str, Any]) -> tuple[int, int]:
    """(MissionState, Zone) codes of a service status dict (unknown names: IDLE, NONE)."""
    state = MissionState.__members__.get(str(status.get("state")), MissionState.IDLE)
    zone = Zone.__members__.get(str(status.get("zone")), Zone.NONE)
    return int(state), int(zone)


class GroundServer:
    """A service's ground port: operator commands in, acknowledgements out. ``control`` is the same
    object the control socket serves (``operator_socket.LatchedCommands``: synchronous handlers)."""

    def __init__(
        self,
        control: Any,
        drone_id: int,
        operator_keys: LinkKeys,
        bind: Address,
        *,
        clocks: Clocks | None = None,
        on_command: Callable[[str, dict[str, Any]], None] | None = None,
    ) -> None:
        self.control = control
        self.drone_id = drone_id
        self.keys = operator_keys
        self.bind = bind
        self.clocks = clocks
        self.on_command = on_command  # (command name, reply) after each command is applied
        self.endpoint: LinkEndpoint | None = None
        self.applied: dict[str, int] = {}  # commands applied, by name
        self.acks_sent = 0
        self.wrong_drone = 0
        self.handler_errors = 0
        self._seen: OrderedDict[int, bool] = OrderedDict()  # command_id -> accepted

    async def start(self) -> Address:
        self.endpoint = await open_endpoint(
            self.bind,
            ground_link_config(self.keys),
            Signer(self.drone_id, self.keys, self.clocks),
            clocks=self.clocks,
            on_datagram=self._on_datagram,
        )
        assert self.endpoint.transport is not None
        sock = self.endpoint.transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, GROUND_RECEIVE_BUFFER_BYTES)
        host, port = self.endpoint.transport.get_extra_info("sockname")[:2]
        return host, port

    def close(self) -> None:
        if self.endpoint is not None:
            self.endpoint.close()
            self.endpoint = None

    def counters(self) -> dict[str, object]:
        out = dict(self.endpoint.counters()) if self.endpoint is not None else {}
        out.update(applied=dict(self.applied), acks_sent=self.acks_sent, wrong_drone=self.wrong_drone)
        return out

    def _on_datagram(self, received: Received) -> None:
        command = received.payload
        if not isinstance(command, OperatorCommand):
            return
        if command.drone_id != self.drone_id:
            self.wrong_drone += 1
            return
        name = OPERATOR_COMMAND_NAMES[command.command]
        accepted = self._seen.get(command.command_id)
        try:
            if accepted is None:  # first copy: apply it
                reply = getattr(self.control, name)()
                accepted = bool(reply.get("accepted", True))
                self._remember(command.command_id, accepted)
                self.applied[name] = self.applied.get(name, 0) + 1
                if self.on_command is not None:
                    self.on_command(name, reply)
            else:  # a re-send: the state now
                reply = self.control.status()
        except Exception:  # the service's handler failed: refuse, and say so
            self.handler_errors += 1
            reply, accepted = {}, False
        state, zone = state_codes(reply)
        ack = OperatorAck(self.drone_id, command.command, command.command_id, accepted, state, zone)
        if self.endpoint is not None and self.endpoint.send(ack, received.source):
            self.acks_sent += 1

    def _remember(self, command_id: int, accepted: bool) -> None:
        self._seen[command_id] = accepted
        while len(self._seen) > REMEMBERED_COMMANDS:
            self._seen.popitem(last=False)


# --- the ground station's side --------------------------------------------------------------------------
@dataclass
class GroundReply:
    """What one drone answered (its latest acknowledgement), or that it did not."""

    drone_id: int
    command: str
    acknowledged: bool = False
    accepted: bool = False
    state: str | None = None
    zone: str | None = None
    sends: int = 0  # copies sent
    acks: int = 0  # acknowledgements received
    first_ack_s: float = math.nan  # after the first send
    done_s: float = math.nan  # when it counted as done (abort: acknowledged in ABORT)

    def as_reply(self) -> dict[str, Any]:
        """The control socket's reply shape (operator_common.describe reads it)."""
        if not self.acknowledged:
            error = f"no acknowledgement over the ground link after {self.sends} sends"
            return {"ok": False, "drone": self.drone_id, "error": error}
        result: dict[str, Any] = {"state": self.state, "zone": self.zone, "sends": self.sends}
        if self.command != "status":
            result["accepted"] = self.accepted
        return {"ok": True, "command": self.command, "drone": self.drone_id, "result": result}


@dataclass
class _Pending:
    drone: GroundDrone
    reply: GroundReply
    done: bool = False
    acks: list[OperatorAck] = field(default_factory=list)


def _is_done(command: str, ack: OperatorAck) -> bool:
    if command == "abort":
        return ack.mission_state == MissionState.ABORT
    return True


async def send_ground_command(
    config: GroundConfig,
    command: str,
    drone_ids: list[int] | None = None,
    *,
    local: Address = ("0.0.0.0", 0),
    clocks: Clocks | None = None,
) -> list[GroundReply]:
    """Send ``command`` to the drones (all of the config's by default) over the ground link; re-send
    until each is done or ``config.timeout_s`` has passed; one ``GroundReply`` per drone, by id."""
    if command not in OPERATOR_COMMAND_CODES:
        raise ValueError(f"unknown command {command!r}; one of {list(OPERATOR_COMMAND_CODES)}")
    targets = [d for d in config.drones if drone_ids is None or d.drone_id in drone_ids]
    missing = sorted(set(drone_ids or ()) - {d.drone_id for d in targets})
    if missing:
        raise GroundConfigError(f"ground config {config.path}: no drone {missing[0]} in it")
    pending = {d.drone_id: _Pending(d, GroundReply(d.drone_id, command)) for d in targets}
    loop = asyncio.get_running_loop()
    started = loop.time()
    woken = asyncio.Event()

    def on_ack(received: Received) -> None:
        ack = received.payload
        if not isinstance(ack, OperatorAck) or ack.command_id != command_id:
            return
        entry = pending.get(received.datagram.header.sender_id)
        if entry is None or ack.drone_id != entry.drone.drone_id:
            return
        reply = entry.reply
        reply.acks += 1
        if not reply.acknowledged:
            reply.first_ack_s = loop.time() - started
        reply.acknowledged, reply.accepted = True, ack.accepted
        reply.state, reply.zone = MissionState(ack.mission_state).name, Zone(ack.zone).name
        if not entry.done and _is_done(command, ack):
            entry.done, reply.done_s = True, loop.time() - started
            woken.set()

    command_id = secrets.randbits(63)
    endpoint = await open_endpoint(
        local,
        ground_ack_config(config.keys, frozenset(pending)),
        Signer(GROUND_SENDER_ID, config.keys, clocks),
        clocks=clocks,
        on_datagram=on_ack,
    )
    try:
        code = OPERATOR_COMMAND_CODES[command]
        deadline = started + config.timeout_s
        while True:
            left = [e for e in pending.values() if not e.done]
            if not left or loop.time() >= deadline:
                break
            for entry in left:
                datagram = OperatorCommand(entry.drone.drone_id, code, command_id)
                if endpoint.send(datagram, entry.drone.address):
                    entry.reply.sends += 1
            woken.clear()
            wait_s = min(config.resend_s, max(0.0, deadline - loop.time()))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(woken.wait(), wait_s)
    finally:
        endpoint.close()
    return [pending[n].reply for n in sorted(pending)]


def ground_command_blocking(
    config: GroundConfig, command: str, drone_ids: list[int] | None = None
) -> list[GroundReply]:
    """``send_ground_command`` from synchronous code (the CLI)."""
    return asyncio.run(send_ground_command(config, command, drone_ids))


__all__ = [
    "DEFAULT_RESEND_S",
    "DEFAULT_TIMEOUT_S",
    "GroundConfig",
    "GroundConfigError",
    "GroundDrone",
    "GroundReply",
    "GroundServer",
    "default_ground_config_path",
    "ground_command_blocking",
    "load_ground_config",
    "send_ground_command",
    "state_codes",
]
