"""Figures of flight logs (``guardian plot``): trajectories, estimation error, state and zone timeline.

Reads the JSON-lines logs of ``companion.flight.flightlog``. Target 2's truth is not known to a guardian; any
record (in any of the given logs) with ``t_s`` and ``target2_truth_ned_m`` is taken as truth (the dry run's
world log can write them), and the estimation error is drawn where it exists.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.statemachine import MissionState, Zone
from companion.flight.flightlog import read_log


class LogPlotError(ValueError):
    """A log that cannot be plotted (missing, empty); one line naming the file."""


@dataclass
class LogSeries:
    label: str
    t_s: list[float] = field(default_factory=list)
    position_ned_m: list[list[float]] = field(default_factory=list)
    estimate_t_s: list[float] = field(default_factory=list)
    estimate_ned_m: list[list[float]] = field(default_factory=list)
    state: list[int] = field(default_factory=list)
    zone: list[int] = field(default_factory=list)
    target1_ned_m: list[list[float]] = field(default_factory=list)


def _vector(value: Any) -> list[float] | None:
    if isinstance(value, list) and len(value) == 3 and all(isinstance(v, int | float) for v in value):
        return [float(v) for v in value]
    return None


def load_series(path: str | os.PathLike[str]) -> tuple[LogSeries, list[tuple[float, list[float]]]]:
    """One log's tick series and the Target-2 truth records it holds."""
    p = Path(path)
    if not p.is_file():
        raise LogPlotError(f"log {p}: no such file")
    header_label = p.stem
    series = LogSeries(header_label)
    truth: list[tuple[float, list[float]]] = []
    try:
        records = list(read_log(p))
    except (OSError, UnicodeDecodeError) as error:
        raise LogPlotError(f"log {p}: cannot read it ({error})") from None
    for record in records:
        t = record.get("t_s")
        if record.get("type") == "header":
            drone = (record.get("metadata") or {}).get("drone")
            if drone is not None:
                series.label = f"guardian {drone} ({p.name})"
        truth_vec = _vector(record.get("target2_truth_ned_m"))
        if truth_vec is not None and isinstance(t, int | float):
            truth.append((float(t), truth_vec))
        if record.get("type") != "tick" or not isinstance(t, int | float):
            continue
        position = _vector(record.get("position_ned_m"))
        if position is None:
            continue
        series.t_s.append(float(t))
        series.position_ned_m.append(position)
        series.state.append(
            int(MissionState[record["state"]]) if record.get("state") in MissionState.__members__ else -1
        )
        series.zone.append(int(Zone[record["zone"]]) if record.get("zone") in Zone.__members__ else 0)
        target1 = _vector(record.get("target1_ned_m"))
        series.target1_ned_m.append(target1 if target1 is not None else [math.nan] * 3)
        estimate = _vector(record.get("target2_estimate_ned_m"))
        if estimate is not None:
            series.estimate_t_s.append(float(t))
            series.estimate_ned_m.append(estimate)
    if not series.t_s and not truth:
        raise LogPlotError(f"log {p}: no tick with a position and no Target-2 truth in it")
    return series, truth


def estimation_error_m(
    estimate_t_s: Sequence[float],
    estimate_ned_m: Sequence[Sequence[float]],
    truth: Sequence[tuple[float, list[float]]],
) -> np.ndarray:
    """|estimate - truth| at the estimate times (truth interpolated linearly; NaN outside its span)."""
    if not truth or not estimate_t_s:
        return np.full(len(estimate_t_s), np.nan)
    truth = sorted(truth)
    tt = np.array([t for t, _ in truth])
    tv = np.array([v for _, v in truth])
    te = np.asarray(estimate_t_s, dtype=float)
    interp = np.stack([np.interp(te, tt, tv[:, i], left=np.nan, right=np.nan) for i in range(3)], axis=-1)
    return np.linalg.norm(np.asarray(estimate_ned_m, dtype=float) - interp, axis=-1)


def plot_logs(paths: Sequence[str | os.PathLike[str]], output: str | os.PathLike[str]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loaded = [load_series(p) for p in paths]
    truth = sorted(t for _, tr in loaded for t in tr)
    all_series = [s for s, _ in loaded if s.t_s]
    t0 = min([s.t_s[0] for s in all_series] + [t for t, _ in truth[:1]])
    fig, axes = plt.subplots(3, 1, figsize=(9, 12), gridspec_kw={"height_ratios": [3, 1.2, 1.2]})
    top, err_ax, timeline = axes
    for s in all_series:
        p = np.asarray(s.position_ned_m)
        top.plot(p[:, 1], p[:, 0], label=s.label)
        if s.estimate_ned_m:
            e = np.asarray(s.estimate_ned_m)
            top.plot(e[:, 1], e[:, 0], ".", markersize=2, alpha=0.5, label=f"Target 2 estimate, {s.label}")
    if all_series:
        t1 = np.asarray(all_series[0].target1_ned_m)
        if np.isfinite(t1).any():
            top.plot(t1[:, 1], t1[:, 0], "k--", label="Target 1")
    if truth:
        tv = np.array([v for _, v in truth])
        top.plot(tv[:, 1], tv[:, 0], "r-", label="Target 2 (truth)")
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.set_aspect("equal", adjustable="datalim")
    top.set_title("Trajectories (mission frame, top view)")
    top.legend(fontsize=7)
    drew_error = False
    for s in all_series:
        error = estimation_error_m(s.estimate_t_s, s.estimate_ned_m, truth)
        if np.isfinite(error).any():
            err_ax.plot(np.asarray(s.estimate_t_s) - t0, error, label=s.label)
            drew_error = True
    err_ax.set_ylabel("|estimate - truth| (m)")
    err_ax.set_title("Target-2 estimation error" + ("" if drew_error else ": no truth in these logs"))
    if drew_error:
        err_ax.legend(fontsize=7)
    for i, s in enumerate(all_series):
        t = np.asarray(s.t_s) - t0
        timeline.step(t, np.asarray(s.state) + 0.1 * i, where="post", label=f"state, {s.label}")
        timeline.step(t, np.asarray(s.zone) * -1.0 - 0.1 * i - 1.0, where="post", label=f"zone, {s.label}")
    ticks = [int(m) for m in MissionState] + [-1.0 - int(z) for z in Zone]
    labels = [m.name for m in MissionState] + [f"zone {z.name}" for z in Zone]
    timeline.set_yticks(ticks, labels, fontsize=6)
    timeline.set_xlabel("time (s)")
    timeline.set_title("State and zone")
    timeline.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
