"""Figures for ``guardian sim --plot``: the paper's error plots per phase and a 3-D view of one run."""

from __future__ import annotations

import numpy as np

from companion.mission import Mission
from sitl.sim.montecarlo import Trace

_PHASE_COLOURS = {1: "#dff0d8", 2: "#fcf8e3", 3: "#f2dede"}


def _shade_phases(ax, time_s: np.ndarray, zone: np.ndarray) -> None:
    start = 0
    for i in range(1, len(zone) + 1):
        if i == len(zone) or zone[i] != zone[start]:
            end = time_s[min(i, len(zone) - 1)]
            ax.axvspan(time_s[start], end, color=_PHASE_COLOURS[int(zone[start])], zorder=0)
            start = i


def plot_run(trace: Trace, mission: Mission, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(trace.time_s)
    zone = np.asarray(trace.zone)
    g = np.asarray(trace.guardians_ned_m)
    s1 = np.asarray(trace.target1_ned_m)
    s2 = np.asarray(trace.target2_ned_m)
    est = np.asarray(trace.estimate_ned_m)
    fig = plt.figure(figsize=(13, 8))
    fig.suptitle(
        f"{mission.mission.name}: estimator {mission.estimator.kind}, run 0 "
        "(green protect, yellow monitor, red take-down)"
    )
    ax1 = fig.add_subplot(2, 2, 1)
    _shade_phases(ax1, t, zone)
    ax1.semilogy(t, np.maximum(trace.est_error_m, 1e-6), "k-", lw=1)
    ax1.set(title="Target 2 estimation error |s2_hat - s2|", xlabel="time [s]", ylabel="m")
    ax2 = fig.add_subplot(2, 2, 3)
    _shade_phases(ax2, t, zone)
    ax2.semilogy(t, np.maximum(trace.tracking_error_m, 1e-7), "b-", lw=1)
    ax2.set(title="AS encirclement tracking error (RMS of both guardians)", xlabel="time [s]", ylabel="m")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    # Plot north/east/up so the picture reads like a map with altitude.
    for i, colour in enumerate(("tab:blue", "tab:orange")):
        ax3.plot(g[:, i, 0], g[:, i, 1], -g[:, i, 2], color=colour, lw=0.8, label=f"guardian {i + 1}")
    ax3.plot(s1[:, 0], s1[:, 1], -s1[:, 2], "g-", lw=2, label="Target 1")
    ax3.plot(s2[:, 0], s2[:, 1], -s2[:, 2], "r-", lw=2, label="Target 2")
    ax3.plot(est[:, 0], est[:, 1], -est[:, 2], "r:", lw=1, label="Target 2 estimate")
    ax3.set(xlabel="north [m]", ylabel="east [m]", zlabel="up [m]", title="3-D view")
    ax3.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sweep(result: dict, path: str) -> None:
    """A heat map of a one- or two-key sweep's success rate (x: the first key, y: the second), each cell
    labelled with its percentage."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sitl.sim.sweep import success_matrix

    xs, ys, grid = success_matrix(result)
    values = 100.0 * np.asarray(grid, dtype=float)
    fig, ax = plt.subplots(figsize=(1.2 * len(xs) + 3.0, 0.8 * len(ys) + 2.2))
    image = ax.imshow(values, cmap="RdYlGn", vmin=0.0, vmax=100.0, origin="lower", aspect="auto")
    for iy in range(len(ys)):
        for ix in range(len(xs)):
            ax.text(ix, iy, f"{values[iy, ix]:.1f}", ha="center", va="center", fontsize=9)
    axes = result["axes"]
    ax.set_xticks(range(len(xs)), [str(x) for x in xs])
    ax.set_xlabel(axes[0]["key"])
    if len(axes) == 2:
        ax.set_yticks(range(len(ys)), [str(y) for y in ys])
        ax.set_ylabel(axes[1]["key"])
    else:
        ax.set_yticks([])
    ax.set_title(f"{result['mission']}: success % ({result['runs']} runs per cell, seed {result['seed']})")
    fig.colorbar(image, ax=ax, label="success %")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
