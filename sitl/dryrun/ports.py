"""Loopback ports for one dry run and the ``guardian run`` options that point the services at them.

The services bind: their autopilot port (MAVSDK ``udpin``), their peer port, their range port and their
Target-1 port. The world binds everything else with port 0 (the OS picks) when it opens it, so only the
services' ports are chosen in advance (``free_udp_ports``).

The peer link goes through the world's relay: guardian N binds ``peer_ports[N-1]`` and sends to the
other entry of its own ``links.peer_ports``, which the dry run sets to the relay's port for N.
"""

from __future__ import annotations

from dataclasses import dataclass

from sitl.mock_autopilot.testing import free_udp_ports

HOST = "127.0.0.1"


@dataclass(frozen=True)
class ServicePorts:
    """Ports the two services bind, index 0 = guardian 1."""

    autopilot: tuple[int, int]
    peer: tuple[int, int]
    range: tuple[int, int]
    target1: tuple[int, int]

    @classmethod
    def allocate(cls) -> ServicePorts:
        p = free_udp_ports(8)
        return cls(autopilot=(p[0], p[1]), peer=(p[2], p[3]), range=(p[4], p[5]), target1=(p[6], p[7]))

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
