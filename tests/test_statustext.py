"""The STATUSTEXT for QGroundControl: one per state change, its severity, at most 50 characters."""

from __future__ import annotations

from companion.core.statemachine import Decision, MissionState, VehicleCommand, Zone
from companion.flight.statustext import MAX_STATUSTEXT_CHARS, status_text_for


def decision(state: MissionState, reason: str, changed: bool = True) -> Decision:
    return Decision(
        state=state, desired_state=state, zone=Zone.NONE, command=VehicleCommand.NONE, reason=reason,
        failsafe=None, engagement_authorised=False, changed=changed, previous_state=MissionState.PROTECT,
    )  # fmt: skip


def test_each_state_change_gets_its_severity() -> None:
    failsafe = status_text_for(2, decision(MissionState.FAILSAFE, "failsafe: peer lost -> hold"))
    assert failsafe is not None and failsafe.severity == "CRITICAL"
    abort = status_text_for(1, decision(MissionState.ABORT, "operator abort -> rtl"))
    assert abort is not None and abort.severity == "WARNING"
    assert abort.text == "G1 ABORT: operator abort -> rtl"
    assert status_text_for(1, decision(MissionState.TAKEDOWN, "engaged")).severity == "NOTICE"
    assert status_text_for(1, decision(MissionState.PROTECT, "at altitude")).severity == "INFO"
    assert status_text_for(1, decision(MissionState.PROTECT, "at altitude", changed=False)) is None


def test_a_long_reason_is_cut_to_one_statustext() -> None:
    text = status_text_for(1, decision(MissionState.FAILSAFE, "failsafe: " + "x" * 100)).text
    assert len(text) == MAX_STATUSTEXT_CHARS and text.endswith("...") and text.startswith("G1 FAILSAFE: ")
