"""The operator is told when Target 2 is out of reach under the altitude floor (status "notice", events),
and the core shadows it from above (the orbit centre held above the floor)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
from service_harness import KEYS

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


def _out(height_m: float, zone: Zone = Zone.TAKEDOWN, valid: bool = True) -> Any:
    estimate = SimpleNamespace(position_ned_m=np.array([[5.0, 3.0, -height_m]]), valid=np.array([valid]))
    return SimpleNamespace(target2=estimate, flown_zone=np.array([int(zone)]))


def test_status_and_log_say_when_target2_is_out_of_reach_under_the_floor() -> None:
    mission = load_mission("dryrun")  # floor 3 m, r_bar 0.5 m
    service = GuardianService(ServiceConfig(mission, 1, "udpin://127.0.0.1:0", KEYS))
    events = _Events()
    service.log = events  # type: ignore[assignment]
    service._note_reach(_out(4.0))
    assert service.status()["notice"] is None and events.names == []
    service._note_reach(_out(2.7))  # under the floor, but within r_bar of it: still reachable
    assert service.status()["notice"] is None
    service._note_reach(_out(2.0))
    notice = service.status()["notice"]
    assert "out of reach" in notice and "2.0 m high" in notice and "3.25 m high" in notice
    service._note_reach(_out(1.9))  # still out of reach: one event per change
    assert [n for n, _ in events.names] == ["target2_out_of_reach"]
    service._note_reach(_out(1.9, zone=Zone.PROTECT))  # not flying round Target 2: nothing to say
    assert service.status()["notice"] is None
    assert [n for n, _ in events.names] == ["target2_out_of_reach", "target2_within_reach"]


def test_a_target2_under_the_floor_is_shadowed_from_above() -> None:
    """Two guardians' cores over a Target 2 parked 1 m under the 3 m floor: the orbit centre is held
    shadow_height_m above the floor, so the vehicles stay above it with room (without the hold they
    press on the floor)."""
    mission = load_mission("dryrun")
    floor_m = mission.safety.altitude_floor_m
    shadowed = run_two_cores(mission, parked([10.0, 3.0, -2.0]), steps=400, seed=0, loss_fraction=0.0,
                             peer_guard=True)
    pressed = run_two_cores(load_mission("dryrun", ["safety.shadow_height_m=0"]), parked([10.0, 3.0, -2.0]),
                            steps=400, seed=0, loss_fraction=0.0, peer_guard=True)
    assert shadowed.hit_s is None  # out of reach
    assert shadowed.lowest_m >= floor_m + 0.5 * mission.safety.shadow_height_m
    assert pressed.lowest_m < floor_m + 0.05
