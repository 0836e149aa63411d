"""``guardian status``: Show the state of running Guardian services (all of them unless --drone N)."""

from __future__ import annotations

from typing import Any

from companion.commands.operator_common import register_operator_command


def register(subparsers: Any) -> None:
    register_operator_command(
        subparsers, "status", "Show the state of running Guardian services (all of them unless --drone N)."
    )
