"""Input checks behind the failsafes: range plausibility, estimator health, geofence, battery, Target 1."""

from __future__ import annotations

import math

import numpy as np

from companion.flight.input_checks import (
    EstimatorHealth,
    RangePlausibility,
    Target1Plausibility,
    inside_geofence,
    known_battery_fraction,
)
from companion.mission import FailsafeSection

LIMITS = FailsafeSection(
    max_range_m=500.0, max_range_rate_m_s=20.0, implausible_ticks=3, max_rejected_ticks=3
)


def test_one_outlier_is_dropped_but_only_a_run_of_them_is_implausible() -> None:
    check = RangePlausibility(LIMITS, range_sigma_m=0.05)
    assert check.check(50.0, 0.0, 100)
    assert not check.check(80.0, 0.1, 100)  # 30 m in 0.1 s: a jump
    assert check.plausible  # one outlier is not a failsafe
    assert check.check(50.5, 0.2, 100)  # consistent with the last good return (20 m/s x 0.2 s)
    for t in (0.3, 0.4, 0.5):
        assert not check.check(600.0, t, 100)  # beyond max_range_m
    assert not check.plausible and check.implausible_total == 4
    assert check.check(51.0, 0.6, 100) and check.plausible


def test_an_accepted_outlier_does_not_refuse_the_good_returns_after_it() -> None:
    """The first return after a reset (nothing to compare with) is 22 m long, as in a dry run with 25 %
    outliers: the next good return is refused, the one after agrees with it and is used, and the check
    stays plausible (it used to refuse good returns for 1.1 s: a range-implausible failsafe)."""
    check = RangePlausibility(LIMITS, range_sigma_m=0.05)
    assert check.check(96.8, 0.0, 100)
    verdicts = [check.check(74.8 + 0.01 * i, 0.05 * (i + 1), 100) for i in range(10)]
    assert verdicts == [False] + [True] * 9
    assert check.plausible and check.implausible_in_row == 0 and check.implausible_total == 1
    assert not check.check(40.0, 0.55, 100) and check.check(74.91, 0.6, 100)  # an outlier is still refused
    check.reset()
    assert math.isnan(check.previous_m)


def test_low_quality_is_implausible() -> None:
    check = RangePlausibility(FailsafeSection(min_range_quality=50), range_sigma_m=0.05)
    assert not check.check(10.0, 0.0, 49) and check.check(10.0, 0.1, 50)


def test_estimator_health() -> None:
    health = EstimatorHealth(LIMITS)
    p = np.zeros(3)
    cov = np.eye(6)
    assert health.update(False, p, cov * math.nan, 0)  # no estimate yet: nothing diverged
    assert health.update(True, p, cov, 0) and health.position_sigma_m == math.sqrt(3)
    assert not health.update(True, p, cov * 1e6, 0)  # sigma beyond max_position_sigma_m
    assert not health.update(True, p * math.nan, cov, 0)
    for refused in (1, 2, 2):  # the estimator's count (a step without a pair keeps it)
        assert health.update(True, p, cov, refused)
    assert not health.update(True, p, cov, 3)  # the gate refused three updates in a row
    assert health.update(True, p, cov, 0)  # an accepted update resets the run


def test_estimator_health_sigma_is_the_numpy_trace_to_the_bit_and_any_non_finite_value_counts() -> None:
    """The update sums the position block's diagonal on floats: the same order as ndarray.trace (a
    different order differs in about one case in five over this dynamic range)."""
    rng = np.random.default_rng(4)
    health = EstimatorHealth(FailsafeSection(max_position_sigma_m=1e300))
    for _ in range(2000):
        a = rng.normal(size=(6, 6)) * rng.lognormal(0.0, 4.0, 6)
        cov = a @ a.T
        assert health.update(True, np.zeros(3), cov, 0)
        assert health.position_sigma_m == float(np.sqrt(max(0.0, float(cov[:3, :3].trace()))))
    for bad in (math.nan, math.inf, -math.inf):
        cov = np.eye(6)
        cov[4, 5] = bad  # off the position block too
        assert not health.update(True, np.zeros(3), cov, 0)
        assert not health.update(True, np.array([0.0, bad, 0.0]), np.eye(6), 0)


def test_geofence_is_a_cylinder_about_the_origin() -> None:
    fence = FailsafeSection(geofence_radius_m=100.0, geofence_max_altitude_m=50.0)
    assert inside_geofence(np.array([60.0, 79.0, -49.0]), fence)
    assert not inside_geofence(np.array([60.0, 81.0, -10.0]), fence)
    assert not inside_geofence(np.array([0.0, 0.0, -51.0]), fence)  # NED: height is -z


def test_battery_remaining_minus_one_or_nan_is_unknown_not_empty() -> None:
    assert math.isnan(known_battery_fraction(-1.0))  # MAVLink's "unknown", as MAVSDK 4 passes it on
    assert math.isnan(known_battery_fraction(-0.01))
    assert math.isnan(known_battery_fraction(math.nan))
    assert known_battery_fraction(0.0) == 0.0 and known_battery_fraction(0.42) == 0.42


def test_an_unknown_battery_triggers_no_battery_failsafe_in_flight() -> None:
    from test_statemachine import reach

    from companion.core.statemachine import MissionState

    h = reach(MissionState.PROTECT)
    h.set(battery_fraction=known_battery_fraction(-1.0))
    for _ in range(20):
        assert h.tick().state is MissionState.PROTECT
    h.set(battery_fraction=known_battery_fraction(0.10))  # known again, and critical: LAND
    assert h.tick().failsafe is not None


def test_an_unknown_battery_is_logged_once_and_again_when_known(tmp_path) -> None:
    import json

    from service_harness import KEYS, test_mission

    from companion.flight.autopilot import Battery
    from companion.flight.flightlog import FlightLog
    from companion.flight.service import GuardianService, ServiceConfig

    service = GuardianService(ServiceConfig(test_mission(), 1, "udpin://127.0.0.1:1", KEYS))
    service.log = FlightLog(tmp_path / "log.jsonl", {"drone": 1})
    fractions = [service._battery_fraction(Battery(r, 16.8)) for r in (0.9, -1.0, -1.0, 0.8)]
    service.log.close()
    assert fractions[0] == 0.9 and math.isnan(fractions[1]) and math.isnan(fractions[2])
    events = [json.loads(line).get("event") for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [e for e in events if e and e.startswith("battery")] == ["battery_unknown", "battery_known"]


def test_a_frozen_range_is_implausible_from_the_third_identical_return() -> None:
    check = RangePlausibility(LIMITS, range_sigma_m=0.05)
    ok = [check.check(r, 0.1 * i, 100) for i, r in enumerate((6.02, 6.0, 6.0, 6.0, 6.0, 6.01, 6.03))]
    assert ok == [True, True, True, False, False, True, True]
    check.reset()
    assert check.check(6.0, 1.0, 100) and check.check(6.0, 1.1, 100)  # the count starts again


T1_LIMITS = FailsafeSection(
    geofence_radius_m=100.0, target1_max_jump_m=5.0, target1_max_speed_m_s=20.0, target1_max_accel_m_s2=5.0
)


def test_target1_on_a_plausible_track_is_used() -> None:
    check = Target1Plausibility(T1_LIMITS)
    for k in range(50):  # 10 m/s east, turning gently, at 10 Hz
        t = 0.1 * k
        assert check.check((0.5 * t * t * 0.2, 10.0 * t, 0.0), (0.2 * t, 10.0, 0.0), t)
    assert check.implausible_total == 0


def test_a_gps_glitch_of_target1_is_refused_and_the_last_plausible_fix_kept() -> None:
    check = Target1Plausibility(T1_LIMITS)
    assert check.check((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0)
    assert not check.check((30.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.1)  # jumped 30 m
    assert "target1_max_jump_m" in check.last_reason
    assert not check.check((0.2, 0.0, 0.0), (1.0, 25.0, 0.0), 0.2)  # a speed it cannot have
    assert "target1_max_speed_m_s" in check.last_reason
    assert not check.check((0.3, 0.0, 0.0), (1.0, 15.0, 0.0), 0.3)  # 0 -> 15 m/s in 0.3 s: 50 m/s^2
    assert "target1_max_accel_m_s2" in check.last_reason
    assert not check.check((120.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.4)  # outside the fence
    assert "geofence" in check.last_reason
    assert check.position_ned_m == (0.0, 0.0, 0.0) and check.implausible_total == 4
    assert check.check((0.5, 0.0, 0.0), (1.0, 0.0, 0.0), 0.5)  # back on its track: used again


def test_a_target1_fix_out_of_order_or_not_finite_is_refused() -> None:
    check = Target1Plausibility(T1_LIMITS)
    assert not check.check((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert check.check((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0)
    assert check.check((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0)  # the same fix again
    assert not check.check((1.5, 0.0, 0.0), (0.0, 0.0, 0.0), 0.9)  # older than the reference
