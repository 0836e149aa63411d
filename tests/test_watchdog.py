"""The setpoint watchdog fires from its own thread, even while the event loop is frozen."""

from __future__ import annotations

import threading
import time

import pytest

from companion.flight.watchdog import SetpointWatchdog


def test_no_trip_while_kicked() -> None:
    trips: list[float] = []
    dog = SetpointWatchdog(0.2, lambda: trips.append(time.monotonic()), check_period_s=0.01)
    dog.start()
    try:
        for _ in range(30):
            dog.kick()
            time.sleep(0.01)
        assert trips == [] and not dog.tripped
    finally:
        dog.stop()


def test_not_armed_until_first_kick() -> None:
    fired = threading.Event()
    dog = SetpointWatchdog(0.02, fired.set, check_period_s=0.005)
    dog.start()
    try:
        assert not fired.wait(0.2)
    finally:
        dog.stop()


async def test_trips_once_when_the_event_loop_freezes() -> None:
    fired: list[float] = []
    dog = SetpointWatchdog(0.05, lambda: fired.append(time.monotonic()), check_period_s=0.005)
    dog.start()
    try:
        dog.kick()
        time.sleep(0.3)  # blocks the event loop itself: no asyncio task could react
        assert len(fired) == 1
        assert dog.tripped
        dog.kick()  # a late kick does not re-arm it
        time.sleep(0.1)
        assert len(fired) == 1 and dog.tripped
        dog.reset()
        assert not dog.tripped
    finally:
        dog.stop()


def test_trip_error_is_kept_and_the_thread_survives() -> None:
    def failing_hold() -> None:
        raise RuntimeError("autopilot link down")

    dog = SetpointWatchdog(0.02, failing_hold, check_period_s=0.005)
    dog.start()
    try:
        dog.kick()
        time.sleep(0.2)
        assert isinstance(dog.trip_error, RuntimeError)
        dog.reset()
        dog.kick()
        time.sleep(0.2)
        assert dog.tripped  # still watching after a failed trip
    finally:
        dog.stop()


def test_deadline_must_be_positive() -> None:
    with pytest.raises(ValueError, match="deadline_s"):
        SetpointWatchdog(0.0, lambda: None)
