"""Several mock vehicles in one process on one event loop, advanced together by one clock."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Sequence

from sitl.mock_autopilot.clock import ManualClock, SimClock
from sitl.mock_autopilot.vehicle import MockVehicle, VehicleConfig, VehicleTruth

DEFAULT_TICK_S = 0.01  # physics + telemetry tick on the vehicle clock (100 Hz)
MIN_REAL_TICK_S = 0.001  # never tick faster than 1 kHz of real time (the speed factor's ceiling)


class MockFleet:
    """Run ``configs`` (one vehicle each) until stopped.

    ``speed`` > 1 runs the vehicle clock faster than real time (see the package docstring for the
    factor MAVSDK tolerates). Use as ``async with MockFleet([...]) as fleet:``. With ``manual=True``
    the clock stands still until ``fleet.step(seconds)`` (deterministic, for Python-only callers).
    """

    def __init__(
        self,
        configs: Sequence[VehicleConfig],
        speed: float = 1.0,
        tick_s: float = DEFAULT_TICK_S,
        manual: bool = False,
    ):
        if not configs:
            raise ValueError("configs: at least one vehicle is needed")
        if not 0.001 <= tick_s <= 0.1:
            raise ValueError(f"tick_s: {tick_s!r} is not in [0.001, 0.1]")
        ids = [c.system_id for c in configs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"instances: system ids {ids} are not unique")
        self.manual = manual
        self.clock: SimClock | ManualClock = ManualClock() if manual else SimClock(speed)
        self.tick_s = tick_s
        self.vehicles = [MockVehicle(c, self.clock) for c in configs]
        self.ticks = 0
        self._task: asyncio.Task | None = None
        self._tick_waiters: list[asyncio.Future] = []

    @property
    def speed(self) -> float:
        return self.clock.speed

    def vehicle(self, system_id: int) -> MockVehicle:
        for v in self.vehicles:
            if v.system_id == system_id:
                return v
        raise KeyError(f"system id {system_id} not in this fleet")

    def truth(self) -> dict[int, VehicleTruth]:
        return {v.system_id: v.truth() for v in self.vehicles}

    async def start(self) -> MockFleet:
        opened = []
        try:
            for v in self.vehicles:
                await v.open()
                opened.append(v)
        except Exception:
            for v in opened:
                v.close()
            raise
        now = self.clock.now_s()
        for v in self.vehicles:
            v.tick(now)
        if not self.manual:
            self._task = asyncio.create_task(self._run(), name="mock-fleet")
        return self

    def step(self, sim_s: float) -> None:
        """Manual fleets only: advance the clock by ``sim_s`` in ticks of ``tick_s``, ticking every
        vehicle (telemetry due in that span is sent, received datagrams are handled between calls)."""
        if not isinstance(self.clock, ManualClock):
            raise RuntimeError("step() needs MockFleet(..., manual=True)")
        remaining = sim_s
        while remaining > 1e-12:
            dt = min(self.tick_s, remaining)
            self.clock.advance(dt)
            remaining -= dt
            now = self.clock.now_s()
            for v in self.vehicles:
                v.tick(now)
            self.ticks += 1

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for v in self.vehicles:
            v.close()
        for waiter in self._tick_waiters:
            if not waiter.done():
                waiter.cancel()
        self._tick_waiters.clear()

    async def __aenter__(self) -> MockFleet:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def run_until_cancelled(self) -> None:
        assert self._task is not None, "start() first"
        await asyncio.shield(self._task)

    async def next_tick(self) -> None:
        """Wait for the next tick (all vehicles advanced once)."""
        waiter = asyncio.get_running_loop().create_future()
        self._tick_waiters.append(waiter)
        await waiter

    async def sleep(self, sim_s: float) -> None:
        """Sleep ``sim_s`` seconds of vehicle time."""
        await asyncio.sleep(self.clock.to_real_s(sim_s))

    async def wait_until(
        self, predicate: Callable[[], bool], timeout_s: float, what: str = "condition"
    ) -> None:
        """Tick by tick until ``predicate()`` holds; TimeoutError after ``timeout_s`` of vehicle time."""
        deadline = self.clock.now_s() + timeout_s
        while not predicate():
            if self.clock.now_s() > deadline:
                raise TimeoutError(f"{what} not reached within {timeout_s} s (vehicle time)")
            await self.next_tick()

    async def _run(self) -> None:
        period = max(self.tick_s / self.clock.speed, MIN_REAL_TICK_S)
        next_at = time.monotonic()
        while True:
            now = self.clock.now_s()
            for v in self.vehicles:
                v.tick(now)
            self.ticks += 1
            waiters, self._tick_waiters = self._tick_waiters, []
            for waiter in waiters:
                if not waiter.done():
                    waiter.set_result(None)
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -period:  # fell behind (busy loop): do not try to catch up in a burst
                next_at = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))
