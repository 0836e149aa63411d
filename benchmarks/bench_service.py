"""Service latency and loop rate: two `guardian run` processes, two mock vehicles, one scripted world.

Measures, in one run:
* range datagram in -> velocity setpoint on the wire: the world stamps each RANGE it sends (monotonic
  clock, shared by all processes on the machine); the mock stamps each SET_POSITION_TARGET_LOCAL_NED it
  receives. A *new* setpoint (one whose velocity differs from the previous one received; MAVSDK's own
  20 Hz re-sends repeat the last value) after a range is the one that range produced.
* the loop rate each service achieved (its flight log's tick times while in PROTECT) against the mission
  rate, and the share of tick intervals more than 1 % off the period;
* CPU per service process (user + system time from /proc over the window, as % of one core);
* the MAVSDK-only baseline, in the same run and on the same loop: an adapter in this process streaming
  setpoints at the mission rate to a third mock vehicle, setpoint call -> mock receipt.

Usage: ``python benchmarks/bench_service.py [--seconds 20] [--rate 50]``. Prints the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.autopilot import AutopilotAdapter
from companion.frames import MissionFrame
from companion.links import LinkKeys
from companion.mission import load_mission
from companion.operator import OperatorError, send_command, socket_path
from sitl.mock_autopilot import GeodeticPoint, MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports
from sitl.scripted_world import GuardianSlot, ScriptedWorld

OVERRIDES = [
    'mission.engagement="auto"',
    "flight.takeoff_altitude_m=3.0",
    'flight.abort_action="land"',
    "control.height_above_target1_m=4.0",
    "control.r1_m=4.0",
    "safety.altitude_floor_m=2.0",
    "target1.speed_m_s=0.0",
]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


class Receipts:
    """New-setpoint receipt times per vehicle (value changed since the previous receipt)."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self._last: tuple[float, float, float] | None = None

    def hook(self, msg, monotonic_s: float) -> None:
        value = (round(msg.vx, 6), round(msg.vy, 6), round(msg.vz, 6))
        if value != self._last:
            self.times.append(monotonic_s)
        self._last = value


def latencies_ms(sent: list[float], received: list[float]) -> list[float]:
    """For each send, the first new receipt after it and before the next send."""
    out = []
    for i, t in enumerate(sent):
        j = bisect.bisect_right(received, t)
        limit = sent[i + 1] if i + 1 < len(sent) else float("inf")
        if j < len(received) and received[j] < limit:
            out.append((received[j] - t) * 1e3)
    return out


async def wait_state(path: Path, drone: int, want: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    last = "?"
    while time.monotonic() < deadline:
        try:
            last = (await asyncio.to_thread(send_command, path, "status", drone))["result"]["state"]
        except (OperatorError, KeyError):
            last = "not running"
        if last == want:
            return
        await asyncio.sleep(0.2)
    raise SystemExit(f"bench: drone {drone} did not reach {want} within {timeout_s} s (state {last})")


async def baseline(adapter: AutopilotAdapter, rate_hz: float, stop: asyncio.Event, sent: list[float]) -> None:
    period = 1.0 / rate_hz
    k = 0
    next_s = time.monotonic()
    while not stop.is_set():
        k += 1
        t = time.monotonic()
        sent.append(t)
        await adapter.set_velocity_ned((0.2 * np.sin(k / 20), 0.2 * np.cos(k / 20), 0.0), 0.0)
        next_s += period
        await asyncio.sleep(max(0.0, next_s - time.monotonic()))


async def run(seconds: float, rate_hz: float) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="gbench"))
    key = os.urandom(32)
    key_file = tmp / "link.key"
    key_file.write_text(key.hex() + "\n")
    key_file.chmod(0o600)
    keys = LinkKeys.single(key)
    ports = free_udp_ports(9)
    overrides = [
        *OVERRIDES,
        f"mission.rate_hz={rate_hz}",
        f"links.peer_ports=[{ports[0]},{ports[1]}]",
        f"links.range_ports=[{ports[2]},{ports[3]}]",
        f"links.target1_ports=[{ports[4]},{ports[5]}]",
    ]
    mission = load_mission("realistic", overrides)
    o = mission.mission.origin
    frame = MissionFrame(o.lat_deg, o.lon_deg, o.alt_m)

    def home(north: float, east: float) -> GeodeticPoint:
        lat, lon, alt = frame.to_geodetic([north, east, 0.0])
        return GeodeticPoint(float(lat), float(lon), float(alt))

    client_ports = ports[6:9]
    homes = [home(0.0, -4.0), home(0.0, 4.0), home(-20.0, 0.0)]
    configs = [
        VehicleConfig(instance=i, home=homes[i], bind_port=0, remote_port=client_ports[i]) for i in range(3)
    ]
    sockets = tmp / "run"
    range_sent: dict[int, list[float]] = {1: [], 2: []}
    receipts = {1: Receipts(), 2: Receipts(), 3: Receipts()}
    window: dict[str, float] = {}

    def on_range(drone: int, t: float) -> None:
        if "start" in window and "end" not in window:
            range_sent[drone].append(t)

    async with MockFleet(configs) as fleet:
        for sid, r in receipts.items():
            fleet.vehicle(sid).setpoint_receipt_hook = r.hook
        slots = [GuardianSlot(i + 1, mission, fleet.vehicle(i + 1), echo_peer=False) for i in range(2)]
        world = await ScriptedWorld(slots, keys, rate_hz=rate_hz, on_range_sent=on_range).start()
        procs = []
        for drone in (1, 2):
            cmd = [
                sys.executable,
                "-m",
                "companion",
                "run",
                "--mission",
                "realistic",
                "--drone",
                str(drone),
                "--autopilot",
                f"udpin://127.0.0.1:{client_ports[drone - 1]}",
                "--key",
                str(key_file),
                "--socket-dir",
                str(sockets),
                "--log",
                str(tmp / f"g{drone}.jsonl"),
            ]
            for ov in overrides:
                cmd += ["--set", ov]
            procs.append(
                await asyncio.create_subprocess_exec(*cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            )
        adapter = AutopilotAdapter(f"udpin://127.0.0.1:{client_ports[2]}")
        stop = asyncio.Event()
        base_sent: list[float] = []
        try:
            await adapter.connect(timeout_s=15.0)
            for drone in (1, 2):
                await wait_state(socket_path(sockets, drone), drone, "IDLE", 30.0)
            for drone in (1, 2):
                await asyncio.to_thread(send_command, socket_path(sockets, drone), "start", drone)
            await adapter.wait_healthy(20.0)
            await adapter.arm()
            await adapter.takeoff()
            await adapter.wait_until(
                lambda: fleet.vehicle(3).truth().relative_altitude_m > 2.0, 20.0, "baseline up"
            )
            await adapter.start_offboard((0.0, 0.0, 0.0), 0.0)
            for drone in (1, 2):
                await wait_state(socket_path(sockets, drone), drone, "PROTECT", 60.0)
            await asyncio.sleep(2.0)  # OFFBOARD entered, orbit under way
            base_task = asyncio.create_task(baseline(adapter, rate_hz, stop, base_sent))
            for r in receipts.values():
                r.times.clear()
            window["start"] = time.monotonic()
            window["wall_start"] = time.time()
            cpu0 = [_cpu_s(p.pid) for p in procs]
            await asyncio.sleep(seconds)
            cpu1 = [_cpu_s(p.pid) for p in procs]
            window["end"] = time.monotonic()
            window["wall_end"] = time.time()
            stop.set()
            await base_task
            for drone in (1, 2):
                await asyncio.to_thread(send_command, socket_path(sockets, drone), "abort", drone)
            await asyncio.wait_for(asyncio.gather(*(p.wait() for p in procs)), 40.0)
        finally:
            for p in procs:
                if p.returncode is None:
                    p.terminate()
                    await p.wait()
            await adapter.close()
            await world.stop()
    span = window["end"] - window["start"]
    out: dict = {"rate_hz": rate_hz, "window_s": round(span, 2), "services": {}}
    base_sent_in = [t for t in base_sent if t >= window["start"]]
    base = latencies_ms(base_sent_in, receipts[3].times)
    out["baseline_setpoint_to_mock_ms"] = {"p50": _pct(base, 50), "p99": _pct(base, 99), "n": len(base)}
    period = 1.0 / rate_hz
    for drone in (1, 2):
        lat = latencies_ms(range_sent[drone], receipts[drone].times)
        records = [
            r
            for r in map(json.loads, (tmp / f"g{drone}.jsonl").read_text().splitlines())
            if r.get("type") == "tick"
            and r.get("state") == "PROTECT"
            and window["wall_start"] <= r["t_s"] <= window["wall_end"]
        ]
        ticks = [r["t_s"] for r in records]
        inside = [r["range_to_setpoint_ms"] for r in records if r.get("range_to_setpoint_ms") is not None]
        tick_ms = [r["tick_duration_ms"] for r in records]
        intervals = np.diff(ticks)
        out["services"][drone] = {
            "range_to_setpoint_ms": {
                "p50": _pct(lat, 50),
                "p99": _pct(lat, 99),
                "n": len(lat),
                "ranges_sent": len(range_sent[drone]),
            },
            "loop_rate_hz": (len(ticks) - 1) / (ticks[-1] - ticks[0]) if len(ticks) > 1 else float("nan"),
            "intervals_off_by_more_than_1pct": float(np.mean(np.abs(intervals - period) > 0.01 * period))
            if len(intervals)
            else float("nan"),
            "interval_p99_ms": _pct(list(intervals * 1e3), 99),
            "in_service_range_to_setpoint_ms": {"p50": _pct(inside, 50), "p99": _pct(inside, 99)},
            "tick_duration_ms": {"p50": _pct(tick_ms, 50), "p99": _pct(tick_ms, 99)},
            "cpu_percent_of_one_core": 100.0 * (cpu1[drone - 1] - cpu0[drone - 1]) / span,
            "exit_code": procs[drone - 1].returncode,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = asyncio.run(run(args.seconds, args.rate))
    if args.json:
        print(json.dumps(result, indent=2))
        return
    b = result["baseline_setpoint_to_mock_ms"]
    print(
        f"bench_service: {result['window_s']} s window, mission rate {result['rate_hz']:g} Hz, "
        f"2 services + 2 mocks (+1 baseline mock), {os.cpu_count()} cores"
    )
    print(
        f"  MAVSDK-only baseline, setpoint call -> mock receipt: p50 {b['p50']:.3f} ms, "
        f"p99 {b['p99']:.3f} ms (n={b['n']})"
    )
    for drone, s in result["services"].items():
        r, inside, tick = (
            s["range_to_setpoint_ms"],
            s["in_service_range_to_setpoint_ms"],
            s["tick_duration_ms"],
        )
        rate_error_pct = 100 * (s["loop_rate_hz"] / result["rate_hz"] - 1)
        print(
            f"  guardian {drone}: range datagram -> setpoint at the mock: p50 {r['p50']:.3f} ms, "
            f"p99 {r['p99']:.3f} ms (n={r['n']} of {r['ranges_sent']} ranges; "
            f"p99 / baseline p99 = {r['p99'] / b['p99']:.2f})"
        )
        print(
            f"    inside the service (datagram received -> setpoint call returned): "
            f"p50 {inside['p50']:.3f} ms, p99 {inside['p99']:.3f} ms; "
            f"tick p50 {tick['p50']:.3f} ms, p99 {tick['p99']:.3f} ms"
        )
        print(
            f"    loop {s['loop_rate_hz']:.2f} Hz ({rate_error_pct:+.2f} % of the mission rate); "
            f"{100 * s['intervals_off_by_more_than_1pct']:.1f} % of tick intervals > 1 % off the period "
            f"(interval p99 {s['interval_p99_ms']:.2f} ms); "
            f"CPU {s['cpu_percent_of_one_core']:.1f} % of one core; exit {s['exit_code']}"
        )


if __name__ == "__main__":
    main()
