"""``guardian plot LOG... [-o FILE.png]``: trajectories, estimation error and state/zone timeline."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "plot",
        help="draw flight logs: trajectories, estimation error (where truth is logged), state/zone timeline",
        description="Draw one or more guardian flight logs (JSON lines) into one PNG.",
    )
    parser.add_argument(
        "logs", nargs="+", metavar="LOG", help="flight log(s) written by `guardian run --log`"
    )
    parser.add_argument(
        "-o", "--output", default="guardian-flight.png", metavar="FILE.png", help="PNG to write"
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from companion.ops.logplot import LogPlotError, plot_logs

    try:
        out = plot_logs(args.logs, args.output)
    except LogPlotError as error:
        print(f"guardian plot: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"guardian plot: cannot write {args.output}: {error.strerror or error}", file=sys.stderr)
        return 2
    print(f"guardian plot: wrote {out}")
    return 0
