"""A flood on a link from another process: does the good traffic get through, and what does it cost?

The range-feed endpoint runs in this process with a legitimate sender at ``--good-rate`` (20 Hz, the
realistic mission's loop rate) and a stand-in control loop ticking at the same rate. An attacker process
(``python -m sitl.hardening.linkattack``: replays of recorded datagrams, a wrong key, spoofed sender ids,
garbage)
floods the port at 10x, 100x the good rate and unpaced. Printed per scenario: the flood rate achieved,
datagrams the kernel dropped before the endpoint saw them, good datagrams sent / accepted, the good
datagrams' send-to-accept latency, the receive path's cost per datagram (``datagram_received``,
accepted and rejected), this process's CPU use, and the stand-in loop's tick lateness and deadline misses
(a tick later than half a period). First, the pure validator's cost per datagram category (no I/O).

    python benchmarks/link_flood.py [--seconds 3] [--good-rate 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from companion.links.codec import Kind
from companion.links.endpoint import Signer, local_address, open_endpoint
from companion.links.keys import LinkKeys
from companion.links.validate import DatagramValidator
from sitl.hardening.linkfuzz import FUZZ_KEY, LINKS, LinkFuzzer, valid_payload

KEYS = LinkKeys.single(FUZZ_KEY)


def percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q / 100.0 * len(ordered)))]


def udp_rcvbuf_errors() -> int:
    """The kernel's count of UDP datagrams dropped for a full receive buffer (Linux), else -1."""
    try:
        lines = [
            line.split()
            for line in Path("/proc/net/snmp").read_text().splitlines()
            if line.startswith("Udp:")
        ]
        return int(lines[1][lines[0].index("RcvbufErrors")])
    except (OSError, ValueError, IndexError):
        return -1


def validator_cost_us(repeats: int = 4000) -> dict[str, float]:
    """Mean cost of ``DatagramValidator.accept`` per category, in microseconds (no I/O)."""
    link = LINKS["range"]
    out: dict[str, float] = {}
    fuzzer = LinkFuzzer(link, random.Random(1))
    categories = {"legit": fuzzer.legit, **fuzzer.categories}
    for name, make in categories.items():
        v = DatagramValidator(link.config(KEYS))
        cases = [make().data for _ in range(repeats)]
        now = time.time()
        for data in fuzzer.recorded:  # what a replay replays has been accepted before
            v.accept(data, now)
        start = time.perf_counter()
        for data in cases:
            v.accept(data, now)
        out[name] = (time.perf_counter() - start) / repeats * 1e6
    return out


async def scenario(flood_rate_hz: float | None, seconds: float, good_rate_hz: float) -> dict[str, object]:
    """``flood_rate_hz`` None: no flood; 0: unpaced."""
    link = LINKS["range"]
    endpoint = await open_endpoint(("127.0.0.1", 0), link.config(KEYS), Signer(link.own_id, KEYS))
    port = local_address(endpoint)[1]
    costs_ok: list[float] = []
    costs_bad: list[float] = []
    latencies_ms: list[float] = []
    original = endpoint.datagram_received
    validator = endpoint.validator

    def timed(data: bytes, addr: tuple[str, int]) -> None:
        before = validator.accepted[Kind.RANGE]
        start = time.perf_counter_ns()
        original(data, addr)
        cost_us = (time.perf_counter_ns() - start) / 1e3
        if validator.accepted[Kind.RANGE] > before:
            costs_ok.append(cost_us)
            got = endpoint.latest(Kind.RANGE)
            assert got is not None
            latencies_ms.append((got.received_wall_s - got.datagram.header.timestamp_s) * 1e3)
        else:
            costs_bad.append(cost_us)

    endpoint.datagram_received = timed  # type: ignore[method-assign]
    good = Signer(link.sender_id, KEYS)
    rng = random.Random(2)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    limits = validator.config.limits
    workdir = Path(tempfile.mkdtemp(prefix="gflood"))
    recorded = [good.sign(valid_payload(Kind.RANGE, rng, time.time(), limits)) for _ in range(50)]
    for data in recorded:
        sock.sendto(data, ("127.0.0.1", port))
    (workdir / "recorded.hex").write_text("".join(d.hex() + "\n" for d in recorded))
    await asyncio.sleep(0.2)
    base_accepted = validator.accepted[Kind.RANGE]
    base_counted = sum(validator.accepted.values()) + sum(validator.rejected.values())
    costs_ok.clear()
    costs_bad.clear()
    latencies_ms.clear()
    attacker = None
    if flood_rate_hz is not None:
        attacker = subprocess.Popen(
            [sys.executable, "-m", "sitl.hardening.linkattack", "--to", f"127.0.0.1:{port}",
             "--link", "range",
             "--modes", "replay,wrong_key,spoof,garbage", "--rate", str(flood_rate_hz),
             "--duration", str(seconds + 1.5), "--replay-file", str(workdir / "recorded.hex")],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        await asyncio.sleep(1.0)  # its start-up: the flood then covers the whole measured window
    loop = asyncio.get_running_loop()
    period = 1.0 / good_rate_hz
    lateness_ms: list[float] = []
    good_sent = 0
    rcvbuf_errors0 = udp_rcvbuf_errors()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    next_tick = loop.time() + period
    end = loop.time() + seconds
    while loop.time() < end:
        await asyncio.sleep(max(0.0, next_tick - loop.time()))
        lateness_ms.append((loop.time() - next_tick) * 1e3)
        payload = valid_payload(Kind.RANGE, rng, time.time(), limits)
        sock.sendto(good.sign(payload), ("127.0.0.1", port))
        good_sent += 1
        next_tick += period
    cpu_s, wall_s = time.process_time() - cpu0, time.perf_counter() - wall0
    flood: dict[str, object] = {"total": 0, "rate_hz": 0.0}
    if attacker is not None:
        out, _ = await asyncio.to_thread(attacker.communicate)  # the loop keeps receiving
        flood = json.loads(out)
    await asyncio.sleep(0.3)  # let the last datagrams in
    rcvbuf_errors = udp_rcvbuf_errors() - rcvbuf_errors0
    counted = sum(validator.accepted.values()) + sum(validator.rejected.values()) - base_counted
    accepted = validator.accepted[Kind.RANGE] - base_accepted
    sock.close()
    endpoint.close()
    for p in workdir.iterdir():
        p.unlink()
    workdir.rmdir()
    sent_total = good_sent + int(flood["total"])  # type: ignore[arg-type]
    return {
        "flood_hz_requested": flood_rate_hz,
        "flood_hz": round(float(flood["rate_hz"]), 1),  # type: ignore[arg-type]
        "flood_sent": flood["total"],
        "kernel_dropped": sent_total - counted,
        "udp_rcvbuf_errors": rcvbuf_errors,  # machine-wide (/proc/net/snmp), other processes included
        "good_sent": good_sent,
        "good_accepted": accepted,
        "good_latency_ms_p50": percentile(latencies_ms, 50),
        "good_latency_ms_p99": percentile(latencies_ms, 99),
        "cost_us_accepted_p50": percentile(costs_ok, 50),
        "cost_us_rejected_p50": percentile(costs_bad, 50),
        "cost_us_rejected_p99": percentile(costs_bad, 99),
        "cpu_percent": 100.0 * cpu_s / wall_s,
        "tick_late_ms_p99": percentile(lateness_ms, 99),
        "tick_late_ms_max": max(lateness_ms),
        "deadline_misses": sum(1 for x in lateness_ms if x > 0.5 * period * 1e3),
        "ticks": len(lateness_ms),
    }


def run(seconds: float, good_rate_hz: float) -> dict[str, object]:
    results = {"validator_cost_us": validator_cost_us(), "scenarios": []}
    for flood in (None, 10 * good_rate_hz, 100 * good_rate_hz, 0.0):
        results["scenarios"].append(asyncio.run(scenario(flood, seconds, good_rate_hz)))  # type: ignore[union-attr]
    return results


def print_results(results: dict[str, object], good_rate_hz: float) -> None:
    costs: dict[str, float] = results["validator_cost_us"]  # type: ignore[assignment]
    legit = costs["legit"]
    print("validator cost per datagram (range link, no I/O), us   [ratio to a legitimate datagram]")
    for name, us in sorted(costs.items(), key=lambda kv: -kv[1]):
        print(f"  {name:16} {us:7.2f}   [{us / legit:4.2f}]")
    rate = f"{good_rate_hz:g} Hz"
    print(f"\nflood on the range port, good traffic at {rate}, stand-in loop at {rate}")
    print(
        f"{'flood':>10} {'achieved':>9} {'dropped':>8} {'rcvbuf':>7} {'good':>9} {'lat p50/p99 ms':>15} "
        f"{'rx us p50 ok/bad, p99 bad':>18} {'cpu %':>6} {'tick late p99/max ms':>21} {'misses':>7}"
    )
    for s in results["scenarios"]:  # type: ignore[union-attr]
        label = (
            "none"
            if s["flood_hz_requested"] is None
            else ("unpaced" if s["flood_hz_requested"] == 0 else f"{s['flood_hz_requested']:g} Hz")
        )
        print(
            f"{label:>10} {s['flood_hz']:9.0f} {s['kernel_dropped']:8d} {s['udp_rcvbuf_errors']:7d} "
            f"{s['good_accepted']:4d}/{s['good_sent']:<4d} "
            f"{s['good_latency_ms_p50']:7.2f}/{s['good_latency_ms_p99']:<7.2f} "
            f"{s['cost_us_accepted_p50']:6.1f}/{s['cost_us_rejected_p50']:5.1f}, "
            f"{s['cost_us_rejected_p99']:<6.1f} "
            f"{s['cpu_percent']:6.1f} {s['tick_late_ms_p99']:10.2f}/{s['tick_late_ms_max']:<10.2f} "
            f"{s['deadline_misses']:3d}/{s['ticks']}"
        )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="per scenario")
    parser.add_argument("--good-rate", type=float, default=20.0, help="Hz (the realistic mission's rate)")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args(argv)
    results = run(args.seconds, args.good_rate)
    print_results(results, args.good_rate)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    ok = all(s["good_accepted"] == s["good_sent"] for s in results["scenarios"])  # type: ignore[union-attr]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
