"""The dry run's figure: trajectories in 3-D (truth), Target 2 estimation error over time with the
phases shaded, and Target 2's distance to Target 1 against the zone radii."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.mission import Mission
from sitl.dryrun.report import PHASES, TruthSeries, estimation_errors

PHASE_COLOURS = {"PROTECT": "#dff0d8", "MONITOR": "#fcf8e3", "TAKEDOWN": "#f2dede"}


def plot_dry_run(
    truth_records: Sequence[Mapping[str, Any]],
    logs: Sequence[Sequence[Mapping[str, Any]]],
    mission: Mission,
    hit: Mapping[str, Any] | None,
    path: str | Path,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = TruthSeries(truth_records)
    if not len(truth):
        raise ValueError("no world records to plot")
    t0 = truth.t_s[0]
    t = truth.t_s - t0
    fig = plt.figure(figsize=(14, 8))
    fig.suptitle(f"guardian dry-run: {mission.mission.name} (truth; green Ω1, yellow Ω2, red Ω3)")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    for i, colour in enumerate(("tab:blue", "tab:orange")):
        g = truth.guardians[:, i, :]
        ax3.plot(g[:, 0], g[:, 1], -g[:, 2], color=colour, lw=0.8, label=f"guardian {i + 1}")
    ax3.plot(truth.target1[:, 0], truth.target1[:, 1], -truth.target1[:, 2], "g-", lw=2, label="Target 1")
    ax3.plot(truth.target2[:, 0], truth.target2[:, 1], -truth.target2[:, 2], "r-", lw=2, label="Target 2")
    if hit:
        p = hit["target2_ned_m"]
        ax3.scatter([p[0]], [p[1]], [-p[2]], color="k", marker="x", s=60, label="hit")
    ax3.set(xlabel="north [m]", ylabel="east [m]", zlabel="up [m]", title="3-D view")
    ax3.legend(loc="upper left", fontsize=8)

    ax1 = fig.add_subplot(2, 2, 1)
    errors = estimation_errors(logs[0], truth, None)
    for phase in PHASES:
        pts = errors[phase]
        if pts:
            times = np.array([p[0] for p in pts]) - t0
            ax1.axvspan(times.min(), times.max(), color=PHASE_COLOURS[phase], zorder=0)
    for i, style in enumerate(("k-", "m:")):
        errs = estimation_errors(logs[i], truth, None)
        pts = sorted(p for phase in PHASES for p in errs[phase])
        if pts:
            ax1.semilogy(
                [p[0] - t0 for p in pts], [max(p[1], 1e-4) for p in pts], style, lw=1,
                label=f"guardian {i + 1}",
            )
    ax1.set(title="Target 2 estimation error |estimate - truth|", xlabel="time since start [s]", ylabel="m")
    if ax1.get_legend_handles_labels()[0]:
        ax1.legend(fontsize=8)

    ax2 = fig.add_subplot(2, 2, 3)
    h = mission.control.height_above_target1_m
    virtual = truth.target1 - np.array([0.0, 0.0, h])
    ax2.plot(t, np.linalg.norm(truth.target2 - virtual, axis=1), "r-", label="Target 2 to Target 1")
    for name, value, style in (("z1", mission.zones.z1_m, "k-"), ("z2", mission.zones.z2_m, "k--"),
                               ("z3", mission.zones.z3_m, "k:")):
        ax2.axhline(value, color="k", ls=style[1:], lw=0.8, label=name)
    for i, colour in enumerate(("tab:blue", "tab:orange")):
        d = np.linalg.norm(truth.guardians[:, i, :] - truth.target2, axis=1)
        ax2.plot(t, d, color=colour, lw=0.8, label=f"guardian {i + 1} to Target 2")
    ax2.set(title="distances and zones", xlabel="time since start [s]", ylabel="m", yscale="log")
    ax2.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
