"""The operator is told when Target 2 is out of reach under the altitude floor (status "notice", events),
and the core shadows it from above (the orbit centre held above the floor)."""

from __future__ import annotations

import dataclasses
import itertools
from types import SimpleNamespace
from typing import Any

import numpy as np
from service_harness import KEYS

from companion.core import SHADOW_DWELL_S
from companion.mission import load_mission
from companion.service import GuardianService, ServiceConfig
from companion.statemachine import Zone
from sitl.two_cores import parked, run_two_cores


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
    assert pressed.lowest_m < floor_m + 0.05
    wide_m = 2.0 * mission.control.r_bar_m + mission.safety.min_separation_m
    assert shadowed.final_m > 0.9 * wide_m
