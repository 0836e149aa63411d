"""sitl.world.px4_feed (the PX4 SITL world feeder) against two mock PX4s sending their telemetry to it."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from companion.flight.frames import MissionFrame
from companion.links import Kind, LinkKeys, open_endpoint
from companion.links.validate import range_feed_config, target1_config
from companion.mission import load_mission
from sitl.dryrun.world import guardian_homes
from sitl.mock_autopilot import MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports
from sitl.world import px4_feed as world_feed

KEYS = LinkKeys.single(bytes(range(32)))


async def test_ranges_and_target1_follow_px4_telemetry(tmp_path) -> None:
    telemetry_port, range1, range2, t1a, t1b = free_udp_ports(5)
    mission = load_mission(
        "dryrun",
        [
            f"links.range_ports=[{range1}, {range2}]",
            f"links.target1_ports=[{t1a}, {t1b}]",
            "sensor.range_sigma_m=0.0",
            "sensor.dropout_probability=0.0",
            "sensor.outlier_probability=0.0",
        ],
    )
    configs = [
        VehicleConfig(instance=i, home=home, bind_port=0, remote_port=telemetry_port)
        for i, home in enumerate(guardian_homes(mission))
    ]
    endpoints = [
        await open_endpoint(("127.0.0.1", range1), range_feed_config(KEYS, 101)),
        await open_endpoint(("127.0.0.1", range2), range_feed_config(KEYS, 102)),
        await open_endpoint(("127.0.0.1", t1a), target1_config(KEYS, 200)),
    ]
    origin = mission.mission.origin
    telemetry = world_feed.Px4Telemetry(
        f"udpin:127.0.0.1:{telemetry_port}", MissionFrame(origin.lat_deg, origin.lon_deg, origin.alt_m)
    )
    feed = world_feed.WorldFeed(mission, KEYS, telemetry)
    try:
        async with MockFleet(configs) as fleet:
            task = asyncio.create_task(feed.run())
            try:
                for _ in range(300):  # up to 6 s for both vehicles' positions and the first datagrams
                    await asyncio.sleep(0.02)
                    if all(e.latest(Kind.RANGE) for e in endpoints[:2]) and endpoints[2].latest(Kind.TARGET1):
                        break
                await asyncio.sleep(0.3)
                assert feed.scene.story_time_s is None  # on the ground, not OFFBOARD: the story waits
                frame = MissionFrame(origin.lat_deg, origin.lon_deg, origin.alt_m)
                target2 = feed.scene.target2_ned_m  # waiting at its (jittered) start
                for drone, endpoint in ((1, endpoints[0]), (2, endpoints[1])):
                    truth = fleet.vehicle(drone).truth()
                    at = frame.to_ned_m(truth.latitude_deg, truth.longitude_deg, truth.altitude_amsl_m)
                    received = endpoint.latest(Kind.RANGE)
                    assert received is not None and received.payload.valid
                    # GLOBAL_POSITION_INT carries mm altitude and 1e-7 deg: centimetres at most.
                    assert received.payload.range_m == pytest.approx(np.linalg.norm(target2 - at), abs=0.05)
                target1 = endpoints[2].latest(Kind.TARGET1)
                assert target1 is not None
                assert np.allclose(target1.payload.position_ned_m, mission.target1.start_ned_m)
            finally:
                task.cancel()
                with pytest.raises(asyncio.CancelledError):
                    await task
    finally:
        feed.close()
        telemetry.close()
        for endpoint in endpoints:
            endpoint.close()


def test_bad_key_file_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    key = tmp_path / "key"
    key.write_text("00" * 32 + "\n")
    key.chmod(0o644)
    assert world_feed.main(["--mission", "dryrun", "--key", str(key)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("world feed: ") and str(key) in err and len(err.strip().splitlines()) == 1


def test_bad_mission_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    key = tmp_path / "key"
    key.write_text("00" * 32 + "\n")
    key.chmod(0o600)
    assert world_feed.main(["--mission", "dryrun", "--key", str(key), "--set", "zones.z1_m=-1"]) == 2
    assert "zones.z1_m" in capsys.readouterr().err
