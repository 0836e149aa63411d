"""The compact live line: each guardian's state, Target 2's distance to Target 1, the estimate error."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import TextIO


def format_progress(
    elapsed_s: float,
    states: Sequence[str | None],
    story_time_s: float | None,
    target2_to_target1_m: float,
    estimate_error_m: float | None,
    note: str = "",
) -> str:
    story = "waiting" if story_time_s is None else f"{story_time_s:5.1f} s"
    error = "  n/a " if estimate_error_m is None or not math.isfinite(estimate_error_m) else (
        f"{estimate_error_m:6.2f}"
    )
    guardians = " ".join(f"G{i + 1} {s or '-':<11}" for i, s in enumerate(states))
    line = (
        f"{elapsed_s:5.1f} s | {guardians}| story {story} | T2-T1 {target2_to_target1_m:6.1f} m | "
        f"est err {error} m"
    )
    return f"{line} | {note}" if note else line


class ProgressLine:
    """On a terminal: one line rewritten in place (at most ``rate_hz``). Otherwise: a new line only when
    the guardians' states change, and every ``quiet_period_s``."""

    def __init__(self, stream: TextIO | None = None, rate_hz: float = 4.0, quiet_period_s: float = 10.0):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period_s = 1.0 / rate_hz
        self.quiet_period_s = quiet_period_s
        self._last_s = -math.inf
        self._last_key: tuple | None = None
        self._width = 0

    def update(self, line: str, key: tuple) -> None:
        now = time.monotonic()
        if self.tty:
            if now - self._last_s < self.period_s:
                return
            self._width = max(self._width, len(line))
            self.stream.write("\r" + line.ljust(self._width))
        else:
            if key == self._last_key and now - self._last_s < self.quiet_period_s:
                return
            self.stream.write(line + "\n")
        self._last_s, self._last_key = now, key
        self.stream.flush()

    def finish(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
