"""The auto modes' horizontal setpoint (sitl.mock_autopilot.trajectory): it reaches its target at rest,
within MPC_XY_CRUISE and MPC_ACC_HOR, without passing it, starting from the vehicle's own velocity."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sitl.mock_autopilot.trajectory import AutoTrajectory, braking_speed_m_s


def test_braking_speed_solves_the_jerk_limited_stopping_distance() -> None:
    v = braking_speed_m_s(7.0, 3.0, 4.0)
    assert v**2 / 6.0 + v * 3.0 / 8.0 == pytest.approx(7.0)
    assert braking_speed_m_s(0.0, 3.0, 4.0) == 0.0


def test_setpoint_brakes_from_speed_to_a_point_ahead_without_passing_it() -> None:
    t = AutoTrajectory.start(np.zeros(3), np.array([5.0, 0.0, 0.0]), np.zeros(3), 0.0)
    target = np.array([8.0, 0.0])
    along, speeds, accels = [], [], []
    for k in range(1, 801):
        t.advance(target, k * 0.01, 5.0, 3.0, 4.0)
        along.append(t.position_m[0])
        speeds.append(float(np.linalg.norm(t.velocity_m_s)))
        accels.append(float(np.linalg.norm(t.acceleration_m_s2)))
    assert max(along) <= 8.0 + 1e-6
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(along))
    assert max(speeds) <= 5.0 + 1e-9 and max(accels) <= 3.0 + 1e-9
    assert along[-1] == pytest.approx(8.0, abs=0.01) and speeds[-1] < 0.01


def test_setpoint_cruises_to_a_far_target() -> None:
    t = AutoTrajectory.start(np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    speeds = []
    for k in range(1, 1001):
        t.advance(np.array([-80.0, 60.0]), k * 0.01, 5.0, 3.0, 4.0)
        speeds.append(float(np.linalg.norm(t.velocity_m_s)))
    assert max(speeds) <= 5.0 + 1e-9
    assert speeds[-1] == pytest.approx(5.0, abs=0.01)  # eased into MPC_XY_CRUISE
    t.advance(np.array([-80.0, 60.0]), 30.0, 5.0, 3.0, 4.0)
    assert t.position_m == pytest.approx([-80.0, 60.0], abs=0.01)
