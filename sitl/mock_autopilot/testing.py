"""Helpers for tests and benchmarks that drive the mock: free loopback ports, fleet configs on them."""

from __future__ import annotations

import asyncio
import concurrent.futures
import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from typing import TypeVar

from sitl.mock_autopilot.fleet import MockFleet
from sitl.mock_autopilot.vehicle import VehicleConfig

T = TypeVar("T")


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


class FleetThread:
    """A :class:`MockFleet` on its own event loop in a background thread, for synchronous callers
    (plain pymavlink clients block). ``with FleetThread(configs) as fleet: fleet.vehicle(1).truth()``.
    Reading truth and assigning ``vehicle.faults`` fields from the caller's thread is safe (attribute
    reads/writes of immutable snapshots)."""

    def __init__(self, configs: list[VehicleConfig], speed: float = 1.0) -> None:
        self.fleet = MockFleet(configs, speed=speed)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> MockFleet:
        started = threading.Event()
        failure: list[BaseException] = []

        def main() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(self.fleet.start())
            except BaseException as error:  # reported to the caller below
                failure.append(error)
                started.set()
                loop.close()
                return
            started.set()
            loop.run_forever()
            loop.run_until_complete(self.fleet.stop())
            loop.close()

        self._thread = threading.Thread(target=main, name="mock-fleet", daemon=True)
        self._thread.start()
        started.wait(10.0)
        if failure:
            raise failure[0]
        return self.fleet

    def call(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on the fleet's loop and return its result (for anything not thread-safe)."""
        assert self._loop is not None
        future: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            try:
                future.set_result(fn())
            except BaseException as error:
                future.set_exception(error)

        self._loop.call_soon_threadsafe(run)
        return future.result(10.0)

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10.0)
