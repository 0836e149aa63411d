"""``guardian run``: run the guardian service of one drone (see companion.service and CONTRACT.md).

Everything is checked before anything connects: a bad mission, key file, URL or drone number is one line on
stderr and exit status 2, and nothing flies. Exit statuses otherwise: companion.service (0 landed and
disarmed, 1 stopped by a signal, 3 autopilot/link/socket set-up failed, 4 internal error).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path
from typing import Any

EXIT_BAD_INPUT = 2
URL_PATTERN = re.compile(
    r"^(?:(?:udpin|udpout|udp|tcpin|tcpout|tcp)://[^:/\s]+:(?P<port>\d{1,5})|serial://[^:\s]+(?::\d+)?)$"
)


def default_autopilot_url(drone_id: int) -> str:
    """PX4 SITL convention: instance N-1 talks to a client listening on 14540 + N - 1."""
    return f"udpin://0.0.0.0:{14540 + drone_id - 1}"


def default_key_path() -> Path:
    config_home = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(config_home) / "guardian" / "link.key"


def check_url(url: str) -> str | None:
    """None if ``url`` is a MAVSDK connection URL Guardian accepts, else the reason."""
    match = URL_PATTERN.match(url)
    if match is None:
        return (
            f"--autopilot {url!r}: expected udpin://HOST:PORT, udpout://HOST:PORT, tcpin://..., tcpout://... "
            "or serial:///dev/DEVICE[:BAUD]"
        )
    port = match.group("port")
    if port is not None and not 1 <= int(port) <= 65535:
        return f"--autopilot {url!r}: port {port} is not in 1..65535"
    return None


def _drone(text: str) -> int:
    if text not in ("1", "2"):
        raise argparse.ArgumentTypeError(f"--drone must be 1 or 2, got {text!r}")
    return int(text)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "run",
        help="run the guardian service of one drone (waits in IDLE for `guardian start`)",
        description="Run the guardian service of one drone: connects the autopilot, opens the links and "
        "the operator socket, and flies the mission when the operator sends `guardian start`.",
    )
    parser.add_argument(
        "--mission", required=True, metavar="FILE_OR_NAME", help="mission file or shipped name"
    )
    parser.add_argument("--drone", required=True, type=_drone, metavar="1|2", help="which guardian this is")
    parser.add_argument("--autopilot", metavar="URL", help="MAVSDK URL (default udpin://0.0.0.0:14540+N-1)")
    parser.add_argument(
        "--key", type=Path, metavar="FILE", help="link key file (default ~/.config/guardian/link.key)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="dotted.key=value",
        help="override a mission key (repeatable)",
    )
    parser.add_argument("--socket-dir", type=Path, metavar="DIR", help="operator socket directory")
    parser.add_argument("--log", type=Path, metavar="FILE.jsonl", help="JSON-lines flight log")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from companion.links.keys import KeyFileError, load_keys
    from companion.mission import MissionError, load_mission

    def fail(message: str) -> int:
        print(f"guardian run: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT

    try:
        mission = load_mission(args.mission, args.overrides)
    except MissionError as error:
        return fail(str(error))
    url = args.autopilot or default_autopilot_url(args.drone)
    why = check_url(url)
    if why is not None:
        return fail(why)
    try:
        keys = load_keys(args.key or default_key_path())
    except KeyFileError as error:
        return fail(str(error))

    import asyncio

    from companion.service import GuardianService, ServiceConfig

    config = ServiceConfig(
        mission=mission,
        drone_id=args.drone,
        autopilot_url=url,
        keys=keys,
        socket_dir=args.socket_dir,
        log_path=args.log,
    )

    async def main() -> int:
        result = await GuardianService(config).run(install_signal_handlers=True)
        stream = sys.stdout if result.exit_code == 0 else sys.stderr
        print(f"guardian run: {result.message}", file=stream)
        return result.exit_code

    return asyncio.run(main())
