"""Loopback ports for one dry run and the ``guardian run`` options that point the services at them.

The services bind: their autopilot port (MAVSDK ``udpin``), their peer port, their range port and their
Target-1 port. The world binds everything else with port 0 (the OS picks) when it opens it, so only the
services' ports are chosen in advance. They are picked at random *below* the kernel's ephemeral range
(``/proc/sys/net/ipv4/ip_local_port_range``), where port-0 binds never land, so the world's own sockets
(and those of dry runs in parallel) cannot take a port between its choice and the service's bind; a
chosen port is held bound (``PortReservation``) until just before the services start.

The peer link goes through the world's relay: guardian N binds ``peer_ports[N-1]`` and sends to the
other entry of its own ``links.peer_ports``, which the dry run sets to the relay's port for N.
"""

from __future__ import annotations

import random
import socket
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

HOST = "127.0.0.1"
FALLBACK_EPHEMERAL_LOW = 32768
LOWEST_PORT = 20000


def ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (32768 if it cannot be read)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return FALLBACK_EPHEMERAL_LOW


class PortReservation:
    """``count`` UDP ports on 127.0.0.1 below the ephemeral range, held bound until ``release()``."""

    def __init__(self, count: int, rng: random.Random | None = None) -> None:
        rng = rng or random.SystemRandom()
        top = ephemeral_low()
        low = min(LOWEST_PORT, top - 4 * count)
        self._stack = ExitStack()
        self.ports: list[int] = []
        for _ in range(200 * count):
            if len(self.ports) == count:
                break
            port = rng.randrange(low, top)
            if port in self.ports:
                continue
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((HOST, port))
            except OSError:
                sock.close()
                continue
            self._stack.enter_context(sock)
            self.ports.append(port)
        if len(self.ports) < count:
            self.release()
            raise OSError(f"could not reserve {count} free UDP ports in [{low}, {top}) on {HOST}")

    def release(self) -> None:
        self._stack.close()


@dataclass(frozen=True)
class ServicePorts:
    """Ports the two services bind, index 0 = guardian 1."""

    autopilot: tuple[int, int]
    peer: tuple[int, int]
    range: tuple[int, int]
    target1: tuple[int, int]

    @classmethod
    def reserve(cls) -> tuple[ServicePorts, PortReservation]:
        """Eight ports, held bound by the returned reservation (release it right before the services)."""
        held = PortReservation(8)
        p = held.ports
        return cls(autopilot=(p[0], p[1]), peer=(p[2], p[3]), range=(p[4], p[5]), target1=(p[6], p[7])), held

    def all(self) -> list[int]:
        return [*self.autopilot, *self.peer, *self.range, *self.target1]

    def autopilot_url(self, drone: int) -> str:
        return f"udpin://{HOST}:{self.autopilot[drone - 1]}"


def service_overrides(ports: ServicePorts, drone: int, relay_ports: tuple[int, int]) -> list[str]:
    """``--set`` values for guardian ``drone``; ``relay_ports[N-1]`` is where guardian N sends peer data."""
    peer = list(ports.peer)
    peer[2 - drone] = relay_ports[drone - 1]  # the other guardian's slot -> the relay
    return [
        f"links.bind_host={HOST!r}".replace("'", '"'),
        f"links.peer_host={HOST!r}".replace("'", '"'),
        f"links.peer_ports=[{peer[0]}, {peer[1]}]",
        f"links.range_ports=[{ports.range[0]}, {ports.range[1]}]",
        f"links.target1_ports=[{ports.target1[0]}, {ports.target1[1]}]",
    ]


def write_ground_config(path: Path, key_file: str, ports: list[int]) -> Path:
    """The ground config (companion.links.ground) for the dry run's two services on loopback."""
    lines = [f'key_file = "{key_file}"']
    for drone, port in enumerate(ports, start=1):
        lines += ["[[drones]]", f"id = {drone}", f'address = "{HOST}"', f"port = {port}"]
    path.write_text("\n".join(lines) + "\n")
    return path
