"""Monte Carlo: fixed-seed regression per estimator, determinism across workers (sitl.sim.montecarlo)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.mission import load_mission
from sitl.sim.montecarlo import run_montecarlo, summarise

# Recorded with: run_montecarlo(load_mission("paper", ["estimator.kind=" + kind]), 12, seed=7, workers=1).
# A change of the algorithm that moves these numbers must be deliberate (re-record and say why).
REGRESSION = {
    "tpe": (0.16666666666666666, 0.9166666666666666, 1.5617372356158623, 31.3),
    "kf": (1.0, 1.0, 0.04061257261508091, 29.3),
    "ekf": (1.0, 1.0, 0.024435175159266652, 29.3),
}


@pytest.mark.parametrize("kind", ["tpe", "kf", "ekf"])
def test_fixed_seed_regression(kind: str) -> None:
    mission = load_mission("paper", [f"estimator.kind={kind}"])
    metrics, _, elapsed = run_montecarlo(mission, 12, seed=7, workers=1)
    s = summarise(metrics, mission, 7, elapsed)
    got = (s["success_rate"], s["capture_rate"], s["t2_error_rmse_m"]["monitor"], s["time_to_capture_s"])
    expected = REGRESSION[kind]
    assert got[0] == pytest.approx(expected[0])
    assert got[1] == pytest.approx(expected[1])
    assert got[2] == pytest.approx(expected[2], rel=1e-6)
    if expected[3] is None:
        assert got[3] is None
    else:
        assert got[3] == pytest.approx(expected[3], rel=1e-9)


def test_paper_behaviour_in_brief() -> None:
    """The faithful TPE loop fails, the Kalman filter on the same varpi succeeds (paper-notes)."""
    tpe = load_mission("paper")
    kf = load_mission("paper", ["estimator.kind=kf"])
    m_tpe, _, e1 = run_montecarlo(tpe, 10, seed=3, workers=1)
    m_kf, _, e2 = run_montecarlo(kf, 10, seed=3, workers=1)
    s_tpe, s_kf = summarise(m_tpe, tpe, 3, e1), summarise(m_kf, kf, 3, e2)
    assert s_tpe["t2_error_rmse_m"]["monitor"] > 0.5
    assert s_kf["t2_error_rmse_m"]["monitor"] < 0.06
    assert s_kf["success_rate"] == 1.0
    assert s_kf["tracking_error_rmse_m"]["t1"] < 1e-3


def test_result_does_not_depend_on_the_number_of_workers() -> None:
    mission = load_mission("paper", ["estimator.kind=kf", "mission.duration_s=5"])
    a, _, _ = run_montecarlo(mission, 1010, seed=11, workers=1)  # two chunks
    b, _, _ = run_montecarlo(mission, 1010, seed=11, workers=2)
    np.testing.assert_array_equal(a.est_sq_sum, b.est_sq_sum)
    np.testing.assert_array_equal(a.captured, b.captured)


def test_realistic_mission_tells_the_whole_story_inside_px4_limits() -> None:
    mission = load_mission("realistic")
    metrics, _, elapsed = run_montecarlo(mission, 20, seed=5, workers=1)
    s = summarise(metrics, mission, 5, elapsed)
    assert all(s["t2_error_rmse_m"][phase] is not None for phase in ("protect", "monitor", "takedown"))
    assert s["success_rate"] >= 0.9
    assert 30.0 < s["time_to_capture_s"] < mission.mission.duration_s
    limits = mission.safety
    assert (
        s["max_speed_command_m_s"] <= (limits.max_speed_xy_m_s**2 + limits.max_speed_up_m_s**2) ** 0.5 + 1e-9
    )


def test_evasive_mission_intercepts_its_evasive_target2_outside_z1() -> None:
    """missions/evasive.toml (issue 16): the dry run's story against the weaving, randomly accelerating
    Target 2, on the PX4 vehicle model."""
    mission = load_mission("evasive")
    assert (mission.target2.mode, mission.sim.vehicle_model) == ("evasive", "px4")
    metrics, _, elapsed = run_montecarlo(mission, 40, seed=5, workers=1)
    s = summarise(metrics, mission, 5, elapsed)
    assert s["success_rate"] >= 0.9
    assert s["time_to_capture_s"] < mission.mission.duration_s
