"""The hardening table (docs/hardening.md): measures what is fast, reads what the long scripts wrote.

Measured by this script, each time it runs:
- link fuzzing over loopback UDP (``sitl.hardening.linkfuzz``): datagrams per link, accepted forgeries,
  rejections counted against what was sent, crashes;
- mission-file fuzzing (``sitl.hardening.inputfuzz.fuzz_missions``): random edits and garbled files, outcomes;
- operator-socket fuzzing (``sitl.hardening.inputfuzz.fuzz_operator``): junk lines, oversized and slow
  clients;
- the flood on a link from another process (``benchmarks/link_flood.py``), unless ``--no-flood``.
Read from the JSON the long scripts wrote, if given:
- ``--matrix``: ``benchmarks/fault_matrix.py --json`` (faults x moments tried and passed);
- ``--soak``: ``benchmarks/soak.py --json`` (duration, memory growth, deadline misses).

    python benchmarks/hardening_report.py [--datagrams 100000] [--matrix m.json] [--soak s.json]

Prints a Markdown table and exits 0 only if every measured row passed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

import link_flood

from sitl.hardening.inputfuzz import fuzz_missions, fuzz_operator
from sitl.hardening.linkfuzz import LINKS, fuzz_endpoint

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
    results = link_flood.run(seconds, 20.0)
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datagrams", type=int, default=100_000, help="per link")
    parser.add_argument("--missions", type=int, default=5_000, help="random mission edits")
    parser.add_argument("--requests", type=int, default=5_000, help="junk operator requests")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-flood", action="store_true")
    parser.add_argument("--matrix", type=Path, help="benchmarks/fault_matrix.py --json output")
    parser.add_argument("--soak", type=Path, help="benchmarks/soak.py --json output")
    args = parser.parse_args(argv)
    rows: list[Row] = []
    rows += link_rows(args.datagrams, args.seed)
    rows.append(mission_row(args.missions, args.seed))
    rows.append(operator_row(args.requests, args.seed))
    if not args.no_flood:
        rows += flood_rows(3.0)
    if args.matrix:
        rows += matrix_rows(args.matrix)
    if args.soak:
        rows += soak_rows(args.soak)
    print("| what | measured | passed |")
    print("| --- | --- | --- |")
    for what, figures, ok in rows:
        print(f"| {what} | {figures} | {'-' if ok is None else ('yes' if ok else '**NO**')} |")
    return 0 if all(ok is not False for _, _, ok in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
