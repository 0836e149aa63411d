"""The world feeder for PX4 SITL: Target 1's broadcast and one range feed per guardian, from PX4's telemetry.

The dry run's world (``sitl.dryrun.world``) knows the mock vehicles' true states in-process; against real
PX4 SITL the truth is what PX4 reports. Every PX4 SITL instance sends its ground-station telemetry to UDP
14550, so this feeder listens there (``--mavlink``), keeps each guardian's latest GLOBAL_POSITION_INT
(system id N = guardian N) and flight mode, converts positions to the mission frame, and runs the same
scene as the dry run (``sitl.dryrun.scene``: Target 1 on its path, Target 2's approach, the hit rule) and
the same feeds (``sitl.dryrun.feeds``: signed RANGE datagrams from sender 100 + N to guardian N's range
port, TARGET1 from sender 200 to both Target-1 ports, as ``[links]`` in the mission says).

The story starts when both guardians fly OFFBOARD, as in the dry run. Used by ``sitl/px4/dry-run.sh``:

    python -m sitl.world.px4_feed --mission FILE --key FILE [--mavlink udpin:0.0.0.0:14550] [--seed S]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np

import sitl.mock_autopilot.mavlink  # noqa: F401  (sets MAVLink 2 before pymavlink loads)
from companion.flight.frames import MissionFrame
from companion.links.keys import KeyFileError, LinkKeys, load_keys
from companion.mission import Mission, MissionError, load_mission
from sitl.dryrun.feeds import (
    TARGET1_RATE_HZ,
    TARGET1_SENDER,
    FeedSocket,
    range_payloads,
    range_sender_id,
    target1_payload,
)
from sitl.dryrun.scene import Scene

PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
DEFAULT_MAVLINK_URL = "udpin:0.0.0.0:14550"
TICK_RATE_HZ = 50.0


@dataclass
class GuardianTelemetry:
    """What PX4 last said about one guardian."""

    position_ned_m: np.ndarray | None = None
    offboard: bool = False
    received_monotonic_s: float = -math.inf


class Px4Telemetry:
    """Non-blocking reader of PX4's ground-station stream: the guardians' positions and modes."""

    def __init__(self, url: str, frame: MissionFrame, guardians: int = 2) -> None:
        from pymavlink import mavutil

        self._connection = mavutil.mavlink_connection(url, source_system=250, dialect="common")
        self.frame = frame
        self.guardians = [GuardianTelemetry() for _ in range(guardians)]
        self.messages = 0

    def poll(self) -> None:
        """Read every message waiting; keep the newest position and mode per guardian."""
        while (message := self._connection.recv_match(blocking=False)) is not None:
            self.messages += 1
            index = message.get_srcSystem() - 1
            if not 0 <= index < len(self.guardians) or message.get_srcComponent() != 1:
                continue
            guardian = self.guardians[index]
            kind = message.get_type()
            if kind == "GLOBAL_POSITION_INT":
                guardian.position_ned_m = self.frame.to_ned_m(
                    message.lat * 1e-7, message.lon * 1e-7, message.alt * 1e-3
                )
                guardian.received_monotonic_s = time.monotonic()
            elif kind == "HEARTBEAT":
                main_mode = (message.custom_mode >> 16) & 0xFF
                guardian.offboard = main_mode == PX4_CUSTOM_MAIN_MODE_OFFBOARD

    def positions_ned_m(self) -> np.ndarray | None:
        """(guardians, 3) once every guardian has reported a position, else None."""
        if any(g.position_ned_m is None for g in self.guardians):
            return None
        return np.array([g.position_ned_m for g in self.guardians])

    def close(self) -> None:
        self._connection.close()


class WorldFeed:
    """The scene and the feeds, ticked from PX4's telemetry; ``await run()`` until cancelled."""

    def __init__(self, mission: Mission, keys: LinkKeys, telemetry: Px4Telemetry, seed: int = 0) -> None:
        self.mission = mission
        self.telemetry = telemetry
        scene_seq, sensor_seq, link_seq = np.random.SeedSequence(seed).spawn(3)
        self.scene = Scene(mission, np.random.default_rng(scene_seq))
        self.sensor_rng = np.random.default_rng(sensor_seq)
        link_rng = np.random.default_rng(link_seq)
        links = mission.links
        host = links.bind_host
        self.range_feeds = [
            FeedSocket(range_sender_id(n), keys, [(host, links.range_ports[n - 1])], link_rng) for n in (1, 2)
        ]
        target1_destinations = [(host, port) for port in links.target1_ports]
        self.target1_feed = FeedSocket(TARGET1_SENDER, keys, target1_destinations, link_rng)
        self._last_monotonic_s: float | None = None
        self._next_range_s = 0.0
        self._next_target1_s = 0.0

    def tick(self, now_monotonic_s: float, now_wall_s: float) -> None:
        self.telemetry.poll()
        guardians = self.telemetry.positions_ned_m()
        if guardians is None:  # not every guardian heard yet: nothing to measure ranges from
            return
        if self.scene.story_time_s is None and all(g.offboard for g in self.telemetry.guardians):
            self.scene.start_story()
            print("world feed: both guardians in OFFBOARD, the story starts", file=sys.stderr)
        last = self._last_monotonic_s if self._last_monotonic_s is not None else now_monotonic_s
        self._last_monotonic_s = now_monotonic_s
        hit = self.scene.step(now_monotonic_s - last, guardians)
        if hit is not None:
            where = "inside" if hit.inside_z1 else "outside"
            print(
                f"world feed: guardian {hit.guardian} hit Target 2 at story time {hit.story_time_s:.1f} s, "
                f"{hit.target2_to_target1_m:.1f} m from Target 1 ({where} z1)",
                file=sys.stderr,
            )
        if now_monotonic_s >= self._next_range_s:
            self._next_range_s = max(self._next_range_s + 1.0 / self.mission.mission.rate_hz, now_monotonic_s)
            payloads = range_payloads(
                self.mission.sensor,
                guardians,
                self.scene.target2_ned_m,
                self.scene.target2_returns,
                now_wall_s,
                self.sensor_rng,
            )
            for feed, payload in zip(self.range_feeds, payloads, strict=True):
                feed.send(payload)
        if now_monotonic_s >= self._next_target1_s:
            self._next_target1_s = max(self._next_target1_s + 1.0 / TARGET1_RATE_HZ, now_monotonic_s)
            self.target1_feed.send(
                target1_payload(self.scene.target1_ned_m, self.scene.target1_velocity_ned_m_s, now_wall_s)
            )

    async def run(self) -> None:
        period_s = 1.0 / TICK_RATE_HZ
        while True:
            self.tick(time.monotonic(), time.time())
            await asyncio.sleep(period_s)

    def close(self) -> None:
        for feed in [*self.range_feeds, self.target1_feed]:
            feed.close()


async def _serve(feed: WorldFeed) -> None:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, task.cancel)
    with contextlib.suppress(asyncio.CancelledError):
        await feed.run()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl.world.px4_feed", description=__doc__.split("\n")[0])
    parser.add_argument("--mission", required=True, help="mission file path or shipped mission name")
    parser.add_argument("--key", required=True, help="the link key file the guardians use")
    parser.add_argument("--mavlink", default=DEFAULT_MAVLINK_URL, help="PX4's ground-station stream")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scene and the sensor noise")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="dotted.key=value")
    args = parser.parse_args(argv)
    try:
        mission = load_mission(args.mission, args.overrides)
        keys = load_keys(args.key)
    except (MissionError, KeyFileError) as error:
        print(f"world feed: {error}", file=sys.stderr)
        return 2
    origin = mission.mission.origin
    telemetry = Px4Telemetry(args.mavlink, MissionFrame(origin.lat_deg, origin.lon_deg, origin.alt_m))
    feed = WorldFeed(mission, keys, telemetry, seed=args.seed)
    print(f"world feed: listening for PX4 telemetry on {args.mavlink}", file=sys.stderr)
    try:
        asyncio.run(_serve(feed))
    finally:
        feed.close()
        telemetry.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
