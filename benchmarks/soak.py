"""Soak: two `guardian run` services flying for a long time while Target 2 comes and goes, with floods.

Two services (the realistic mission at its 20 Hz, with ``bench_service``'s overrides for the scripted
world), two mock PX4s (battery drain off, so the soak is not cut short by a battery failsafe) and the
scripted world (``sitl.scripted_world``: ranges from the mocks' true positions, Target 1 still). Target 2
comes and goes repeatedly: it flies in from ~86 m to ``--closest-m`` from Target 1 in 36 s on a smooth
(cosine) profile, stays 20 s, goes back out the same way and stays out 15 s, then comes again (every
107 s). The default, 35 m, stays outside z3 (30 m), so the guardians stay in PROTECT while their
estimators follow it: an interception ends a service's mission (INTERCEPTED -> RETURN -> LANDED), so a
soak of one flight cannot include one, and with this scripted world a closest approach inside z3 (22 m:
MONITOR) ended in an "estimator diverged" failsafe ~8 s into MONITOR (reported to the service's owner).
Every other window an attacker process per service floods its range
and peer ports at ``--flood-factor`` times the mission rate (wrong key, spoofed sender, garbage), without
the key: with it, a spoofed sender id can be the peer's own and is then accepted — a key holder can forge
peer state (SECURITY.md); a first soak that gave the attackers the key ended in "peer aborted" on both.

Printed per window (``--window-s``): each service's memory (RSS of its process tree) and growth since the
first window, loop deadline misses (tick intervals over 1.5 periods, the service's own overrun rule),
tick interval and tick duration percentiles, range-datagram -> setpoint-at-the-mock latency percentiles,
good ranges sent / accepted, rejections, and the states visited.

    python benchmarks/soak.py --minutes 30 [--window-s 300] [--flood-factor 10] [--json soak.json]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from bench_service import OVERRIDES, Receipts, latencies_ms, wait_state

from companion.frames import MissionFrame
from companion.links import LinkKeys
from companion.mission import load_mission
from companion.operator import OperatorError, send_command, socket_path
from sitl.mock_autopilot import GeodeticPoint, MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports
from sitl.scripted_world import TARGET2_NED_M, GuardianSlot, ScriptedWorld

TRAVEL_S = 36.0  # in (and out) on a cosine profile: peak 2.2 m/s, 0.2 m/s² over 51 m
HOLD_NEAR_S, HOLD_FAR_S = 20.0, 15.0


def target2_at(t_s: float, closest_m: float) -> np.ndarray:
    """Target 2's position on its repeating attack, ``t_s`` after the first one starts (NED, m)."""
    far_m = float(np.linalg.norm(TARGET2_NED_M))
    unit = TARGET2_NED_M / far_m
    span_m = far_m - closest_m
    t = t_s % (2 * TRAVEL_S + HOLD_NEAR_S + HOLD_FAR_S)
    if t < TRAVEL_S:  # coming in
        closed = 0.5 * (1.0 - math.cos(math.pi * t / TRAVEL_S))
    elif t < TRAVEL_S + HOLD_NEAR_S:
        closed = 1.0
    elif t < 2 * TRAVEL_S + HOLD_NEAR_S:  # going out
        closed = 0.5 * (1.0 + math.cos(math.pi * (t - TRAVEL_S - HOLD_NEAR_S) / TRAVEL_S))
    else:
        closed = 0.0
    return unit * (far_m - closed * span_m)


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


def window_figures(
    log: Path, start_wall: float, end_wall: float, period_s: float, prev_links: dict[str, Any] | None
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    ticks = [
        r
        for r in map(json.loads, log.read_text().splitlines())
        if r.get("type") == "tick" and start_wall <= r["t_s"] < end_wall
    ]
    times = [r["t_s"] for r in ticks]
    intervals = list(np.diff(times) * 1e3) if len(times) > 1 else []
    durations = [r["tick_duration_ms"] for r in ticks if r.get("tick_duration_ms") is not None]
    logged = [r["links"] for r in ticks if r.get("links")]  # the log carries counters every few ticks
    links = logged[-1] if logged else None
    accepted = rejected = 0
    if links:

        def total(d: dict[str, Any], key: str) -> int:
            return sum(sum(v.get(key, {}).values()) for k, v in d.items() if isinstance(v, dict))

        accepted = total(links, "accepted") - (total(prev_links, "accepted") if prev_links else 0)
        rejected = total(links, "rejected") - (total(prev_links, "rejected") if prev_links else 0)
    return {
        "ticks": len(ticks),
        "misses": sum(1 for x in intervals if x > 1.5 * period_s * 1e3),
        "interval_ms_p50": pct(intervals, 50),
        "interval_ms_p99": pct(intervals, 99),
        "interval_ms_max": max(intervals) if intervals else float("nan"),
        "tick_ms_p50": pct(durations, 50),
        "tick_ms_p99": pct(durations, 99),
        "accepted": accepted,
        "rejected": rejected,
        "states": dict(Counter(r["state"] for r in ticks)),
    }, links or prev_links


async def run(
    minutes: float, window_s: float, flood_factor: float, closest_m: float, modes: str, extra: list[str]
) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="gsoak"))
    key = os.urandom(32)
    key_file = tmp / "link.key"
    key_file.write_text(key.hex() + "\n")
    key_file.chmod(0o600)
    keys = LinkKeys.single(key)
    ports = free_udp_ports(8)
    overrides = [
        *OVERRIDES,
        f"links.peer_ports=[{ports[0]},{ports[1]}]",
        f"links.range_ports=[{ports[2]},{ports[3]}]",
        f"links.target1_ports=[{ports[4]},{ports[5]}]",
        *extra,
    ]
    mission = load_mission("realistic", overrides)
    rate_hz = mission.mission.rate_hz
    o = mission.mission.origin
    frame = MissionFrame(o.lat_deg, o.lon_deg, o.alt_m)

    def home(north: float, east: float) -> GeodeticPoint:
        lat, lon, alt = frame.to_geodetic([north, east, 0.0])
        return GeodeticPoint(float(lat), float(lon), float(alt))

    client_ports = ports[6:8]
    configs = [
        VehicleConfig(
            instance=i, home=home(0.0, -4.0 if i == 0 else 4.0), bind_port=0, remote_port=client_ports[i],
            battery_drain_per_s=0.0,
        )
        for i in range(2)
    ]  # fmt: skip
    sockets = tmp / "run"
    range_sent: dict[int, list[float]] = {1: [], 2: []}
    receipts = {1: Receipts(), 2: Receipts()}
    result: dict[str, Any] = {"rate_hz": rate_hz, "window_s": window_s, "flood_factor": flood_factor,
                              "closest_m": closest_m, "overrides": extra,
                              "windows": [], "exit_codes": []}  # fmt: skip
    prev_links: dict[int, Any] = {1: None, 2: None}
    async with MockFleet(configs) as fleet:
        for sid, r in receipts.items():
            fleet.vehicle(sid).setpoint_receipt_hook = r.hook
        slots = [GuardianSlot(i + 1, mission, fleet.vehicle(i + 1), echo_peer=False) for i in range(2)]
        world = await ScriptedWorld(
            slots, keys, rate_hz=rate_hz, on_range_sent=lambda d, t: range_sent[d].append(t)
        ).start()
        procs = []
        for drone in (1, 2):
            cmd = [sys.executable, "-m", "companion", "run", "--mission", "realistic", "--drone", str(drone),
                   "--autopilot", f"udpin://127.0.0.1:{client_ports[drone - 1]}", "--key", str(key_file),
                   "--socket-dir", str(sockets), "--log", str(tmp / f"g{drone}.jsonl")]  # fmt: skip
            for ov in overrides:
                cmd += ["--set", ov]
            procs.append(await asyncio.create_subprocess_exec(*cmd, stdout=subprocess.DEVNULL,
                                                              stderr=subprocess.DEVNULL))  # fmt: skip
        attackers: list[tuple[int, subprocess.Popen]] = []  # (drone attacked, process)
        try:
            for drone in (1, 2):
                await wait_state(socket_path(sockets, drone), drone, "IDLE", 30.0)
            for drone in (1, 2):
                await asyncio.to_thread(send_command, socket_path(sockets, drone), "start", drone)
            for drone in (1, 2):
                await wait_state(socket_path(sockets, drone), drone, "PROTECT", 90.0)
            await asyncio.sleep(2.0)
            t_attack0 = time.monotonic()

            async def move_target2() -> None:
                while True:
                    world.target2_ned_m = target2_at(time.monotonic() - t_attack0, closest_m)
                    await asyncio.sleep(0.05)

            mover = asyncio.create_task(move_target2())
            rss0: dict[int, int] = {}
            n_windows = max(1, round(minutes * 60.0 / window_s))
            for w in range(n_windows):
                flood = flood_factor > 0 and w % 2 == 1
                if flood:
                    for port, link, drone in ((ports[2], "range", 1), (ports[3], "range", 2),
                                              (ports[0], "peer", 1), (ports[1], "peer", 2)):  # fmt: skip
                        rate = str(flood_factor * rate_hz)
                        cmd = [sys.executable, "-m", "sitl.linkattack", "--to", f"127.0.0.1:{port}",
                               "--link", link, "--modes", modes,
                               "--rate", rate, "--duration", str(window_s)]  # fmt: skip
                        attackers.append((drone, subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)))
                start_wall, start_mono = time.time(), time.monotonic()
                for r in receipts.values():
                    r.times = [t for t in r.times if t >= start_mono]
                await asyncio.sleep(window_s)
                end_wall, end_mono = time.time(), time.monotonic()
                attack_sent = {1: 0, 2: 0}
                for drone_attacked, a in attackers:
                    out, _ = await asyncio.to_thread(a.communicate)
                    attack_sent[drone_attacked] += int(json.loads(out)["total"]) if out.strip() else 0
                attackers.clear()
                # Only cheap bookkeeping here: the scripted world runs on this event loop, and reading
                # the flight logs now would stall its range feeds (an earlier version failed both
                # services with "range feed lost" exactly so). The logs are read after the soak.
                row: dict[str, Any] = {"window": w, "t_min": round((end_mono - t_attack0) / 60.0, 2),
                                       "flood": flood, "services": {}}  # fmt: skip
                for drone in (1, 2):
                    proc = procs[drone - 1]
                    if proc.returncode is not None:
                        row["services"][drone] = {"exited": proc.returncode}
                        continue
                    rss = rss_tree_kib(proc.pid)
                    rss0.setdefault(drone, rss)
                    sent = [t for t in range_sent[drone] if start_mono <= t < end_mono]
                    lat = latencies_ms(sent, receipts[drone].times)
                    row["services"][drone] = {
                        "span_wall": (start_wall, end_wall),
                        "attack_sent": attack_sent[drone],
                        "rss_mib": rss / 1024.0,
                        "rss_growth_mib": (rss - rss0[drone]) / 1024.0,
                        "ranges_sent": len(sent),
                        "latency_ms_p50": pct(lat, 50),
                        "latency_ms_p99": pct(lat, 99),
                        "latency_n": len(lat),
                    }
                result["windows"].append(row)
                print(f"window {w} done ({row['t_min']:.1f} min)", flush=True)
                if all(p.returncode is not None for p in procs):
                    break  # both services have ended (a failsafe landed them): nothing left to soak
            mover.cancel()
            for drone in (1, 2):
                with contextlib.suppress(OperatorError):  # already landed after a failsafe and exited
                    await asyncio.to_thread(send_command, socket_path(sockets, drone), "abort", drone)
            with contextlib.suppress(TimeoutError):  # landing from wherever they are; then terminated
                await asyncio.wait_for(asyncio.gather(*(p.wait() for p in procs)), 120.0)
        finally:
            for _drone, a in attackers:
                a.kill()
                a.wait()
            for p in procs:
                if p.returncode is None:
                    p.terminate()
                    await p.wait()
            await world.stop()
    result["exit_codes"] = [p.returncode for p in procs]
    for row in result["windows"]:  # the flight logs, now that nothing runs on the loop
        for drone, figures in row["services"].items():
            if "exited" in figures:
                continue
            start_wall, end_wall = figures.pop("span_wall")
            log_figures, prev_links[drone] = window_figures(
                tmp / f"g{drone}.jsonl", start_wall, end_wall, 1.0 / rate_hz, prev_links[drone]
            )
            figures.update(log_figures)
        print_window(row)
    return result


def print_window(row: dict[str, Any]) -> None:
    for drone, s in row["services"].items():
        if "exited" in s:
            print(f"{row['t_min']:6.1f} min  G{drone}  EXITED {s['exited']}")
            continue
        states = ",".join(f"{k[:3]}{v}" for k, v in sorted(s["states"].items()))
        print(
            f"{row['t_min']:6.1f} min {'flood' if row['flood'] else '     '} G{drone} "
            f"rss {s['rss_mib']:6.1f} MiB ({s['rss_growth_mib']:+5.1f}) "
            f"misses {s['misses']:3d}/{s['ticks']:<5d} interval p50/p99/max "
            f"{s['interval_ms_p50']:5.1f}/{s['interval_ms_p99']:5.1f}/{s['interval_ms_max']:6.1f} ms  "
            f"tick p99 {s['tick_ms_p99']:5.2f} ms  "
            f"range->setpoint p50/p99 {s['latency_ms_p50']:5.2f}/{s['latency_ms_p99']:6.2f} ms  "
            f"accepted {s['accepted']:6d} rejected {s['rejected']:7d} of {s['attack_sent']:7d} sent  "
            f"[{states}]"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--window-s", type=float, default=300.0)
    parser.add_argument("--flood-factor", type=float, default=10.0, help="0: no flood windows")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="extra mission override (repeatable)"
    )
    parser.add_argument("--modes", default="wrong_key,spoof,garbage", help="sitl.linkattack --modes")
    parser.add_argument("--closest-m", type=float, default=35.0, help="Target 2's closest approach")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    flood = (
        f"flood {args.flood_factor:g}x the mission rate in odd windows" if args.flood_factor else "no flood"
    )
    print(f"soak: {args.minutes:g} min, windows of {args.window_s:g} s, {flood}, T2 to {args.closest_m:g} m")
    result = asyncio.run(
        run(args.minutes, args.window_s, args.flood_factor, args.closest_m, args.modes, args.set)
    )
    print(f"service exit codes after the final abort: {result['exit_codes']}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=str))
    alive = all("exited" not in s for w in result["windows"] for s in w["services"].values())
    return 0 if alive else 1


if __name__ == "__main__":
    sys.exit(main())
