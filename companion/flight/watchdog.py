"""Setpoint-deadline watchdog, running in its own thread, apart from the asyncio control loop.

MAVSDK re-sends the last offboard setpoint at 20 Hz by itself, so if the control loop hangs (a blocked event
loop, a stuck await) the vehicle keeps flying its last command and PX4's offboard-loss failsafe never fires.
The control loop calls :meth:`SetpointWatchdog.kick` after every setpoint it sends; if no kick arrives within
``deadline_s``, the watchdog thread calls ``on_trip`` once (the service passes a blocking "zero the setpoint
and command HOLD" that does not need the event loop) and stays tripped until :meth:`reset`.

Because it is a thread, it fires even when the event loop itself is frozen.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class SetpointWatchdog:
    def __init__(
        self,
        deadline_s: float,
        on_trip: Callable[[], None],
        *,
        check_period_s: float | None = None,
        clock_s: Callable[[], float] = time.monotonic,
    ) -> None:
        if not deadline_s > 0:
            raise ValueError(f"watchdog deadline_s must be > 0, got {deadline_s!r}")
        self.deadline_s = deadline_s
        self._on_trip = on_trip
        self._check_period_s = check_period_s if check_period_s is not None else deadline_s / 10.0
        self._clock_s = clock_s
        self._lock = threading.Lock()
        self._last_kick_s: float | None = None
        self._tripped_at_s: float | None = None
        self._trip_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="setpoint-watchdog", daemon=True)

    # ---- used by the control loop --------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def kick(self) -> None:
        """A setpoint went out on time. Ignored once tripped (only :meth:`reset` re-arms)."""
        with self._lock:
            self._last_kick_s = self._clock_s()

    def disarm(self) -> None:
        """Stop watching (the service is not commanding setpoints, e.g. before OFFBOARD or after takeover)."""
        with self._lock:
            self._last_kick_s = None

    def reset(self) -> None:
        with self._lock:
            self._tripped_at_s = None
            self._trip_error = None
            self._last_kick_s = None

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
        """What ``on_trip`` raised, if it failed (the service reports it)."""
        return self._trip_error

    # ---- the thread ------------------------------------------------------------------------------------
    def _overdue(self) -> bool:
        with self._lock:
            if self._tripped_at_s is not None or self._last_kick_s is None:
                return False
            if self._clock_s() - self._last_kick_s <= self.deadline_s:
                return False
            self._tripped_at_s = self._clock_s()
            return True

    def _run(self) -> None:
        while not self._stop.wait(self._check_period_s):
            if self._overdue():
                try:
                    self._on_trip()
                except BaseException as error:  # reported, never lost: the thread must survive
                    self._trip_error = error
