"""Reference range-sensor driver: reads ranges as text and forwards them as signed RANGE datagrams.

Usage::

    python -m companion.links.range_driver --key /etc/guardian/link.key --to 127.0.0.1:14601 --sender-id 101
    python -m companion.links.range_driver ... --listen 127.0.0.1:9000   # text datagrams instead of stdin

Each input line is ``range_m`` or ``range_m quality`` (quality 0..100, default 100); ``nan``, ``none`` or
``-`` means the sensor has no return (sent with valid = 0). A line that is not a number is reported on
stderr with its content and skipped. The wire format is in docs/range-feed.md.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from companion.links.codec import Range
from companion.links.endpoint import Clocks, Signer
from companion.links.keys import KeyFileError, load_keys

NO_RETURN = frozenset({"nan", "none", "-", "no-return"})


class RangeLineError(ValueError):
    pass


def parse_range_line(line: str, measured_time_s: float) -> Range:
    """One text line -> a ``Range``; ``RangeLineError`` naming the text when it is not one."""
    fields = line.split()
    if not fields or len(fields) > 2:
        raise RangeLineError(f"expected 'range_m [quality]', got {line.strip()!r}")
    quality = 100
    if len(fields) == 2:
        try:
            quality = int(fields[1])
        except ValueError:
            raise RangeLineError(f"quality must be an integer 0..100, got {fields[1]!r}") from None
        if not 0 <= quality <= 100:
            raise RangeLineError(f"quality must be an integer 0..100, got {fields[1]!r}")
    if fields[0].lower() in NO_RETURN:
        return Range(range_m=math.nan, measured_time_s=measured_time_s, valid=False, quality=0)
    try:
        range_m = float(fields[0])
    except ValueError:
        raise RangeLineError(f"range_m must be a number, got {fields[0]!r}") from None
    if not (math.isfinite(range_m) and range_m >= 0):
        raise RangeLineError(f"range_m must be a finite number >= 0, got {fields[0]!r}")
    return Range(range_m=range_m, measured_time_s=measured_time_s, valid=True, quality=quality)


@dataclass
class RangeDriver:
    signer: Signer
    destination: tuple[str, int]
    sent: int = 0
    bad_lines: int = 0

    def forward(self, lines: Iterable[str], sock: socket.socket, errors=sys.stderr) -> None:
        for line in lines:
            if not line.strip():
                continue
            try:
                reading = parse_range_line(line, self.signer.clocks.wall_s())
            except RangeLineError as err:
                self.bad_lines += 1
                print(f"range_driver: skipped: {err}", file=errors)
                continue
            sock.sendto(self.signer.sign(reading), self.destination)
            self.sent += 1


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _udp_lines(listen: tuple[str, int]) -> Iterable[str]:
    source = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    source.bind(listen)
    try:
        while True:
            data, _ = source.recvfrom(4096)
            yield from data.decode("ascii", errors="replace").splitlines()
    finally:
        source.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m companion.links.range_driver", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--key", required=True, help="link key file (hex, mode 0600)")
    parser.add_argument(
        "--to", required=True, type=_address, metavar="HOST:PORT", help="the service's range port"
    )
    parser.add_argument(
        "--sender-id", required=True, type=int, help="this driver's sender id (e.g. 100 + drone)"
    )
    parser.add_argument(
        "--listen", type=_address, metavar="HOST:PORT", help="read text datagrams here, not stdin"
    )
    args = parser.parse_args(argv)
    if not 0 <= args.sender_id <= 0xFFFF:
        parser.error(f"--sender-id must be 0..65535, got {args.sender_id}")
    try:
        keys = load_keys(args.key)
    except KeyFileError as err:
        print(f"range_driver: {err}", file=sys.stderr)
        return 2
    driver = RangeDriver(Signer(args.sender_id, keys, Clocks()), args.to)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        driver.forward(_udp_lines(args.listen) if args.listen else sys.stdin, sock)
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    print(f"range_driver: sent {driver.sent}, skipped {driver.bad_lines}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
