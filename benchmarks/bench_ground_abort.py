"""Ground abort latency: from the ground station's first abort datagram until both vehicles are commanded
to a safe mode, over loopback, with and without loss on the ground link.

Per trial: two guardian services (``GuardianService`` in threads of this process, each on its own event
loop, each with its ground port open) against two mock PX4 vehicles and the scripted world; the ground
station starts both over the ground link and waits until both fly OFFBOARD in PROTECT; then it sends
``abort`` to both (``companion.links.ground.send_ground_command``: one command id, re-sent every
``resend_s`` until each drone acknowledges it in ABORT). The figure is the time from the first abort
datagram to the moment the later of the two mock vehicles has switched to the abort's flight mode (the
mock applies a MAVLink mode command as it receives it; polled every millisecond). Loss: a relay in front of
each service drops that fraction of the datagrams each way (``sitl.hardening.lossyrelay``). The services
exit after landing; each trial starts fresh services.

Usage: ``python benchmarks/bench_ground_abort.py [--trials 20] [--loss 0 0.2] [--json]``. Prints p50,
p99 and max per loss level (with few trials, p99 is close to the maximum: the count is printed).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from service_harness import (
    KEYS,
    GuardianSlot,
    ScriptedWorld,
    ServiceThread,
    home_for,
    socket_dir,
    test_mission,
)

from companion.core.statemachine import MissionState
from companion.flight.service import ServiceConfig
from companion.links.ground import GroundConfig, GroundDrone, send_ground_command
from companion.links.keys import LinkKeys
from sitl.hardening.lossyrelay import open_lossy_relay
from sitl.mock_autopilot import FlightMode, MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports

OPERATOR_KEYS = LinkKeys.single(bytes(range(70, 102)))
SAFE_MODES = frozenset({FlightMode.LAND, FlightMode.RTL, FlightMode.HOLD})


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, round(q / 100.0 * (len(ordered) - 1))))
    return ordered[index]


async def wait_until(predicate, timeout_s: float, what: str, period_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} within {timeout_s:.0f} s")
        await asyncio.sleep(period_s)


async def one_trial(fleet: MockFleet, mission, autopilot_ports: list[int], sockets: Path, loss: float,
                    seed: int) -> tuple[float, int]:  # fmt: skip
    """(ms from the first abort datagram to both vehicles in a safe mode, abort datagrams sent)."""
    ground_ports = free_udp_ports(2)
    slots = [GuardianSlot(i + 1, mission, fleet.vehicle(i + 1), echo_peer=False) for i in range(2)]
    world = await ScriptedWorld(slots, KEYS).start()
    guardians = [
        ServiceThread(
            ServiceConfig(
                mission, i + 1, f"udpin://127.0.0.1:{autopilot_ports[i]}", KEYS, sockets,
                ground_listen=("127.0.0.1", ground_ports[i]), operator_keys=OPERATOR_KEYS,
            )
        )
        for i in range(2)
    ]  # fmt: skip
    relays = []
    rng = random.Random(seed)
    try:
        for g in guardians:
            g.start()
        await wait_until(lambda: all(g.service.ticks > 0 for g in guardians), 30.0, "ticks")
        drones = []
        for i in range(2):
            address = ("127.0.0.1", ground_ports[i])
            if loss > 0:
                transport, _relay, address = await open_lossy_relay(address, loss, rng)
                relays.append(transport)
            drones.append(GroundDrone(i + 1, address))
        config = GroundConfig(OPERATOR_KEYS, tuple(drones), timeout_s=5.0, resend_s=0.05)
        started = await send_ground_command(config, "start")
        assert all(r.acknowledged and r.accepted for r in started), started
        vehicles = [fleet.vehicle(i + 1) for i in range(2)]
        await wait_until(
            lambda: all(g.state is MissionState.PROTECT for g in guardians)
            and all(v.truth().mode is FlightMode.OFFBOARD for v in vehicles),
            60.0,
            "PROTECT in OFFBOARD",
        )
        t0 = time.perf_counter()
        abort = asyncio.create_task(send_ground_command(config, "abort"))
        safe_at = None
        while safe_at is None and time.perf_counter() - t0 < 10.0:
            if all(v.truth().mode in SAFE_MODES for v in vehicles):
                safe_at = time.perf_counter()
                break
            await asyncio.sleep(0.001)
        replies = await abort
        if safe_at is None:
            raise TimeoutError(f"the vehicles were not in a safe mode 10 s after the abort: {replies}")
        assert all(r.acknowledged and r.state == "ABORT" for r in replies), replies
        await wait_until(lambda: not any(g.alive for g in guardians), 60.0, "both services to land and exit")
        return (safe_at - t0) * 1e3, sum(r.sends for r in replies)
    finally:
        for transport in relays:
            transport.close()
        for g in guardians:
            g.stop()
        await world.stop()


async def main_async(trials: int, losses: list[float]) -> dict[str, dict[str, float]]:
    all_ports = free_udp_ports(8)
    mission = test_mission(ports=all_ports[:6])
    autopilot_ports = all_ports[6:]
    homes = [home_for(mission, (0.0, -4.0)), home_for(mission, (0.0, 4.0))]
    ports = autopilot_ports
    configs = [VehicleConfig(instance=i, home=homes[i], bind_port=0, remote_port=ports[i]) for i in range(2)]
    results: dict[str, dict[str, float]] = {}
    with socket_dir() as sockets:
        async with MockFleet(configs) as fleet:
            for loss in losses:
                latencies, sends = [], []
                for trial in range(trials):
                    ms, sent = await one_trial(fleet, mission, autopilot_ports, sockets, loss, seed=trial)
                    latencies.append(ms)
                    sends.append(sent)
                    print(f"loss {loss:.0%} trial {trial + 1}/{trials}: {ms:.1f} ms, {sent} abort datagrams",
                          file=sys.stderr, flush=True)  # fmt: skip
                results[f"{loss:g}"] = {
                    "trials": trials,
                    "p50_ms": statistics.median(latencies),
                    "p99_ms": percentile(latencies, 99),
                    "max_ms": max(latencies),
                    "mean_abort_datagrams": statistics.fmean(sends),
                }
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.2])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = asyncio.run(main_async(args.trials, args.loss))
    if args.json:
        print(json.dumps(results))
    else:
        for loss, r in results.items():
            print(
                f"ground abort -> both vehicles in a safe mode, loss {float(loss):.0%} each way, "
                f"{r['trials']} trials: p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms, "
                f"max {r['max_ms']:.1f} ms; {r['mean_abort_datagrams']:.1f} abort datagrams per abort"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
