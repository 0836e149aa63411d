"""``guardian preflight``: check one drone before flight, without arming or changing anything.

Prints one row per check (see companion.ops.preflight) and exits 0 when none failed, 1 when one did.
A bad mission, key or URL is a failing row, never a traceback; the checks that need it are SKIP.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from companion.commands.drone_args import (
    add_drone_arguments,
    check_url,
    default_autopilot_url,
    default_key_path,
)

EXIT_ALL_PASSED = 0
EXIT_CHECK_FAILED = 1


def _seconds(flag: str, lo_s: float, hi_s: float):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number of seconds, got {text!r}") from None
        if not (math.isfinite(value) and lo_s <= value <= hi_s):
            raise argparse.ArgumentTypeError(f"{flag} = {text}: must be in [{lo_s:g}, {hi_s:g}] s")
        return value

    return parse


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "preflight",
        help="check one drone before flight (autopilot, PX4 parameters, key, links, geofence)",
        description="Connect to the autopilot and listen on the mission's links for a few seconds, then "
        "print a pass/fail table. Never arms, changes a mode or writes a parameter. Stop this drone's "
        "`guardian run` first: it uses the same autopilot link and ports. Exit 0 only if every check passed.",
    )
    add_drone_arguments(parser)
    parser.add_argument(
        "--listen-s",
        type=_seconds("--listen-s", 0.5, 60.0),
        default=3.0,
        metavar="S",
        help="how long to listen to the peer, Target 1 and the range feed (default 3 s)",
    )
    parser.add_argument(
        "--connect-timeout-s",
        type=_seconds("--connect-timeout-s", 0.1, 600.0),
        default=10.0,
        metavar="S",
        help="how long to wait for the autopilot's first heartbeat (default 10 s)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from companion.links.keys import KeyFileError, load_keys
    from companion.mission import MissionError, load_mission
    from companion.ops.preflight import GatherConfig, all_passed, as_json, evaluate, format_table, gather

    mission = mission_error = None
    try:
        mission = load_mission(args.mission, args.overrides)
    except MissionError as error:
        mission_error = str(error)
    key_path = args.key or default_key_path()
    keys = key_error = None
    try:
        keys = load_keys(key_path)
    except KeyFileError as error:
        key_error = str(error)
    url = args.autopilot or default_autopilot_url(args.drone)
    config = GatherConfig(
        drone_id=args.drone,
        autopilot_url=url,
        listen_s=args.listen_s,
        connect_timeout_s=args.connect_timeout_s,
    )
    facts = asyncio.run(
        gather(config, mission, mission_error, str(key_path), keys, key_error, url_error=check_url(url))
    )
    rows = evaluate(facts)
    if args.json:
        print(json.dumps(as_json(rows)))
    else:
        print(format_table(rows))
    sys.stdout.flush()
    return EXIT_ALL_PASSED if all_passed(rows) else EXIT_CHECK_FAILED
