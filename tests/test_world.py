"""The world model (sitl.world.model): Target 1's path, Target 2's motion, the range sensor."""

from __future__ import annotations

import math

import numpy as np

from companion.mission import load_mission
from sitl.world.model import (
    make_target2,
    measure_ranges,
    ou_stationary_sigma_m_s,
    step_target2,
    target1_position_ned_m,
)


def test_target1_drives_its_arc_at_constant_speed_on_the_ground() -> None:
    cfg = load_mission("paper").target1
    t = np.arange(0.0, 60.0, 0.1)
    pos = np.array([target1_position_ned_m(cfg, float(x), 1)[0] for x in t])
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / 0.1
    np.testing.assert_allclose(speed, cfg.speed_m_s, rtol=1e-3)
    assert np.all(pos[:, 2] == cfg.start_ned_m[2])
    heading = np.degrees(np.arctan2(np.diff(pos[:, 1]), np.diff(pos[:, 0])))
    assert heading[-1] < heading[0]  # negative turn rate = left turn (heading decreasing)


def test_target2_straight_flies_at_its_speed_towards_the_aim_point() -> None:
    m = load_mission("paper")
    rng = np.random.default_rng(0)
    t2 = make_target2(m.target2, 5, rng)
    t1 = target1_position_ned_m(m.target1, 0.0, 5)
    before = np.linalg.norm(t2.position_ned_m - (t1 - [0, 0, m.target2.aim_height_m]), axis=1)
    t2 = step_target2(m.target2, t2, t1, 0.0, 0.1, rng)
    np.testing.assert_allclose(np.linalg.norm(t2.velocity_ned_m_s, axis=1), m.target2.speed_m_s)
    after = np.linalg.norm(t2.position_ned_m - (t1 - [0, 0, m.target2.aim_height_m]), axis=1)
    np.testing.assert_allclose(before - after, 0.1 * m.target2.speed_m_s, atol=1e-9)


def test_evasive_target2_weaves_within_its_speed_bound() -> None:
    m = load_mission("realistic", ["target2.mode=evasive", "target2.accel_sigma_m_s2=5.0"])
    rng = np.random.default_rng(1)
    t2 = make_target2(m.target2, 200, rng)
    t1 = target1_position_ned_m(m.target1, 0.0, 200)
    speeds, lateral = [], []
    for k in range(300):
        t2 = step_target2(m.target2, t2, t1, k * 0.05, 0.05, rng)
        speeds.append(np.linalg.norm(t2.velocity_ned_m_s, axis=1))
        lateral.append(t2.velocity_ned_m_s[:, 1])
    assert np.max(speeds) <= m.target2.max_speed_m_s + 1e-9
    assert np.std(np.array(lateral)) > 0.3  # it does weave


def _evasive_velocity_samples(rate_hz: float, times_s: tuple[float, ...], batch: int) -> list[np.ndarray]:
    """Target 2's velocity (B,3) at ``times_s`` when it is the random perturbation alone (no pursuit, no
    weave, no cap), stepped at ``rate_hz`` from rest."""
    m = load_mission(
        "realistic",
        [
            "target2.mode=evasive",
            "target2.speed_m_s=0",
            "target2.weave_amplitude_m=0",
            "target2.max_speed_m_s=100",
            f"mission.rate_hz={rate_hz}",
        ],
    )
    rng = np.random.default_rng(round(rate_hz))
    t2 = make_target2(m.target2, batch, rng)
    t1 = target1_position_ned_m(m.target1, 0.0, batch)
    dt = 1.0 / rate_hz
    wanted = {round(t * rate_hz): t for t in times_s}
    out: dict[float, np.ndarray] = {}
    for k in range(1, max(wanted) + 1):
        t2 = step_target2(m.target2, t2, t1, (k - 1) * dt, dt, rng)
        if k in wanted:
            out[wanted[k]] = t2.velocity_ned_m_s.copy()
    return [out[t] for t in times_s]


def test_random_acceleration_has_the_same_statistics_at_10_and_50_hz() -> None:
    """The OU perturbation is stepped exactly: variance and autocorrelation at a lag in seconds do not depend
    on the loop rate (Euler steps without sqrt(dt) scaling gave 5 times the variance at 10 Hz as at 50 Hz)."""
    cfg = load_mission("realistic").target2
    sigma = ou_stationary_sigma_m_s(cfg.accel_sigma_m_s2, cfg.accel_correlation_s)
    lag_s, start_s = 1.0, 20.0  # 20 s = 6.7 correlation times: stationary
    rho = math.exp(-lag_s / cfg.accel_correlation_s)
    stats = {}
    for rate in (10.0, 50.0):
        a, b = _evasive_velocity_samples(rate, (start_s, start_s + lag_s), 3000)
        x, y = a.ravel(), b.ravel()  # three axes pooled: 9000 samples
        stats[rate] = (np.var(x), np.corrcoef(x, y)[0, 1])
    for variance, corr in stats.values():
        assert abs(variance / sigma**2 - 1.0) < 0.06  # sampling error of the variance ~1.5 %
        assert abs(corr - rho) < 0.03  # ~0.005
    assert abs(stats[10.0][0] / stats[50.0][0] - 1.0) < 0.08
    assert abs(stats[10.0][1] - stats[50.0][1]) < 0.03


def test_range_sensor_noise_dropouts_and_outliers_follow_the_mission() -> None:
    m = load_mission(
        "realistic",
        ["sensor.range_sigma_m=0.1", "sensor.dropout_probability=0.2", "sensor.outlier_probability=0.01"],
    )
    rng = np.random.default_rng(2)
    n = 50000
    p = np.zeros((n, 2, 3))
    p[:, 1, 0] = 10.0
    s = np.broadcast_to([0.0, 30.0, 0.0], (n, 3))
    ranges, valid = measure_ranges(m.sensor, p, s, rng)
    truth = np.array([30.0, math.hypot(10.0, 30.0)])
    assert abs(np.mean(~valid) - 0.2) < 0.01
    assert np.all(np.isnan(ranges[~valid]))
    err = (ranges - truth)[valid]
    gross = np.abs(err) > 1.0
    assert 0.005 < np.mean(gross) < 0.015
    assert abs(np.std(err[~gross]) - 0.1) < 0.005
