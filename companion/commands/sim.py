"""``guardian sim``: closed-loop Monte Carlo of a mission (imports the simulator lazily)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "sim",
        help="Monte Carlo of a whole mission (protect -> monitor -> take-down)",
        description="Closed-loop Monte Carlo of a mission. MISSION is a TOML path or the name of a "
        "shipped mission (paper, realistic, ...).",
    )
    parser.add_argument("mission", metavar="MISSION", help="mission file path or shipped mission name")
    parser.add_argument("--runs", type=_positive_int, default=100, help="number of runs (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="dotted.key=value",
        help="override a mission key, e.g. --set estimator.kind=ekf (repeatable)",
    )
    parser.add_argument(
        "--sweep",
        dest="sweeps",
        action="append",
        default=[],
        metavar="dotted.key=v1,v2,...",
        help="run a grid: one axis per --sweep (repeatable), every cell with the same runs and seed, e.g. "
        "--sweep target2.speed_m_s=1,2,3 --sweep target2.accel_sigma_m_s2=0,0.1,0.2",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument(
        "--markdown", action="store_true", help="with --sweep: print the grid as Markdown tables"
    )
    parser.add_argument(
        "--plot",
        metavar="FILE.png",
        help="draw error and tracking plots and a 3-D view of run 0; with --sweep (one or two keys): a heat "
        "map of the success rate",
    )
    parser.add_argument("--workers", type=_positive_int, default=None, help="processes (default: all cores)")
    parser.set_defaults(handler=run)


def _progress_bar(fraction: float) -> None:
    width = 30
    filled = round(width * min(max(fraction, 0.0), 1.0))
    sys.stderr.write(f"\rsim [{'#' * filled}{'.' * (width - filled)}] {100 * fraction:5.1f}%")
    sys.stderr.flush()


def _fmt(value: Any, unit: str = "", digits: int = 4) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}g}{(' ' + unit) if unit else ''}"
    return f"{value}{(' ' + unit) if unit else ''}"


def format_table(summary: dict[str, Any]) -> str:
    e, t = summary["t2_error_rmse_m"], summary["tracking_error_rmse_m"]
    rows = [
        ("mission / estimator", f"{summary['mission']} / {summary['estimator']}"),
        ("runs (seed)", f"{summary['runs']} ({summary['seed']})"),
        ("success rate", f"{100 * summary['success_rate']:.1f} %  (captured while T2 outside z1)"),
        ("capture rate", f"{100 * summary['capture_rate']:.1f} %"),
        ("T2 error RMSE protect", _fmt(e["protect"], "m")),
        ("T2 error RMSE monitor", _fmt(e["monitor"], "m")),
        ("T2 error RMSE takedown", _fmt(e["takedown"], "m")),
        ("tracking RMSE around T1", _fmt(t["t1"], "m")),
        ("tracking RMSE around T2", _fmt(t["t2"], "m")),
        ("time to capture", _fmt(summary["time_to_capture_s"], "s")),
        ("T2 to T1 at capture", _fmt(summary["t2_to_t1_at_capture_m"], "m")),
        ("max speed command", _fmt(summary["max_speed_command_m_s"], "m/s")),
        ("zone switches (mean)", _fmt(summary["zone_switches"])),
        ("vehicle model", summary["vehicle_model"]),
        (
            "guardian separation",
            f"min {_fmt(summary['min_guardian_separation_m'], 'm')}; "
            f"{summary['runs_under_min_separation']} runs under {summary['min_separation_limit_m']:g} m",
        ),
        ("wall time", f"{summary['elapsed_s']:.2f} s ({summary['runs_per_s']:.0f} runs/s)"),
    ]
    width = max(len(name) for name, _ in rows)
    lines = [f"{name:<{width}}  {value}" for name, value in rows]
    lines.append("(RMSEs, times and distances are medians over runs)")
    return "\n".join(lines)


def _write_plot(draw, path: str) -> int:
    try:
        draw(path)
    except OSError as exc:
        print(f"guardian sim: error: cannot write plot {path!r}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    return 0


def run_sweep_command(args: argparse.Namespace) -> int:
    from companion.mission import MissionError
    from sitl.sim.sweep import format_sweep_markdown, format_sweep_table, run_sweep, sweep_cells

    try:
        axes, cells = sweep_cells(args.mission, args.overrides, args.sweeps)
    except MissionError as exc:
        print(f"guardian sim: error: {exc}", file=sys.stderr)
        return 2
    if args.plot and len(axes) > 2:
        print(
            f"guardian sim: error: --plot draws one or two --sweep keys, got {len(axes)}: "
            f"{', '.join(a.key for a in axes)}",
            file=sys.stderr,
        )
        return 2
    result = run_sweep(axes, cells, args.runs, args.seed, workers=args.workers, progress=_progress_bar)
    sys.stderr.write("\n")
    if args.plot:
        from sitl.sim.plot import plot_sweep

        if _write_plot(lambda path: plot_sweep(result, path), args.plot):
            return 1
        result["plot"] = args.plot
    if args.json:
        print(json.dumps(result, allow_nan=False))
    elif args.markdown:
        print(format_sweep_markdown(result))
    else:
        print(format_sweep_table(result))
    return 0


def run(args: argparse.Namespace) -> int:
    from companion.mission import MissionError, load_mission

    if args.sweeps:
        return run_sweep_command(args)
    if args.markdown:
        print("guardian sim: error: --markdown needs --sweep", file=sys.stderr)
        return 2
    try:
        mission = load_mission(args.mission, args.overrides)
    except MissionError as exc:
        print(f"guardian sim: error: {exc}", file=sys.stderr)
        return 2
    from sitl.multicopter.params import ParamError
    from sitl.sim.montecarlo import run_montecarlo, summarise, vehicle_params

    try:
        vehicle_params(mission)
    except ParamError as exc:
        print(f"guardian sim: error: {exc}", file=sys.stderr)
        return 2
    metrics, trace, elapsed = run_montecarlo(
        mission,
        args.runs,
        args.seed,
        workers=args.workers,
        progress=_progress_bar,
        want_trace=bool(args.plot),
    )
    sys.stderr.write("\n")
    summary = summarise(metrics, mission, args.seed, elapsed)
    if args.plot:
        from sitl.sim.plot import plot_run

        if _write_plot(lambda path: plot_run(trace, mission, path), args.plot):
            return 1
        summary["plot"] = args.plot
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        print(format_table(summary))
    return 0
