"""``guardian dry-run``: the whole mission on this machine (imports the dry run lazily, in the handler)."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path
from typing import Any

DEFAULT_MISSION = "dryrun"


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _terminate_like_ctrl_c(signum: int, _frame: object) -> None:
    signal.raise_signal(signal.SIGINT)  # asyncio.run's SIGINT handler cancels the run, which cleans up


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "dry-run",
        help="the whole mission on this machine: world, two mock PX4s, two guardian services",
        description="Fly the whole mission on this machine: the world (Target 1, Target 2, range sensors), "
        "two mock PX4 autopilots and two `guardian run` services on 127.0.0.1, then print the report. "
        "Exit status: 0 when Target 2 was intercepted outside z1 and both guardians landed; 3 when a "
        "--fault run ended in that fault's documented safe state instead, or `guardian abort` from another "
        "terminal did (the console command is printed at the start); 1 otherwise; 2 on bad input.",
    )
    parser.add_argument(
        "mission", metavar="MISSION", nargs="?", default=DEFAULT_MISSION,
        help=f"mission file path or shipped mission name (default {DEFAULT_MISSION})",
    )
    parser.add_argument("--speed", type=_speed, default=1.0, help="time factor (only 1.0: real time)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the world (default 0)")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default runs/<timestamp>/)")
    parser.add_argument(
        "--fault", dest="faults", action="append", default=[], metavar="NAME",
        help="inject a named fault (repeatable); --list-faults shows them",
    )
    parser.add_argument("--list-faults", action="store_true", help="list the fault names and exit")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="dotted.key=value",
        help="override a mission key for the world and both services (repeatable)",
    )
    parser.add_argument(
        "--engage", action="store_true",
        help="authorise engagement at start (needed when the mission's engagement is \"operator\")",
    )
    parser.add_argument(
        "--no-battery-drain", action="store_true",
        help="the mock batteries do not drain (their default pack lasts 20 min; for long missions: soak)",
    )
    parser.add_argument("--json", action="store_true", help="print the JSON summary instead of the report")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from companion.mission import MissionError, check_flyable, load_mission
    from sitl.dryrun.faults import FAULTS

    if args.list_faults:
        for name, plan in FAULTS.items():
            print(f"{name:<20} {plan.summary}\n{'':<20} safe state: {plan.safe_state}")
        return 0
    unknown = [name for name in args.faults if name not in FAULTS]
    if unknown:
        print(
            f"guardian dry-run: error: --fault {unknown[0]!r}: unknown fault (known: {', '.join(FAULTS)})",
            file=sys.stderr,
        )
        return 2
    if args.speed != 1.0:
        print(
            f"guardian dry-run: error: --speed {args.speed:g}: only 1.0 is supported (the guardian services "
            "run on the wall clock; a faster world would not be the same mission)",
            file=sys.stderr,
        )
        return 2
    try:
        mission = load_mission(args.mission, args.overrides)
    except MissionError as exc:
        print(f"guardian dry-run: error: {exc}", file=sys.stderr)
        return 2
    if mission.mission.purpose != "flight":
        why = check_flyable(mission, autopilot_is_mock=True, allow_auto_engagement=False)
        print(f"guardian dry-run: error: {why}", file=sys.stderr)
        return 2
    from sitl.dryrun.run import DryRunConfig, run_dry_run

    if mission.mission.engagement == "operator" and not args.engage:
        print(
            "guardian dry-run: note: engagement = \"operator\" and no --engage: the guardians will hold the "
            "Ω2 orbit and not take Target 2 down",
            file=sys.stderr,
        )
    cfg = DryRunConfig(
        mission_name=args.mission,
        mission=mission,
        overrides=tuple(args.overrides),
        seed=args.seed,
        out_dir=args.out,
        faults=tuple(dict.fromkeys(args.faults)),
        engage=args.engage,
        battery_drain_per_s=0.0 if args.no_battery_drain else None,
    )
    # SIGTERM (`kill`, `timeout`, a CI runner) stops the run like Ctrl-C: the services are stopped and
    # waited for; without this the services, in their own process groups, outlived it.
    signal.signal(signal.SIGTERM, _terminate_like_ctrl_c)
    try:
        result = asyncio.run(run_dry_run(cfg))
    except FileExistsError as exc:
        print(f"guardian dry-run: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"guardian dry-run: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({k: v for k, v in result.summary.items() if k != "report"}, allow_nan=False))
    elif result.summary:
        print(result.summary["report"])
        print(f"output: {result.out_dir}")
    if result.exit_status != 0:
        print(f"guardian dry-run: {result.reason}", file=sys.stderr)
    return result.exit_status
