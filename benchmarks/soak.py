"""Soak: the dry run's soak mission for a long time, Target 2 attacking again after each interception.

It runs ``missions/soak.toml`` through the dry-run machinery (``sitl.dryrun.run.DryRun``: the world with
its range sensors from the mocks' true positions, two mock PX4s, the peer relay and two ``guardian run``
services as processes), in real time, with the mock batteries not draining. The mission keeps protecting
after each interception (``mission.after_interception = "protect"``) and the world launches a new
Target 2 ``sim.target2_respawn_s`` (20 s) after each hit, so the guardians intercept about once a minute;
the services end the mission themselves (RETURN -> LANDED) ``--minutes`` after PROTECT began.
Every other window an attacker process per service floods its range and peer ports at
``--flood-factor`` times the mission rate (wrong key, spoofed sender, garbage), without the key (with
it a spoofed sender id can be the peer's own and is then accepted: a key holder can forge peer state,
SECURITY.md).

Printed per window (``--window-s``, from the moment both guardians fly OFFBOARD), for each service:
memory (RSS of its process tree) and growth since the story started; loop deadline misses (tick intervals
over 1.5 periods, the service's own overrun rule) out of its ticks; tick interval and tick duration
percentiles; latency percentiles of range datagram sent by the world -> new setpoint received by the
mock, and of the service's own part (datagram received -> setpoint call returned); the service's
INTERCEPTED entries; good and rejected datagrams; the states visited. And for the world: the hits so far
(inside z1 or not) and the Target 2s launched. The flight logs are read after the run (reading them
while it runs would stall the world's loop).

    python benchmarks/soak.py --minutes 30 [--window-s 300] [--flood-factor 10] [--out DIR] [--json F]

Exit status 0 when both services ended the mission themselves (exit 0, LANDED) after at least two
interceptions, 1 otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import contextlib
import json
import math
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

from companion.mission import load_mission
from sitl.dryrun.run import DryRun, DryRunConfig

MISSION = "soak"
STARTUP_S = 40.0  # DryRunConfig.startup_timeout_s
END_MARGIN_S = 300.0  # after the mission's duration: the last engagement, the return and the landing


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


async def soak(args: argparse.Namespace) -> dict[str, Any]:
    overrides = [f"mission.duration_s={args.minutes * 60.0}", *args.set]
    mission = load_mission(MISSION, overrides)
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="gsoak")) / "run"
    cfg = DryRunConfig(
        mission_name=MISSION,
        mission=mission,
        overrides=tuple(overrides),
        seed=args.seed,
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
        "mission": MISSION, "minutes": args.minutes, "window_s": args.window_s, "rate_hz": 1.0 / period_s,
        "flood_factor": args.flood_factor, "seed": args.seed, "overrides": overrides, "out_dir": str(out_dir),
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="mission duration after PROTECT began")
    parser.add_argument("--window-s", type=float, default=300.0)
    parser.add_argument("--flood-factor", type=float, default=10.0, help="0: no flood windows")
    parser.add_argument(
        "--modes", default="wrong_key,spoof,garbage", help="sitl.hardening.linkattack --modes"
    )
    parser.add_argument("--seed", type=int, default=0, help="the world's seed")
    parser.add_argument("--out", type=Path, help="the run's directory (default: a new temporary one)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="extra mission override (repeatable)"
    )
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path, metavar="JSON", help="print a stored run's table; no run")
    args = parser.parse_args(argv)
    if args.markdown:
        stored = json.loads(args.markdown.read_text())
        stored.setdefault("z3_m", load_mission(MISSION).zones.z3_m)
        print(markdown_table(stored))
        print(f"\nhits {len(stored['hits'])}: {hit_places(stored)}")
        return 0
    flood = f"flood {args.flood_factor:g}x the rate in odd windows" if args.flood_factor else "no flood"
    print(f"soak: mission {MISSION}, {args.minutes:g} min, windows of {args.window_s:g} s, {flood}")
    result = asyncio.run(soak(args))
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


if __name__ == "__main__":
    sys.exit(main())
