"""A grid of Monte Carlo runs over mission keys (``guardian sim MISSION --sweep key=v1,v2,...``).

Each ``--sweep dotted.key=v1,v2,...`` is one axis; the grid is their product, in the order given (the
last axis varies fastest). Every cell is the mission with the ``--set`` overrides, then the cell's values
(read as TOML, like ``--set``), validated before anything runs, so a bad key or value is refused at once
with the mission's own message naming it. Every cell runs with the same runs and seed (common random
numbers: differences between cells are the configuration's, not the draw's).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from companion.mission import Mission, MissionError, load_mission, parse_override


@dataclass(frozen=True)
class SweepAxis:
    key: str  # dotted mission key
    texts: tuple[str, ...]  # the values as written (labels)
    values: tuple[Any, ...]  # the values as TOML read them


@dataclass(frozen=True)
class SweepCell:
    values: tuple[Any, ...]  # one value per axis
    overrides: tuple[str, ...]  # "key=value" per axis, after the --set overrides
    mission: Mission


def _split_values(text: str) -> list[str]:
    """Split at commas outside brackets and quotes (an array value such as [1, 2, 3] stays whole)."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
    parts.append(text[start:].strip())
    return parts


def parse_sweep(text: str) -> SweepAxis:
    """``dotted.key=v1,v2,...`` -> :class:`SweepAxis`; raises :class:`MissionError` naming the argument."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    texts = _split_values(raw) if sep else []
    if not key or not sep or not any(texts):
        raise MissionError(f"--sweep {text!r}: expected dotted.key=v1,v2,...")
    if any(not t for t in texts):
        raise MissionError(f"--sweep {text!r}: an empty value in the list")
    values = tuple(parse_override(f"{key}={t}")[1] for t in texts)
    return SweepAxis(key=key, texts=tuple(texts), values=values)


def sweep_cells(
    mission_name: str, overrides: Sequence[str], sweeps: Sequence[str]
) -> tuple[list[SweepAxis], list[SweepCell]]:
    """The axes and the validated missions of every cell; raises :class:`MissionError` on the first bad one,
    with the ``--sweep`` key and value it came from."""
    axes = [parse_sweep(s) for s in sweeps]
    seen: set[str] = set()
    for axis in axes:
        if axis.key in seen:
            raise MissionError(f"--sweep {axis.key}: given twice (one --sweep per key)")
        seen.add(axis.key)
    cells = []
    for combo in itertools.product(*(range(len(a.texts)) for a in axes)):
        cell_overrides = tuple(f"{a.key}={a.texts[i]}" for a, i in zip(axes, combo, strict=True))
        try:
            mission = load_mission(mission_name, [*overrides, *cell_overrides])
        except MissionError as exc:
            raise MissionError(f"--sweep {' '.join(cell_overrides)}: {exc}") from None
        values = tuple(a.values[i] for a, i in zip(axes, combo, strict=True))
        cells.append(SweepCell(values=values, overrides=cell_overrides, mission=mission))
    return axes, cells


def run_sweep(
    axes: Sequence[SweepAxis],
    cells: Sequence[SweepCell],
    runs: int,
    seed: int,
    workers: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Run every cell; returns the JSON-ready result: the axes and, per cell, its values and summary."""
    from sitl.sim.montecarlo import run_montecarlo, summarise

    results = []
    for index, cell in enumerate(cells):

        def cell_progress(fraction: float, index: int = index) -> None:
            if progress:
                progress((index + fraction) / len(cells))

        metrics, _, elapsed = run_montecarlo(
            cell.mission, runs, seed, workers=workers, progress=cell_progress
        )
        summary = summarise(metrics, cell.mission, seed, elapsed)
        results.append({"values": dict(zip((a.key for a in axes), cell.values, strict=True)), **summary})
    return {
        "mission": cells[0].mission.mission.name if cells else None,
        "runs": runs,
        "seed": seed,
        "axes": [{"key": a.key, "values": list(a.values)} for a in axes],
        "cells": results,
    }


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _metres(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.3f}"


_COLUMNS = (
    ("success", lambda c: _pct(c["success_rate"])),
    ("capture", lambda c: _pct(c["capture_rate"])),
    ("T2 err Omega2 m", lambda c: _metres(c["t2_error_rmse_m"]["monitor"])),
    ("T2 err Omega3 m", lambda c: _metres(c["t2_error_rmse_m"]["takedown"])),
    ("capture s", lambda c: "n/a" if c["time_to_capture_s"] is None else f"{c['time_to_capture_s']:.1f}"),
)


def _rows(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    keys = [a["key"] for a in result["axes"]]
    header = [*keys, *(name for name, _ in _COLUMNS)]
    rows = [[str(c["values"][k]) for k in keys] + [f(c) for _, f in _COLUMNS] for c in result["cells"]]
    return header, rows


def format_sweep_table(result: dict[str, Any]) -> str:
    """One line per cell: the axis values, success, capture, T2 error in Omega2 / Omega3, time to capture."""
    header, rows = _rows(result)
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True)) for r in [header, *rows]]
    lines.append(
        f"({result['mission']}, {result['runs']} runs per cell, seed {result['seed']}; "
        "success = captured while T2 outside z1; errors and times: medians over runs)"
    )
    return "\n".join(lines)


def success_matrix(result: dict[str, Any]) -> tuple[list[Any], list[Any], list[list[float]]]:
    """(x values, y values, success[y][x]) of a one- or two-axis sweep (one axis: one row, y = [None])."""
    axes = result["axes"]
    if not 1 <= len(axes) <= 2:
        raise ValueError(f"a heat map needs one or two --sweep keys, got {len(axes)}")
    xs = axes[0]["values"]
    ys = axes[1]["values"] if len(axes) == 2 else [None]
    grid = [[math.nan] * len(xs) for _ in ys]
    for index, cell in enumerate(result["cells"]):
        # itertools.product order: the last axis fastest
        x, y = (index // len(ys), index % len(ys)) if len(axes) == 2 else (index, 0)
        grid[y][x] = cell["success_rate"]
    return xs, ys, grid


def format_sweep_markdown(result: dict[str, Any]) -> str:
    """The cells as a Markdown table; for two axes also the success rates as a matrix (rows: key 2)."""
    header, rows = _rows(result)
    out = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    if len(result["axes"]) == 2:
        xs, ys, grid = success_matrix(result)
        kx, ky = result["axes"][0]["key"], result["axes"][1]["key"]
        out += ["", f"| success: {ky} \\ {kx} | " + " | ".join(map(str, xs)) + " |"]
        out.append("|" + " --- |" * (len(xs) + 1))
        out += [
            f"| {y} | " + " | ".join(_pct(v) for v in row) + " |" for y, row in zip(ys, grid, strict=True)
        ]
    return "\n".join(out)


__all__ = [
    "SweepAxis",
    "SweepCell",
    "format_sweep_markdown",
    "format_sweep_table",
    "parse_sweep",
    "run_sweep",
    "success_matrix",
    "sweep_cells",
]
