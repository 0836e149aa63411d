"""The ``guardian`` command line: one sub-command per module in ``companion.commands``.

Each command module exposes ``register(subparsers) -> None``, which adds its parser and sets
``handler`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit status).
Registration must be cheap: heavy imports belong inside the handler.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from companion import __version__

# Sub-commands in the order ``guardian --help`` lists them. Add one line per command that lands.
COMMAND_MODULES: tuple[str, ...] = (
    "companion.commands.dry_run",
    "companion.commands.sim",
    "companion.commands.mock_autopilot",
    "companion.commands.run",
    "companion.commands.plot",
    "companion.commands.start",
    "companion.commands.abort",
    "companion.commands.engage",
    "companion.commands.status",
    "companion.commands.preflight",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="guardian",
        description="Guardian: two PX4 guardian drones that protect a vehicle from a hostile drone.",
    )
    parser.add_argument("--version", action="version", version=f"guardian {__version__}")
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:  # bare ``guardian``: show what there is
        parser.print_help()
        return 0
    try:
        return int(handler(args) or 0)
    except KeyboardInterrupt:
        print("guardian: interrupted", file=sys.stderr)
        return 130
