"""Fuzz the three links over loopback UDP: >= 100,000 random and mutated datagrams per link.

Each link (peer, Target 1, range feed) gets a fresh ``LinkEndpoint`` on 127.0.0.1 and a stream of cases
from ``sitl.hardening.linkfuzz`` (10 % legitimate; the rest bit flips, truncations, extensions, random
bytes, the
wrong key, replays, out-of-range / non-finite values re-signed with the RIGHT key, spoofed senders, wrong
kinds, versions, magic and timestamps). Printed per link: datagrams sent, legitimate, accepted, accepted
forgeries (must be 0), rejections by reason (must equal, reason by reason, what each case must get),
datagrams lost in the kernel (0 expected: batches wait until all are counted), batches after which the
latest value was not the last legitimate one (must be 0), internal errors and loop exceptions (0).

    python benchmarks/fuzz_links.py                    # 100,000 per link
    python benchmarks/fuzz_links.py --count 300000 --seed 7 --json fuzz.json

Exit status 0 only if every check passed on every link.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from sitl.hardening.linkfuzz import LINKS, FuzzReport, fuzz_endpoint


def run(count: int, seed: int) -> list[FuzzReport]:
    return [asyncio.run(fuzz_endpoint(name, count, seed=seed + i)) for i, name in enumerate(LINKS)]


def report_dict(r: FuzzReport) -> dict[str, object]:
    return {
        "link": r.link,
        "sent": r.sent,
        "legit": r.legit,
        "accepted": r.accepted,
        "accepted_forgeries": r.accepted_forgeries,
        "rejected_total": sum(r.rejected.values()),
        "rejected": dict(sorted(r.rejected.items())),
        "by_category": dict(sorted(r.by_category.items())),
        "lost": r.lost,
        "latest_violations": r.latest_violations,
        "internal_errors": r.internal_errors,
        "loop_exceptions": r.loop_exceptions,
        "accounting_errors": r.accounting_errors,
        "seconds": round(r.seconds, 2),
        "ok": r.ok,
    }


def print_reports(reports: list[FuzzReport]) -> None:
    print(
        f"{'link':8} {'sent':>8} {'legit':>7} {'accepted':>8} {'forgeries':>9} {'rejected':>8} "
        f"{'lost':>5} {'latest!':>7} {'crashes':>7} {'rate/s':>8}  ok"
    )
    for r in reports:
        print(
            f"{r.link:8} {r.sent:8d} {r.legit:7d} {r.accepted:8d} {r.accepted_forgeries:9d} "
            f"{sum(r.rejected.values()):8d} {r.lost:5d} {r.latest_violations:7d} "
            f"{r.internal_errors + r.loop_exceptions:7d} {r.sent / r.seconds:8.0f}  {'yes' if r.ok else 'NO'}"
        )
    reasons = sorted({k for r in reports for k in r.rejected})
    print("\nrejections by reason (counted / expected for exact-reason cases; replays share the last three)")
    print(f"{'reason':18} " + " ".join(f"{r.link:>17}" for r in reports))
    for reason in reasons:
        cells = " ".join(f"{r.rejected[reason]:>8d} / {r.expected[reason]:<6d}" for r in reports)
        print(f"{reason:18} {cells}")
    print(f"{'(replays sent)':18} " + " ".join(f"{r.replays:>17d}" for r in reports))
    for r in reports:
        for err in r.accounting_errors:
            print(f"ACCOUNTING {r.link}: {err}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100_000, help="datagrams per link (default 100000)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    reports = run(args.count, args.seed)
    print_reports(reports)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump([report_dict(r) for r in reports], out, indent=2)
    return 0 if all(r.ok for r in reports) else 1


if __name__ == "__main__":
    sys.exit(main())
