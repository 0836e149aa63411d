"""Flight log: one JSON line per control tick and one per event (state change, command, failsafe).

Each line is a JSON object with ``"type"``: ``"header"`` (first line of a session: log version and the
service's metadata), ``"tick"`` (the dict the service provides: inputs with their ages, estimate,
covariance trace, zone, state, raw and filtered setpoint, link counters), or ``"event"``.
Lines are flushed to the OS as they are written, so a crash of the service loses at most the line being
written (or the one tick line kept by ``tick_later``, written a few milliseconds after its tick);
``fsync_period_s`` also bounds what a power loss can take. Non-finite floats are written as ``null``; enums
by name; dataclasses, tuples and numpy values as plain JSON. Writing never raises into
the control loop: a failed write is counted in ``write_errors`` (and the first error kept).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from enum import Enum
from pathlib import Path
from typing import Any, TextIO

import numpy as np

LOG_VERSION = 1


def to_jsonable(value: Any) -> Any:
    """A JSON-safe copy of ``value``: NaN/inf -> None, enums -> name, containers and numpy -> lists/dicts."""
    # the plain types of a tick record first, by exact type (a tick line holds ~80 values; subclasses such
    # as enums, numpy scalars and named tuples take the general path below, as before)
    cls = type(value)
    if cls is float:
        return value if math.isfinite(value) else None
    if cls is str or cls is bool or cls is int or value is None:
        return value
    if cls is list or cls is tuple:
        return [to_jsonable(v) for v in value]
    if cls is dict:
        return {k if type(k) is str else _key(k): to_jsonable(v) for k, v in value.items()}
    if cls is np.ndarray:
        return to_jsonable(value.tolist())
    return _to_jsonable_general(value)


def _key(key: Any) -> str:
    return str(key.name if isinstance(key, Enum) else key)


def _to_jsonable_general(value: Any) -> Any:
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, Enum):
        return value.name
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {_key(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return to_jsonable(tolist())
    return repr(value)


class FlightLog:
    """Append-only JSON-lines writer for one service run."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, Any] | None = None,
        *,
        fsync_period_s: float | None = 1.0,
        clock_s: Callable[[], float] = time.time,
    ) -> None:
        self.path = Path(path)
        self.fsync_period_s = fsync_period_s
        self.clock_s = clock_s
        self.ticks_written = 0
        self.events_written = 0
        self.write_errors = 0
        self.first_error: str | None = None
        self._last_fsync_s = -math.inf
        self._pending_tick: dict[str, Any] | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO | None = open(self.path, "a", encoding="utf-8")  # noqa: SIM115  closed in close()
        self._write({"type": "header", "log_version": LOG_VERSION, "metadata": dict(metadata or {})})

    def tick(self, record: Mapping[str, Any]) -> bool:
        """Write one tick line; False if it could not be written (counted)."""
        self.write_pending()
        return self._write_tick({"type": "tick", **record})

    def tick_later(self, record: Mapping[str, Any]) -> None:
        """Keep one tick line (its ``wall_time_s`` stamped now) to write at :meth:`write_pending`, so the
        service can serialise it a few milliseconds after its tick, away from the setpoint's path. The
        next line of any kind, and ``close``, write a kept line first: lines stay in order, none is lost."""
        self.write_pending()
        line = {"type": "tick", **record}
        line.setdefault("wall_time_s", self.clock_s())
        self._pending_tick = line

    def write_pending(self) -> bool:
        """Write the tick line kept by :meth:`tick_later`, if any; False if none or it failed (counted)."""
        line, self._pending_tick = self._pending_tick, None
        return line is not None and self._write_tick(line)

    def _write_tick(self, line: dict[str, Any]) -> bool:
        ok = self._write(line)
        self.ticks_written += ok
        return ok

    def event(self, name: str, **fields: Any) -> bool:
        """Write one event line, e.g. ``event("state", previous="PROTECT", state="MONITOR", reason=...)``."""
        self.write_pending()
        ok = self._write({"type": "event", "event": name, **fields})
        self.events_written += ok
        return ok

    def state_change(self, decision: Any, **fields: Any) -> bool:
        """The event line for a ``companion.core.statemachine.Decision`` whose ``changed`` is set."""
        return self.event(
            "state",
            previous=decision.previous_state,
            state=decision.state,
            command=decision.command,
            reason=decision.reason,
            failsafe=decision.failsafe,
            **fields,
        )

    def _write(self, record: dict[str, Any]) -> bool:
        if self._file is None:
            self._count_error("log is closed")
            return False
        record.setdefault("wall_time_s", self.clock_s())
        try:
            line = json.dumps(to_jsonable(record), allow_nan=False, separators=(",", ":"))
            self._file.write(line + "\n")
            self._file.flush()
            now = self.clock_s()
            if self.fsync_period_s is not None and now - self._last_fsync_s >= self.fsync_period_s:
                os.fsync(self._file.fileno())
                self._last_fsync_s = now
        except (OSError, ValueError, TypeError) as err:
            self._count_error(f"{type(err).__name__}: {err}")
            return False
        return True

    def _count_error(self, text: str) -> None:
        self.write_errors += 1
        if self.first_error is None:
            self.first_error = text

    def close(self) -> None:
        if self._file is not None:
            self.write_pending()
            try:
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError as err:
                self._count_error(f"close: {err}")
            finally:
                self._file.close()
                self._file = None

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """The records of a log; a torn last line (the service died while writing it) is skipped."""
    with open(path, encoding="utf-8") as handle:
        for line in handle:
            if not line.endswith("\n"):
                return  # torn final line
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict):
                yield record
