"""How often, and for how long, a busy thread on this machine is stalled (timer ticks, the host's own work).

    python benchmarks/vm_stalls.py [--seconds 2] [--gap-us 5]

Spins on ``time.perf_counter_ns`` for ``--seconds`` and counts every gap between two readings longer than
``--gap-us``: what a short computation (the control step, ~100 us) loses now and then whatever its code
does. Prints the stalls per second with their median, p90 and largest length, and the local timer
interrupts per second of each CPU meanwhile (``/proc/interrupts``, where readable). A step of length T
is hit by a stall with probability about T x (stalls per second); when that exceeds 1 %, the step's p99
is a step plus a stall (bench_core's p99 against its p50).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path


def timer_interrupts() -> list[int] | None:
    """The LOC (local timer) counts per CPU, or None where /proc/interrupts has none."""
    try:
        for line in Path("/proc/interrupts").read_text().splitlines():
            fields = line.split()
            if fields and fields[0] == "LOC:":
                return [int(f) for f in fields[1:] if f.isdigit()]
    except OSError:
        return None
    return None


def stalls_ns(seconds: float, gap_ns: int) -> list[int]:
    """The gaps longer than ``gap_ns`` in a tight loop of ``seconds``, sorted."""
    previous = time.perf_counter_ns()
    end = previous + int(seconds * 1e9)
    gaps = []
    while previous < end:
        now = time.perf_counter_ns()
        if now - previous > gap_ns:
            gaps.append(now - previous)
        previous = now
    return sorted(gaps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--gap-us", type=float, default=5.0)
    args = parser.parse_args()
    before = timer_interrupts()
    gaps = stalls_ns(args.seconds, int(args.gap_us * 1000))
    after = timer_interrupts()
    if before and after:
        rates = ", ".join(f"{(b - a) / args.seconds:.0f}" for a, b in zip(before, after, strict=True))
        print(f"local timer interrupts per second, per CPU: {rates}")
    if not gaps:
        print(f"no stall longer than {args.gap_us:g} us in {args.seconds:g} s")
        return
    per_s = len(gaps) / args.seconds
    print(
        f"stalls > {args.gap_us:g} us: {per_s:.0f}/s, median {statistics.median(gaps) / 1e3:.1f} us, "
        f"p90 {gaps[int(0.9 * len(gaps))] / 1e3:.1f} us, max {gaps[-1] / 1e3:.1f} us; a 100 us step is hit "
        f"about {100e-6 * per_s * 100:.1f} % of the time"
    )


if __name__ == "__main__":
    main()
