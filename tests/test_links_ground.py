"""The ground link on 127.0.0.1: each kind of datagram gets its documented outcome
(companion/links/ground.py), an abort gets through 20 % loss and a flood, and `guardian abort --all
--ground FILE` reaches both drones."""

from __future__ import annotations

import asyncio
import json
import random
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from links_helpers import KEY, NOW_S, peer_state

from companion.commands import cli
from companion.links import codec
from companion.links.codec import Kind, OperatorAck, OperatorCommand
from companion.links.endpoint import Signer
from companion.links.ground import (
    GroundConfig,
    GroundConfigError,
    GroundDrone,
    GroundServer,
    load_ground_config,
    send_ground_command,
)
from companion.links.keys import LinkKeys
from companion.links.operator_socket import LatchedCommands
from companion.links.validate import GROUND_SENDER_ID, DatagramValidator, Rejection, peer_link_config
from sitl.hardening.lossyrelay import open_lossy_relay

OPERATOR_KEY = bytes(range(50, 82))
OPERATOR_KEYS = LinkKeys.single(OPERATOR_KEY)
LINK_KEYS = LinkKeys.single(KEY)  # the drones' key (peer link, range feed, Target 1)
ABORT = codec.OPERATOR_COMMAND_CODES["abort"]


class Drone:
    """A service's command handling in miniature: abort is ABORT at once, start is latched."""

    def __init__(self, drone_id: int) -> None:
        self.state = {"drone": drone_id, "state": "PROTECT", "zone": "PROTECT"}
        self.control = LatchedCommands(lambda: dict(self.state), on_abort=self._abort)
        self.aborts = 0

    def _abort(self) -> None:
        self.aborts += 1
        self.state["state"] = "ABORT"


async def started(drone_id: int) -> tuple[Drone, GroundServer, tuple[str, int]]:
    drone = Drone(drone_id)
    server = GroundServer(drone.control, drone_id, OPERATOR_KEYS, ("127.0.0.1", 0))
    return drone, server, await server.start()


def command(
    drone_id: int = 1, *, command_id: int = 7, seq: int = 1, key: bytes = OPERATOR_KEY, sender: int = 250
) -> bytes:
    payload = OperatorCommand(drone_id, ABORT, command_id)
    return codec.encode(payload, sender_id=sender, sequence=seq, timestamp_s=time.time(), key=key)


async def exchange(address: tuple[str, int], datagram: bytes, wait_s: float = 0.3) -> OperatorAck | None:
    """Send one datagram from a fresh socket; the acknowledgement it gets (checked), or None."""
    loop = asyncio.get_running_loop()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sock.bind(("127.0.0.1", 0))
    try:
        sock.sendto(datagram, address)
        try:
            data = await asyncio.wait_for(loop.sock_recv(sock, 2048), wait_s)
        except TimeoutError:
            return None
    finally:
        sock.close()
    from companion.links.validate import ground_ack_config

    got = DatagramValidator(ground_ack_config(OPERATOR_KEYS, frozenset({1, 2}))).accept(data, time.time())
    assert got is not None and isinstance(got.payload, OperatorAck)
    return got.payload


async def test_each_kind_of_ground_datagram_gets_its_documented_outcome() -> None:
    drone, server, address = await started(1)
    try:
        first = command(seq=1)
        ack = await exchange(address, first)  # good
        assert ack is not None and ack.accepted and ack.command_id == 7 and ack.drone_id == 1
        assert ack.mission_state == 9  # ABORT: the state it led to
        assert drone.aborts == 1
        ack = await exchange(address, command(seq=2))  # the same command re-sent: acked, not applied again
        assert ack is not None and ack.mission_state == 9 and drone.aborts == 1
        assert await exchange(address, first) is None  # replayed: no ack
        forged = bytearray(command(seq=3))
        forged[-1] ^= 1
        assert await exchange(address, bytes(forged)) is None
        assert await exchange(address, command(seq=4, key=bytes(32))) is None  # a wrong key
        assert await exchange(address, command(seq=5, key=KEY)) is None  # a drone's (link) key
        assert await exchange(address, command(seq=6, sender=2, key=KEY)) is None  # the other drone, its key
        assert await exchange(address, command(2, seq=7, command_id=8)) is None  # for the other drone
        rejected = server.endpoint.validator.rejected
        assert rejected == {Rejection.REPLAYED: 1, Rejection.BAD_MAC: 4}
        assert server.wrong_drone == 1 and server.applied == {"abort": 1} and server.acks_sent == 2
    finally:
        server.close()


def test_the_operator_key_cannot_forge_a_drones_datagram() -> None:
    validator = DatagramValidator(peer_link_config(LINK_KEYS, 2))
    forged = codec.encode(peer_state(), sender_id=2, sequence=1, timestamp_s=NOW_S, key=OPERATOR_KEY)
    assert validator.accept(forged, NOW_S) is None and validator.rejected == {Rejection.BAD_MAC: 1}
    genuine = codec.encode(peer_state(), sender_id=2, sequence=2, timestamp_s=NOW_S, key=KEY)
    assert validator.accept(genuine, NOW_S) is not None


async def test_commands_other_than_abort_are_acknowledged_once_with_their_outcome() -> None:
    drone, server, address = await started(2)
    try:
        config = GroundConfig(OPERATOR_KEYS, (GroundDrone(2, address),), timeout_s=2.0)
        (reply,) = await send_ground_command(config, "start")
        assert reply.acknowledged and reply.accepted and reply.state == "PROTECT" and reply.sends == 1
        assert drone.control.take().start
        (reply,) = await send_ground_command(config, "engage")  # no engage_allowed hook: accepted
        assert reply.acknowledged and reply.accepted
        (reply,) = await send_ground_command(config, "status")
        assert reply.acknowledged and reply.state == "PROTECT" and reply.zone == "PROTECT"
    finally:
        server.close()


async def lossy_pair(loss: float, seed: int):
    rng = random.Random(seed)
    parts, drones = [], []
    for n in (1, 2):
        drone, server, address = await started(n)
        transport, relay, relay_address = await open_lossy_relay(address, loss, rng)
        parts.append((drone, server, transport, relay))
        drones.append(GroundDrone(n, relay_address))
    return GroundConfig(OPERATOR_KEYS, tuple(drones), timeout_s=3.0, resend_s=0.05), parts


async def test_an_abort_over_20_percent_loss_is_acknowledged_by_both_drones() -> None:
    dropped = 0
    for seed in range(10):  # ten aborts, each through relays that lose 20 % each way
        config, parts = await lossy_pair(0.2, seed)
        try:
            replies = await send_ground_command(config, "abort")
            got = [(r.drone_id, r.acknowledged, r.state) for r in replies]
            assert got == [(1, True, "ABORT"), (2, True, "ABORT")]
            assert all(p[0].aborts == 1 for p in parts)  # applied once each, however many copies came
            dropped += sum(p[3].dropped for p in parts)
        finally:
            for _drone, server, transport, _relay in parts:
                server.close()
                transport.close()
    assert dropped > 0  # the loss did happen


FLOOD = r"""
import socket, sys, time
host, port, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
junk = bytes(range(65)) * 1  # the size of an OPERATOR_COMMAND, a MAC that never matches
sent, end = 0, time.monotonic() + seconds
print("flooding", flush=True)
while time.monotonic() < end:
    for _ in range(200):
        try:
            sock.sendto(junk, (host, port))
            sent += 1
        except OSError:
            pass
print(sent, flush=True)
"""


async def test_a_flood_on_the_ground_port_does_not_keep_abort_out() -> None:
    _drone, server, address = await started(1)
    flood = subprocess.Popen(
        [sys.executable, "-c", FLOOD, address[0], str(address[1]), "4"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert flood.stdout is not None and flood.stdout.readline().strip() == "flooding"
        await asyncio.sleep(0.5)  # the flood is on
        config = GroundConfig(OPERATOR_KEYS, (GroundDrone(1, address),), timeout_s=3.0, resend_s=0.05)
        (reply,) = await send_ground_command(config, "abort")
        assert reply.acknowledged and reply.state == "ABORT", reply
        rejected = server.endpoint.validator.rejected
        flooded = rejected[Rejection.WRONG_SIZE] + rejected[Rejection.BAD_MAGIC] + rejected[Rejection.BAD_MAC]
        assert flooded > 1000, server.endpoint.validator.rejected  # it was a flood
        print(f"ABORT after {reply.done_s * 1e3:.1f} ms, {reply.sends} sends; junk rejected: {flooded}")
    finally:
        flood.wait(10)
        server.close()


def write_ground_config(tmp_path: Path, drones: list[tuple[int, tuple[str, int]]], **extra: Any) -> Path:
    key = tmp_path / "operator.key"
    key.write_text(OPERATOR_KEY.hex() + "\n")
    key.chmod(0o600)
    lines = ['key_file = "operator.key"', *(f"{k} = {json.dumps(v)}" for k, v in extra.items())]
    for n, (host, port) in drones:
        lines += ["[[drones]]", f"id = {n}", f'address = "{host}"', f"port = {port}"]
    path = tmp_path / "ground.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


async def test_guardian_abort_all_with_a_ground_config_reaches_both_drones(tmp_path, capsys) -> None:
    parts = [await started(n) for n in (1, 2)]
    try:
        path = write_ground_config(tmp_path, [(n, p[2]) for n, p in zip((1, 2), parts, strict=True)])
        rc = await asyncio.to_thread(cli.main, ["abort", "--all", "--ground", str(path)])
        out = capsys.readouterr().out.splitlines()
        assert rc == 0 and out == [f"drone {n}: abort accepted state ABORT" for n in (1, 2)], out
        rc = await asyncio.to_thread(cli.main, ["status", "--drone", "2", "--ground", str(path), "--json"])
        reply = json.loads(capsys.readouterr().out)
        assert rc == 0 and reply["drone"] == 2 and reply["result"]["state"] == "ABORT"
    finally:
        for _drone, server, _address in parts:
            server.close()


def test_a_drone_that_does_not_answer_is_reported(tmp_path, capsys) -> None:
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    try:
        path = write_ground_config(tmp_path, [(1, silent.getsockname())], timeout_s=0.3)
        assert cli.main(["abort", "--all", "--ground", str(path)]) == 1
        err = capsys.readouterr().err
        assert "drone 1: no acknowledgement over the ground link after" in err
    finally:
        silent.close()


HEAD = 'key_file = "operator.key"\n'


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('key_file = "operator.key"\n', "drones = None: must be one [[drones]] table per drone"),
        ('key_file = "operator.key"\n[[drones]]\nid = 0\naddress = "h"\nport = 1\n', "drones[0].id = 0"),
        (f"{HEAD}[[drones]]\nid = 1\naddress = 'h'\nport = 7e4\n", "drones[0].port = 70000.0"),
        (f"{HEAD}timeout_s = -1\n[[drones]]\nid = 1\naddress = 'h'\nport = 1\n", "timeout_s = -1"),
        ('key_file = "missing.key"\n[[drones]]\nid = 1\naddress = "h"\nport = 1\n', "missing.key"),
        ('key_file = "operator.key"\nkeyfile = 1\n', "keyfile = 1: unknown key"),
        ("not toml [", "not TOML"),
    ],
)
def test_a_bad_ground_config_is_one_line_naming_the_field(tmp_path, text: str, message: str) -> None:
    path = write_ground_config(tmp_path, [])
    path.write_text(text)
    with pytest.raises(GroundConfigError, match=None) as error:
        load_ground_config(path)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_signer_of_the_ground_station_uses_its_own_id() -> None:
    data = Signer(GROUND_SENDER_ID, OPERATOR_KEYS).sign(OperatorCommand(1, ABORT, 1))
    assert codec.decode_header(data).sender_id == GROUND_SENDER_ID
    assert codec.decode_header(data).kind == Kind.OPERATOR_COMMAND
