"""Setpoint-deadline watchdog, running in its own thread, apart from the asyncio control loop.

MAVSDK re-sends the last offboard setpoint at 20 Hz by itself, so if the control loop hangs (a blocked event
loop, a stuck await) the vehicle keeps flying its last command and PX4's offboard-loss failsafe never fires.
The control loop calls :meth:`SetpointWatchdog.kick` after every setpoint it sends, and
:meth:`SetpointWatchdog.heartbeat` on every tick. If no kick arrives within ``deadline_s`` the watchdog
thread calls ``on_trip`` (the service passes a blocking "zero the setpoint and command HOLD" that does not
need the event loop) and stays tripped until :meth:`reset`.

While the loop stays stale after the trip (no heartbeat since) and ``still_needed()`` says the vehicle may
still fly the old setpoint (the service: MAVSDK's own view of the mode is still OFFBOARD, or unknown), the
hold is retried on a bounded schedule: ``retry_s`` after the trip, then twice as long each time, at most
``max_attempts`` calls in all. A hold that went through (the mode left OFFBOARD) or a pilot who took the
vehicle stops the retries: the watchdog never fights a mode it did not cause.

The commander keeps it armed (no :meth:`disarm`) after the last setpoint until telemetry shows the vehicle out
of OFFBOARD or the zero setpoint is confirmed sent. Because it is a thread, it fires even when the event loop
itself is frozen; :attr:`alive` lets the service's supervisor notice a dead thread.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

MAX_HOLD_ATTEMPTS = 5


class SetpointWatchdog:
    def __init__(
        self,
        deadline_s: float,
        on_trip: Callable[[], None],
        *,
        check_period_s: float | None = None,
        clock_s: Callable[[], float] = time.monotonic,
        retry_s: float | None = None,
        max_attempts: int = MAX_HOLD_ATTEMPTS,
        still_needed: Callable[[], bool] = lambda: True,
    ) -> None:
        if not deadline_s > 0:
            raise ValueError(f"watchdog deadline_s must be > 0, got {deadline_s!r}")
        if max_attempts < 1:
            raise ValueError(f"watchdog max_attempts must be >= 1, got {max_attempts!r}")
        self.deadline_s = deadline_s
        self.retry_s = retry_s if retry_s is not None else deadline_s
        self.max_attempts = max_attempts
        self._on_trip = on_trip
        self._still_needed = still_needed
        self._check_period_s = check_period_s if check_period_s is not None else deadline_s / 10.0
        self._clock_s = clock_s
        self._lock = threading.Lock()
        self._last_kick_s: float | None = None
        self._last_heartbeat_s = -float("inf")
        self._tripped_at_s: float | None = None
        self._trip_error: BaseException | None = None
        self._attempts = 0
        self._next_attempt_s = float("inf")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="setpoint-watchdog", daemon=True)

    # ---- used by the control loop --------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    @property
    def alive(self) -> bool:
        """The watchdog thread is running (False before ``start`` and once it has died or stopped)."""
        return self._thread.is_alive()

    def kick(self) -> None:
        """A setpoint went out on time. Ignored once tripped (only :meth:`reset` re-arms)."""
        with self._lock:
            self._last_kick_s = self._clock_s()

    def heartbeat(self) -> None:
        """The control loop ticked (every tick, setpoint or not): a tripped watchdog stops retrying."""
        with self._lock:
            self._last_heartbeat_s = self._clock_s()

    def disarm(self) -> None:
        """Stop watching (the service is not commanding setpoints, e.g. before OFFBOARD or after takeover)."""
        with self._lock:
            self._last_kick_s = None

    def reset(self) -> None:
        with self._lock:
            self._tripped_at_s = None
            self._trip_error = None
            self._last_kick_s = None
            self._attempts = 0
            self._next_attempt_s = float("inf")

    @property
    def tripped(self) -> bool:
        return self._tripped_at_s is not None

    @property
    def last_kick_s(self) -> float | None:
        """When the last setpoint kicked the watchdog (its clock); None while disarmed."""
        with self._lock:
            return self._last_kick_s

    @property
    def tripped_at_s(self) -> float | None:
        return self._tripped_at_s

    @property
    def trip_error(self) -> BaseException | None:
        """What ``on_trip`` raised on its latest attempt, if it failed (the service reports it)."""
        return self._trip_error

    @property
    def attempts(self) -> int:
        """How many times ``on_trip`` was called since the trip (1 + the retries)."""
        return self._attempts

    # ---- the thread ------------------------------------------------------------------------------------
    def _due(self) -> bool:
        """Trip now (the deadline passed), or retry now (the loop still stale, the hold still needed)."""
        with self._lock:
            now = self._clock_s()
            if self._tripped_at_s is None:
                if self._last_kick_s is None or now - self._last_kick_s <= self.deadline_s:
                    return False
                self._tripped_at_s = now
                return True
            if self._attempts >= self.max_attempts or now < self._next_attempt_s:
                return False
            if self._last_heartbeat_s >= self._tripped_at_s:  # the loop is back: it decides from here on
                self._next_attempt_s = float("inf")
                return False
        try:
            return bool(self._still_needed())
        except Exception:  # cannot tell: hold again (bounded)
            return True

    def _attempt(self) -> None:
        with self._lock:
            self._attempts += 1
            self._next_attempt_s = self._clock_s() + self.retry_s * 2 ** (self._attempts - 1)
        try:
            self._on_trip()
        except BaseException as error:  # reported, never lost: the thread must survive
            self._trip_error = error
        else:
            self._trip_error = None

    def _run(self) -> None:
        while not self._stop.wait(self._check_period_s):
            if self._due():
                self._attempt()
