"""``guardian status --watch``: the operator's view of every drone, refreshed (not a command module).

A terminal view (redrawn in place when stdout is a terminal): per drone its state, zone, Target 2's
estimate with its 1-sigma uncertainty, the age of each input (own position, peer, range, Target 1) and the
battery. With ``--json``, one JSON line per refresh: ``{"t_s": ..., "drones": [reply, ...]}``, the replies
as ``guardian status --json`` gives them. Over the ground link (``--ground``) an acknowledgement carries
the state and zone only, so the other columns show ``-``. Ctrl-C ends it (exit 0).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

CLEAR = "\x1b[H\x1b[2J"
AGES = (("position", "pos"), ("peer", "peer"), ("range", "range"), ("target1", "T1"))


def _age(value: Any) -> str:
    return "-" if not isinstance(value, int | float) else (f"{value:.1f}s" if value < 100 else ">99s")


def format_row(reply: dict[str, Any]) -> str:
    """One line for one drone's status reply."""
    drone = reply.get("drone", "?")
    if not reply.get("ok"):
        return f"drone {drone}: {reply.get('error', 'no reply')}"
    r = reply.get("result") or {}
    estimate, sigma = r.get("estimate_ned_m"), r.get("estimate_sigma_m")
    if isinstance(estimate, list) and len(estimate) == 3:
        where = "T2 ({:.1f}, {:.1f}, {:.1f}) m".format(*estimate)
        where += f" ±{sigma:.1f} m" if isinstance(sigma, int | float) else ""
    else:
        where = "T2 -"
    ages = r.get("input_ages_s") or {}
    age_text = " ".join(f"{label} {_age(ages.get(name))}" for name, label in AGES)
    battery = r.get("battery_fraction")
    power = f"batt {battery:.0%}" if isinstance(battery, int | float) else "batt -"
    state, zone = r.get("state", "?"), r.get("zone") or "-"
    return f"drone {drone}: {state:<11} zone {zone:<8} {where} | {age_text} | {power}"


def watch(
    fetch: Callable[[], list[dict[str, Any]]],
    *,
    interval_s: float,
    as_json: bool,
    out: TextIO | None = None,
    count: int | None = None,
) -> int:
    """Call ``fetch`` every ``interval_s`` and show what it returns (``count`` refreshes, default: until
    Ctrl-C)."""
    out = out or sys.stdout
    redraw = not as_json and out.isatty()
    shown = 0
    try:
        while count is None or shown < count:
            started = time.monotonic()
            replies = fetch()
            if as_json:
                out.write(json.dumps({"t_s": time.time(), "drones": replies}, default=str) + "\n")
            else:
                stamp = time.strftime("%H:%M:%S")
                lines = [f"guardian status --watch  {stamp}  (every {interval_s:g} s; Ctrl-C to stop)"]
                lines += [format_row(r) for r in replies] or ["no Guardian service running"]
                out.write((CLEAR if redraw else "") + "\n".join(lines) + "\n")
            out.flush()
            shown += 1
            if count is None or shown < count:
                time.sleep(max(0.0, interval_s - (time.monotonic() - started)))
    except KeyboardInterrupt:
        pass
    return 0
