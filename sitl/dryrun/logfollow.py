"""Reading a service's flight log (JSON lines, ``companion.flight.flightlog``) while it is being written."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


class LogFollower:
    """``poll()`` returns the records appended since the last call (complete lines only)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._partial = b""
        self.last_tick: dict[str, Any] | None = None
        self.state: str | None = None  # from the latest tick or state event
        self.state_events: list[dict[str, Any]] = []

    def poll(self) -> list[dict[str, Any]]:
        try:
            with open(self.path, "rb") as handle:
                handle.seek(self._offset)
                data = handle.read()
        except OSError:
            return []
        self._offset += len(data)
        data = self._partial + data
        lines = data.split(b"\n")
        self._partial = lines.pop()  # b"" when data ended with a newline
        records = []
        for line in lines:
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict):
                records.append(record)
                self._take(record)
        return records

    def _take(self, record: dict[str, Any]) -> None:
        if record.get("type") == "tick":
            self.last_tick = record
            if isinstance(record.get("state"), str):
                self.state = record["state"]
        elif record.get("type") == "event" and record.get("event") == "state":
            self.state_events.append(record)
            if isinstance(record.get("state"), str):
                self.state = record["state"]
