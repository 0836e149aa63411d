"""Telemetry log (.tlog) recorder: every MAVLink packet sent or received, each prefixed by a big-endian
uint64 UNIX timestamp in microseconds — the format MAVProxy writes and pymavlink's mavlogdump.py reads."""

from __future__ import annotations

import struct
import time
from pathlib import Path
from typing import BinaryIO


class TlogWriter:
    """Append-only .tlog file; ``record`` is cheap (buffered) and ``close`` flushes."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.packets = 0

    def record(self, packet: bytes, unix_time_s: float | None = None) -> None:
        if self._file is None:
            return
        stamp_us = int((time.time() if unix_time_s is None else unix_time_s) * 1e6)
        self._file.write(struct.pack(">Q", stamp_us) + packet)
        self.packets += 1

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
