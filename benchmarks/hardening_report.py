"""Hardening figures (docs/hardening.md): bad input, attacks on the links and faults, measured.

    python benchmarks/hardening_report.py [--section summary] [--datagrams 100000] [--matrix m.json]
                                          [--soak s.json] [--no-flood]
    python benchmarks/hardening_report.py --section fuzz [--datagrams 100000] [--seed 1] [--json F]
    python benchmarks/hardening_report.py --section flood [--seconds 3] [--good-rate 20] [--json F]
    python benchmarks/hardening_report.py --section soak --minutes 30 [--window-s 300] [--flood-factor 10]
                                          [--out DIR] [--json F] | --markdown F
    python benchmarks/hardening_report.py --section separation [--seeds 6] [--loss 0,0.1,0.3]

``summary`` (the default): the hardening table; measures what is fast, reads what the long runs wrote.
Measured each time it runs:
- link fuzzing over loopback UDP (``sitl.hardening.linkfuzz``): datagrams per link, accepted forgeries,
  rejections counted against what was sent, crashes;
- mission-file fuzzing (``sitl.hardening.inputfuzz.fuzz_missions``): random edits and garbled files, outcomes;
- operator-socket fuzzing (``sitl.hardening.inputfuzz.fuzz_operator``): junk lines, oversized and slow
  clients;
- the flood on a link from another process (the ``flood`` section, ``--seconds`` per scenario), unless
  ``--no-flood``.
Read from the JSON the long runs wrote, if given:
- ``--matrix``: ``benchmarks/fault_matrix.py --json`` (faults x moments tried and passed);
- ``--soak``: ``--section soak --json`` (duration, memory growth, deadline misses).
Prints a Markdown table and exits 0 only if every measured row passed.

``fuzz``: the three links over loopback UDP, ``--datagrams`` (>= 100,000) random and mutated datagrams per
link. Each link (peer, Target 1, range feed) gets a fresh ``LinkEndpoint`` on 127.0.0.1 and a stream of
cases from ``sitl.hardening.linkfuzz`` (10 % legitimate; the rest bit flips, truncations, extensions,
random bytes, the wrong key, replays, out-of-range / non-finite values re-signed with the RIGHT key,
spoofed senders, wrong kinds, versions, magic and timestamps). Printed per link: datagrams sent,
legitimate, accepted, accepted forgeries (must be 0), rejections by reason (must equal, reason by reason,
what each case must get), datagrams lost in the kernel (0 expected: batches wait until all are counted),
batches after which the latest value was not the last legitimate one (must be 0), internal errors and
loop exceptions (0). Exit status 0 only if every check passed on every link.

``flood``: a flood on a link from another process; does the good traffic get through, and what does it
cost? The range-feed endpoint runs in this process with a legitimate sender at ``--good-rate`` (20 Hz,
the realistic mission's loop rate) and a stand-in control loop ticking at the same rate. An attacker
process (``python -m sitl.hardening.linkattack``: replays of recorded datagrams, a wrong key, spoofed
sender ids, garbage) floods the port at 10x, 100x the good rate and unpaced. Printed per scenario: the
flood rate achieved, datagrams the kernel dropped before the endpoint saw them, good datagrams sent /
accepted, the good datagrams' send-to-accept latency, the receive path's cost per datagram
(``datagram_received``, accepted and rejected), this process's CPU use, and the stand-in loop's tick
lateness and deadline misses (a tick later than half a period). First, the pure validator's cost per
datagram category (no I/O). Exit status 0 only if every good datagram was accepted.

``soak``: the dry run's soak mission for a long time, Target 2 attacking again after each interception.
It runs ``missions/soak.toml`` through the dry-run machinery (``sitl.dryrun.run.DryRun``: the world with
its range sensors from the mocks' true positions, two mock PX4s, the peer relay and two ``guardian run``
services as processes), in real time, with the mock batteries not draining. The mission keeps protecting
after each interception (``mission.after_interception = "protect"``) and the world launches a new
Target 2 ``sim.target2_respawn_s`` (20 s) after each hit, so the guardians intercept about once a minute;
the services end the mission themselves (RETURN -> LANDED) ``--minutes`` after PROTECT began. Every other
window an attacker process per service floods its range and peer ports at ``--flood-factor`` times the
mission rate (wrong key, spoofed sender, garbage), without the key (with it a spoofed sender id can be
the peer's own and is then accepted: a key holder can forge peer state, SECURITY.md). Printed per window
(``--window-s``, from the moment both guardians fly OFFBOARD), for each service: memory (RSS of its
process tree) and growth since the story started; loop deadline misses (tick intervals over 1.5 periods,
the service's own overrun rule) out of its ticks; tick interval and tick duration percentiles; latency
percentiles of range datagram sent by the world -> new setpoint received by the mock, and of the
service's own part (datagram received -> setpoint call returned); the service's INTERCEPTED entries; good
and rejected datagrams; the states visited. And for the world: the hits so far (inside z1 or not) and the
Target 2s launched. The flight logs are read after the run (reading them while it runs would stall the
world's loop). ``--markdown F`` prints the table of a stored run. Exit status 0 when both services ended
the mission themselves (exit 0, LANDED) after at least two interceptions, 1 otherwise.

``separation``: separation and hits of two guardians' cores on lossy, stale views of each other
(``sitl.sim.two_cores``, in-process, no services). Each case is a Target-2 path; each cell runs
``--seeds`` seeds at one packet-loss fraction, with and without the service's peer-separation guard
(``companion.core.peer_separation``), on ``missions/dryrun.toml`` (``--set`` overrides). Printed per
cell: the closest approach of the two vehicles over all seeds, the lowest height, hits / runs and the
guard's ticks.
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import contextlib
import json
import math
import random
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from bench_service import Receipts, latencies_ms

from companion.links.codec import Kind
from companion.links.endpoint import Signer, local_address, open_endpoint
from companion.links.keys import LinkKeys
from companion.links.validate import DatagramValidator
from companion.mission import load_mission
from sitl.dryrun.run import DryRun, DryRunConfig
from sitl.hardening.inputfuzz import fuzz_missions, fuzz_operator
from sitl.hardening.linkfuzz import FUZZ_KEY, LINKS, FuzzReport, LinkFuzzer, fuzz_endpoint, valid_payload
from sitl.sim.two_cores import parked, run_two_cores, straight

SECTIONS = ("summary", "fuzz", "flood", "soak", "separation")
FLOOD_KEYS = LinkKeys.single(FUZZ_KEY)
SOAK_MISSION = "soak"
STARTUP_S = 40.0  # DryRunConfig.startup_timeout_s
END_MARGIN_S = 300.0  # after the mission's duration: the last engagement, the return and the landing


# ----- section summary ---------------------------------------------------------------------------
Row = tuple[str, str, bool | None]  # what, figures, passed (None: not a pass/fail figure)


def link_rows(count: int, seed: int) -> list[Row]:
    rows: list[Row] = []
    for i, name in enumerate(LINKS):
        r = asyncio.run(fuzz_endpoint(name, count, seed=seed + i))
        crashes = r.internal_errors + r.loop_exceptions
        rows.append((
            f"fuzz: {name} link (UDP, running endpoint)",
            f"{r.sent:,} datagrams ({r.legit:,} legitimate, {len(r.by_category) - 1} bad categories); "
            f"accepted forgeries **{r.accepted_forgeries}**; rejected {sum(r.rejected.values()):,} = sent - "
            f"legitimate, each for the reason it must get: {'yes' if not r.accounting_errors else 'NO'}; "
            f"latest value changed by a bad datagram: {r.latest_violations}; crashes {crashes}; "
            f"lost {r.lost}",
            r.ok,
        ))  # fmt: skip
    return rows


def mission_row(count: int, seed: int) -> Row:
    r = fuzz_missions(count, seed)
    return (
        "fuzz: mission files",
        f"{r.edits:,} random key edits + {r.garbled:,} garbled files of the shipped missions: {r.loaded:,} "
        f"loaded, {r.refused:,} refused with a MissionError naming the key; other exceptions / errors "
        f"without the key: **{len(r.violations)}**",
        r.ok,
    )


def operator_row(count: int, seed: int) -> Row:
    r = asyncio.run(fuzz_operator(count, seed))
    return (
        "fuzz: operator socket",
        f"{r.junk_lines:,} junk request lines over {r.connections} concurrent connections: "
        f"{r.error_replies:,} JSON errors; {r.oversized} oversized + {r.slowloris} slowloris clients "
        f"cut off: {r.cut_off}; state "
        f"changes **{r.state_changes}**; served afterwards: {'yes' if r.served_after else 'NO'}",
        r.ok,
    )


def flood_rows(seconds: float) -> list[Row]:
    results = flood_run(seconds, 20.0)
    rows: list[Row] = []
    for s in results["scenarios"]:
        requested = s["flood_hz_requested"]
        if requested is None:
            continue
        label = "unpaced" if requested == 0 else f"{requested / 20.0:g}x (the {requested:g} Hz)"
        all_good = s["good_accepted"] == s["good_sent"]
        rows.append((
            f"flood on the range port from another process, {label}",
            f"{s['flood_hz']:,.0f} datagrams/s achieved; good datagrams accepted {s['good_accepted']}/"
            f"{s['good_sent']}; kernel drops {s['kernel_dropped']:,}; receive path p50 "
            f"{s['cost_us_rejected_p50']:.0f} us per rejected datagram; "
            f"CPU {s['cpu_percent']:.0f} % of a core; "
            f"20 Hz stand-in loop misses {s['deadline_misses']}/{s['ticks']}",
            all_good if requested else None,
        ))  # fmt: skip
    return rows


def matrix_rows(path: Path) -> list[Row]:
    rows = json.loads(path.read_text())
    faults = sorted({r["fault"] for r in rows})
    timed = sorted({r["fault"] for r in rows if r["moment"] != "whole run"})
    whole = sorted(set(faults) - set(timed))
    passed = sum(bool(r.get("passed")) for r in rows)
    out: list[Row] = [(
        "fault matrix over the dry run",
        f"{len(rows)} cells ({len(timed)} timed faults x 2 severities x 3 moments, {len(whole)} whole-run "
        f"faults x 2 severities): **{passed}/{len(rows)} passed** every check (no crash, safe state in time, "
        f"separation, altitude floor, setpoint age)",
        passed == len(rows),
    )]  # fmt: skip
    for fault in faults:
        mine = [r for r in rows if r["fault"] == fault]
        ok = sum(bool(r.get("passed")) for r in mine)
        failed = [
            f"{r['severity']}/{r['moment']}: "
            + ", ".join(k for k, v in r.get("checks", {}).items() if not v)
            + (f" ({r['safe_note']})" if r.get("safe_note") else "")
            for r in mine
            if not r.get("passed")
        ]
        safe = [r["safe_after_s"] for r in mine if r.get("safe_after_s") is not None]
        seps = [r["separation_min_m"] for r in mine if r.get("separation_min_m") is not None]
        text = f"{ok}/{len(mine)} passed"
        if safe:
            text += f"; safe state {min(safe):.2f} to {max(safe):.2f} s after injection"
        if seps:
            text += f"; min separation {min(seps):.2f} m"
        if failed:
            text += "; failed: " + "; ".join(failed)
        out.append((f"  {fault}", text, ok == len(mine)))
    return out


def soak_rows(path: Path) -> list[Row]:
    soak = json.loads(path.read_text())
    windows = soak["windows"]
    minutes = windows[-1]["t_min"] if windows else 0.0  # from the story's start to the last window's end
    hits = soak.get("hits", [])
    out: list[Row] = []
    for drone in ("1", "2"):
        mine = [w["services"][drone] for w in windows if drone in w["services"]]
        alive = [s for s in mine if "rss_mib" in s]
        if not alive:
            continue
        misses = sum(s["misses"] for s in mine)
        ticks = sum(s["ticks"] for s in mine)
        flood = sum(1 for w in windows if w["flood"])
        p99 = max((s["mock_latency_ms_p99"] for s in mine if s["mock_latency_n"]), default=float("nan"))
        out.append((
            f"soak: guardian {drone}, {minutes:.1f} min",
            f"RSS {soak['rss_start_mib'][drone]:.1f} -> {alive[-1]['rss_mib']:.1f} MiB "
            f"({alive[-1]['rss_growth_mib']:+.1f}); deadline misses {misses}/{ticks} ticks "
            f"(interval > 1.5 periods); worst window interval p99 "
            f"{max(s['interval_ms_p99'] for s in mine):.1f} ms, max "
            f"{max(s['interval_ms_max'] for s in mine):.0f} ms; worst window range->setpoint p99 "
            f"{p99:.1f} ms; INTERCEPTED "
            f"{sum(s['intercepted'] for s in mine)}x; {flood} of {len(windows)} windows under a "
            f"{soak['flood_factor']:g}x flood; exit code {soak['exit_codes'][int(drone) - 1]}, "
            f"final state {soak['final_states'][int(drone) - 1]}",
            None,
        ))  # fmt: skip
    out.append((
        "soak: the world",
        f"{len(hits)} Target 2s hit ({sum(h['inside_z1'] for h in hits)} inside z1, "
        f"{sum(h['target2_to_target1_m'] >= soak.get('z3_m', 30.0) for h in hits)} beyond z3), "
        f"{windows[-1]['attacks_total'] if windows else 0} launched (re-spawn {soak['respawn_s']:g} s after "
        f"each hit); {soak['end_reason']}",
        None,
    ))  # fmt: skip
    return out


def section_summary(args: argparse.Namespace) -> int:
    seed = 1 if args.seed is None else args.seed
    rows: list[Row] = []
    rows += link_rows(args.datagrams, seed)
    rows.append(mission_row(args.missions, seed))
    rows.append(operator_row(args.requests, seed))
    if not args.no_flood:
        rows += flood_rows(args.seconds)
    if args.matrix:
        rows += matrix_rows(args.matrix)
    if args.soak:
        rows += soak_rows(args.soak)
    print("| what | measured | passed |")
    print("| --- | --- | --- |")
    for what, figures, ok in rows:
        print(f"| {what} | {figures} | {'-' if ok is None else ('yes' if ok else '**NO**')} |")
    return 0 if all(ok is not False for _, _, ok in rows) else 1



# ----- section fuzz ------------------------------------------------------------------------------
def fuzz_run(count: int, seed: int) -> list[FuzzReport]:
    return [asyncio.run(fuzz_endpoint(name, count, seed=seed + i)) for i, name in enumerate(LINKS)]


def fuzz_report_dict(r: FuzzReport) -> dict[str, object]:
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


def print_fuzz(reports: list[FuzzReport]) -> None:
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


def section_fuzz(args: argparse.Namespace) -> int:
    reports = fuzz_run(args.datagrams, 1 if args.seed is None else args.seed)
    print_fuzz(reports)
    if args.json:
        args.json.write_text(json.dumps([fuzz_report_dict(r) for r in reports], indent=2))
    return 0 if all(r.ok for r in reports) else 1


# ----- section flood -----------------------------------------------------------------------------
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
        v = DatagramValidator(link.config(FLOOD_KEYS))
        cases = [make().data for _ in range(repeats)]
        now = time.time()
        for data in fuzzer.recorded:  # what a replay replays has been accepted before
            v.accept(data, now)
        start = time.perf_counter()
        for data in cases:
            v.accept(data, now)
        out[name] = (time.perf_counter() - start) / repeats * 1e6
    return out


async def flood_scenario(
    flood_rate_hz: float | None, seconds: float, good_rate_hz: float
) -> dict[str, object]:
    """``flood_rate_hz`` None: no flood; 0: unpaced."""
    link = LINKS["range"]
    endpoint = await open_endpoint(("127.0.0.1", 0), link.config(FLOOD_KEYS), Signer(link.own_id, FLOOD_KEYS))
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
    good = Signer(link.sender_id, FLOOD_KEYS)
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


def flood_run(seconds: float, good_rate_hz: float) -> dict[str, object]:
    results = {"validator_cost_us": validator_cost_us(), "scenarios": []}
    for flood in (None, 10 * good_rate_hz, 100 * good_rate_hz, 0.0):
        results["scenarios"].append(asyncio.run(flood_scenario(flood, seconds, good_rate_hz)))  # type: ignore[union-attr]
    return results


def print_flood(results: dict[str, object], good_rate_hz: float) -> None:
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


def section_flood(args: argparse.Namespace) -> int:
    results = flood_run(args.seconds, args.good_rate)
    print_flood(results, args.good_rate)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    ok = all(s["good_accepted"] == s["good_sent"] for s in results["scenarios"])  # type: ignore[union-attr]
    return 0 if ok else 1


# ----- section soak ------------------------------------------------------------------------------
def rss_tree_kib(pid: int) -> int:
    """Resident memory of a process and its descendants (Linux /proc), KiB."""
    total = 0
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError):
            continue
    return total


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


@dataclass
class LogWindow:
    """What one service's flight log says about one window."""

    intervals_ms: list[float] = field(default_factory=list)
    durations_ms: list[float] = field(default_factory=list)
    service_latency_ms: list[float] = field(default_factory=list)
    states: Counter = field(default_factory=Counter)
    intercepted: int = 0
    links: dict[str, Any] | None = None  # the last link counters logged in the window

    def figures(self, period_s: float, prev_links: dict[str, Any] | None) -> dict[str, Any]:
        def total(d: dict[str, Any] | None, key: str) -> int:
            if not d:
                return 0
            return sum(sum(v.get(key, {}).values()) for v in d.values() if isinstance(v, dict))

        links = self.links or prev_links
        return {
            "ticks": sum(self.states.values()),
            "misses": sum(1 for x in self.intervals_ms if x > 1.5 * period_s * 1e3),
            "interval_ms_p50": pct(self.intervals_ms, 50),
            "interval_ms_p99": pct(self.intervals_ms, 99),
            "interval_ms_max": max(self.intervals_ms, default=math.nan),
            "tick_ms_p50": pct(self.durations_ms, 50),
            "tick_ms_p99": pct(self.durations_ms, 99),
            "service_latency_ms_p50": pct(self.service_latency_ms, 50),
            "service_latency_ms_p99": pct(self.service_latency_ms, 99),
            "intercepted": self.intercepted,
            "accepted": total(links, "accepted") - total(prev_links, "accepted"),
            "rejected": total(links, "rejected") - total(prev_links, "rejected"),
            "states": dict(self.states),
        }


def read_log_windows(log: Path, starts_wall: list[float], end_wall: float) -> list[LogWindow]:
    """Stream a flight log into windows ``[starts[i], starts[i+1])``, the last ending at ``end_wall``."""
    out = [LogWindow() for _ in starts_wall]
    last_t: float | None = None
    with open(log, encoding="utf-8") as handle:
        for line in handle:
            try:
                r = json.loads(line)
            except ValueError:
                continue  # a torn last line
            t = r.get("t_s")
            if not isinstance(t, int | float):
                continue
            i = bisect.bisect_right(starts_wall, t) - 1
            inside = i >= 0 and t < end_wall
            if r.get("type") == "event" and r.get("event") == "state":
                if inside and r.get("state") == "INTERCEPTED":
                    out[i].intercepted += 1
                continue
            if r.get("type") != "tick":
                continue
            if inside:
                w = out[i]
                if last_t is not None:
                    w.intervals_ms.append((t - last_t) * 1e3)
                if isinstance(r.get("tick_duration_ms"), int | float):
                    w.durations_ms.append(r["tick_duration_ms"])
                if isinstance(r.get("range_to_setpoint_ms"), int | float):
                    w.service_latency_ms.append(r["range_to_setpoint_ms"])
                w.states[str(r.get("state"))] += 1
                if r.get("links"):
                    w.links = r["links"]
            last_t = t
    return out


def start_attackers(dry: DryRun, factor: float, modes: str, seconds: float) -> list[tuple[int, Any]]:
    rate = str(factor * dry.mission.mission.rate_hz)
    out = []
    for drone in (1, 2):
        for link, port in (("range", dry.ports.range[drone - 1]), ("peer", dry.ports.peer[drone - 1])):
            cmd = [sys.executable, "-m", "sitl.hardening.linkattack", "--to", f"127.0.0.1:{port}",
                   "--link", link,
                   "--modes", modes, "--rate", rate, "--duration", str(seconds)]  # fmt: skip
            out.append((drone, subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)))
    return out


async def soak_run(args: argparse.Namespace) -> dict[str, Any]:
    seed = 0 if args.seed is None else args.seed
    overrides = [f"mission.duration_s={args.minutes * 60.0}", *args.set]
    mission = load_mission(SOAK_MISSION, overrides)
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="gsoak")) / "run"
    cfg = DryRunConfig(
        mission_name=SOAK_MISSION,
        mission=mission,
        overrides=tuple(overrides),
        seed=seed,
        out_dir=out_dir,
        startup_timeout_s=STARTUP_S,
        timeout_s=STARTUP_S + mission.mission.duration_s + END_MARGIN_S,
        progress=False,
        analyse=False,
        battery_drain_per_s=0.0,
    )
    dry = DryRun(cfg)
    period_s = 1.0 / mission.mission.rate_hz
    range_sent: dict[int, list[float]] = {1: [], 2: []}
    receipts = {1: Receipts(), 2: Receipts()}
    dry.world.on_range_sent = lambda drone, t: range_sent[drone].append(t)
    result: dict[str, Any] = {
        "mission": SOAK_MISSION, "minutes": args.minutes, "window_s": args.window_s,
        "rate_hz": 1.0 / period_s,
        "flood_factor": args.flood_factor, "seed": seed, "overrides": overrides, "out_dir": str(out_dir),
        "respawn_s": mission.sim.target2_respawn_s, "windows": [],
    }  # fmt: skip
    run_task = asyncio.create_task(dry.run())
    while dry.world.fleet is None and not run_task.done():
        await asyncio.sleep(0.02)
    if dry.world.fleet is not None:
        for drone, r in receipts.items():
            dry.world.vehicle(drone).setpoint_receipt_hook = r.hook
    while dry.world.story_start_wall_s is None and not run_task.done():
        await asyncio.sleep(0.2)
    print(f"story started {time.time() - dry.t0_wall_s:.1f} s after start; out {out_dir}", flush=True)
    rss0 = {s.drone: rss_tree_kib(s.pid) for s in dry.services if s.running() and s.pid is not None}
    result["rss_start_mib"] = {drone: kib / 1024.0 for drone, kib in rss0.items()}
    attackers: list[tuple[int, Any]] = []
    spans: list[tuple[float, float]] = []
    try:
        while not run_task.done():
            w = len(result["windows"])
            flood = args.flood_factor > 0 and w % 2 == 1
            if flood:
                attackers = start_attackers(dry, args.flood_factor, args.modes, args.window_s)
            start_wall, start_mono = time.time(), time.monotonic()
            for r in receipts.values():
                r.times = [t for t in r.times if t >= start_mono - 1.0]
            for sent in range_sent.values():
                sent[:] = [t for t in sent if t >= start_mono]
            await asyncio.wait({run_task}, timeout=args.window_s)
            end_wall, end_mono = time.time(), time.monotonic()
            attack_sent: dict[int, int | None] = {1: 0, 2: 0}
            for drone, a in attackers:
                if run_task.done():
                    a.kill()  # the run ended inside the window: its count is lost
                out, _ = await asyncio.to_thread(a.communicate)
                count = attack_sent[drone]
                attack_sent[drone] = None if not out.strip() or count is None else count + int(
                    json.loads(out)["total"]
                )
            attackers = []
            spans.append((start_wall, end_wall))
            hits = [(h, t) for h, t in zip(dry.world.scene.hits, dry.world.hit_walls_s, strict=True)]
            row: dict[str, Any] = {
                "window": w, "t_min": round((end_wall - dry.world.story_start_wall_s) / 60.0, 2),
                "seconds": round(end_wall - start_wall, 1), "flood": flood,
                "hits": sum(1 for _, t in hits if start_wall <= t < end_wall), "hits_total": len(hits),
                "hits_inside_z1_total": sum(1 for h, _ in hits if h.inside_z1),
                "attacks_total": dry.world.scene.attacks, "services": {},
            }  # fmt: skip
            for service in dry.services:
                drone = service.drone
                entry: dict[str, Any] = {"attack_sent": attack_sent[drone]}
                if service.running() and service.pid is not None:
                    rss = rss_tree_kib(service.pid)
                    entry.update(rss_mib=rss / 1024.0, rss_growth_mib=(rss - rss0[drone]) / 1024.0)
                else:
                    entry["exited"] = service.returncode
                sent = [t for t in range_sent[drone] if start_mono <= t < end_mono]
                lat = latencies_ms(sent, receipts[drone].times)
                entry.update(
                    ranges_sent=len(sent),
                    mock_latency_ms_p50=pct(lat, 50),
                    mock_latency_ms_p99=pct(lat, 99),
                    mock_latency_n=len(lat),
                )
                row["services"][drone] = entry
            result["windows"].append(row)
            rss_now = ", ".join(
                f"G{d} {e['rss_mib']:.1f} MiB" if "rss_mib" in e else f"G{d} exited {e['exited']}"
                for d, e in row["services"].items()
            )
            print(f"window {w} done ({row['t_min']:.1f} min, {row['hits_total']} hits so far; {rss_now})",
                  flush=True)  # fmt: skip
        run_task.result()  # raises what the dry run raised
    finally:
        for _drone, a in attackers:
            a.kill()
            a.wait()
        if not run_task.done():
            run_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await run_task
    result["end_reason"] = dry._end_reason or "both services exited by themselves"
    result["exit_codes"] = [s.returncode for s in dry.services]
    result["notes"] = dry.notes
    result["final_states"] = [f.state for f in dry.followers]
    result["z3_m"] = mission.zones.z3_m
    result["hits"] = [
        {"t_min": round((t - dry.world.story_start_wall_s) / 60.0, 2), "guardian": h.guardian,
         "target2_to_target1_m": round(h.target2_to_target1_m, 2), "inside_z1": h.inside_z1}
        for h, t in zip(dry.world.scene.hits, dry.world.hit_walls_s, strict=True)
    ]  # fmt: skip
    starts = [s for s, _ in spans]
    end_wall = spans[-1][1] if spans else 0.0
    for drone in (1, 2):  # the flight logs, now that nothing runs
        windows = read_log_windows(out_dir / f"guardian-{drone}.jsonl", starts, end_wall)
        prev_links = None
        for row, lw in zip(result["windows"], windows, strict=True):
            row["services"][drone].update(lw.figures(period_s, prev_links))
            prev_links = lw.links or prev_links
    return result


def print_window(row: dict[str, Any]) -> None:
    print(
        f"{row['t_min']:6.1f} min {'flood' if row['flood'] else '     '} world: hits {row['hits']} "
        f"(total {row['hits_total']}, inside z1 {row['hits_inside_z1_total']}), Target 2s launched "
        f"{row['attacks_total']}, window {row['seconds']:.0f} s"
    )
    for drone, s in row["services"].items():
        states = ",".join(f"{k[:3]}{v}" for k, v in sorted(s["states"].items()))
        memory = (
            f"rss {s['rss_mib']:6.1f} MiB ({s['rss_growth_mib']:+5.1f})"
            if "rss_mib" in s
            else f"exited {s['exited']}"
        )
        print(
            f"{'':16}G{drone} {memory} misses {s['misses']:3d}/{s['ticks']:<5d} "
            f"interval p50/p99/max {s['interval_ms_p50']:5.1f}/{s['interval_ms_p99']:5.1f}/"
            f"{s['interval_ms_max']:6.1f} ms tick p99 {s['tick_ms_p99']:5.2f} ms  "
            f"range->setpoint@mock p50/p99 {s['mock_latency_ms_p50']:5.2f}/"
            f"{s['mock_latency_ms_p99']:6.2f} ms "
            f"(service {s['service_latency_ms_p50']:4.2f}/{s['service_latency_ms_p99']:5.2f})  "
            f"INTERCEPTED x{s['intercepted']}  accepted {s['accepted']:6d} rejected {s['rejected']:7d} "
            f"of {'?' if s['attack_sent'] is None else s['attack_sent']:>7} attack  [{states}]"
        )


def hit_places(result: dict[str, Any]) -> str:
    """Where the hits were: inside z1 (a failed defence) and beyond z3 (engaged while it should protect)."""
    hits, z3_m = result["hits"], result.get("z3_m", math.inf)
    far = [h["target2_to_target1_m"] for h in hits if h["target2_to_target1_m"] >= z3_m]
    far_text = f" ({', '.join(f'{d:.0f}' for d in far)} m)" if far else ""
    return (
        f"inside z1 {sum(h['inside_z1'] for h in hits)}, beyond z3 = {z3_m:g} m from Target 1 {len(far)}"
        + far_text
    )


def markdown_table(result: dict[str, Any]) -> str:
    """The per-window figures as a Markdown table (docs/hardening.md)."""
    lines = [
        "| window end, min | flood | hits (total) | guardian | RSS, MiB (growth) | deadline misses / ticks | "
        "tick interval p50 / p99 / max, ms | tick duration p99, ms | "
        "range -> setpoint at the mock p50 / p99, ms | service's part p50 / p99, ms | INTERCEPTED | "
        "rejected / attack sent | states (ticks) |",
        "| ---: | --- | --- | ---: | --- | --- | --- | ---: | --- | --- | ---: | --- | --- |",
    ]
    for w in result["windows"]:
        for drone, s in w["services"].items():
            memory = f"exited {s.get('exited')}"
            if "rss_mib" in s:
                memory = f"{s['rss_mib']:.1f} ({s['rss_growth_mib']:+.1f})"
            sent = "?" if s["attack_sent"] is None else f"{s['attack_sent']:,}"
            states = ", ".join(f"{k} {v}" for k, v in sorted(s["states"].items()))
            lines.append(
                f"| {w['t_min']:.1f} | {'yes' if w['flood'] else 'no'} | {w['hits']} ({w['hits_total']}) | "
                f"{drone} | {memory} | {s['misses']} / {s['ticks']} | {s['interval_ms_p50']:.1f} / "
                f"{s['interval_ms_p99']:.1f} / {s['interval_ms_max']:.1f} | {s['tick_ms_p99']:.2f} | "
                f"{s['mock_latency_ms_p50']:.2f} / {s['mock_latency_ms_p99']:.2f} | "
                f"{s['service_latency_ms_p50']:.2f} / {s['service_latency_ms_p99']:.2f} | "
                f"{s['intercepted']} | "
                f"{s['rejected']:,} / {sent} | {states} |"
            )
    return "\n".join(lines)


def section_soak(args: argparse.Namespace) -> int:
    if args.markdown:
        stored = json.loads(args.markdown.read_text())
        stored.setdefault("z3_m", load_mission(SOAK_MISSION).zones.z3_m)
        print(markdown_table(stored))
        print(f"\nhits {len(stored['hits'])}: {hit_places(stored)}")
        return 0
    flood = f"flood {args.flood_factor:g}x the rate in odd windows" if args.flood_factor else "no flood"
    print(f"soak: mission {SOAK_MISSION}, {args.minutes:g} min, windows of {args.window_s:g} s, {flood}")
    result = asyncio.run(soak_run(args))
    for row in result["windows"]:
        print_window(row)
    for drone in (1, 2):
        alive = [w["services"][drone] for w in result["windows"] if "rss_mib" in w["services"][drone]]
        misses = sum(w["services"][drone]["misses"] for w in result["windows"])
        ticks = sum(w["services"][drone]["ticks"] for w in result["windows"])
        if alive and drone in result["rss_start_mib"]:
            print(
                f"G{drone}: rss {result['rss_start_mib'][drone]:.1f} (story start) -> "
                f"{alive[-1]['rss_mib']:.1f} MiB ({alive[-1]['rss_growth_mib']:+.1f}); "
                f"deadline misses {misses}/{ticks}; INTERCEPTED x"
                f"{sum(w['services'][drone]['intercepted'] for w in result['windows'])}"
            )
    print(f"hits {len(result['hits'])} ({hit_places(result)}); exit codes {result['exit_codes']}; "
          f"final states {result['final_states']}; {result['end_reason']}")  # fmt: skip
    for note in result["notes"]:
        print(f"  note: {note}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=str))
    ended_ok = result["exit_codes"] == [0, 0] and result["final_states"] == ["LANDED", "LANDED"]
    return 0 if ended_ok and len(result["hits"]) >= 2 else 1



# ----- section separation ------------------------------------------------------------------------
SEPARATION_CASES = {
    "parked under the floor": (parked([10.0, 3.0, -2.0]), 1200),
    "parked 5 m high": (parked([10.0, 3.0, -5.0]), 1200),
    "straight to 2 m (NE)": (straight([40.0, 20.0, -15.0], 1.5, [0.0, 0.0, -2.0]), 1200),
    "straight to 2 m (NW)": (straight([-30.0, 25.0, -12.0], 1.5, [0.0, 0.0, -2.0]), 1200),
    "straight to 4 m (SE)": (straight([45.0, -20.0, -20.0], 1.5, [0.0, 0.0, -4.0]), 1200),
}


def section_separation(args: argparse.Namespace) -> int:
    mission = load_mission("dryrun", args.set)
    start = time.monotonic()
    head = f"{'loss':>4} {'case':24} {'guard':5} {'closest m':>9} {'lowest m':>8} {'hits':>7}"
    head += f" {'guard ticks':>11}"
    print(head)
    for loss in (float(x) for x in args.loss.split(",")):
        for name, (path, steps) in SEPARATION_CASES.items():
            for guard in (False, True):
                runs = [
                    run_two_cores(mission, path, steps=steps, seed=s, loss_fraction=loss, peer_guard=guard)
                    for s in range(args.seeds)
                ]
                hits = sum(r.hit_s is not None for r in runs)
                closest = min(r.closest_m for r in runs)
                lowest = min(r.lowest_m for r in runs)
                print(
                    f"{loss:4.1f} {name:24} {'on' if guard else 'off':5} {closest:9.2f} {lowest:8.2f} "
                    f"{hits:>3}/{len(runs):<3} {sum(r.guard_ticks for r in runs):11d}",
                    flush=True,
                )
    print(f"wall time {time.monotonic() - start:.0f} s")
    return 0



def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--section", choices=SECTIONS, default="summary")
    parser.add_argument(
        "--seed", type=int, help="summary, fuzz: the fuzzers' seed (default 1); soak: the world's (default 0)"
    )
    parser.add_argument("--json", type=Path, help="fuzz, flood, soak: also write the figures to this file")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="soak, separation: mission override"
    )
    summary = parser.add_argument_group("summary and fuzz sections")
    summary.add_argument("--datagrams", type=int, default=100_000, help="per link")
    summary.add_argument("--missions", type=int, default=5_000, help="summary: random mission edits")
    summary.add_argument("--requests", type=int, default=5_000, help="summary: junk operator requests")
    summary.add_argument("--no-flood", action="store_true", help="summary: skip the flood rows")
    summary.add_argument("--matrix", type=Path, help="summary: benchmarks/fault_matrix.py --json output")
    summary.add_argument("--soak", type=Path, help="summary: the soak section's --json output")
    flood = parser.add_argument_group("flood section")
    flood.add_argument("--seconds", type=float, default=3.0, help="per scenario")
    flood.add_argument("--good-rate", type=float, default=20.0, help="Hz (the realistic mission's rate)")
    soak = parser.add_argument_group("soak section")
    soak.add_argument("--minutes", type=float, default=30.0, help="mission duration after PROTECT began")
    soak.add_argument("--window-s", type=float, default=300.0)
    soak.add_argument("--flood-factor", type=float, default=10.0, help="0: no flood windows")
    soak.add_argument("--modes", default="wrong_key,spoof,garbage", help="sitl.hardening.linkattack --modes")
    soak.add_argument("--out", type=Path, help="the run's directory (default: a new temporary one)")
    soak.add_argument("--markdown", type=Path, metavar="JSON", help="print a stored run's table; no run")
    separation = parser.add_argument_group("separation section")
    separation.add_argument("--seeds", type=int, default=6)
    separation.add_argument("--loss", default="0,0.1,0.3", help="comma-separated packet-loss fractions")
    args = parser.parse_args(argv)
    sections = {
        "summary": section_summary,
        "fuzz": section_fuzz,
        "flood": section_flood,
        "soak": section_soak,
        "separation": section_separation,
    }
    return sections[args.section](args)


if __name__ == "__main__":
    sys.exit(main())
