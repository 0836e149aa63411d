"""Mock autopilot figures: setpoint latency, CPU per vehicle and telemetry rates; MAVSDK's speed-factor limit.

    .venv/bin/python benchmarks/bench_mock.py [--section load] [--seconds 10] [--counts 1,2,8]
    .venv/bin/python benchmarks/bench_mock.py --section speed-limit [--factors 1,2,4,6,8,10,12,16,24]

``load`` (the default): setpoint call -> mock receipt latency at 50 Hz, CPU share per vehicle, achieved
telemetry rates, for 1, 2 and 8 vehicles in one mock process. The mock fleet runs in a child process (so
its CPU use is its own); this process runs one MAVSDK 4 client per vehicle, each calling
``offboard.set_velocity_ned`` at 50 Hz with a sequence number encoded in the velocity. The child stamps
each setpoint's arrival with CLOCK_MONOTONIC (shared by both processes) and reports, at the end, the
arrival times, its CPU time and the telemetry it sent in the window.

``speed-limit``: up to which clock speed factor (``--speed``) does a MAVSDK 4 client still fly the mock
correctly? For each factor: connect, wait for health, arm, take off, OFFBOARD at 1 m/s north for 4 s of
vehicle time (first with the client streaming at 50 Hz of real time, then with only MAVSDK's own 20 Hz
re-send), stop offboard, land, wait for the auto-disarm. Prints, per factor, whether each step worked
(``reached``), the real time it took, the achieved telemetry rates in vehicle time, and whether OFFBOARD
was left for a failsafe.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SEQ_SCALE = 1e-4  # velocity north = seq * SEQ_SCALE m/s (tiny, unique per call)
WARMUP_S = 3.0


# ----- child: the mock fleet --------------------------------------------------------------------
async def child(count: int, ports: list[int], seconds: float, out_path: str) -> None:
    from sitl.mock_autopilot import MockFleet, VehicleConfig
    from sitl.mock_autopilot.endpoint import LinkStats
    from sitl.mock_autopilot.telemetry import DEFAULT_RATES_HZ

    configs = [VehicleConfig(instance=i, bind_port=0, remote_port=ports[i]) for i in range(count)]
    fleet = MockFleet(configs)
    receipts: dict[int, dict[int, float]] = {c.system_id: {} for c in configs}

    def hook_for(system_id: int):
        def hook(msg, monotonic: float) -> None:
            seq = round(msg.vx / SEQ_SCALE)
            receipts[system_id].setdefault(seq, monotonic)

        return hook

    for v in fleet.vehicles:
        v.setpoint_receipt_hook = hook_for(v.system_id)
    await fleet.start()
    print("ready", flush=True)
    await asyncio.sleep(WARMUP_S)
    for v in fleet.vehicles:  # count from here: rate = (n - 1) / (last - first send) per message
        v.endpoint.stats = LinkStats()
    cpu0, wall0 = time.process_time(), time.monotonic()
    await asyncio.sleep(seconds)
    cpu1, wall1 = time.process_time(), time.monotonic()
    stats = [v.endpoint.stats for v in fleet.vehicles]
    await fleet.stop()
    window = wall1 - wall0
    rates = {
        str(message_id): [
            (st.sent[message_id] - 1) / (st.last_sent_s[message_id] - st.first_sent_s[message_id])
            for st in stats
        ]
        for message_id in DEFAULT_RATES_HZ
    }
    Path(out_path).write_text(json.dumps({
        "receipts": {str(k): {str(s): t for s, t in v.items()} for k, v in receipts.items()},
        "cpu_share": (cpu1 - cpu0) / window,
        "rates": rates,
        "nominal": {str(k): r for k, r in DEFAULT_RATES_HZ.items()},
    }))


# ----- parent: MAVSDK clients -------------------------------------------------------------------
async def client_stream(port: int, seconds: float, calls: dict[int, float], seen: dict[str, float]) -> None:
    """Stream setpoints at 50 Hz; count ATTITUDE and LOCAL_POSITION_NED updates MAVSDK delivers."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as drone:
        await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await drone.first_autopilot(timeout_s=15)
        assert system is not None, "no autopilot"
        offboard, telemetry = OffboardAsync(system), TelemetryAsync(system)
        counting = {"ATTITUDE": 0, "LOCAL_POSITION_NED": 0}

        async def count(name: str, stream) -> None:
            async for _ in stream:
                counting[name] += 1

        counters = [
            asyncio.create_task(count("ATTITUDE", telemetry.subscribe_attitude_euler())),
            asyncio.create_task(count("LOCAL_POSITION_NED", telemetry.subscribe_position_velocity_ned())),
        ]
        await asyncio.sleep(WARMUP_S)
        seq, period = 1, 1.0 / 50.0
        start = next_at = time.monotonic()
        before = dict(counting)
        end = next_at + seconds
        while time.monotonic() < end:
            calls[seq] = time.monotonic()
            await offboard.set_velocity_ned(VelocityNedYaw(seq * SEQ_SCALE, 0.0, 0.0, 0.0))
            seq += 1
            next_at += period
            await asyncio.sleep(max(0.0, next_at - time.monotonic()))
        elapsed = time.monotonic() - start
        seen.update({k: (counting[k] - before[k]) / elapsed for k in counting})
        for task in counters:
            task.cancel()


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


async def run(count: int, seconds: float) -> dict:
    from sitl.mock_autopilot.testing import free_udp_ports

    ports = free_udp_ports(count)
    with tempfile.TemporaryDirectory() as tmp:
        out_path = os.path.join(tmp, "child.json")
        proc = await asyncio.create_subprocess_exec(
            sys.executable, __file__, "--child", str(count), "--ports", ",".join(map(str, ports)),
            "--seconds", str(seconds + 1.0), "--out", out_path,
            stdout=subprocess.PIPE,
        )
        assert (await proc.stdout.readline()).strip() == b"ready"
        calls = [{} for _ in range(count)]
        seen = [{} for _ in range(count)]
        await asyncio.gather(
            *(client_stream(p, seconds, c, s) for p, c, s in zip(ports, calls, seen, strict=True))
        )
        await proc.wait()
        result = json.loads(Path(out_path).read_text())
    latencies, lost = [], 0
    for i, sent in enumerate(calls):
        got = result["receipts"][str(i + 1)]
        for seq, t_call in sent.items():
            t_recv = got.get(str(seq))
            if t_recv is None:
                lost += 1
            else:
                latencies.append((t_recv - t_call) * 1000.0)
    worst_rate_error = 0.0
    for message_id, per_vehicle in result["rates"].items():
        nominal = result["nominal"][message_id]
        for rate in per_vehicle:
            worst_rate_error = max(worst_rate_error, abs(rate - nominal) / nominal)
    return {"count": count, "latencies_ms": latencies, "lost": lost, "calls": sum(map(len, calls)),
            "cpu_share": result["cpu_share"], "rates": result["rates"], "nominal": result["nominal"],
            "worst_rate_error": worst_rate_error, "client_rates": seen}


async def parent(counts: list[int], seconds: float) -> None:
    from sitl.mock_autopilot import mavlink2 as m

    prefix = "MAVLINK_MSG_ID_"
    names = {str(getattr(m, n)): n[len(prefix):] for n in dir(m) if n.startswith(prefix)}
    baseline = None
    print(f"setpoints at 50 Hz per vehicle for {seconds:.0f} s; one mock process; MAVSDK clients in another")
    for count in counts:
        r = await run(count, seconds)
        lat = r["latencies_ms"]
        median, p99 = statistics.median(lat), percentile(lat, 0.99)
        baseline = baseline or median
        cpu = 100 * r["cpu_share"]
        print(
            f"vehicles={count}: setpoint->receipt median {median:.2f} ms, p99 {p99:.2f} ms, "
            f"max {max(lat):.2f} ms (median x{median / baseline:.2f} of 1 vehicle), "
            f"lost {r['lost']}/{r['calls']}; mock CPU {cpu:.1f} % of a core = {cpu / count:.1f} % per vehicle"
        )
        for message_id, per_vehicle in r["rates"].items():
            nominal = r["nominal"][message_id]
            print(f"    {names.get(message_id, message_id):22s} nominal {nominal:5.1f} Hz  achieved "
                  f"min {min(per_vehicle):6.2f} max {max(per_vehicle):6.2f} Hz")
        for name in ("ATTITUDE", "LOCAL_POSITION_NED"):
            got = [c[name] for c in r["client_rates"]]
            print(f"    as MAVSDK delivers {name:18s} min {min(got):6.2f} max {max(got):6.2f} Hz")
        verdict = "OK" if r["worst_rate_error"] <= 0.05 else "FAILS"
        print(f"    worst telemetry rate error {100 * r['worst_rate_error']:.1f} % (limit 5 %): {verdict}")


# ----- section speed-limit ----------------------------------------------------------------------
SPEED_LIMIT_RATES = ("ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT")  # telemetry rates printed, vehicle time


async def speed_limit_flight(speed: float, app_stream: bool) -> dict[str, object]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from sitl.mock_autopilot import FlightMode, MockFleet
    from sitl.mock_autopilot.testing import loopback_configs

    (config, port), = loopback_configs(1)
    out: dict[str, object] = {"speed": speed, "app_stream": app_stream}
    started = time.monotonic()
    async with MockFleet([config], speed=speed) as fleet:
        vehicle = fleet.vehicles[0]
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as drone:
            await drone.add_any_connection(f"udpin://0.0.0.0:{port}")
            system = await drone.first_autopilot(timeout_s=10)
            action, offboard, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
            step = "health"
            try:
                deadline = time.monotonic() + 10
                while not (await tel.health()).is_armable:
                    if time.monotonic() > deadline:
                        raise TimeoutError("never armable")
                    await asyncio.sleep(0.02)
                step = "arm"
                await action.arm()
                step = "takeoff"
                await action.takeoff()
                await fleet.wait_until(lambda: vehicle.truth().mode is FlightMode.HOLD, 30, "takeoff")
                step = "offboard start"
                await offboard.set_velocity_ned(VelocityNedYaw(0, 0, 0, 0))
                await offboard.start()
                step = "offboard flight"
                t0 = fleet.clock.now_s()
                north0 = vehicle.truth().position_ned_m[0]
                await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0, 0, 0))
                while fleet.clock.now_s() - t0 < 4.0:
                    if app_stream:
                        await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0, 0, 0))
                    await asyncio.sleep(0.02)
                    if vehicle.truth().mode is not FlightMode.OFFBOARD:
                        raise RuntimeError(f"left OFFBOARD: {vehicle.events[-1].text}")
                out["north_m"] = round(vehicle.truth().position_ned_m[0] - north0, 2)
                step = "offboard stop"
                await offboard.stop()
                step = "land"
                await action.land()
                await fleet.wait_until(lambda: not vehicle.truth().armed, 60, "disarm")
                step = "done"
            except Exception as error:  # the figure to report is which step broke
                out["error"] = f"{type(error).__name__}: {error}"
            out["reached"] = step
        stats = vehicle.endpoint.stats
        from sitl.mock_autopilot import mavlink2 as m

        for name in SPEED_LIMIT_RATES:
            message_id = getattr(m, f"MAVLINK_MSG_ID_{name}")
            first, last = stats.first_sent_s.get(message_id), stats.last_sent_s.get(message_id)
            if first is not None and last is not None and last > first:
                out[f"{name}_hz"] = round((stats.sent[message_id] - 1) / (last - first), 1)
    out["real_s"] = round(time.monotonic() - started, 1)
    return out


async def speed_limit(factors: list[float]) -> None:
    print("MAVSDK 4 flying the mock at each clock speed factor (app_stream: the client re-sends at 50 Hz)")
    for app_stream in (True, False):
        for speed in factors:
            result = await speed_limit_flight(speed, app_stream)
            print(" ".join(f"{k}={v}" for k, v in result.items()), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--section", choices=("load", "speed-limit"), default="load")
    p.add_argument("--seconds", type=float, default=10.0, help="load: seconds per vehicle count")
    p.add_argument("--counts", default="1,2,8", help="load: comma-separated vehicle counts")
    p.add_argument(
        "--factors", default="1,2,4,6,8,10,12,16,24", help="speed-limit: comma-separated speed factors"
    )
    p.add_argument("--child", type=int)
    p.add_argument("--ports")
    p.add_argument("--out")
    args = p.parse_args()
    if args.child:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        asyncio.run(child(args.child, [int(x) for x in args.ports.split(",")], args.seconds, args.out))
    elif args.section == "speed-limit":
        asyncio.run(speed_limit([float(f) for f in args.factors.split(",")]))
    else:
        asyncio.run(parent([int(c) for c in args.counts.split(",")], args.seconds))


if __name__ == "__main__":
    main()
