"""Arguments shared by the commands that act as one drone (``guardian run``, ``guardian preflight``)."""

from __future__ import annotations

import argparse
import os
import re
from pathlib import Path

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


def drone_number(text: str) -> int:
    if text not in ("1", "2"):
        raise argparse.ArgumentTypeError(f"--drone must be 1 or 2, got {text!r}")
    return int(text)


def add_drone_arguments(parser: argparse.ArgumentParser) -> None:
    """--mission, --drone, --autopilot, --key and --set, as both commands take them."""
    parser.add_argument(
        "--mission", required=True, metavar="FILE_OR_NAME", help="mission file or shipped name"
    )
    parser.add_argument(
        "--drone", required=True, type=drone_number, metavar="1|2", help="which guardian this is"
    )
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
