"""Shared by ``guardian start|abort|engage|status``: find the services' sockets and talk to them.

Not a command module itself (not in ``COMMAND_MODULES``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def register_operator_command(subparsers: Any, name: str, help_text: str) -> None:
    parser = subparsers.add_parser(name, help=help_text, description=help_text)
    target = parser.add_mutually_exclusive_group(required=name != "status")
    target.add_argument("--drone", type=_drone_id, metavar="N", help="the service of drone N")
    target.add_argument("--all", action="store_true", help="every service running on this machine")
    parser.add_argument("--json", action="store_true", help="print the replies as JSON")
    parser.add_argument(
        "--socket-dir",
        type=Path,
        metavar="DIR",
        help="directory of the services' control sockets (default: $GUARDIAN_SOCKET_DIR, else "
        "/run/guardian/<N> (the systemd unit's) and $XDG_RUNTIME_DIR/guardian or /tmp/guardian-<uid>)",
    )
    parser.add_argument(
        "--ground",
        nargs="?",
        type=Path,
        const=GROUND_DEFAULT,
        metavar="GROUND.toml",
        help="over the ground link (UDP) to the drones in this ground config instead of the local sockets "
        "(without a file: $GUARDIAN_GROUND, else ~/.config/guardian/ground.toml)",
    )
    parser.add_argument("--timeout", type=float, default=3.0, metavar="S", help="reply timeout (default 3 s)")
    if name == "status":
        parser.add_argument(
            "--watch", action="store_true", help="refresh the view until Ctrl-C (with --json: one line each)"
        )
        parser.add_argument(
            "--interval", type=_interval, default=1.0, metavar="S", help="--watch refresh (default 1 s)"
        )
    parser.set_defaults(handler=lambda args: run_operator_command(name, args))


def _interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.05 <= value <= 3600:
        message = f"--interval must be a number of seconds in [0.05, 3600], got {text!r}"
        raise argparse.ArgumentTypeError(message)
    return value


def _drone_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--drone must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"--drone must be a positive integer, got {text!r}")
    return value


def describe(drone_id: int, command: str, reply: dict[str, Any]) -> str:
    """One human line for one service's reply."""
    if not reply.get("ok"):
        return f"drone {drone_id}: {command} failed: {reply.get('error', 'no error text')}"
    result = reply.get("result") or {}
    parts = [f"drone {drone_id}: {command}"]
    if "accepted" in result:
        parts.append("accepted" if result["accepted"] else "REFUSED")
    if result.get("message"):
        parts.append(f"({result['message']})")
    if "state" in result:
        parts.append(f"state {result['state']}")
    if result.get("reason"):
        parts.append(f"- {result['reason']}")
    if result.get("notice"):
        parts.append(f"- {result['notice']}")
    return " ".join(parts)


GROUND_DEFAULT = Path("<default ground config>")  # --ground without a file


def ground_fetcher(command: str, args: argparse.Namespace) -> Callable[[], list[dict[str, Any]]]:
    """A function sending ``command`` over the ground link to the drones of the ground config ``--ground``
    names (one reply dict per drone); ``GroundConfigError`` if the config is bad."""
    from companion.links.ground import default_ground_config_path, ground_command_blocking, load_ground_config

    path = default_ground_config_path() if args.ground == GROUND_DEFAULT else args.ground
    config = load_ground_config(path)
    drones = [args.drone] if args.drone is not None else None
    return lambda: [r.as_reply() for r in ground_command_blocking(config, command, drones)]


def run_over_ground(command: str, args: argparse.Namespace) -> int:
    """The command over the ground link (companion.links.ground), one line (or JSON object) per drone."""
    from companion.links.ground import GroundConfigError

    try:
        replies = ground_fetcher(command, args)()
    except GroundConfigError as err:
        print(f"guardian {command}: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"guardian {command}: ground link: {err.strerror or err}", file=sys.stderr)
        return 1
    return report_replies(command, args, replies)


def run_watch(args: argparse.Namespace) -> int:
    """``guardian status --watch``: the query of ``status``, repeated (companion.commands.status_watch)."""
    from companion.commands.status_watch import watch
    from companion.links.ground import GroundConfigError

    if args.ground is not None:
        try:
            fetch = ground_fetcher("status", args)
        except GroundConfigError as err:
            print(f"guardian status: {err}", file=sys.stderr)
            return 2
    else:
        from companion.links.operator_socket import OperatorError, find_sockets, send_command

        def fetch() -> list[dict[str, Any]]:
            replies = []
            for drone_id, path in find_sockets(args.socket_dir, args.drone):
                try:
                    replies.append(send_command(path, "status", drone_id, timeout_s=args.timeout))
                except OperatorError as err:
                    replies.append({"ok": False, "drone": drone_id, "error": str(err)})
            return replies

    return watch(fetch, interval_s=args.interval, as_json=args.json)


def report_replies(command: str, args: argparse.Namespace, replies: list[dict[str, Any]]) -> int:
    """Print the replies (lines, or JSON with --json); 0 only if every one was ok and not refused."""
    status = 0
    for reply in replies:
        if not reply.get("ok") or (reply.get("result") or {}).get("accepted") is False:
            status = 1
        if args.json:
            continue
        if reply.get("ok"):
            print(describe(reply["drone"], command, reply))
        else:
            print(f"guardian {command}: drone {reply['drone']}: {reply.get('error')}", file=sys.stderr)
    if args.json:
        print(json.dumps(replies if args.drone is None else replies[0], indent=None, default=str))
    return status


def run_operator_command(command: str, args: argparse.Namespace) -> int:
    if getattr(args, "watch", False):
        return run_watch(args)
    if args.ground is not None:
        return run_over_ground(command, args)
    from companion.links.operator_socket import OperatorError, client_socket_dirs, find_sockets, send_command

    targets = find_sockets(args.socket_dir, args.drone)
    if not targets:
        where = ", ".join(str(d) for d in client_socket_dirs(args.socket_dir))
        message = f"guardian {command}: no Guardian service running (no control socket in {where})"
        print(message, file=sys.stderr)
        return 1
    status = 0
    replies: list[dict[str, Any]] = []
    for drone_id, path in targets:
        try:
            reply = send_command(path, command, drone_id, timeout_s=args.timeout)
        except OperatorError as err:
            reply = {"ok": False, "drone": drone_id, "error": str(err)}
            if not args.json:
                print(f"guardian {command}: {err}", file=sys.stderr)
            status = 1
        else:
            if not reply.get("ok") or (reply.get("result") or {}).get("accepted") is False:
                status = 1
            if not args.json:
                print(describe(drone_id, command, reply))
        reply.setdefault("drone", drone_id)
        replies.append(reply)
    if args.json:
        print(json.dumps(replies if args.drone is None else replies[0], indent=None, default=str))
    return status
