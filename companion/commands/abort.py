"""``guardian abort``: talks to running services through the control socket (see operator_common)."""

from __future__ import annotations

from typing import Any

from companion.commands.operator_common import register_operator_command


def register(subparsers: Any) -> None:
    register_operator_command(
        subparsers,
        "abort",
        "Abort the mission on running Guardian services: the vehicle returns (or lands); always accepted.",
    )
