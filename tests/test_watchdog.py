"""The setpoint watchdog fires from its own thread, even while the event loop is frozen."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable

import pytest

from companion.flight.watchdog import SetpointWatchdog


def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline_s = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline_s, "timed out"
        time.sleep(0.005)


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
    dog = SetpointWatchdog(
        0.05, lambda: fired.append(time.monotonic()), check_period_s=0.005, still_needed=lambda: False
    )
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


def test_retries_the_hold_on_a_bounded_schedule_while_the_loop_is_stale() -> None:
    attempts: list[float] = []

    def failing_hold() -> None:
        attempts.append(time.monotonic())
        raise RuntimeError("hold not acknowledged")

    dog = SetpointWatchdog(0.02, failing_hold, check_period_s=0.002, retry_s=0.02, max_attempts=4)
    dog.start()
    try:
        dog.kick()
        wait_until(lambda: len(attempts) >= 4)  # the loop stays stale: trip + 3 retries, +0.02/0.04/0.08 s
        time.sleep(0.3)  # then no more
        assert len(attempts) == 4 == dog.attempts
        gaps = [b - a for a, b in itertools.pairwise(attempts)]
        assert gaps[0] >= 0.02 and gaps[1] >= 0.04 and gaps[2] >= 0.08  # each wait twice the one before
        assert isinstance(dog.trip_error, RuntimeError)
    finally:
        dog.stop()


def test_no_retry_once_the_loop_is_back_or_the_hold_is_no_longer_needed() -> None:
    calls: list[float] = []
    dog = SetpointWatchdog(0.02, lambda: calls.append(1.0), check_period_s=0.002, retry_s=0.02)
    dog.start()
    try:
        dog.kick()
        wait_until(lambda: len(calls) >= 1)
        dog.heartbeat()  # the loop ticks again: it decides from here on
        time.sleep(0.2)
        assert len(calls) == 1
    finally:
        dog.stop()
    mode = ["OFFBOARD"]
    calls.clear()
    dog = SetpointWatchdog(
        0.02,
        lambda: calls.append(1.0),
        check_period_s=0.002,
        retry_s=0.02,
        still_needed=lambda: mode[0] == "OFFBOARD",
    )
    dog.start()
    try:
        dog.kick()
        wait_until(lambda: len(calls) >= 2)  # the vehicle still shows OFFBOARD: held again
        mode[0] = "POSCTL"  # a pilot has it: never fight that
        seen = len(calls)
        time.sleep(0.3)
        assert len(calls) == seen <= 3
    finally:
        dog.stop()


def test_alive_is_the_thread() -> None:
    dog = SetpointWatchdog(0.1, lambda: None)
    assert not dog.alive
    dog.start()
    assert dog.alive
    dog.stop()
    assert not dog.alive
