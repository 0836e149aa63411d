"""Cost of the link codec on this machine: sign (encode + HMAC) and validate one datagram, per kind.

Run: ``python benchmarks/links_codec.py``. Prints microseconds per datagram (median of 5 runs of N) and,
as a baseline measured in the same run, one bare HMAC-SHA256 over the same bytes.
"""

from __future__ import annotations

import hashlib
import hmac
import statistics
import time

from companion.links import codec
from companion.links.codec import Kind, PeerState, Ping, Pong, Range, Target1
from companion.links.keys import LinkKeys
from companion.links.validate import DatagramValidator, ValidatorConfig

N = 20_000
KEY = bytes(range(32))


def per_call_us(fn, n: int = N) -> float:
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        runs.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(runs)


def main() -> None:
    now = time.time()
    samples = {
        Kind.PEER_STATE: PeerState(
            (1.0, 2.0, -3.0), (0.1, 0.2, 0.3), (1.0, 2.0, 90.0), 40.0, now, 1.0, 3, 3, 4, 2, True, False
        ),
        Kind.PING: Ping(1),
        Kind.PONG: Pong(1, now, now, now),
        Kind.TARGET1: Target1((1.0, 2.0, -3.0), (1.0, 0.0, 0.0), now),
        Kind.RANGE: Range(40.0, now, True, 90),
    }
    print(f"{'kind':<11} {'bytes':>5} {'sign_us':>8} {'validate_us':>12} {'bare_hmac_us':>13}")
    for kind, payload in samples.items():
        sign_us = per_call_us(
            lambda i, p=payload: codec.encode(p, sender_id=2, sequence=i + 1, timestamp_s=now, key=KEY)
        )
        datagrams = [
            codec.encode(payload, sender_id=2, sequence=i + 1, timestamp_s=now, key=KEY) for i in range(N)
        ]
        runs = []
        for _ in range(5):  # a fresh validator per run, so every datagram is new to it (the accept path)
            validator = DatagramValidator(
                ValidatorConfig(LinkKeys.single(KEY), frozenset({2}), frozenset(Kind), max_age_s=3600.0)
            )
            t0 = time.perf_counter()
            for d in datagrams:
                validator.accept(d, now)
            runs.append((time.perf_counter() - t0) / N * 1e6)
            assert validator.accepted[kind] == N, validator.counters()
        validate_us = statistics.median(runs)
        body = datagrams[0][:-32]
        bare_us = per_call_us(lambda i, b=body: hmac.new(KEY, b, hashlib.sha256).digest())
        print(f"{kind.name:<11} {len(datagrams[0]):>5} {sign_us:>8.2f} {validate_us:>12.2f} {bare_us:>13.2f}")


if __name__ == "__main__":
    main()
