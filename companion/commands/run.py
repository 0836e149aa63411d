"""``guardian run``: run the guardian service of one drone (see companion.flight.service).

Everything is checked before anything connects: a bad mission, key file, URL or drone number is one line on
stderr and exit status 2, and nothing flies. Exit statuses otherwise: companion.flight.service (0 landed and
disarmed, 1 stopped by a signal, 3 autopilot/link/socket set-up failed, 4 internal error).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from companion.commands.drone_args import (
    add_drone_arguments,
    check_url,
    default_autopilot_url,
    default_key_path,
)

EXIT_BAD_INPUT = 2


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "run",
        help="run the guardian service of one drone (waits in IDLE for `guardian start`)",
        description="Run the guardian service of one drone: connects the autopilot, opens the links and "
        "the operator socket, and flies the mission when the operator sends `guardian start`.",
    )
    add_drone_arguments(parser)
    parser.add_argument("--socket-dir", type=Path, metavar="DIR", help="operator socket directory")
    parser.add_argument("--log", type=Path, metavar="FILE.jsonl", help="JSON-lines flight log")
    parser.add_argument(
        "--allow-auto-engagement",
        action="store_true",
        help='fly a mission with engagement = "auto" (take-down without `guardian engage`) on an autopilot '
        "that is not the mock, e.g. PX4 SITL; logged. Never on a real vehicle",
    )
    parser.add_argument(
        "--ground-listen",
        metavar="HOST:PORT",
        default=os.environ.get("GUARDIAN_GROUND_LISTEN"),
        help="open the ground link (operator commands over UDP) here (default $GUARDIAN_GROUND_LISTEN)",
    )
    parser.add_argument(
        "--operator-key",
        type=Path,
        metavar="FILE",
        default=os.environ.get("GUARDIAN_OPERATOR_KEY"),
        help="the operator key of the ground link, not the link key (default $GUARDIAN_OPERATOR_KEY)",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from companion.links.keys import KeyFileError, load_keys
    from companion.mission import MissionError, check_flyable, load_mission

    def fail(message: str) -> int:
        print(f"guardian run: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT

    try:
        mission = load_mission(args.mission, args.overrides)
    except MissionError as error:
        return fail(str(error))
    if mission.mission.purpose != "flight":
        return fail(check_flyable(mission, autopilot_is_mock=False, allow_auto_engagement=True) or "")
    url = args.autopilot or default_autopilot_url(args.drone)
    why = check_url(url)
    if why is not None:
        return fail(why)
    try:
        keys = load_keys(args.key or default_key_path())
    except KeyFileError as error:
        return fail(str(error))

    ground_listen, operator_keys = None, None
    if (args.ground_listen is None) != (args.operator_key is None):
        return fail("--ground-listen and --operator-key go together (the ground link needs both)")
    if args.ground_listen is not None:
        host, _, port = str(args.ground_listen).rpartition(":")
        if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            return fail(f"--ground-listen {args.ground_listen!r}: expected HOST:PORT, PORT in 1..65535")
        try:
            operator_keys = load_keys(args.operator_key)
        except KeyFileError as error:
            return fail(f"--operator-key: {error}")
        if set(operator_keys.accepted_keys) & set(keys.accepted_keys):
            return fail("--operator-key holds a link key: the ground link needs a key of its own")
        ground_listen = (host, int(port))

    import asyncio

    from companion.flight.service import GuardianService, ServiceConfig

    # systemd's StateDirectory= (the unit: /var/lib/guardian) keeps the peer link's sequence numbers
    state_directory = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    sequence_file = Path(state_directory) / f"sequence-drone{args.drone}" if state_directory else None
    config = ServiceConfig(
        mission=mission,
        drone_id=args.drone,
        autopilot_url=url,
        keys=keys,
        socket_dir=args.socket_dir,
        log_path=args.log,
        sequence_file=sequence_file,
        ground_listen=ground_listen,
        operator_keys=operator_keys,
        freeze_gc_after_start=True,
        allow_auto_engagement=args.allow_auto_engagement,
    )

    async def main() -> int:
        result = await GuardianService(config).run(install_signal_handlers=True)
        stream = sys.stdout if result.exit_code == 0 else sys.stderr
        print(f"guardian run: {result.message}", file=stream)
        return result.exit_code

    return asyncio.run(main())
