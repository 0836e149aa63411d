"""Service latency and loop rate: two `guardian run` processes, two mock vehicles, one scripted world.

Measures, in one run:
* range datagram in -> velocity setpoint on the wire (the headline figure): both ends are kernel receive
  timestamps (SIOCGSTAMPNS, CLOCK_REALTIME; ``companion.links.kernel_time``): the RANGE's on the service's
  range socket (flight log ``range_kernel_t_s``) and the SET_POSITION_TARGET_LOCAL_NED's on the mock's
  socket. On loopback the kernel stamps a datagram inside the sender's ``sendto``, so the second stamp is
  the moment the setpoint was on the wire, before the mock (a busy process here) got round to reading it.
  One figure per tick that consumed a fresh range and sent a setpoint: the first *new* setpoint (velocity
  differing from the previous one received; MAVSDK's own 20 Hz re-sends repeat the last value) after it.
  The match is by time: in a stall longer than a period an older tick's late setpoint can be taken for
  this one's (rare; it shows as a negative call -> wire stage).
* where that time goes, per stage, from the service's own marks in the flight log (``stages_ms``): kernel
  receive -> ``datagram_received``; -> the tick starts (HMAC + validation, then the tick runs in that
  callback); inputs (telemetry, links, range check and pairing); ``core_step``; decide (estimator health,
  facts, state machine); the MAVSDK setpoint call; call returned -> on the wire (MAVSDK 4 only queues the
  message: its sender thread sends it); and, not Guardian's, wire -> the mock's user-space receipt. Means
  add up to the mean total; p50/p99 per stage are printed too.
* the earlier figure, kept alongside: the world's monotonic stamp just after its ``sendto`` -> the mock's
  user-space receipt. It also counts the mock's own scheduling delay (the mock, the world and the baseline
  share one busy process), and a world stamp taken late (its process preempted after ``sendto``) shifts it.
* the loop rate each service achieved (its flight log's tick times while in PROTECT) against the mission
  rate, the share of tick intervals more than 1 % off the period and |interval - period| p50/p99, next to
  the same figures for the range feed the service ticks on (the world's send times): a service that ticks
  on range arrival cannot be steadier than its feed;
* CPU per service process (user + system time from /proc over the window, as % of one core);
* the MAVSDK-only baseline, in the same run and on the same loop: an adapter in this process streaming
  setpoints at the mission rate to a third mock vehicle, setpoint call -> on the wire (kernel stamp) and
  -> mock receipt (user space, the earlier baseline).

``--nice N`` runs the two services at niceness N (a negative N needs CAP_SYS_NICE; a unit's ``Nice=``
would set it): the mocks and the world stay at the default; it gained nothing (docs/performance.md), so
the deploy unit does not set it. ``--realtime-priority N`` runs the services under
SCHED_FIFO N, or SCHED_RR N with ``--realtime-policy rr`` (needs CAP_SYS_NICE), set before the exec as
systemd does: ``--realtime-priority 10 --realtime-policy rr`` is the deployed configuration (the unit's
``CPUSchedulingPolicy=rr``, ``CPUSchedulingPriority=10``; docs/deploy.md, "Real-time scheduling"), and
no flag is what ``guardian run`` started by hand gets. The mocks and the world stay at the default
(PX4 runs on its own flight controller). ``--repeat K`` runs K times and prints the medians;
``--alternate`` alternates runs with and without ``--nice`` / ``--realtime-priority`` and prints both
medians.

Usage: ``python benchmarks/bench_service.py [--seconds 20] [--rate 50] [--repeat 1] [--nice N]
[--realtime-priority N [--realtime-policy fifo|rr]] [--alternate] [--json]``. Prints the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.flight.autopilot import AutopilotAdapter
from companion.flight.frames import MissionFrame
from companion.links import LinkKeys
from companion.links.kernel_time import kernel_receive_wall_s
from companion.links.operator_socket import OperatorError, send_command, socket_path
from companion.mission import load_mission
from sitl.mock_autopilot import GeodeticPoint, MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports
from sitl.world.scripted import GuardianSlot, ScriptedWorld

OVERRIDES = [
    'mission.engagement="auto"',
    "flight.takeoff_altitude_m=3.0",
    'flight.abort_action="land"',
    "control.height_above_target1_m=4.0",
    "control.r1_m=4.0",
    "safety.altitude_floor_m=2.0",
    "target1.speed_m_s=0.0",
]


REALTIME_POLICIES = {"fifo": os.SCHED_FIFO, "rr": os.SCHED_RR}


def service_scheduling(realtime_priority: int | None, nice: int | None, realtime_policy: str = "fifo"):
    """preexec_fn (or None): the service process (and every thread it starts, MAVSDK's too) under SCHED_FIFO
    or SCHED_RR (``realtime_policy``) ``realtime_priority``, as the deploy unit's ``CPUSchedulingPolicy=``
    and ``CPUSchedulingPriority=`` set it before the exec, and/or at niceness ``nice`` (``Nice=``)."""
    if realtime_priority is None and nice is None:
        return None

    def apply() -> None:
        if nice is not None:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        if realtime_priority is not None:
            os.sched_setscheduler(0, REALTIME_POLICIES[realtime_policy], os.sched_param(realtime_priority))

    return apply


def check_scheduling_allowed(realtime_priority: int | None, nice: int | None, realtime_policy: str) -> None:
    try:
        preexec = service_scheduling(realtime_priority, nice, realtime_policy)
        subprocess.run([sys.executable, "-c", "pass"], check=True, preexec_fn=preexec)
    except (OSError, subprocess.SubprocessError) as error:
        raise SystemExit(
            f"bench: --realtime-priority {realtime_priority} / --nice {nice}: cannot start a process so "
            f"here ({error}); SCHED_FIFO / SCHED_RR and a negative niceness need CAP_SYS_NICE (or "
            "RLIMIT_RTPRIO / RLIMIT_NICE); priorities are 1..99, niceness -20..19"
        ) from None


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


class Receipts:
    """New-setpoint receipts per vehicle (value changed since the previous receipt): the mock's user-space
    receipt (monotonic) and, with ``fd``, the kernel's receive timestamp of that datagram on the mock's
    socket (wall clock): the moment the setpoint was on loopback, before any scheduling of the mock."""

    def __init__(self, fd: int | None = None) -> None:
        self.fd = fd
        self.times: list[float] = []
        self.wire_wall_s: list[float] = []
        self._last: tuple[float, float, float] | None = None
        if fd is not None:
            kernel_receive_wall_s(fd)  # turn receive stamping on for this socket

    def hook(self, msg, monotonic_s: float) -> None:
        value = (round(msg.vx, 6), round(msg.vy, 6), round(msg.vz, 6))
        if value != self._last:
            self.times.append(monotonic_s)
            if self.fd is not None:
                # asyncio read exactly this datagram just before calling the protocol (one per read)
                self.wire_wall_s.append(kernel_receive_wall_s(self.fd))
        self._last = value

    def clear(self) -> None:
        self.times.clear()
        self.wire_wall_s.clear()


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


async def baseline(
    adapter: AutopilotAdapter, rate_hz: float, stop: asyncio.Event, sent: list[float], sent_wall: list[float]
) -> None:
    period = 1.0 / rate_hz
    k = 0
    next_s = time.monotonic()
    while not stop.is_set():
        k += 1
        t = time.monotonic()
        sent.append(t)
        sent_wall.append(time.time())
        await adapter.set_velocity_ned((0.2 * np.sin(k / 20), 0.2 * np.cos(k / 20), 0.0), 0.0)
        next_s += period
        await asyncio.sleep(max(0.0, next_s - time.monotonic()))


async def run(
    seconds: float,
    rate_hz: float,
    realtime_priority: int | None = None,
    nice: int | None = None,
    realtime_policy: str = "fifo",
) -> dict:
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
    receipts: dict[int, Receipts] = {}
    window: dict[str, float] = {}

    def on_range(drone: int, t: float) -> None:
        if "start" in window and "end" not in window:
            range_sent[drone].append(t)

    async with MockFleet(configs) as fleet:
        for sid in (1, 2, 3):
            # the mock's UDP socket (bench-only reach into the endpoint): its kernel receive timestamps
            sock = fleet.vehicle(sid).endpoint._transport.get_extra_info("socket")
            receipts[sid] = Receipts(sock.fileno())
            fleet.vehicle(sid).setpoint_receipt_hook = receipts[sid].hook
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
                await asyncio.create_subprocess_exec(
                    *cmd,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    preexec_fn=service_scheduling(realtime_priority, nice, realtime_policy),
                )
            )
        adapter = AutopilotAdapter(f"udpin://127.0.0.1:{client_ports[2]}")
        stop = asyncio.Event()
        base_sent: list[float] = []
        base_sent_wall: list[float] = []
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
            base_task = asyncio.create_task(baseline(adapter, rate_hz, stop, base_sent, base_sent_wall))
            for r in receipts.values():
                r.clear()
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
    mono_to_wall_s = time.time() - time.monotonic()  # both clocks tick alike over a run
    out: dict = {
        "rate_hz": rate_hz,
        "window_s": round(span, 2),
        "realtime_priority": realtime_priority,
        "realtime_policy": realtime_policy if realtime_priority is not None else None,
        "nice": nice,
        "services": {},
    }
    n_base = bisect.bisect_left(base_sent, window["start"])
    base = latencies_ms(base_sent[n_base:], receipts[3].times)
    base_wire = latencies_ms(base_sent_wall[n_base:], receipts[3].wire_wall_s)
    out["baseline_setpoint_to_mock_ms"] = {"p50": _pct(base, 50), "p99": _pct(base, 99), "n": len(base)}
    out["baseline_setpoint_to_wire_ms"] = {
        "p50": _pct(base_wire, 50),
        "p99": _pct(base_wire, 99),
        "n": len(base_wire),
    }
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
        feed_intervals = np.diff(range_sent[drone])
        out["services"][drone] = {
            "range_to_setpoint_ms": {
                "p50": _pct(lat, 50),
                "p99": _pct(lat, 99),
                "n": len(lat),
                "ranges_sent": len(range_sent[drone]),
            },
            **wire_figures(records, receipts[drone], mono_to_wall_s),
            "loop_rate_hz": (len(ticks) - 1) / (ticks[-1] - ticks[0]) if len(ticks) > 1 else float("nan"),
            "intervals_off_by_more_than_1pct": float(np.mean(np.abs(intervals - period) > 0.01 * period))
            if len(intervals)
            else float("nan"),
            "interval_p99_ms": _pct(list(intervals * 1e3), 99),
            "interval_abs_error_ms": {
                "p50": _pct(list(np.abs(intervals - period) * 1e3), 50),
                "p99": _pct(list(np.abs(intervals - period) * 1e3), 99),
            },
            "range_feed_rate_hz": (len(feed_intervals)) / (range_sent[drone][-1] - range_sent[drone][0])
            if len(feed_intervals)
            else float("nan"),
            "range_feed_intervals_off_by_more_than_1pct": float(
                np.mean(np.abs(feed_intervals - period) > 0.01 * period)
            )
            if len(feed_intervals)
            else float("nan"),
            "range_feed_interval_abs_error_ms": {
                "p50": _pct(list(np.abs(feed_intervals - period) * 1e3), 50),
                "p99": _pct(list(np.abs(feed_intervals - period) * 1e3), 99),
            },
            "in_service_range_to_setpoint_ms": {"p50": _pct(inside, 50), "p99": _pct(inside, 99)},
            "tick_duration_ms": {"p50": _pct(tick_ms, 50), "p99": _pct(tick_ms, 99)},
            "cpu_percent_of_one_core": 100.0 * (cpu1[drone - 1] - cpu0[drone - 1]) / span,
            "exit_code": procs[drone - 1].returncode,
        }
    return out


STAGES = (
    ("kernel -> read", "the range datagram's kernel receive -> the service's datagram_received"),
    ("wake", "datagram_received -> the tick starts"),
    ("inputs", "telemetry, links, range check and pairing"),
    ("core", "core_step"),
    ("decide", "estimator health, facts, state machine"),
    ("setpoint_call", "VehicleCommander.apply: the MAVSDK set_velocity_ned call returned"),
    ("call -> wire", "call returned -> the datagram on loopback (MAVSDK's sender thread; < 0: sent first)"),
    ("wire -> mock", "on loopback -> the mock's user-space receipt (the mock's scheduling, not Guardian's)"),
)


def wire_figures(records: list[dict], receipts: Receipts, mono_to_wall_s: float) -> dict:
    """Range datagram in -> velocity setpoint on the wire, both ends kernel receive timestamps (wall clock):
    the range's on the service's socket (flight log ``range_kernel_t_s``), the setpoint's on the mock's. One
    figure per tick that consumed a fresh range and sent a setpoint: the first new setpoint on the wire after
    that range and before the next tick's range. With it, p50/p99 (ms) of each stage of that path (the
    service's own marks, flight log ``stages_ms``, between the two kernel stamps)."""
    per: dict[str, list[float]] = {name: [] for name, _ in STAGES}
    total: list[float] = []
    mock_user_wall = [t + mono_to_wall_s for t in receipts.times]
    stamped = [r for r in records if r.get("range_kernel_t_s") is not None and r.get("stages_ms")]
    wire_s = receipts.wire_wall_s
    for k, r in enumerate(stamped):
        kernel_in = r["range_kernel_t_s"]
        limit = stamped[k + 1]["range_kernel_t_s"] if k + 1 < len(stamped) else math.inf
        j = bisect.bisect_right(wire_s, kernel_in)
        if j >= len(wire_s) or wire_s[j] >= limit or r.get("setpoint_sent_t_s") is None:
            continue
        total.append((wire_s[j] - kernel_in) * 1e3)
        per["kernel -> read"].append((r["range_received_t_s"] - kernel_in) * 1e3)
        for name in ("wake", "inputs", "core", "decide", "setpoint_call"):
            per[name].append(r["stages_ms"][name])
        per["call -> wire"].append((wire_s[j] - r["setpoint_sent_t_s"]) * 1e3)
        per["wire -> mock"].append((mock_user_wall[j] - wire_s[j]) * 1e3)
    return {
        "range_to_wire_ms": {
            "mean": statistics.fmean(total) if total else math.nan,
            "p50": _pct(total, 50),
            "p99": _pct(total, 99),
            "n": len(total),
        },
        "stages_ms": {
            name: {"mean": statistics.fmean(v) if v else math.nan, "p50": _pct(v, 50), "p99": _pct(v, 99)}
            for name, v in per.items()
        },
    }


def _policy_name(priority: int | None, realtime_policy: str | None) -> str:
    return "SCHED_OTHER" if priority is None else f"SCHED_{(realtime_policy or 'fifo').upper()} {priority}"


def print_run(result: dict) -> None:
    b, bw = result["baseline_setpoint_to_mock_ms"], result["baseline_setpoint_to_wire_ms"]
    priority, nice = result["realtime_priority"], result.get("nice")
    policy = _policy_name(priority, result.get("realtime_policy"))
    policy += ", nice 0 (default)" if nice is None else f", nice {nice}"
    print(
        f"bench_service: {result['window_s']} s window, mission rate {result['rate_hz']:g} Hz, "
        f"2 services + 2 mocks (+1 baseline mock), {os.cpu_count()} cores; services scheduled {policy}"
    )
    print(
        f"  MAVSDK-only baseline, setpoint call -> on the wire: p50 {bw['p50']:.3f} ms, "
        f"p99 {bw['p99']:.3f} ms; "
        f"-> mock receipt: p50 {b['p50']:.3f} ms, p99 {b['p99']:.3f} ms (n={b['n']})"
    )
    for drone, s in result["services"].items():
        r, w, inside, tick = (
            s["range_to_setpoint_ms"],
            s["range_to_wire_ms"],
            s["in_service_range_to_setpoint_ms"],
            s["tick_duration_ms"],
        )
        rate_error_pct = 100 * (s["loop_rate_hz"] / result["rate_hz"] - 1)
        print(
            f"  guardian {drone}: range datagram -> setpoint on the wire: p50 {w['p50']:.3f} ms, "
            f"p99 {w['p99']:.3f} ms (n={w['n']} of {r['ranges_sent']} ranges; "
            f"p99 / baseline wire p99 = {w['p99'] / bw['p99']:.2f})"
        )
        print(
            f"    -> setpoint at the mock (user space, the earlier figure): p50 {r['p50']:.3f} ms, "
            f"p99 {r['p99']:.3f} ms (n={r['n']}; p99 / baseline p99 = {r['p99'] / b['p99']:.2f})"
        )
        print(
            f"    inside the service (datagram received -> setpoint call returned): "
            f"p50 {inside['p50']:.3f} ms, p99 {inside['p99']:.3f} ms; "
            f"tick p50 {tick['p50']:.3f} ms, p99 {tick['p99']:.3f} ms"
        )
        stages = "; ".join(
            f"{name} {v['mean']:.3f}/{v['p50']:.3f}/{v['p99']:.3f}" for name, v in s["stages_ms"].items()
        )
        print(f"    stages mean/p50/p99 ms (the means add up to the mean {w['mean']:.3f} ms): {stages}")
        print(
            f"    loop {s['loop_rate_hz']:.2f} Hz ({rate_error_pct:+.2f} % of the mission rate); "
            f"{100 * s['intervals_off_by_more_than_1pct']:.1f} % of tick intervals > 1 % off the period "
            f"(|interval - period| p50 {s['interval_abs_error_ms']['p50']:.2f} ms, "
            f"p99 {s['interval_abs_error_ms']['p99']:.2f} ms; interval p99 {s['interval_p99_ms']:.2f} ms); "
            f"CPU {s['cpu_percent_of_one_core']:.1f} % of one core; exit {s['exit_code']}"
        )
        print(
            f"    range feed it ticks on: {s['range_feed_rate_hz']:.2f} Hz, "
            f"{100 * s['range_feed_intervals_off_by_more_than_1pct']:.1f} % of send intervals > 1 % off "
            f"(|interval - period| p50 {s['range_feed_interval_abs_error_ms']['p50']:.2f} ms, "
            f"p99 {s['range_feed_interval_abs_error_ms']['p99']:.2f} ms)"
        )


def summary(results: list[dict]) -> dict[str, float]:
    """Medians over repeated runs of the headline figures (both guardians pooled per run: their mean)."""

    def med(get) -> float:
        return statistics.median(get(r) for r in results)

    def both(r: dict, get) -> float:
        return statistics.mean(get(s) for s in r["services"].values())

    return {
        "runs": len(results),
        "range_to_wire_p50_ms": med(lambda r: both(r, lambda s: s["range_to_wire_ms"]["p50"])),
        "range_to_wire_p99_ms": med(lambda r: both(r, lambda s: s["range_to_wire_ms"]["p99"])),
        "range_to_mock_p50_ms": med(lambda r: both(r, lambda s: s["range_to_setpoint_ms"]["p50"])),
        "range_to_mock_p99_ms": med(lambda r: both(r, lambda s: s["range_to_setpoint_ms"]["p99"])),
        "baseline_wire_p50_ms": med(lambda r: r["baseline_setpoint_to_wire_ms"]["p50"]),
        "baseline_wire_p99_ms": med(lambda r: r["baseline_setpoint_to_wire_ms"]["p99"]),
        "baseline_mock_p50_ms": med(lambda r: r["baseline_setpoint_to_mock_ms"]["p50"]),
        "baseline_mock_p99_ms": med(lambda r: r["baseline_setpoint_to_mock_ms"]["p99"]),
        "loop_rate_hz": med(lambda r: both(r, lambda s: s["loop_rate_hz"])),
        "cpu_percent_of_one_core": med(lambda r: both(r, lambda s: s["cpu_percent_of_one_core"])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--repeat", type=int, default=1, help="runs; with > 1 also prints the medians")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        metavar="N",
        help="run the two services under SCHED_FIFO priority N (needs CAP_SYS_NICE): how much of the tail "
        "is other load on the machine",
    )
    parser.add_argument(
        "--realtime-policy",
        choices=sorted(REALTIME_POLICIES),
        default="fifo",
        help="with --realtime-priority: SCHED_FIFO (default) or SCHED_RR; the deploy unit sets rr 10",
    )
    parser.add_argument(
        "--nice",
        type=int,
        metavar="N",
        help="run the two services at niceness N (a negative N needs CAP_SYS_NICE)",
    )
    parser.add_argument(
        "--alternate",
        action="store_true",
        help="with --nice / --realtime-priority: alternate runs with and without them (--repeat each) and "
        "print the medians of both, so a burst of load on the machine hits both alike",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.realtime_priority is not None or args.nice is not None:
        check_scheduling_allowed(args.realtime_priority, args.nice, args.realtime_policy)
    configs = [(args.realtime_priority, args.nice, args.realtime_policy)]
    if args.alternate:
        configs = [(None, None, "fifo"), *configs]
    results: dict[tuple, list[dict]] = {config: [] for config in configs}
    for _ in range(args.repeat):
        for config in configs:
            results[config].append(asyncio.run(run(args.seconds, args.rate, *config)))
    if args.json:
        print(json.dumps([{"runs": r, "median": summary(r)} for r in results.values()], indent=2))
        return
    for runs in results.values():
        for result in runs:
            print_run(result)
    for (priority, nice, realtime_policy), runs in results.items():
        if len(runs) < 2 and len(results) < 2:
            continue
        m = summary(runs)
        print(
            f"services {_policy_name(priority, realtime_policy)}, nice {nice or 0}: "
            f"median of {m['runs']} runs (guardians averaged per run): range -> wire "
            f"p50 {m['range_to_wire_p50_ms']:.3f} ms, p99 {m['range_to_wire_p99_ms']:.3f} ms; "
            f"baseline call -> wire p50 {m['baseline_wire_p50_ms']:.3f} ms, "
            f"p99 {m['baseline_wire_p99_ms']:.3f} ms; "
            f"range -> mock p50 {m['range_to_mock_p50_ms']:.3f} ms, p99 {m['range_to_mock_p99_ms']:.3f} ms; "
            f"baseline call -> mock p50 {m['baseline_mock_p50_ms']:.3f} ms, "
            f"p99 {m['baseline_mock_p99_ms']:.3f} ms; loop {m['loop_rate_hz']:.2f} Hz; "
            f"CPU {m['cpu_percent_of_one_core']:.1f} % of one core per service"
        )


if __name__ == "__main__":
    main()
