"""The dry run's world side: feeds validate with the links' validator, the hit rule and Target 2's fall,
the peer relay, the ports the services get, the key file."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import stat
import time
from dataclasses import replace

import numpy as np
import pytest

from companion.links import DatagramValidator, load_keys, range_feed_config, target1_config
from companion.links.codec import Range, Target1
from companion.mission import load_mission
from sitl.dryrun.feeds import TARGET1_SENDER, FeedSocket, range_payloads, range_sender_id, target1_payload
from sitl.dryrun.keyfile import write_key_file
from sitl.dryrun.ports import ServicePorts, ephemeral_low, service_overrides
from sitl.dryrun.relay import PeerRelay
from sitl.dryrun.scene import Scene, first_hit, target1_velocity_ned_m_s
from sitl.world.model import target1_position_ned_m


@pytest.fixture
def keys(tmp_path):
    return load_keys(write_key_file(tmp_path / "link.key"))


def _receiver() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    return sock


def test_key_file_is_private_loadable_and_never_reused(tmp_path) -> None:
    path = write_key_file(tmp_path / "k")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert len(load_keys(path).signing_key) == 32
    assert load_keys(write_key_file(tmp_path / "k2")).signing_key != load_keys(path).signing_key
    with pytest.raises(FileExistsError):
        write_key_file(path)


def test_range_datagrams_validate_as_the_service_checks_them(keys) -> None:
    m = load_mission("dryrun")
    rx = _receiver()
    feed = FeedSocket(range_sender_id(1), keys, [rx.getsockname()], np.random.default_rng(0))
    guardians = np.array([[0.0, -8.0, -10.0], [0.0, 8.0, -10.0]])
    target2 = np.array([30.0, 0.0, -20.0])
    sensor = replace(m.sensor, dropout_probability=0.0, outlier_probability=0.0)
    payloads = range_payloads(sensor, guardians, target2, True, time.time(), np.random.default_rng(1))
    assert len(payloads) == 2
    assert feed.send(payloads[0]) == 1
    validator = DatagramValidator(range_feed_config(keys, 101))
    datagram = validator.accept(rx.recv(200), time.time())
    assert datagram is not None, validator.counters()
    got = datagram.payload
    assert isinstance(got, Range) and got.valid and got.quality == 90
    true_range = float(np.linalg.norm(guardians[0] - target2))
    assert abs(got.range_m - true_range) < 5 * m.sensor.range_sigma_m
    assert got.range_m == payloads[0].range_m
    # The other guardian's validator refuses guardian 1's sensor.
    feed.send(payloads[0])
    other = DatagramValidator(range_feed_config(keys, 102))
    assert other.accept(rx.recv(200), time.time()) is None
    assert other.counters()["rejected"] == {"unexpected_sender": 1}
    feed.close()
    rx.close()


def test_no_return_after_target2_fell_is_a_valid_datagram(keys) -> None:
    m = load_mission("dryrun")
    rx = _receiver()
    feed = FeedSocket(range_sender_id(2), keys, [rx.getsockname()], np.random.default_rng(0))
    payloads = range_payloads(
        m.sensor, np.zeros((2, 3)), np.ones(3), False, time.time(), np.random.default_rng(0)
    )
    assert not any(p.valid for p in payloads) and all(math.isnan(p.range_m) for p in payloads)
    feed.send(payloads[1])
    datagram = DatagramValidator(range_feed_config(keys, 102)).accept(rx.recv(200), time.time())
    assert datagram is not None and datagram.payload.valid is False
    feed.close()
    rx.close()


def test_target1_broadcast_reaches_both_ports_and_validates(keys) -> None:
    rx1, rx2 = _receiver(), _receiver()
    feed = FeedSocket(TARGET1_SENDER, keys, [rx1.getsockname(), rx2.getsockname()], np.random.default_rng(0))
    payload = target1_payload(np.array([1.0, 2.0, 0.0]), np.array([0.5, 0.0, 0.0]), time.time())
    assert feed.send(payload) == 2
    for rx in (rx1, rx2):
        datagram = DatagramValidator(target1_config(keys, 200)).accept(rx.recv(200), time.time())
        assert datagram is not None
        assert isinstance(datagram.payload, Target1) and datagram.payload.position_ned_m == (1.0, 2.0, 0.0)
        rx.close()
    feed.close()


def test_injected_loss_drops_about_that_share_and_counts_it(keys) -> None:
    rx = _receiver()
    feed = FeedSocket(200, keys, [rx.getsockname()], np.random.default_rng(3), loss_fraction=0.2)
    payload = target1_payload(np.zeros(3), np.zeros(3), time.time())
    for _ in range(2000):
        feed.send(payload)
    assert feed.counters.sent + feed.counters.dropped == 2000
    assert 300 < feed.counters.dropped < 500
    assert feed.send(payload, silenced=True) == 0
    feed.close()
    rx.close()


def test_target1_velocity_is_the_derivative_of_its_path() -> None:
    cfg = load_mission("dryrun").target1
    for t in (0.0, 10.0, 40.0):
        h = 1e-4
        ahead, behind = target1_position_ned_m(cfg, t + h, 1)[0], target1_position_ned_m(cfg, t - h, 1)[0]
        numeric = (ahead - behind) / (2 * h)
        np.testing.assert_allclose(target1_velocity_ned_m_s(cfg, t), numeric, atol=1e-6)


def test_hit_rule_picks_the_closest_guardian_within_the_capture_radius() -> None:
    t2 = np.array([10.0, 0.0, -10.0])
    assert first_hit(np.array([[0.0, 0.0, -10.0], [10.0, 0.7, -10.0]]), t2, 0.6) is None
    assert first_hit(np.array([[10.0, 0.5, -10.0], [10.0, 0.3, -10.0]]), t2, 0.6) == 2
    assert first_hit(np.array([[10.0, 0.0, -10.6], [0.0, 0.0, 0.0]]), t2, 0.6) == 1


def test_scene_waits_for_the_story_then_target2_approaches_then_falls_after_a_hit() -> None:
    m = load_mission("dryrun")
    scene = Scene(m, np.random.default_rng(0))
    start = scene.target2_ned_m.copy()
    far = np.array([[0.0, -8.0, -10.0], [0.0, 8.0, -10.0]])
    assert scene.step(0.02, far) is None
    np.testing.assert_array_equal(scene.target2_ned_m, start)  # no story yet: nothing moves
    scene.start_story()
    d0 = scene.target2_to_target1_m()
    for _ in range(50):
        scene.step(0.02, far)
    assert scene.story_time_s == pytest.approx(1.0)
    assert np.linalg.norm(scene.target2_ned_m - start) == pytest.approx(m.target2.speed_m_s, rel=1e-6)
    assert scene.target2_to_target1_m() < d0
    assert scene.target2_returns
    on_it = np.array([scene.target2_ned_m + np.array([0.0, 0.3, 0.0]), [0.0, 8.0, -10.0]])
    hit = scene.step(0.02, on_it)
    assert hit is not None and hit.guardian == 1 and not hit.inside_z1
    assert hit.target2_to_target1_m > m.zones.z1_m
    assert not scene.target2_returns
    assert scene.step(0.02, on_it) is None  # a hit happens once
    where = scene.target2_ned_m.copy()
    for _ in range(200):  # 4 s: a fall from ~24 m takes ~2.2 s
        scene.step(0.02, far)
    assert scene.target2_ned_m[2] == pytest.approx(scene.ground_z_m)
    np.testing.assert_allclose(scene.target2_ned_m[:2], where[:2])
    np.testing.assert_array_equal(scene.target2_velocity_ned_m_s, 0.0)


def test_no_respawn_by_default_and_a_new_target2_after_each_hit_with_respawn() -> None:
    m = load_mission("dryrun")
    assert m.sim.target2_respawn_s == 0.0  # the default dry run: one Target 2
    far = np.array([[0.0, -8.0, -10.0], [0.0, 8.0, -10.0]])

    def hit_now(scene: Scene) -> None:
        on_it = np.array([scene.target2_ned_m + np.array([0.0, 0.3, 0.0]), [0.0, 8.0, -10.0]])
        assert scene.step(0.02, on_it) is not None

    scene = Scene(m, np.random.default_rng(0))
    scene.start_story()
    hit_now(scene)
    for _ in range(1000):  # 20 s
        scene.step(0.02, far)
    assert not scene.target2_returns and scene.attacks == 1 and len(scene.hits) == 1

    respawn_s = 5.0
    m = load_mission("dryrun", [f"sim.target2_respawn_s={respawn_s}", "target2.start_jitter_m=0.0"])
    scene = Scene(m, np.random.default_rng(0))
    scene.start_story()
    for _ in range(500):  # 10 s of the first attack: Target 1 has moved too
        scene.step(0.02, far)
    hit_now(scene)
    hit_t = scene.story_time_s
    while not scene.target2_returns:  # fallen; nothing until the re-spawn
        scene.step(0.02, far)
        assert scene.story_time_s < hit_t + respawn_s + 0.1
    assert scene.story_time_s - hit_t >= respawn_s and scene.attacks == 2
    moved = scene.target1_ned_m - np.asarray(m.target1.start_ned_m)
    expected = np.asarray(m.target2.start_ned_m) + moved
    assert np.linalg.norm(scene.target2_ned_m - expected) < 2 * 0.02 * m.target2.speed_m_s + 0.02
    hit_now(scene)
    assert len(scene.hits) == 2 and scene.hits[1].story_time_s > scene.hits[0].story_time_s


def test_service_overrides_point_each_guardian_at_its_relay_port() -> None:
    ports = ServicePorts(autopilot=(1, 2), peer=(11, 12), range=(21, 22), target1=(31, 32))
    g1 = service_overrides(ports, 1, (41, 42))
    g2 = service_overrides(ports, 2, (41, 42))
    assert "links.peer_ports=[11, 41]" in g1  # binds 11, sends to the relay's 41
    assert "links.peer_ports=[42, 12]" in g2  # binds 12, sends to the relay's 42
    assert "links.range_ports=[21, 22]" in g1 and "links.target1_ports=[31, 32]" in g2
    assert 'links.bind_host="127.0.0.1"' in g1
    assert ports.autopilot_url(2) == "udpin://127.0.0.1:2"
    reserved, held = ServicePorts.reserve()
    ports_now = reserved.all()
    assert len(set(ports_now)) == 8 and max(ports_now) < ephemeral_low()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock, pytest.raises(OSError):
        sock.bind(("127.0.0.1", ports_now[0]))  # held until released
    held.release()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", ports_now[0]))


async def test_relay_forwards_both_ways_from_the_address_each_guardian_sends_to() -> None:
    g1, g2 = _receiver(), _receiver()
    for s in (g1, g2):
        s.setblocking(False)
    relay = await PeerRelay.open((g1.getsockname()[1], g2.getsockname()[1]), np.random.default_rng(0))
    r1, r2 = relay.relay_ports
    loop = asyncio.get_running_loop()
    try:
        g1.sendto(b"from-1", ("127.0.0.1", r1))
        data, source = await asyncio.wait_for(loop.sock_recvfrom(g2, 100), 2.0)
        assert data == b"from-1" and source == ("127.0.0.1", r2)  # g2 sends to r2: replies go back
        g2.sendto(b"from-2", source)
        data, source = await asyncio.wait_for(loop.sock_recvfrom(g1, 100), 2.0)
        assert data == b"from-2" and source == ("127.0.0.1", r1)
        relay.blocked = lambda: True
        g1.sendto(b"cut", ("127.0.0.1", r1))
        g2.sendto(b"cut", ("127.0.0.1", r2))
        for _ in range(100):
            if sum(relay.counters.dropped) == 2:
                break
            await asyncio.sleep(0.01)
        assert relay.counters.dropped == [1, 1] and relay.counters.forwarded == [1, 1]
    finally:
        relay.close()
        g1.close()
        g2.close()
