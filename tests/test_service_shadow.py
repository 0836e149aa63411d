"""The operator is told when Target 2 is out of reach under the altitude floor (status "notice", events),
and the core shadows it from above (the orbit centre held above the floor)."""

from __future__ import annotations

import dataclasses
import itertools
from types import SimpleNamespace
from typing import Any

import numpy as np
from service_harness import KEYS

from companion.core.statemachine import VehicleCommand, Zone
from companion.core.step import SHADOW_DWELL_S
from companion.flight.service import RETURN_CLEAR_M, RETURN_WAIT_MAX_S, GuardianService, ServiceConfig
from companion.mission import load_mission
from sitl.sim.two_cores import parked, run_two_cores


class _Events:
    def __init__(self) -> None:
        self.names: list[tuple[str, dict[str, Any]]] = []

    def event(self, name: str, **fields: Any) -> bool:
        self.names.append((name, fields))
        return True


def _note(service: GuardianService, height_m: float, steps_out_of_reach: int) -> None:
    """One tick's core output (the estimate's height) and the core's count of steps out of reach."""
    counted = np.array([steps_out_of_reach])
    service.core_state = dataclasses.replace(service.core_state, steps_out_of_reach=counted)
    estimate = SimpleNamespace(position_ned_m=np.array([[5.0, 3.0, -height_m]]), valid=np.array([True]))
    service._note_reach(SimpleNamespace(target2=estimate, flown_zone=np.array([int(Zone.TAKEDOWN)])))


def test_status_and_log_say_when_target2_is_out_of_reach_under_the_floor() -> None:
    mission = load_mission("dryrun")  # floor 3 m, r_bar 0.5 m
    service = GuardianService(ServiceConfig(mission, 1, "udpin://127.0.0.1:0", KEYS))
    events = _Events()
    service.log = events  # type: ignore[assignment]
    _note(service, 4.0, 0)
    assert service.status()["notice"] is None and events.names == []
    _note(service, 2.0, 1)
    notice = service.status()["notice"]
    assert "out of reach" in notice and "2.0 m high" in notice
    assert "3.25 m high" in notice and "0.95 m" in notice
    _note(service, 1.9, 2)  # still out of reach: one event per change
    assert [n for n, _ in events.names] == ["target2_out_of_reach"]
    _note(service, 2.8, 0)
    assert service.status()["notice"] is None
    assert [n for n, _ in events.names] == ["target2_out_of_reach", "target2_within_reach"]


def test_the_core_counts_steps_out_of_reach_only_around_target2() -> None:
    """Target 2 parked 1 m under the floor: the count starts once the guardians fly round it (Omega2/3)
    with its estimate more than r_bar under the floor, and grows one a step."""
    mission = load_mission("dryrun")
    counts: list[int] = []
    zones: list[int] = []
    run_two_cores(mission, parked([10.0, 3.0, -2.0]), steps=500, seed=0, loss_fraction=0.0, peer_guard=True,
                  on_step=lambda state, out: (counts.append(int(state.steps_out_of_reach[0])),
                                              zones.append(int(out.flown_zone[0]))))
    assert all(n == 0 for n, z in zip(counts, zones, strict=True) if z == int(Zone.PROTECT))
    assert all(b in (a + 1, 0) for a, b in itertools.pairwise(counts))  # one a step, or back to 0
    assert max(counts) >= round(SHADOW_DWELL_S * mission.mission.rate_hz)  # long enough to widen


def test_a_target2_under_the_floor_is_shadowed_from_above() -> None:
    """Two guardians' cores over a Target 2 parked 1 m under the 3 m floor: the orbit centre is held
    shadow_height_m above the floor, so the vehicles stay above it with room (without the hold they
    press on the floor), and once it has been out of reach for SHADOW_DWELL_S the guardians widen to
    r_bar + d_min / 2 each (2 r_bar + d_min apart)."""
    mission = load_mission("dryrun")
    floor_m = mission.safety.altitude_floor_m
    shadowed = run_two_cores(mission, parked([10.0, 3.0, -2.0]), steps=700, seed=0, loss_fraction=0.0,
                             peer_guard=True)
    pressed = run_two_cores(load_mission("dryrun", ["safety.shadow_height_m=0"]), parked([10.0, 3.0, -2.0]),
                            steps=400, seed=0, loss_fraction=0.0, peer_guard=True)
    assert shadowed.hit_s is None  # out of reach
    assert shadowed.lowest_m >= floor_m + 0.5 * mission.safety.shadow_height_m
    # without the hold they sink to where the shadowed ones never go (with velocity_lag_s 0.75 s, PX4's loop,
    # the last stretch to the floor closes at room / (4 lag + dt): 0.12 m above it after 400 steps)
    assert pressed.lowest_m < floor_m + 0.5 * mission.safety.shadow_height_m <= shadowed.lowest_m
    wide_m = 2.0 * mission.control.r_bar_m + mission.safety.min_separation_m
    assert shadowed.final_m > 0.9 * wide_m


def _service_near_peer(drone: int, gap_m: float) -> GuardianService:
    service = GuardianService(ServiceConfig(load_mission("dryrun"), drone, "udpin://127.0.0.1:0", KEYS))
    service.log = _Events()  # type: ignore[assignment]
    service._position_ned_m = np.array([0.0, 0.0, -5.0])
    service._position_finite, service._position_wall_s = True, 100.0
    service._peer_position_ned_m = np.array([gap_m, 0.0, -5.0])
    service._peer_velocity_ned_m_s = np.zeros(3)
    service._peer_position_wall_s = 100.0
    return service


def test_drone_1_holds_its_rtl_until_drone_2_has_climbed_clear() -> None:
    """Two RTLs started close together cross (each climbs to its own return altitude at the same speed):
    drone 1 holds while drone 2 is within RETURN_CLEAR_M, then returns; never longer than
    RETURN_WAIT_MAX_S; drone 2 and every other command are never changed."""
    near = _service_near_peer(1, 1.5)
    assert near._staggered_return(VehicleCommand.OFFBOARD, 10.0, 100.0) is VehicleCommand.OFFBOARD
    assert near._staggered_return(VehicleCommand.RTL, 10.0, 100.0) is VehicleCommand.HOLD
    near._peer_position_ned_m = np.array([1.5, 0.0, -5.0 - RETURN_CLEAR_M])  # drone 2 climbed
    assert near._staggered_return(VehicleCommand.RTL, 11.0, 100.0) is VehicleCommand.RTL
    near._peer_position_ned_m = np.array([1.5, 0.0, -5.0])
    assert near._staggered_return(VehicleCommand.RTL, 11.1, 100.0) is VehicleCommand.RTL  # released: stays

    stuck = _service_near_peer(1, 1.5)
    assert stuck._staggered_return(VehicleCommand.RTL, 10.0, 100.0) is VehicleCommand.HOLD
    assert stuck._staggered_return(VehicleCommand.RTL, 10.0 + RETURN_WAIT_MAX_S, 100.0) is VehicleCommand.RTL

    lost = _service_near_peer(1, 16.0)  # last heard of 16 m away 0.5 s ago: clear (4 m + 10 m/s x 0.5 s)
    assert lost._staggered_return(VehicleCommand.RTL, 10.0, 100.5) is VehicleCommand.RTL
    lost_near = _service_near_peer(1, 6.0)  # 6 m away, but 0.5 s ago: it may be here by now
    assert lost_near._staggered_return(VehicleCommand.RTL, 10.0, 100.5) is VehicleCommand.HOLD

    assert _service_near_peer(1, 6.0)._staggered_return(VehicleCommand.RTL, 10.0, 100.0) is VehicleCommand.RTL
    assert _service_near_peer(2, 1.5)._staggered_return(VehicleCommand.RTL, 10.0, 100.0) is VehicleCommand.RTL
