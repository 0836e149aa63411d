"""An attacker process for the links: replays, a wrong key, a spoofed sender id, garbage, at a set rate.

Run it as a separate process against a link port on this machine (loopback only)::

    python -m sitl.hardening.linkattack --to 127.0.0.1:PORT --link range --modes replay,wrong_key,spoof \\
        --rate 200 --duration 2 [--replay-file recorded.hex] [--key-file key]

``--modes`` are drawn round-robin: ``replay`` (datagrams recorded from the legitimate sender, one hex
string per line in ``--replay-file``), ``wrong_key`` (well-formed, signed with a key of the attacker's
own), ``spoof`` (another sender id; signed with ``--key-file`` if given — a key holder on the wrong port —
else with the attacker's key), ``garbage`` (random bytes), ``fuzz`` (every bad category of
``sitl.hardening.linkfuzz`` but replays: mutations, and out-of-range values re-signed with ``--key-file``).
``--rate 0`` sends as fast as it can. On exit it prints one JSON line: datagrams sent per mode and the
achieved rate.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import socket
import sys
import time

from companion.links.keys import load_keys
from sitl.hardening.linkfuzz import LINKS, LinkFuzzer

MODES = ("replay", "wrong_key", "spoof", "garbage", "fuzz")


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if host not in ("127.0.0.1", "localhost") and not host.startswith("127."):
        raise argparse.ArgumentTypeError(f"--to {text}: only loopback targets (127.0.0.0/8)")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sitl.hardening.linkattack", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--to", type=_address, required=True, help="127.0.0.1:PORT of the link")
    parser.add_argument("--link", choices=sorted(LINKS), required=True)
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)}")
    parser.add_argument("--rate", type=float, default=200.0, help="datagrams per second (0: unpaced)")
    parser.add_argument("--duration", type=float, default=2.0, help="seconds")
    parser.add_argument("--replay-file", help="recorded legitimate datagrams, hex, one per line")
    parser.add_argument("--key-file", help="the link key (for `spoof` by a key holder)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        parser.error(f"--modes: unknown {unknown}; choose from {', '.join(MODES)}")
    recorded: list[bytes] = []
    if "replay" in modes:
        if not args.replay_file:
            parser.error("--modes replay needs --replay-file")
        with open(args.replay_file, encoding="ascii") as f:
            recorded = [bytes.fromhex(line.strip()) for line in f if line.strip()]
        if not recorded:
            parser.error(f"--replay-file {args.replay_file}: no datagrams in it")
    rng = random.Random(args.seed)
    own_key = os.urandom(32)
    key = load_keys(args.key_file).signing_key if args.key_file else own_key
    fuzzer = LinkFuzzer(LINKS[args.link], rng, key=key, wrong_key=own_key)
    fuzz_cases = [make for name, make in fuzzer.categories.items() if name != "replay"]
    makers = {
        "replay": lambda i: recorded[i % len(recorded)],
        "wrong_key": lambda i: fuzzer.wrong_key_case().data,
        "spoof": lambda i: fuzzer.spoofed_sender().data,
        "garbage": lambda i: fuzzer.random_bytes().data,
        "fuzz": lambda i: fuzz_cases[i % len(fuzz_cases)]().data,
    }
    sent = dict.fromkeys(modes, 0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic()
    n = 0
    try:
        while (elapsed := time.monotonic() - start) < args.duration:
            due = n + 1 if args.rate <= 0 else int(elapsed * args.rate) + 1
            while n < due:
                mode = modes[n % len(modes)]
                try:
                    sock.sendto(makers[mode](n), args.to)
                    sent[mode] += 1
                except OSError:  # ECONNREFUSED from an earlier ICMP, ENOBUFS: keep going
                    pass
                n += 1
            if args.rate > 0:
                time.sleep(min(0.001, max(0.0, (n / args.rate) - (time.monotonic() - start))))
    finally:
        sock.close()
    total_s = time.monotonic() - start
    print(
        json.dumps(
            {
                "sent": sent,
                "total": sum(sent.values()),
                "seconds": total_s,
                "rate_hz": sum(sent.values()) / total_s,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
