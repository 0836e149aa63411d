"""The world process side of a dry run: the mock fleet (two vehicles at different homes, tlogs), the
scene (Target 1, Target 2, the hit rule), a range sensor per guardian, the Target-1 broadcast and the
peer relay, all on one asyncio loop; ``run()`` ticks it in real time at ``WORLD_RATE_HZ``.

Each tick reads the vehicles' true global positions, converts them to the mission frame
(``companion.flight.frames.MissionFrame``), advances the scene, sends what is due and records the truth (one
JSON line per tick in ``world.jsonl``). The story (the targets' clock) starts when both vehicles fly
OFFBOARD, i.e. both guardians have started protecting Target 1, as a ``guardian sim`` run starts with
the guardians on their orbit.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.flight.frames import MissionFrame
from companion.links.keys import LinkKeys
from companion.mission import Mission
from sitl.dryrun.feeds import (
    TARGET1_RATE_HZ,
    TARGET1_SENDER,
    FeedSocket,
    range_payloads,
    range_sender_id,
    target1_payload,
)
from sitl.dryrun.ports import HOST, ServicePorts
from sitl.dryrun.relay import PeerRelay
from sitl.dryrun.scene import Hit, Scene
from sitl.mock_autopilot import FlightMode, GeodeticPoint, MockFleet, VehicleConfig
from sitl.mock_autopilot.faults import Faults

WORLD_RATE_HZ = 50.0

# The mock's PX4 parameters for the dry run (PX4 defaults otherwise): land at 1.5 m/s instead of 0.7 m/s
# and return at 12 m / 18 m instead of 60 m, so the return fits the 90 s budget. The two vehicles
# return at different altitudes (as multi-vehicle operations do): their straight RTL paths home cross,
# and at one altitude they came within 0.6 m of each other in a dry run.
DRY_RUN_PX4_PARAMS: dict[str, float] = {"MPC_LAND_SPEED": 1.5}
DRY_RUN_RTL_RETURN_ALT_M: tuple[float, float] = (12.0, 18.0)


@dataclass
class WorldOptions:
    link_loss_fraction: float = 0.0  # every world link and MAVLink both ways
    outlier_probability: float | None = None
    outlier_sigma_m: float = 10.0
    px4_params: dict[str, float] = field(default_factory=lambda: dict(DRY_RUN_PX4_PARAMS))
    rtl_return_alt_m: tuple[float, float] = DRY_RUN_RTL_RETURN_ALT_M
    speed: float = 1.0
    battery_drain_per_s: float | None = None  # None: the mock's own (a 20-minute pack); 0: no drain


def guardian_homes(mission: Mission) -> list[GeodeticPoint]:
    """Each guardian's home: below its mission start position, on Target 1's ground level."""
    frame = MissionFrame(mission.mission.origin.lat_deg, mission.mission.origin.lon_deg,
                         mission.mission.origin.alt_m)
    ground_z = mission.target1.start_ned_m[2]
    homes = []
    for start in mission.guardians.start_ned_m:
        lat, lon, alt = frame.to_geodetic([start[0], start[1], ground_z])
        homes.append(GeodeticPoint(float(lat), float(lon), float(alt)))
    return homes


class World:
    """Open with ``await world.open()``, run ``await world.run()`` as a task, ``await world.close()``."""

    def __init__(
        self,
        mission: Mission,
        ports: ServicePorts,
        keys: LinkKeys,
        out_dir: Path,
        seed: int,
        options: WorldOptions | None = None,
    ) -> None:
        self.mission = mission
        self.ports = ports
        self.keys = keys
        self.out_dir = out_dir
        self.options = options or WorldOptions()
        origin = mission.mission.origin
        self.frame = MissionFrame(origin.lat_deg, origin.lon_deg, origin.alt_m)
        scene_seq, sensor_seq, link_seq, mock_seq = np.random.SeedSequence(seed).spawn(4)
        self.scene = Scene(mission, np.random.default_rng(scene_seq))
        self.sensor_rng = np.random.default_rng(sensor_seq)
        self.link_rng = np.random.default_rng(link_seq)
        self.mock_seed = int(mock_seq.generate_state(1)[0])
        sensor = mission.sensor
        if self.options.outlier_probability is not None:
            sensor = replace(
                sensor,
                outlier_probability=self.options.outlier_probability,
                outlier_sigma_m=self.options.outlier_sigma_m,
            )
        self.sensor = sensor
        self.fleet: MockFleet | None = None
        self.relay: PeerRelay | None = None
        self.range_feeds: list[FeedSocket] = []
        self.target1_feed: FeedSocket | None = None
        self.range_silenced_until: list[float] = [-math.inf, -math.inf]  # monotonic
        self.peer_cut: tuple[float, float] | None = None  # monotonic span
        self.hit: Hit | None = None  # the first hit (the report's interception)
        self.hit_wall_s: float | None = None
        self.hit_walls_s: list[float] = []  # wall time of every hit (scene.hits), re-spawns included
        self.on_range_sent: Callable[[int, float], None] | None = None  # (drone, monotonic s): benchmarks
        self.story_start_wall_s: float | None = None
        self.guardians_ned_m = np.zeros((2, 3))
        self.truth_path = out_dir / "world.jsonl"
        self.ticks = 0
        self._truth_file: Any = None
        self._last_monotonic: float | None = None
        self._next_range_s = 0.0
        self._next_target1_s = 0.0

    # --- life cycle ---------------------------------------------------------------------------------
    async def open(self) -> None:
        loss = self.options.link_loss_fraction
        drain = self.options.battery_drain_per_s
        battery = {} if drain is None else {"battery_drain_per_s": drain}
        configs = [
            VehicleConfig(
                instance=i,
                home=home,
                bind_port=0,
                remote_port=self.ports.autopilot[i],
                params={**self.options.px4_params, "RTL_RETURN_ALT": self.options.rtl_return_alt_m[i]},
                faults=Faults(drop_in_fraction=loss, drop_out_fraction=loss),
                tlog_path=str(self.out_dir / f"guardian-{i + 1}.tlog"),
                seed=self.mock_seed + i,
                **battery,
            )
            for i, home in enumerate(guardian_homes(self.mission))
        ]
        self._truth_file = open(self.truth_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self.fleet = await MockFleet(configs, speed=self.options.speed).start()
        self.relay = await PeerRelay.open(self.ports.peer, self.link_rng)
        self.relay.loss_fraction = loss
        self.relay.blocked = self._peer_blocked
        self.range_feeds = [
            FeedSocket(range_sender_id(n), self.keys, [(HOST, self.ports.range[n - 1])], self.link_rng, loss)
            for n in (1, 2)
        ]
        self.target1_feed = FeedSocket(
            TARGET1_SENDER, self.keys, [(HOST, p) for p in self.ports.target1], self.link_rng, loss
        )

    async def close(self) -> None:
        if self.fleet is not None:
            await self.fleet.stop()
            self.fleet = None
        if self.relay is not None:
            self.relay.close()
            self.relay = None
        for feed in [*self.range_feeds, self.target1_feed]:
            if feed is not None:
                feed.close()
        self.range_feeds, self.target1_feed = [], None
        if self._truth_file is not None:
            self._truth_file.close()
            self._truth_file = None

    @property
    def relay_ports(self) -> tuple[int, int]:
        assert self.relay is not None, "open() first"
        return self.relay.relay_ports

    def vehicle(self, drone: int):
        assert self.fleet is not None, "open() first"
        return self.fleet.vehicle(drone)

    def vehicle_now_s(self) -> float:
        assert self.fleet is not None
        return self.fleet.clock.now_s()

    def _peer_blocked(self) -> bool:
        span = self.peer_cut
        return span is not None and span[0] <= time.monotonic() < span[1]

    # --- the tick -----------------------------------------------------------------------------------
    async def run(self) -> None:
        period = 1.0 / WORLD_RATE_HZ
        next_at = time.monotonic()
        while True:
            self.tick(time.monotonic(), time.time())
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -period:
                next_at, delay = time.monotonic(), 0.0
            await asyncio.sleep(max(0.0, delay))

    def tick(self, now_monotonic_s: float, now_wall_s: float) -> None:
        assert self.fleet is not None
        truths = [self.fleet.vehicle(n).truth() for n in (1, 2)]
        self.guardians_ned_m = np.array(
            [self.frame.to_ned_m(t.latitude_deg, t.longitude_deg, t.altitude_amsl_m) for t in truths]
        )
        if self.scene.story_time_s is None and all(t.mode is FlightMode.OFFBOARD for t in truths):
            self.scene.start_story()
            self.story_start_wall_s = now_wall_s
        last = self._last_monotonic if self._last_monotonic is not None else now_monotonic_s
        self._last_monotonic = now_monotonic_s
        hit = self.scene.step((now_monotonic_s - last) * self.options.speed, self.guardians_ned_m)
        if hit is not None:
            self.hit_walls_s.append(now_wall_s)
            if self.hit is None:
                self.hit, self.hit_wall_s = hit, now_wall_s
        if now_monotonic_s >= self._next_range_s:
            self._next_range_s = max(self._next_range_s + 1.0 / self.mission.mission.rate_hz, now_monotonic_s)
            self._send_ranges(now_monotonic_s, now_wall_s)
        if now_monotonic_s >= self._next_target1_s:
            self._next_target1_s = max(self._next_target1_s + 1.0 / TARGET1_RATE_HZ, now_monotonic_s)
            assert self.target1_feed is not None
            self.target1_feed.send(
                target1_payload(self.scene.target1_ned_m, self.scene.target1_velocity_ned_m_s, now_wall_s)
            )
        self._record(now_wall_s, truths)
        self.ticks += 1

    def _send_ranges(self, now_monotonic_s: float, now_wall_s: float) -> None:
        payloads = range_payloads(
            self.sensor,
            self.guardians_ned_m,
            self.scene.target2_ned_m,
            self.scene.target2_returns,
            now_wall_s,
            self.sensor_rng,
        )
        for i, (feed, payload) in enumerate(zip(self.range_feeds, payloads, strict=True)):
            sent = feed.send(payload, silenced=now_monotonic_s < self.range_silenced_until[i])
            if sent and self.on_range_sent is not None:
                self.on_range_sent(i + 1, time.monotonic())

    def _record(self, now_wall_s: float, truths: list) -> None:
        if self._truth_file is None:
            return
        record = {
            "t_s": now_wall_s,
            "story_t_s": self.scene.story_time_s,
            "target1_ned_m": [float(x) for x in self.scene.target1_ned_m],
            "target2_ned_m": [float(x) for x in self.scene.target2_ned_m],
            "target2_hit": self.scene.hit is not None,
            "guardians": [
                {
                    "ned_m": [float(x) for x in self.guardians_ned_m[i]],
                    "velocity_ned_m_s": [float(x) for x in t.velocity_ned_m_s],
                    "mode": t.mode.name,
                    "armed": t.armed,
                    "landed": t.landed,
                    "failed": t.failed,
                }
                for i, t in enumerate(truths)
            ],
        }
        self._truth_file.write(json.dumps(record, separators=(",", ":")) + "\n")

    # --- what the report needs ----------------------------------------------------------------------
    def link_counters(self) -> dict[str, dict[str, int]]:
        out = {}
        for n, feed in enumerate(self.range_feeds, start=1):
            out[f"range{n}"] = {"sent": feed.counters.sent, "dropped": feed.counters.dropped}
        if self.target1_feed is not None:
            c = self.target1_feed.counters
            out["target1"] = {"sent": c.sent, "dropped": c.dropped}
        if self.relay is not None:
            c = self.relay.counters
            out["peer_relay"] = {"sent": sum(c.forwarded), "dropped": sum(c.dropped)}
        return out

    def hit_summary(self) -> dict[str, Any] | None:
        """The first hit (the report's interception)."""
        hits = self.hit_summaries()
        return hits[0] if hits else None

    def hit_summaries(self) -> list[dict[str, Any]]:
        """Every hit in order (more than one only with ``sim.target2_respawn_s``)."""
        return [
            {
                "guardian": h.guardian,
                "story_time_s": h.story_time_s,
                "t_s": t_s,
                "target2_ned_m": list(h.target2_ned_m),
                "target2_to_target1_m": h.target2_to_target1_m,
                "inside_z1": h.inside_z1,
            }
            for h, t_s in zip(self.scene.hits, self.hit_walls_s, strict=True)
        ]
