"""Mission files: shipped missions validate; bad input is refused clearly (companion.mission)."""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources

import pytest

from companion.mission import (
    Mission,
    MissionError,
    load_mission,
    mission_from_dict,
    parse_override,
    shipped_missions,
)


def _raw(name: str = "paper") -> dict:
    return tomllib.loads(resources.files("companion.missions").joinpath(f"{name}.toml").read_text())


def test_shipped_missions_load_into_frozen_dataclasses() -> None:
    assert {"paper", "realistic"} <= set(shipped_missions())
    for name in shipped_missions():
        m = load_mission(name)
        assert isinstance(m, Mission)
        with pytest.raises(dataclasses.FrozenInstanceError):
            m.control.alpha = 0.5  # type: ignore[misc]


def test_paper_mission_stores_per_step_values_per_second() -> None:
    m = load_mission("paper")
    dt = 1.0 / m.mission.rate_hz
    assert m.mission.rate_hz == 10.0
    assert 2 * dt / m.control.orbit_period_s == pytest.approx(1 / 40)  # nu
    assert m.control.vertical_period_s == pytest.approx(16 * dt)  # g(k) = 0.3 cos(k pi / 8)
    assert m.control.iota_m_s * dt == pytest.approx(0.03)  # iota per step
    assert (m.control.alpha, m.control.r1_m, m.control.r2_m, m.control.r_bar_m) == (-0.001, 5.8, 3.0, 0.1)
    assert m.estimator.forgetting_factor == 0.45


def test_realistic_mission_stays_inside_px4_default_limits_and_above_the_floor() -> None:
    m = load_mission("realistic")
    s, c = m.safety, m.control
    assert s.max_speed_xy_m_s <= 12 and s.max_speed_up_m_s <= 3 and s.max_speed_down_m_s <= 1.5
    lowest_orbit = c.height_above_target1_m - c.vertical_amplitude * c.r1_m
    assert lowest_orbit > s.altitude_floor_m
    assert m.mission.engagement == "auto"
    assert 60 <= m.mission.duration_s <= 80


# missions/evasive.toml's header: "Changes from dryrun.toml, nothing else"
EVASIVE_CHANGES_FROM_DRYRUN = (
    "mission.name=evasive",
    "target2.mode=evasive",
    "target2.weave_amplitude_m=1.0",
    "estimator.kind=gsf",
    "estimator.v_check_m_s=6.0",
    "estimator.process_accel_m_s2=0.6",
    "control.vertical_amplitude=0.15",
    "control.vertical_period_s=2.5",
    "control.vertical_amplitude_target2=-1.0",
    "control.elevation_target2=-0.8",
    "control.takedown_lead_s=0.5",
    "control.takedown_level_m=1.0",
    "control.r2_m=5.0",
    "zones.closing_speed_m_s=1.0",
    "zones.z2_m=24.0",
    "zones.z3_m=36.0",
)


def test_evasive_mission_is_dryrun_with_the_changes_its_header_lists() -> None:
    evasive = load_mission("evasive")
    assert evasive == load_mission("dryrun", EVASIVE_CHANGES_FROM_DRYRUN)
    assert evasive.target2.mode == "evasive" and evasive.estimator.kind == "gsf"
    # realistic's issue-16 estimator and orbit, as the header says
    realistic = load_mission("realistic")
    assert evasive.estimator == realistic.estimator
    shared = ("vertical_amplitude", "vertical_period_s", "elevation_target2", "takedown_lead_s", "r2_m")
    assert all(getattr(evasive.control, k) == getattr(realistic.control, k) for k in shared)


@pytest.mark.parametrize(
    ("section", "key", "value", "expected"),
    [
        ("control", "r1_ft", 3.0, "control.r1_ft = 3.0: unknown key (did you mean 'r1_m'?"),
        ("control", "colour", "red", "control.colour = 'red': unknown key"),
        ("control", "alpha", "fast", "control.alpha = 'fast': expected a number"),
        ("control", "alpha", 1.5, "control.alpha = 1.5: out of range"),
        ("zones", "latch_takedown", 1, "zones.latch_takedown = 1: expected true or false"),
        ("estimator", "kind", "ukf", "estimator.kind = 'ukf': must be one of 'tpe', 'kf', 'ekf'"),
        ("mission", "engagement", "maybe", "mission.engagement = 'maybe': must be one of 'operator', 'auto'"),
        ("mission", "rate_hz", 0.0, "mission.rate_hz = 0.0: out of range"),
        (
            "guardians",
            "start_ned_m",
            [[0, 0, 0]],
            "guardians.start_ned_m = [[0, 0, 0]]: expected an array of 2",
        ),
        ("zones", "z1_m", 30.0, "zones.z2_m = 12.0: must be greater than zones.z1_m (30.0)"),
        ("safety", "altitude_floor_m", 2000.0, "safety.altitude_ceiling_m = 1000.0: must be above"),
    ],
)
def test_bad_values_are_refused_with_the_key_path_and_the_value(section, key, value, expected) -> None:
    raw = _raw()
    raw[section][key] = value
    with pytest.raises(MissionError) as err:
        mission_from_dict(raw)
    assert expected in str(err.value)


def test_missing_keys_sections_and_nested_errors_name_their_path() -> None:
    raw = _raw()
    del raw["control"]["r2_m"]
    with pytest.raises(MissionError, match=r"control\.r2_m: missing required key"):
        mission_from_dict(raw)
    raw = _raw()
    del raw["sensor"]
    with pytest.raises(MissionError, match="sensor: missing required key"):
        mission_from_dict(raw)
    raw = _raw()
    raw["mission"]["origin"]["lat_deg"] = 123.0
    with pytest.raises(MissionError, match=r"mission\.origin\.lat_deg = 123\.0: out of range"):
        mission_from_dict(raw)
    raw = _raw()
    raw["surprise"] = {"x": 1}
    with pytest.raises(MissionError, match=r"surprise = .*unknown key"):
        mission_from_dict(raw)


def test_overrides_are_parsed_as_toml_and_validated() -> None:
    assert parse_override("estimator.kind=ekf") == ("estimator.kind", "ekf")
    assert parse_override("control.alpha = 0.5") == ("control.alpha", 0.5)
    assert parse_override("zones.latch_takedown=false") == ("zones.latch_takedown", False)
    m = load_mission("paper", ["estimator.kind=kf", "sensor.range_sigma_m=0.05"])
    assert (m.estimator.kind, m.sensor.range_sigma_m) == ("kf", 0.05)
    with pytest.raises(MissionError, match=r"estimator\.knd = 'kf': unknown key"):
        load_mission("paper", ["estimator.knd=kf"])
    with pytest.raises(MissionError, match=r"expected dotted\.key=value"):
        load_mission("paper", ["estimator.kind"])


def test_missions_resolve_by_path_or_name(tmp_path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(resources.files("companion.missions").joinpath("paper.toml").read_text())
    assert load_mission(str(path)).mission.name == "paper"
    with pytest.raises(MissionError, match="no such file or shipped mission"):
        load_mission("no-such-mission")
    with pytest.raises(MissionError, match="No such file"):
        load_mission(str(tmp_path / "absent.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission\n")
    with pytest.raises(MissionError, match="not valid TOML"):
        load_mission(str(bad))


def test_vertical_amplitude_around_target2_defaults_to_the_orbit_amplitude() -> None:
    assert load_mission("paper").control.vertical_amplitude_target2 == -1.0  # -1: same as vertical_amplitude
    wide = load_mission("paper", ["control.vertical_amplitude_target2=1.0"])
    assert wide.control.vertical_amplitude_target2 == 1.0
    with pytest.raises(MissionError, match=r"control\.vertical_amplitude_target2 = -0\.5: must be -1"):
        load_mission("paper", ["control.vertical_amplitude_target2=-0.5"])


# --------------------------------------------------------------------------- flight safety (issue 15)


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("flight.watchdog_deadline_s=10", "flight.watchdog_deadline_s = 10"),
        ("flight.watchdog_deadline_s=0.05", "flight.watchdog_deadline_s = 0.05"),  # < 2 periods at 20 Hz
        ("safety.altitude_floor_m=-50", "safety.altitude_floor_m = -50"),
        ("safety.min_separation_m=0", "safety.min_separation_m = 0"),
        ("failsafe.peer_timeout_s=60", "failsafe.peer_timeout_s = 60"),
        ("failsafe.range_timeout_s=60", "failsafe.range_timeout_s = 60"),
        ("failsafe.range_timeout_s=0.05", "failsafe.range_timeout_s = 0.05"),
        ("failsafe.peer_timeout_s=0.1", "failsafe.peer_timeout_s = 0.1"),  # < 2 periods at 10 Hz
        ("flight.interception_radius_m=31", "flight.interception_radius_m = 31"),  # > z3 (30 m)
        # = r2 (5 m), < z3
        ("flight.interception_radius_m=5.0", "flight.interception_radius_m = 5.0: must be less than c"),
        ("safety.altitude_ceiling_m=200", "safety.altitude_ceiling_m = 200"),  # above the fence
        ("target1.speed_m_s=40", "target1.speed_m_s = 40"),  # above target1_max_speed_m_s
    ],
)
def test_unsafe_flight_values_are_refused_naming_their_key(override: str, key: str) -> None:
    with pytest.raises(MissionError, match=key.replace(".", r"\.")):
        load_mission("realistic", [override])


def test_interception_radius_beyond_the_loss_radius_is_refused() -> None:
    with pytest.raises(MissionError, match=r"flight\.interception_radius_m = 3.0: must not exceed"):
        load_mission("realistic", ["flight.interception_radius_m=3.0", "flight.loss_radius_m=2.0"])


def test_simulation_missions_keep_the_papers_values_and_are_not_flyable() -> None:
    from companion.mission import check_flyable

    paper = load_mission("paper")
    assert paper.mission.purpose == "simulation"
    assert paper.safety.altitude_floor_m == -100.0 and paper.safety.min_separation_m == 0.0
    why = check_flyable(paper, autopilot_is_mock=True, allow_auto_engagement=True)
    assert why is not None and "mission.purpose" in why
    with pytest.raises(MissionError, match=r"safety\.altitude_floor_m = -100"):
        load_mission("paper", ['mission.purpose="flight"'])


def test_auto_engagement_is_flyable_only_on_the_mock_or_when_allowed_explicitly() -> None:
    from companion.mission import check_flyable

    auto = load_mission("realistic")
    assert auto.mission.engagement == "auto"
    why = check_flyable(auto, autopilot_is_mock=False, allow_auto_engagement=False)
    assert why is not None and "mission.engagement" in why and "--allow-auto-engagement" in why
    assert check_flyable(auto, autopilot_is_mock=True, allow_auto_engagement=False) is None
    assert check_flyable(auto, autopilot_is_mock=False, allow_auto_engagement=True) is None
    operator = load_mission("realistic", ['mission.engagement="operator"'])
    assert check_flyable(operator, autopilot_is_mock=False, allow_auto_engagement=False) is None


def test_section_fingerprints_are_stable_and_name_the_section_that_differs() -> None:
    from companion.mission import SECTION_NAMES, differing_sections, section_fingerprints

    a = section_fingerprints(load_mission("realistic"))
    assert a == section_fingerprints(load_mission("realistic")) and len(a) == len(SECTION_NAMES) <= 16
    b = section_fingerprints(load_mission("realistic", ["safety.min_separation_m=1.0"]))
    assert differing_sections(a, b) == ["safety"]
    c = section_fingerprints(load_mission("realistic", ["failsafe.peer_timeout_s=0.6", "control.r1_m=5.0"]))
    assert differing_sections(a, c) == ["control", "failsafe"]
    # each drone's own addresses and ports are not compared
    own_links = ["links.peer_host='10.0.0.2'", "links.peer_ports=[1, 2]"]
    d = section_fingerprints(load_mission("realistic", own_links))
    assert "links" not in SECTION_NAMES and d == a
