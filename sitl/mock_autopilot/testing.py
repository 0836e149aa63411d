"""Helpers for tests and benchmarks that drive the mock: free loopback ports, fleet configs on them."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import ExitStack

from sitl.mock_autopilot.vehicle import VehicleConfig


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports free on 127.0.0.1 right now (the OS picks them)."""
    with ExitStack() as stack:
        ports = []
        for _ in range(count):
            sock = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            sock.bind(("127.0.0.1", 0))
            ports.append(sock.getsockname()[1])
        return ports


def loopback_configs(count: int, **overrides: object) -> Iterator[tuple[VehicleConfig, int]]:
    """``count`` vehicle configs (instances 0..count-1) that bind an OS-chosen port and send to a free
    client port each; yields (config, client_port). Pass VehicleConfig fields as overrides."""
    for instance, client_port in enumerate(free_udp_ports(count)):
        fields = {"instance": instance, "bind_port": 0, "remote_port": client_port, **overrides}
        yield VehicleConfig(**fields), client_port
