"""``guardian preflight``: the pure checks, then the whole command against mock PX4 vehicles and the
scripted world (signed Target-1 and range datagrams, an echo peer), on free loopback ports.

Against the mock, each bad setup must fail exactly the check it breaks, naming what is wrong; the bad
setups that need a vehicle each get their own vehicle and run side by side (one fleet, one world) to keep
the file fast.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
from pathlib import Path

import pytest
from service_harness import KEY, KEYS, TEST_OVERRIDES, home_for, test_mission

from companion.commands import cli
from companion.flight.autopilot import Battery, GlobalPosition, GpsInfo, Health
from companion.flight.frames import MissionFrame
from companion.links import LinkKeys
from companion.mission import Mission
from companion.ops.preflight import (
    OFFBOARD_PARAM_RULES,
    AutopilotFacts,
    GatherConfig,
    LinkFacts,
    ParamReading,
    PreflightFacts,
    RangeSample,
    Status,
    all_passed,
    check_altitude_envelope,
    check_autopilot_health,
    check_battery,
    check_companion_link,
    check_geofence,
    check_param,
    check_range_plausible,
    evaluate,
    format_table,
    gather,
)
from sitl.mock_autopilot import Faults, MockFleet
from sitl.mock_autopilot.testing import free_udp_ports, loopback_configs
from sitl.world.scripted import FeedFaults, GuardianSlot, ScriptedWorld

SAFE_PARAMS = {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 0}
RULES = {r.name: r for r in OFFBOARD_PARAM_RULES}
LISTEN_S = 1.5


# --------------------------------------------------------------------------- pure checks


def _param_status(name: str, value: float) -> Status:
    return check_param(RULES[name], ParamReading(value)).status


@pytest.mark.parametrize(
    ("value", "expected"),
    [(0.0, Status.FAIL), (0.01, Status.PASS), (0.5, Status.PASS), (1.0, Status.PASS), (1.01, Status.FAIL),
     (30.0, Status.FAIL), (math.nan, Status.FAIL)],
)  # fmt: skip
def test_com_of_loss_t_rule(value: float, expected: Status) -> None:
    assert _param_status("COM_OF_LOSS_T", value) is expected


@pytest.mark.parametrize("value", range(8))
def test_com_obl_rc_act_rule_allows_only_hold_and_land(value: int) -> None:
    row = check_param(RULES["COM_OBL_RC_ACT"], ParamReading(float(value)))
    assert row.status is (Status.PASS if value in (4, 5) else Status.FAIL)
    assert "COM_OBL_RC_ACT" in row.detail and str(value) in row.detail


@pytest.mark.parametrize("value", range(32))
def test_com_rcl_except_rule_is_bit_2(value: int) -> None:
    assert _param_status("COM_RCL_EXCEPT", value) is (Status.FAIL if value & 4 else Status.PASS)


def test_failing_param_row_names_parameter_value_and_rule() -> None:
    row = check_param(RULES["COM_OBL_RC_ACT"], ParamReading(3.0))
    assert row.name == "param COM_OBL_RC_ACT"
    assert row.detail == "COM_OBL_RC_ACT = 3 (Return): must be 5 (Hold) or 4 (Land)"
    row = check_param(RULES["COM_OF_LOSS_T"], ParamReading(5.0))
    assert row.detail == "COM_OF_LOSS_T = 5 s: must be > 0 and <= 1.0 s"


def test_unreadable_param_fails_naming_it() -> None:
    row = check_param(RULES["COM_RCL_EXCEPT"], ParamReading(error="could not read: TIMEOUT"))
    assert row.status is Status.FAIL
    assert "COM_RCL_EXCEPT: could not read: TIMEOUT" in row.detail


def test_companion_link_params_only_on_serial_links() -> None:
    good = {
        "MAV_1_CONFIG": ParamReading(102),
        "MAV_1_MODE": ParamReading(2),
        "SER_TEL2_BAUD": ParamReading(921600),
    }
    assert check_companion_link("udpin://0.0.0.0:14540", {}).status is Status.SKIP
    assert check_companion_link("serial:///dev/ttyAMA0:921600", good).status is Status.PASS
    bad = {**good, "MAV_1_MODE": ParamReading(0), "SER_TEL2_BAUD": ParamReading(57600)}
    row = check_companion_link("serial:///dev/ttyAMA0:921600", bad)
    assert row.status is Status.FAIL
    assert "MAV_1_MODE = 0: must be 2 (Onboard)" in row.detail and "SER_TEL2_BAUD = 57600" in row.detail
    row = check_companion_link("serial:///dev/ttyTHS0:921600", {**good, "MAV_1_CONFIG": ParamReading(101)})
    assert row.status is Status.FAIL and "MAV_1_CONFIG = 101" in row.detail


def _mission() -> Mission:
    return test_mission(ports=list(range(20001, 20007)))


def _at(mission: Mission, north_m: float, east_m: float, height_m: float) -> GlobalPosition:
    o = mission.mission.origin
    lat, lon, alt = MissionFrame(o.lat_deg, o.lon_deg, o.alt_m).to_geodetic([north_m, east_m, -height_m])
    return GlobalPosition(float(lat), float(lon), float(alt), 0.0)


def _vehicle(mission: Mission, **fields: object) -> AutopilotFacts:
    base: dict[str, object] = {
        "system_id": 1,
        "health": Health(True, True, True, True),
        "gps": GpsInfo(12, "FIX_3D"),
        "position": _at(mission, -4.0, 0.0, 0.0),
        "battery": Battery(0.9, 16.0),
        "params": {name: ParamReading(float(v)) for name, v in SAFE_PARAMS.items()},
    }
    return AutopilotFacts("udpin://0.0.0.0:14540", **{**base, **fields})  # type: ignore[arg-type]


def test_health_lists_every_problem() -> None:
    m = _mission()
    sick = _vehicle(m, health=Health(True, False, False, False), gps=GpsInfo(3, "NO_FIX"))
    row = check_autopilot_health(sick)
    assert row.status is Status.FAIL
    expected = ("global position not ok", "home position not set", "not armable", "GPS NO_FIX, 3 satellites")
    for words in expected:
        assert words in row.detail
    assert check_autopilot_health(_vehicle(m)).status is Status.PASS
    assert check_autopilot_health(_vehicle(m, health=None)).status is Status.FAIL


def test_battery_must_be_above_the_low_threshold() -> None:
    m = _mission()  # failsafe.low_battery_fraction = 0.30
    assert check_battery(_vehicle(m, battery=Battery(0.31, 15.0)), m).status is Status.PASS
    row = check_battery(_vehicle(m, battery=Battery(0.30, 15.0)), m)
    assert row.status is Status.FAIL and "failsafe.low_battery_fraction 30%" in row.detail
    assert check_battery(_vehicle(m, battery=None), m).status is Status.FAIL


def test_preflight_fails_on_an_unknown_battery() -> None:
    m = _mission()
    for remaining in (-1.0, math.nan):
        row = check_battery(_vehicle(m, battery=Battery(remaining, 16.8)), m)
        assert row.status is Status.FAIL and "battery level unknown" in row.detail


def test_geofence_contains_the_start_in_the_mission_frame() -> None:
    m = _mission()  # geofence radius 500 m (default) about the origin
    assert check_geofence(_vehicle(m, position=_at(m, 300.0, 390.0, 0.0)), m).status is Status.PASS  # 492 m
    row = check_geofence(_vehicle(m, position=_at(m, 300.0, 410.0, 0.0)), m)  # 508 m
    assert row.status is Status.FAIL and "508" in row.detail and "outside the geofence" in row.detail
    high = check_geofence(_vehicle(m, position=_at(m, 0.0, 0.0, 130.0)), m)  # above 120 m
    assert high.status is Status.FAIL


def test_altitude_envelope_floor_above_ground_and_takeoff_under_ceiling() -> None:
    m = _mission()  # floor 2 m, ceiling 60 m, take-off 3 m
    assert check_altitude_envelope(_vehicle(m), m).status is Status.PASS
    row = check_altitude_envelope(_vehicle(m, position=_at(m, 0.0, 0.0, 2.5)), m)
    assert row.status is Status.FAIL and "above safety.altitude_floor_m 2 m" in row.detail
    m_low_ceiling = test_mission("safety.altitude_ceiling_m=2.5", ports=list(range(20001, 20007)))
    row = check_altitude_envelope(_vehicle(m_low_ceiling), m_low_ceiling)
    assert row.status is Status.FAIL and "take-off height 3.0 m" in row.detail


def _ranges(values: list[float], dt_s: float = 0.1, valid: bool = True, noise_m: float = 0.01) -> LinkFacts:
    """A feed of ``values`` with a sensor's noise (a few cm, never the same reading three times in a row:
    that is a frozen sensor, which the range check refuses)."""
    samples = tuple(
        RangeSample(v + noise_m * ((3 * i) % 5 - 2), i * dt_s, valid, 100) for i, v in enumerate(values)
    )
    return LinkFacts("127.0.0.1:1", ranges=samples)


def test_range_plausibility_uses_the_service_rule() -> None:
    m = _mission()  # max_range_m 1000, implausible_ticks 10
    assert check_range_plausible(_ranges([80.0] * 20), m).status is Status.PASS
    one_outlier = [80.0] * 10 + [5000.0] + [80.0] * 9
    assert check_range_plausible(_ranges(one_outlier), m).status is Status.PASS  # one outlier is normal
    assert check_range_plausible(_ranges([80.0] * 19 + [5000.0]), m).status is Status.FAIL  # newest bad
    row = check_range_plausible(_ranges([5000.0] * 12 + [80.0] * 3), m)  # ten in a row: the failsafe
    assert row.status is Status.FAIL and "12 of 15 returns implausible" in row.detail
    assert check_range_plausible(_ranges([math.nan] * 5, valid=False), m).status is Status.PASS  # no return
    frozen = check_range_plausible(_ranges([80.0] * 20, noise_m=0.0), m)  # a frozen sensor
    assert frozen.status is Status.FAIL and "18 of 20 returns implausible" in frozen.detail


def _facts(mission: Mission | None, **fields: object) -> PreflightFacts:
    live = LinkFacts("127.0.0.1:1", accepted={"PEER_STATE": 10, "TARGET1": 10}, last_age_s=0.05)
    base: dict[str, object] = {
        "drone_id": 1,
        "listen_s": 1.0,
        "mission": mission,
        "mission_error": None if mission is not None else "m.toml: control.r1_ft = 3: unknown key",
        "key_path": "/k",
        "key_error": None,
        "autopilot": _vehicle(mission or _mission()),
        "peer": live,
        "target1": live,
        "range_feed": LinkFacts("127.0.0.1:1", last_age_s=0.05, ranges=_ranges([80.0] * 10).ranges),
    }
    return PreflightFacts(**{**base, **fields})  # type: ignore[arg-type]


def _by_name(rows) -> dict[str, tuple[Status, str]]:
    return {r.name: (r.status, r.detail) for r in rows}


def test_evaluate_all_pass_and_the_udp_companion_row_does_not_fail() -> None:
    rows = evaluate(_facts(_mission()))
    statuses = {name: status for name, (status, _) in _by_name(rows).items()}
    assert statuses.pop("companion link params") is Status.SKIP
    assert set(statuses.values()) == {Status.PASS}
    assert all_passed(rows)
    assert format_table(rows).endswith("preflight: all checks passed")


def test_evaluate_bad_mission_skips_what_needs_it() -> None:
    rows = _by_name(evaluate(_facts(None, peer=None, target1=None, range_feed=None)))
    assert rows["mission file"] == (Status.FAIL, "m.toml: control.r1_ft = 3: unknown key")
    for name in ("battery", "start inside geofence", "peer reachable", "range feed live"):
        assert rows[name][0] is Status.SKIP
    assert rows["battery"][1] == "needs a valid mission file"
    assert rows["param COM_OBL_RC_ACT"][0] is Status.PASS  # the autopilot needs no mission


def test_evaluate_bad_key_and_no_autopilot_skip_what_needs_them() -> None:
    no_ap = AutopilotFacts("udpin://0.0.0.0:14540", error="no autopilot heard on 'udpin://0.0.0.0:14540'")
    rows = evaluate(_facts(_mission(), key_error="key file /k has mode 0644: ...", autopilot=no_ap))
    by = _by_name(rows)
    assert by["key file"][0] is Status.FAIL and by["autopilot reachable"][0] is Status.FAIL
    assert by["peer reachable"] == (Status.SKIP, "needs the key file")
    assert by["param COM_OF_LOSS_T"] == (Status.SKIP, "needs the autopilot")
    assert by["battery"] == (Status.SKIP, "needs the autopilot")
    assert not all_passed(rows)


# --------------------------------------------------------------------------- against the mock


def _key_file(directory: Path, mode: int = 0o600) -> Path:
    path = directory / "link.key"
    path.write_text(KEY.hex() + "\n")
    os.chmod(path, mode)
    return path


def _failing(rows) -> dict[str, str]:
    return {r.name: r.detail for r in rows if r.status is Status.FAIL}


async def _run_side_by_side(
    cases: list[dict[str, object]],
) -> list[list]:
    """One mock vehicle, mission (own ports) and world slot per case; all preflights at once.

    A case may give ``params`` (over SAFE_PARAMS), ``faults`` (mock), ``feed`` (FeedFaults), ``peer``
    (False: no echo peer), ``home_ne_m`` (start position in the mission frame) and ``keys`` (the key
    preflight holds; the world signs with KEYS).
    """
    # one call for every port, the mocks' own included: ports from separate calls can repeat (a mock's
    # bind port, picked by loopback_configs on its own, once took the world's echo-peer port in CI)
    n = len(cases)
    ports = free_udp_ports(8 * n)
    missions = [test_mission(ports=ports[6 * i : 6 * i + 6]) for i in range(n)]
    client_ports, bind_ports = ports[6 * n : 7 * n], ports[7 * n :]
    configs = []
    for i, (case, mission) in enumerate(zip(cases, missions, strict=True)):
        (config, _), = loopback_configs(
            1,
            instance=i,
            remote_port=client_ports[i],
            bind_port=bind_ports[i],
            home=home_for(mission, case.get("home_ne_m", (-4.0, 0.0))),  # type: ignore[arg-type]
            params={**SAFE_PARAMS, **case.get("params", {})},  # type: ignore[dict-item]
            faults=case.get("faults", Faults()),
        )
        configs.append(config)
    async with MockFleet(configs) as fleet:
        slots = [
            GuardianSlot(1, m, fleet.vehicle(i + 1), echo_peer=bool(c.get("peer", True)),
                         faults=c.get("feed", FeedFaults()))  # type: ignore[arg-type]
            for i, (c, m) in enumerate(zip(cases, missions, strict=True))
        ]  # fmt: skip
        world = await ScriptedWorld(slots, KEYS).start()
        case_keys = [c.get("keys", KEYS) for c in cases]
        try:
            facts = await asyncio.gather(
                *(
                    gather(GatherConfig(1, f"udpin://127.0.0.1:{port}", LISTEN_S), m, None, "k", keys, None)
                    for port, m, keys in zip(client_ports, missions, case_keys, strict=True)
                )
            )
        finally:
            await world.stop()
    return [evaluate(f) for f in facts]


@pytest.mark.slow
async def test_good_setup_passes_every_check_through_the_cli(tmp_path: Path, capsys) -> None:
    ports = free_udp_ports(8)  # the mock's bind port too: ports from separate calls can repeat
    mission = test_mission(ports=ports[:6])
    (config, _), = loopback_configs(
        1, remote_port=ports[6], bind_port=ports[7], home=home_for(mission, (-4.0, 0.0)), params=SAFE_PARAMS
    )
    key = _key_file(tmp_path)
    links = [f"--set=links.{k}=[{ports[2 * i]},{ports[2 * i + 1]}]" for i, k in
             enumerate(("peer_ports", "range_ports", "target1_ports"))]  # fmt: skip
    argv = ["preflight", "--mission", "realistic", "--drone", "1", "--autopilot", f"udpin://127.0.0.1:{ports[6]}",
            "--key", str(key), "--listen-s", str(LISTEN_S), "--json",
            *[f"--set={o}" for o in TEST_OVERRIDES], *links]  # fmt: skip
    async with MockFleet([config]) as fleet:
        slot = GuardianSlot(1, mission, fleet.vehicle(1), echo_peer=True)
        world = await ScriptedWorld([slot], KEYS).start()
        try:
            code = await asyncio.to_thread(cli.main, argv)
        finally:
            await world.stop()
        vehicle = fleet.vehicle(1).truth()
    report = json.loads(capsys.readouterr().out)
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert statuses.pop("companion link params") == "SKIP"  # a UDP link: TELEM2 parameters do not apply
    assert set(statuses.values()) == {"PASS"}, report
    assert report["ok"] is True and code == 0
    assert not vehicle.armed and vehicle.mode.name != "OFFBOARD"  # nothing was commanded
    assert fleet.vehicle(1).params["COM_OBL_RC_ACT"] == 5  # nothing was written


@pytest.mark.slow
async def test_each_unsafe_offboard_parameter_is_named_and_a_wrong_key_shows() -> None:
    cases = [
        {"params": {"COM_OBL_RC_ACT": 3}},  # Return
        {"params": {"COM_OF_LOSS_T": 5.0}},
        {"params": {"COM_RCL_EXCEPT": 4}},  # Offboard ignores RC loss
        {"keys": LinkKeys.single(bytes(range(1, 33)))},  # this drone holds another key than the others
    ]
    obl, loss, rcl, other_key = await _run_side_by_side(cases)
    assert _failing(obl) == {
        "param COM_OBL_RC_ACT": "COM_OBL_RC_ACT = 3 (Return): must be 5 (Hold) or 4 (Land)"
    }
    assert _failing(loss) == {"param COM_OF_LOSS_T": "COM_OF_LOSS_T = 5 s: must be > 0 and <= 1.0 s"}
    assert _failing(rcl) == {
        "param COM_RCL_EXCEPT": "COM_RCL_EXCEPT = 4: bit 2 (Offboard, value 4) must be clear"
    }
    wrong_key = _failing(other_key)  # every datagram is refused, and the rows say why
    assert set(wrong_key) == {"peer reachable", "Target 1 heard", "range feed live"}
    assert "rejected: " in wrong_key["Target 1 heard"] and "bad_mac" in wrong_key["Target 1 heard"]
    assert "bad_mac" in wrong_key["range feed live"]
    # the echo peer refuses our PINGs (and so never answers): nothing at all arrives on the peer port
    assert "nothing valid from drone 2" in wrong_key["peer reachable"]


@pytest.mark.slow
async def test_each_bad_link_or_position_fails_its_own_check() -> None:
    cases = [
        {"peer": False},
        {"feed": FeedFaults(range_silent=True)},
        {"feed": FeedFaults(range_value_m=5000.0)},  # beyond failsafe.max_range_m = 1000
        {"home_ne_m": (450.0, 300.0)},  # 541 m from the origin, geofence radius 500 m
        {"faults": Faults(position_lost_at_s=0.0)},  # the mock's position-loss fault
        {"faults": Faults(battery_fraction=0.2)},  # below failsafe.low_battery_fraction 0.3
    ]
    no_peer, no_range, bad_range, outside, unhealthy, low = await _run_side_by_side(cases)
    assert list(_failing(no_peer)) == ["peer reachable"]
    assert "nothing valid from drone 2" in _failing(no_peer)["peer reachable"]
    assert list(_failing(no_range)) == ["range feed live"]
    assert _by_name(no_range)["range feed plausible"] == (Status.SKIP, "needs a live range feed")
    assert list(_failing(bad_range)) == ["range feed plausible"]
    assert "returns implausible, last 5000.00 m" in _failing(bad_range)["range feed plausible"]
    assert list(_failing(outside)) == ["start inside geofence"]
    assert "540.8 m from the origin" in _failing(outside)["start inside geofence"]
    sick = _failing(unhealthy)  # no position: nothing to place in the geofence either
    assert set(sick) == {"autopilot health", "start inside geofence", "start altitude envelope"}
    assert "global position not ok" in sick["autopilot health"] and "GPS NO_FIX" in sick["autopilot health"]
    assert sick["start inside geofence"] == "no position telemetry received"
    assert list(_failing(low)) == ["battery"]
    assert "20%" in _failing(low)["battery"]


@pytest.mark.slow
async def test_key_file_readable_by_others_fails_and_skips_the_links(tmp_path: Path, capsys) -> None:
    ports = free_udp_ports(8)  # the mock's bind port too: ports from separate calls can repeat
    mission = test_mission(ports=ports[:6])
    (config, _), = loopback_configs(
        1, remote_port=ports[6], bind_port=ports[7], home=home_for(mission, (-4.0, 0.0)), params=SAFE_PARAMS
    )
    key = _key_file(tmp_path, 0o644)
    argv = ["preflight", "--mission", "realistic", "--drone", "1", "--autopilot", f"udpin://127.0.0.1:{ports[6]}",
            "--key", str(key), "--listen-s", "0.5"]  # fmt: skip
    async with MockFleet([config]):
        code = await asyncio.to_thread(cli.main, argv)
    out = capsys.readouterr().out
    assert code == 1
    rows = {line.split()[0] + " " + line.split()[1]: line for line in out.splitlines()[2:-1]}
    assert "FAIL" in rows["key file"] and f"key file {key} has mode 0644" in rows["key file"]
    assert "SKIP" in rows["peer reachable"] and "needs the key file" in rows["peer reachable"]
    assert "PASS" in rows["param COM_OBL_RC_ACT"]  # the autopilot was still checked
    assert out.rstrip().endswith("check(s) FAILED")


async def test_no_autopilot_bad_mission_and_busy_port_are_rows_not_tracebacks(tmp_path: Path, capsys) -> None:
    ports = free_udp_ports(7)
    key = _key_file(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission\n")
    argv = ["preflight", "--mission", str(bad), "--drone", "2", "--autopilot", f"udpin://127.0.0.1:{ports[6]}",
            "--key", str(key), "--listen-s", "0.5", "--connect-timeout-s", "0.5", "--json"]  # fmt: skip
    code = await asyncio.to_thread(cli.main, argv)
    report = {c["name"]: c for c in json.loads(capsys.readouterr().out)["checks"]}
    assert code == 1
    assert report["mission file"]["status"] == "FAIL" and "not valid TOML" in report["mission file"]["detail"]
    assert report["autopilot reachable"]["status"] == "FAIL"
    assert "no autopilot heard" in report["autopilot reachable"]["detail"]
    assert report["param COM_OF_LOSS_T"] == {"name": "param COM_OF_LOSS_T", "status": "SKIP",
                                             "detail": "needs the autopilot"}  # fmt: skip
    assert report["range feed live"]["detail"] == "needs a valid mission file"

    # the mission is fine, but this drone's service still holds the peer port
    mission = test_mission(ports=ports[:6])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", mission.links.peer_ports[0]))
        facts = await gather(
            GatherConfig(1, f"udpin://127.0.0.1:{ports[6]}", 0.5, connect_timeout_s=0.5),
            mission, None, str(key), KEYS, None,
        )  # fmt: skip
    rows = _failing(evaluate(facts))
    assert "stop this drone's guardian service first" in rows["peer reachable"]
    assert "no autopilot heard" in rows["autopilot reachable"]


async def test_malformed_autopilot_url_is_a_failing_row(tmp_path: Path, capsys) -> None:
    ports = free_udp_ports(6)
    links = [f"--set=links.{k}=[{ports[2 * i]},{ports[2 * i + 1]}]" for i, k in
             enumerate(("peer_ports", "range_ports", "target1_ports"))]  # fmt: skip
    argv = ["preflight", "--mission", "realistic", "--drone", "1", "--autopilot", "nonsense",
            "--key", str(_key_file(tmp_path)), "--listen-s", "0.5", "--json", *links]  # fmt: skip
    code = await asyncio.to_thread(cli.main, argv)
    report = {c["name"]: c for c in json.loads(capsys.readouterr().out)["checks"]}
    assert code == 1
    assert "--autopilot 'nonsense'" in report["autopilot reachable"]["detail"]


def test_serial_links_also_read_the_telem2_parameters() -> None:
    from companion.ops.preflight import params_to_read

    offboard = [("COM_OF_LOSS_T", False), ("COM_OBL_RC_ACT", True), ("COM_RCL_EXCEPT", True)]
    assert params_to_read("udpin://0.0.0.0:14540") == offboard
    assert params_to_read("serial:///dev/ttyAMA0:921600") == [
        *offboard, ("MAV_1_CONFIG", True), ("MAV_1_MODE", True), ("SER_TEL2_BAUD", True)
    ]
