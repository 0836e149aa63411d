"""The world model (sitl.world.model): Target 1's path, Target 2's motion, the range sensor."""

from __future__ import annotations

import math

import numpy as np

from companion.mission import load_mission
from sitl.world.model import make_target2, measure_ranges, step_target2, target1_position_ned_m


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
