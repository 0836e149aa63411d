"""The service's per-tick path outside ``core_step``, piece by piece, warm: one service against fakes.

    python benchmarks/service_pieces.py [--ticks 600] [--against TREE [--repeat K]] [--json] [--trace FILE]

Builds one ``GuardianService`` (drone 1, the ``dryrun`` mission) with nothing opened: its three links are
``LinkEndpoint``\\ s without a socket (datagrams go in through ``datagram_received``), its autopilot a
telemetry cache the script fills and a stand-in for MAVSDK's blocking offboard plugin that records each
setpoint, its vehicle commander starts no transition task (the script plays the vehicle: armed, in the
air, OFFBOARD once commanded). The clocks are a fake the script sets, so a run is deterministic: a scripted
30 s of flight (the guardian and its peer orbit Target 1, Target 2 closes from 32 m to a few metres;
noisy ranges with dropouts and outliers, a lost peer report now and then, the peer reporting itself close
for two seconds so the separation guard acts), every datagram encoded and signed beforehand.

It prints, per piece, the warm time per call (the best of 5 timeit repeats): the conversion of one
telemetry sample to the mission frame, ``_inputs`` (with a new position sample and a new range, and
without), ``_ages``, ``_run_core`` without ``core_step`` (stubbed to return the last outputs), the separation
guard, the estimator health check, ``Facts`` + ``MissionStateMachine.step``, ``VehicleCommander.apply_now``,
``AutopilotAdapter.set_velocity_ned_now``, ``LinkEndpoint.datagram_received`` and
``DatagramValidator.accept`` of one RANGE, and the codec's decode; then the replay's own stage means
(``stages_ms`` of the tick records: inputs, core, decide, setpoint call; ``tick_duration_ms``) and the
mean ``datagram_received`` of a RANGE in it. All warm (back-to-back calls: caches hot), so these are lower
bounds of what a tick costs after 20 ms idle; a piece's change is what to read, not its absolute value.

``--against TREE`` runs the same script on the ``companion`` package of another tree (e.g. an export of
the baseline commit: ``git archive BASE companion | tar -x -C /tmp/base``) in a subprocess and prints
both side by side, then compares the two replays' flight-log records (timing fields left out) and
setpoints: identical, or the largest difference in ulps; ``--repeat K`` runs each side K times, alternating,
and prints the medians (the machine is shared: single runs scatter by tens of percent). ``--trace FILE``
writes this run's records and setpoints as JSON.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import statistics
import subprocess
import sys
import time
import timeit
from enum import Enum
from pathlib import Path
from types import SimpleNamespace
from typing import Any

sys.path.insert(0, os.environ.get("GUARDIAN_TREE") or str(Path(__file__).resolve().parents[1]))

import numpy as np

import companion.flight.service as service_module
from companion.core.statemachine import Facts, MissionState, PeerView, VehicleCommand
from companion.flight.autopilot import OFFBOARD, Battery, GlobalPosition, Health, VelocityNed
from companion.flight.frames import MissionFrame
from companion.flight.service import GuardianService, ServiceConfig
from companion.flight.vehicle_commander import VehicleCommander
from companion.links import codec
from companion.links.codec import Kind, PeerState, Range, Target1
from companion.links.endpoint import Clocks, LinkEndpoint
from companion.links.keys import LinkKeys
from companion.links.validate import (
    DatagramValidator,
    peer_link_config,
    range_feed_config,
    target1_config,
)
from companion.mission import load_mission

KEY = bytes(range(32))
KEYS = LinkKeys.single(KEY)
WALL0_S, MONO0_S = 1_800_000_000.25, 5_000.0
PEER_CLOCK_AHEAD_S = 0.004  # the peer's wall clock minus ours (known through one PING/PONG)
RANGE_SENDER, TARGET1_SENDER, PEER_ID = 101, 200, 2
ADDR = ("127.0.0.1", 9)
TIMING_KEYS = ("tick_duration_ms", "range_to_setpoint_ms", "stages_ms", "setpoint_sent_t_s")


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def wall_s(self) -> float:
        return WALL0_S + self.t_s

    def monotonic_s(self) -> float:
        return MONO0_S + self.t_s


class VelocityNedYaw:
    """Stands in for MAVSDK's ``VelocityNedYaw`` (not installed here)."""

    __slots__ = ("down_m_s", "east_m_s", "north_m_s", "yaw_deg")

    def __init__(self, north_m_s: float, east_m_s: float, down_m_s: float, yaw_deg: float) -> None:
        self.north_m_s, self.east_m_s, self.down_m_s, self.yaw_deg = north_m_s, east_m_s, down_m_s, yaw_deg


class OffboardPlugin:
    """Stands in for MAVSDK's blocking offboard plugin: records the setpoints."""

    def __init__(self) -> None:
        self.setpoints: list[tuple[float, float, float, float]] = []

    def set_velocity_ned(self, sp: VelocityNedYaw) -> None:
        self.setpoints.append((sp.north_m_s, sp.east_m_s, sp.down_m_s, sp.yaw_deg))


def build_service(clock: FakeClock) -> tuple[GuardianService, OffboardPlugin]:
    mission = load_mission("dryrun")
    clocks = Clocks(wall_s=clock.wall_s, monotonic_s=clock.monotonic_s)
    service = GuardianService(ServiceConfig(mission, 1, "udpin://127.0.0.1:1", KEYS, clocks=clocks))
    plugin = OffboardPlugin()
    service.adapter._offboard = SimpleNamespace(_plugin=plugin)
    service.adapter._velocity_ned_yaw = VelocityNedYaw
    service.range_link = LinkEndpoint(DatagramValidator(range_feed_config(KEYS, RANGE_SENDER)), clocks=clocks)
    service.peer_link = LinkEndpoint(DatagramValidator(peer_link_config(KEYS, PEER_ID)), clocks=clocks)
    service.target1_link = LinkEndpoint(
        DatagramValidator(target1_config(KEYS, TARGET1_SENDER)), clocks=clocks
    )
    service.commander = VehicleCommander(
        service.adapter,
        service.watchdog,
        takeoff_altitude_m=mission.flight.takeoff_altitude_m,
        retry_s=mission.flight.command_retry_s,
        on_event=service._event,
    )
    service.commander._start_transition = lambda command, previous: None  # the script plays the vehicle
    # one PING/PONG: the peer's clock is PEER_CLOCK_AHEAD_S ahead, 1 ms round trip
    t1 = WALL0_S - 1.0
    service.peer_link.clock_offset(PEER_ID).add(
        t1, t1 + 0.0005 + PEER_CLOCK_AHEAD_S, t1 + 0.0005 + PEER_CLOCK_AHEAD_S, t1 + 0.001
    )
    return service, plugin


def _orbit(t_s: np.ndarray, phase0: float, radius_m: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    w = 2.0 * math.pi / 20.0
    a = phase0 + w * t_s
    p = np.stack([radius_m * np.cos(a), radius_m * np.sin(a), -10.0 + 0.3 * np.sin(0.5 * t_s)], axis=-1)
    v = np.stack([-radius_m * w * np.sin(a), radius_m * w * np.cos(a), 0.15 * np.cos(0.5 * t_s)], axis=-1)
    return p, v


def scenario(service: GuardianService, ticks: int) -> list[dict[str, Any]]:
    """Per tick: the telemetry to put and the datagrams to receive (all deterministic)."""
    m = service.mission
    dt = 1.0 / m.mission.rate_hz
    rng = np.random.default_rng(7)
    t = np.arange(ticks) * dt
    own_p, own_v = _orbit(t - 0.004, -math.pi / 2)
    lat, lon, alt = service.frame.to_geodetic(own_p)
    peer_t = t - 0.012  # the peer's range time (our clock)
    peer_p, peer_v = _orbit(peer_t, math.pi / 2)
    near = (t >= 19.0) & (t < 21.0)  # the peer reports itself 1.4 m from us: the separation guard acts
    near_p, _ = _orbit(peer_t[near], -math.pi / 2)
    peer_p[near] = near_p + np.array([0.0, 1.4, 0.2])
    t2_start, t2_v = np.array([30.0, 10.0, -8.0]), np.array([-1.0, -0.3, 0.0])
    epoch_s = math.floor(WALL0_S)
    seq = {"range": 1_000, "peer": 2_000, "t1": 3_000}
    out = []
    for k in range(ticks):
        wall = WALL0_S + t[k]
        frame: dict[str, Any] = {"datagrams": []}
        if math.floor(t[k] * 30.0) != math.floor((t[k] - dt) * 30.0) or k == 0:  # telemetry at ~30 Hz
            frame["position"] = GlobalPosition(
                float(lat[k]), float(lon[k]), float(alt[k]), float(-own_p[k, 2])
            )
            frame["velocity"] = VelocityNed(*(float(x) for x in own_v[k]))
        measured = t[k] - 0.003
        own_at, _ = _orbit(np.array([measured]), -math.pi / 2)
        t2 = t2_start + measured * t2_v
        r = float(np.linalg.norm(own_at[0] - t2)) + float(rng.normal(0.0, 0.05))
        if k % 53 == 17:
            r += 25.0  # an outlier
        valid = k % 37 != 5
        seq["range"] += 1
        frame["datagrams"].append(
            (
                "range",
                codec.encode(
                    Range(r if valid else 0.0, WALL0_S + measured, valid, 90 if valid else 0),
                    sender_id=RANGE_SENDER,
                    sequence=seq["range"],
                    timestamp_s=wall - 0.001,
                    key=KEY,
                ),
            )
        )
        if k % 29 != 3:  # a lost peer report now and then
            peer_wall = wall - 0.008 + PEER_CLOCK_AHEAD_S
            peer_range_time = WALL0_S + peer_t[k] + PEER_CLOCK_AHEAD_S
            t2p = t2_start + peer_t[k] * t2_v
            pr = float(np.linalg.norm(peer_p[k] - t2p)) + float(rng.normal(0.0, 0.05))
            seq["peer"] += 1
            state = PeerState(
                position_ned_m=tuple(float(x) for x in peer_p[k]),
                velocity_ned_m_s=tuple(float(x) for x in peer_v[k]),
                attitude_deg=(0.5, -0.3, 90.0),
                range_m=pr,
                range_time_s=peer_range_time,
                orbit_phase_rad=0.1 * k,
                orbit_step=max(0, math.floor((peer_wall - epoch_s) * m.mission.rate_hz)),
                mission_state=int(MissionState.PROTECT),
                desired_state=int(MissionState.TAKEDOWN),
                zone=1,
                range_valid=k % 41 != 9,
                engagement_authorised=True,
            )
            frame["datagrams"].append(
                (
                    "peer",
                    codec.encode(
                        state, sender_id=PEER_ID, sequence=seq["peer"], timestamp_s=peer_wall, key=KEY
                    ),
                )
            )
        if k % 5 == 0:
            seq["t1"] += 1
            fix = t[k] - 0.01
            t1 = Target1((0.05 * fix, 0.0, 0.0), (0.05, 0.0, 0.0), WALL0_S + fix)
            frame["datagrams"].append(
                (
                    "t1",
                    codec.encode(
                        t1, sender_id=TARGET1_SENDER, sequence=seq["t1"], timestamp_s=wall - 0.002, key=KEY
                    ),
                )
            )
        out.append(frame)
    return out


def _exact(value: Any) -> Any:
    """A JSON-ready copy that keeps every float exactly (NaN and inf as strings)."""
    if isinstance(value, Enum):
        return value.name
    if isinstance(value, dict):
        return {str(k.name if isinstance(k, Enum) else k): _exact(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_exact(v) for v in value]
    if isinstance(value, np.ndarray):
        return _exact(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else repr(f)
    return value if value is None or isinstance(value, str) else repr(value)


def replay(ticks: int) -> dict[str, Any]:
    clock = FakeClock()
    service, plugin = build_service(clock)
    frames = scenario(service, ticks)
    dt = service.period_s
    links = {"range": service.range_link, "peer": service.peer_link, "t1": service.target1_link}
    tel = service.adapter.telemetry
    records: list[Any] = []
    service.tick_hooks.append(
        lambda s: records.append(_exact({k: v for k, v in s.last_tick.items() if k not in TIMING_KEYS}))
    )
    stages: dict[str, list[float]] = {}
    receive_s: list[float] = []
    mode = "HOLD"
    service.commands.start()
    perf = time.perf_counter
    for k, frame in enumerate(frames):
        clock.t_s = k * dt - 0.004
        if k == 0:
            tel.put("armed", True)
            tel.put("landed_state", "IN_AIR")
            tel.put("health", Health(True, True, True, True))
            tel.put("flight_mode", mode)
        if k % 20 == 0:
            tel.put("battery", Battery(0.9 - 0.001 * k / 20, 16.0))
        if "position" in frame:
            tel.put("position", frame["position"])
            tel.put("velocity_ned", frame["velocity"])
        wanted = OFFBOARD if service.commander.command is VehicleCommand.OFFBOARD else "HOLD"
        if wanted != mode:
            mode = wanted
            tel.put("flight_mode", mode)
        clock.t_s = k * dt
        for name, data in frame["datagrams"]:
            start = perf()
            links[name].datagram_received(data, ADDR)
            if name == "range":
                receive_s.append(perf() - start)
        clock.t_s = k * dt + 0.0005
        service.tick()
        last = service.last_tick
        if "stages_ms" in last:
            for stage, ms in last["stages_ms"].items():
                if stage == "wake":  # from the fake clock's receive time: meaningless here
                    continue
                stages.setdefault(stage, []).append(ms)
            stages.setdefault("tick_duration", []).append(last["tick_duration_ms"])
    states = [r["state"] for r in records]
    return {
        "service": service,
        "plugin": plugin,
        "clock": clock,
        "records": records,
        "setpoints": list(plugin.setpoints),  # before the pieces add theirs
        "states": {s: states.count(s) for s in dict.fromkeys(states)},
        "separation_acted": service._peer_separation_total,
        "stages_us": {k: 1e3 * statistics.fmean(v) for k, v in stages.items()},
        "stages_ticks": len(stages.get("inputs", [])),
        "receive_range_us": 1e6 * statistics.fmean(receive_s),
    }


def _best_us(fn, number: int, setup=None) -> float:
    best = math.inf
    for _ in range(5):
        if setup is not None:
            setup()
        best = min(best, timeit.timeit(fn, number=number) / number)
    return best * 1e6


def pieces(run: dict[str, Any]) -> dict[str, float]:
    service: GuardianService = run["service"]
    clock: FakeClock = run["clock"]
    now_mono, now_wall = clock.monotonic_s(), clock.wall_s()
    position = service.adapter.telemetry.value("position")
    frame: MissionFrame = service.frame
    result: dict[str, float] = {}
    lat, lon, alt = position.latitude_deg, position.longitude_deg, position.absolute_altitude_m
    result["to_ned_m (one sample)"] = _best_us(lambda: frame.to_ned_m(lat, lon, alt), 5000)

    def fresh_inputs() -> None:
        service._position_sample = None
        service._last_range_seq = -1
        service._inputs(now_mono, now_wall)

    result["_inputs (new sample + range)"] = _best_us(fresh_inputs, 3000)
    result["_inputs (nothing new)"] = _best_us(lambda: service._inputs(now_mono, now_wall), 3000)
    result["_ages"] = _best_us(service._ages, 5000)
    inp = service._inputs(now_mono, now_wall)
    step = service.step_clock.step(now_wall)
    saved_state = service.core_state
    out = service._run_core(step, inp, False)
    service.core_state = saved_state
    real_core = service_module.core_step
    service_module.core_step = lambda params, state, inputs: (state, out)
    try:
        result["_run_core without core_step"] = _best_us(lambda: service._run_core(step, inp, False), 5000)
    finally:
        service_module.core_step = real_core
    flown_before = service.core_state.velocity_cmd_ned_m_s[0, service.config.row].copy()
    keep_clear = service._keep_clear_of_peer
    result["_keep_clear_of_peer (as replayed)"] = _best_us(
        lambda: keep_clear(out, flown_before, now_wall), 5000
    )
    peer_position = service._peer_position_ned_m
    service._peer_position_ned_m = peer_position + np.array([60.0, 0.0, 0.0])  # far: the common case
    result["_keep_clear_of_peer (far)"] = _best_us(lambda: keep_clear(out, flown_before, now_wall), 5000)
    service._peer_position_ned_m = peer_position
    service.core_state = saved_state
    est = out.target2
    health = copy.deepcopy(service.estimator_health)
    refused = int(service.core_state.estimator.refused_in_row[0])
    result["EstimatorHealth.update"] = _best_us(
        lambda: health.update(bool(est.valid[0]), est.position_ned_m[0], est.covariance[0], refused), 5000
    )
    peer = inp["peer"]
    view = PeerView.from_wire(peer.mission_state, peer.desired_state, peer.zone)
    kw = dict(
        now_s=now_mono, autopilot_connected=True, autopilot_healthy=True, armed=True, in_air=True,
        landed=False, offboard_active=True, watchdog_tripped=False, pilot_mode=False,
        takeoff_altitude_reached=True, battery_fraction=0.8, inside_geofence=True, estimator_ok=True,
        peer_age_s=0.01, target1_age_s=0.1, range_age_s=0.001, range_plausible=True,
        zone=service.decision.zone, peer=view, closest_range_m=7.0, start=False, abort=False, engage=False,
    )  # fmt: skip
    result["Facts(...)"] = _best_us(lambda: Facts(**kw), 5000)
    facts = Facts(**kw)
    machine = copy.deepcopy(service.machine)
    result["MissionStateMachine.step"] = _best_us(lambda: machine.step(facts), 5000)
    commander = service.commander
    velocity, yaw = (1.0, 2.0, 0.1), 30.0
    result["VehicleCommander.apply_now"] = _best_us(
        lambda: commander.apply_now(VehicleCommand.OFFBOARD, velocity, yaw), 5000
    )
    adapter = service.adapter
    result["set_velocity_ned_now"] = _best_us(lambda: adapter.set_velocity_ned_now(velocity, yaw), 5000)
    # one RANGE through the receive path: a fresh sequence number per call
    n = 2000
    base_seq = 10_000_000
    datagrams = [
        codec.encode(
            Range(7.5, now_wall - 0.003, True, 90), sender_id=RANGE_SENDER, sequence=base_seq + i,
            timestamp_s=now_wall - 0.001, key=KEY,
        )
        for i in range(6 * n)
    ]  # fmt: skip
    endpoint = LinkEndpoint(
        DatagramValidator(range_feed_config(KEYS, RANGE_SENDER)), clocks=service.range_link.clocks
    )
    it = iter(datagrams)
    result["datagram_received (RANGE)"] = _best_us(lambda: endpoint.datagram_received(next(it), ADDR), n // 2)
    validator = DatagramValidator(range_feed_config(KEYS, RANGE_SENDER))
    it2 = iter(datagrams)
    result["DatagramValidator.accept (RANGE)"] = _best_us(
        lambda: validator.accept(next(it2), now_wall), n // 2
    )
    data = datagrams[0]
    result["codec.decode_header"] = _best_us(lambda: codec.decode_header(data), 5000)
    result["codec.decode_payload (RANGE)"] = _best_us(lambda: codec.decode_payload(Kind.RANGE, data), 5000)
    return result


def measure(ticks: int) -> dict[str, Any]:
    run = replay(ticks)
    figures = pieces(run)
    for stage, us in run["stages_us"].items():
        figures[f"replay stage {stage}"] = us
    figures["replay datagram_received (RANGE)"] = run["receive_range_us"]
    return {
        "figures": figures,
        "states": run["states"],
        "stages_ticks": run["stages_ticks"],
        "separation_acted": run["separation_acted"],
        "trace": json.loads(json.dumps({"records": run["records"], "setpoints": run["setpoints"]})),
    }


def _ulps(a: float, b: float) -> int:
    return abs(int(np.float64(a).view(np.int64)) - int(np.float64(b).view(np.int64)))


def compare(a: Any, b: Any, path: str, diffs: list[tuple[str, Any, Any, int]]) -> None:
    """Collect (path, a, b, ulps) of every differing leaf (ulps -1: not two floats)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in dict.fromkeys([*a, *b]):
            compare(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{path}.{k}", diffs)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            compare(x, y, f"{path}[{i}]", diffs)
    elif a != b:
        both_float = isinstance(a, float) and isinstance(b, float)
        diffs.append((path, a, b, _ulps(a, b) if both_float else -1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ticks", type=int, default=600)
    parser.add_argument("--against", type=Path, help="a tree whose companion package is the baseline")
    parser.add_argument("--json", action="store_true", help="print this run as JSON (figures and trace)")
    parser.add_argument("--trace", type=Path, help="write this run's records and setpoints here (JSON)")
    parser.add_argument(
        "--repeat", type=int, default=1, help="with --against: K runs of each, alternating, medians printed"
    )
    args = parser.parse_args()
    base = None
    if args.against is not None:
        runs: dict[str, list[dict[str, Any]]] = {"base": [], "mine": []}
        trees = {"base": args.against.resolve(), "mine": Path(__file__).resolve().parents[1]}
        for _ in range(args.repeat):  # alternating, each in a fresh process: the machine's load shifts
            for side, tree in trees.items():
                if side == "mine" and args.repeat == 1:
                    runs[side].append(measure(args.ticks))
                    continue
                done = subprocess.run(
                    [sys.executable, __file__, "--ticks", str(args.ticks), "--json"],
                    env={**os.environ, "GUARDIAN_TREE": str(tree)},
                    capture_output=True, text=True, check=True,
                )  # fmt: skip
                runs[side].append(json.loads(done.stdout))
        base, mine = (
            {**r[0], "figures": {k: statistics.median(x["figures"][k] for x in r) for k in r[0]["figures"]}}
            for r in (runs["base"], runs["mine"])
        )
    else:
        mine = measure(args.ticks)
    if args.trace is not None:
        args.trace.write_text(json.dumps(mine["trace"]))
    if args.json:
        print(json.dumps(mine))
        return 0
    runs_note = f", median of {args.repeat} alternating runs" if args.against and args.repeat > 1 else ""
    print(
        f"service per-tick pieces, warm (us per call, best of 5{runs_note}), "
        f"{args.ticks} ticks of dryrun replayed"
    )
    print(f"   states {mine['states']}; {mine['stages_ticks']} ticks with stages; separation guard acted "
          f"{mine['separation_acted']} times")  # fmt: skip
    header = f"   {'piece':<40}" + (f"{'before':>10}{'after':>10}{'change':>9}" if base else f"{'us':>10}")
    print(header)
    for name, us in mine["figures"].items():
        if base is None:
            print(f"   {name:<40}{us:10.2f}")
        else:
            before = base["figures"].get(name, math.nan)
            print(f"   {name:<40}{before:10.2f}{us:10.2f}{(us - before) / before:+9.0%}")
    if base is not None:
        diffs: list[tuple[str, Any, Any, int]] = []
        compare(base["trace"], mine["trace"], "trace", diffs)
        n_records, n_setpoints = len(mine["trace"]["records"]), len(mine["trace"]["setpoints"])
        if not diffs:
            print(
                f"   replay: {n_records} tick records and {n_setpoints} setpoints identical to the baseline's"
            )
        else:
            floats = [d for d in diffs if d[3] >= 0]
            print(
                f"   replay: {len(diffs)} differing values ({len(diffs) - len(floats)} not float-vs-float); "
                f"largest float difference {max((d[3] for d in floats), default=0)} ulp"
            )
            for d in diffs[:10]:
                print(f"      {d[0]}: {d[1]!r} vs {d[2]!r} ({d[3]} ulp)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
