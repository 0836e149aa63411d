"""The service's non-cooperative separation guard (companion.core.peer_separation) and what it holds on
vehicles.

Unit behaviour of the guard; a hypothesis property on the mock PX4's airframe model (a peer that ignores
us, reports lost at random); two guardians' cores on lossy, stale views of each other (sitl.sim.two_cores):
without the guard the vehicles come closer than the minimum, with it they do not.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.peer_separation import (
    FLAG_PEER_SEPARATION,
    PeerReport,
    peer_margin_m,
    peer_separation_velocity_ned_m_s,
)
from companion.core.step import make_core_params
from companion.mission import load_mission
from sitl.mock_autopilot.dynamics import AirframeState, FlightLimits, VelocityCommand, step_powered
from sitl.sim.two_cores import parked, run_two_cores, straight

MISSION = load_mission("dryrun")
PARAMS = make_core_params(MISSION)
LIMITS = PARAMS.safety
DT = PARAMS.dt_s
D_MIN = LIMITS.min_separation_m


def _guard(v, prev, own, peer_p, peer_v=(0.0, 0.0, 0.0), age=0.0):
    return peer_separation_velocity_ned_m_s(
        LIMITS, DT, np.array(v, float), np.array(prev, float), np.array(own, float),
        PeerReport(np.array(peer_p, float), np.array(peer_v, float), age),
    )


def test_a_far_peer_leaves_the_setpoint_alone() -> None:
    v, acted = _guard([5.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 0.0, -10.0], [60.0, 0.0, -10.0])
    assert not acted
    assert np.array_equal(v, [5.0, 0.0, 0.0])


def test_a_close_approach_is_braked_and_the_motion_across_kept() -> None:
    # 1.2 m from a hovering peer, heading at it at 1 m/s and sideways at 1 m/s
    v, acted = _guard([1.0, 1.0, -0.2], [1.0, 1.0, -0.2], [0.0, 0.0, -10.0], [1.2, 0.0, -10.0])
    assert acted
    assert v[0] < 1.0  # the closing part is cut
    assert v[1] == pytest.approx(1.0)  # across the line of sight: kept
    assert v[2] == -0.2  # vertical: the altitude envelope's, untouched


def test_the_peer_is_extrapolated_by_its_reports_age() -> None:
    # the peer was 3 m away 0.4 s ago, flying at us at 5 m/s: it is now 1 m away
    own, peer = [0.0, 0.0, -10.0], [3.0, 0.0, -10.0]
    v, acted = _guard([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], own, peer, [-5.0, 0.0, 0.0], 0.4)
    assert acted
    assert v[0] == pytest.approx(-LIMITS.max_accel_xy_m_s2 * DT)  # we give way, as fast as we can


def test_the_margin_grows_with_the_age() -> None:
    assert peer_margin_m(LIMITS, 0.0, 0.05) == pytest.approx(0.05)
    assert peer_margin_m(LIMITS, 0.2, 0.05) == pytest.approx(0.05 + 0.5 * LIMITS.max_accel_xy_m_s2 * 0.04)
    assert peer_margin_m(LIMITS, 0.4, 0.05) > peer_margin_m(LIMITS, 0.2, 0.05)


def test_off_in_the_paper() -> None:
    paper = make_core_params(load_mission("paper")).safety
    assert paper.min_separation_m == 0.0
    peer = PeerReport(np.array([0.3, 0.0, 0.0]), np.zeros(3), 0.0)
    command = np.array([1.0, 0.0, 0.0])
    v, acted = peer_separation_velocity_ned_m_s(paper, DT, command, np.zeros(3), np.zeros(3), peer)
    assert not acted and np.array_equal(v, [1.0, 0.0, 0.0])


@settings(max_examples=40, deadline=None)
@given(
    bearing_rad=st.floats(0.0, 2.0 * math.pi),
    start_m=st.floats(D_MIN + 1.5, 8.0),
    speed_m_s=st.floats(0.5, 6.0),
    aim_off_rad=st.floats(-0.6, 0.6),
    peer_speed_m_s=st.floats(0.0, 1.0),
    peer_heading_rad=st.floats(0.0, 2.0 * math.pi),
    loss=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**31 - 1),
)
def test_a_lagging_vehicle_keeps_clear_of_a_peer_that_ignores_it(
    bearing_rad, start_m, speed_m_s, aim_off_rad, peer_speed_m_s, peer_heading_rad, loss, seed
) -> None:
    """Our law flies (about) at the peer; the peer flies straight on, doing nothing for us; its reports
    are lost at random. On the mock PX4's airframe (PX4's velocity controller, sitl.multicopter) the
    vehicles never come within the minimum separation (horizontally, so in 3-D too)."""
    rng = np.random.default_rng(seed)
    peer_p = np.array([0.0, 0.0, -10.0])
    peer_v = peer_speed_m_s * np.array([math.cos(peer_heading_rad), math.sin(peer_heading_rad), 0.0])
    start = peer_p + start_m * np.array([math.cos(bearing_rad), math.sin(bearing_rad), 0.0])
    own = AirframeState(position_ned_m=start)
    air = FlightLimits()
    heard = (peer_p.copy(), peer_v.copy(), 0)
    prev = np.zeros(3)
    closest = math.inf
    for k in range(80):  # 4 s
        if rng.random() >= loss:
            heard = (peer_p.copy(), peer_v.copy(), k)
        to_peer = peer_p - own.position_ned_m
        heading = math.atan2(to_peer[1], to_peer[0]) + aim_off_rad
        law = speed_m_s * np.array([math.cos(heading), math.sin(heading), 0.0])
        step = LIMITS.max_accel_xy_m_s2 * DT  # the core's acceleration limit, upstream of the guard
        change = law - prev
        law = prev + change * min(1.0, step / max(float(np.linalg.norm(change)), 1e-12))
        v, _ = peer_separation_velocity_ned_m_s(
            LIMITS, DT, law, prev, own.position_ned_m, PeerReport(heard[0], heard[1], (k - heard[2]) * DT)
        )
        prev = v
        for _ in range(5):
            own = step_powered(own, VelocityCommand(tuple(v)), air, DT / 5)
            peer_p = peer_p + peer_v * DT / 5
            gap = own.position_ned_m[:2] - peer_p[:2]
            closest = min(closest, math.hypot(gap[0], gap[1]))
    assert closest >= D_MIN


@pytest.mark.parametrize(
    "case, loss, seed",
    # seeds where the vehicles do come closer than the minimum without the guard (on dryrun.toml with
    # vertical_amplitude_target2 = 0.2; at 0.08 seeds 3 and 7 were such cases; on PX4's velocity loop,
    # sitl.multicopter, "straight" at 30 % loss comes within 0.73 m at seed 2 and no longer at seed 4)
    [("parked", 0.0, 4), ("straight", 0.3, 2)],
)
def test_two_cores_on_stale_views_keep_the_vehicles_apart_with_the_guard(
    case: str, loss: float, seed: int
) -> None:
    """Cores that do not know the vehicles' velocities guard their own commands only: lagging vehicles
    (and, under packet loss, two cores on different stale views) come closer than the minimum in the
    take-down; with the service's guard they do not, and Target 2 is still hit. With the measured
    velocities (as the service passes them) each core's lag-predicted separation (safety step 4a) keeps
    them apart even without the service's guard (at 30 % loss "straight" seed 2 then hits nothing in
    35 s), and with both, as the service flies, they stay apart and hit. Target 2 parked 5 m high, or
    flying in at 1.5 m/s towards a point 2 m above Target 1."""
    if case == "parked":
        target2 = parked([10.0, 3.0, -5.0])
    else:
        target2 = straight([-30.0, 25.0, -12.0], 1.5, [0.0, 0.0, -2.0])
    kwargs = {"steps": 700, "seed": seed, "loss_fraction": loss}
    without = run_two_cores(MISSION, target2, peer_guard=False, measured_velocities=False, **kwargs)
    with_guard = run_two_cores(MISSION, target2, peer_guard=True, measured_velocities=False, **kwargs)
    assert without.closest_m < D_MIN  # the case is a real one
    assert with_guard.closest_m >= D_MIN
    assert with_guard.guard_ticks > 0
    assert with_guard.hit_s is not None
    lag_predicted = run_two_cores(MISSION, target2, peer_guard=False, **kwargs)
    assert lag_predicted.closest_m >= D_MIN
    service = run_two_cores(MISSION, target2, peer_guard=True, **kwargs)  # what the service does: both
    assert service.closest_m >= D_MIN
    assert service.hit_s is not None


def test_the_guards_flag_bit_is_its_own() -> None:
    """The flight log's safety flags name each guard by its bit: the peer guard's is none of the filter's."""
    from companion.core import safety

    filter_bits = [getattr(safety, n) for n in dir(safety) if n.startswith("FLAG_")]
    assert filter_bits and all(FLAG_PEER_SEPARATION & bit == 0 for bit in filter_bits)
