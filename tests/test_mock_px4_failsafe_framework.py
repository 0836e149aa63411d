"""The failsafe framework alone (sitl/mock_autopilot/failsafe.py, after PX4's
src/modules/commander/failsafe/framework.cpp): the worst action wins, Return / Land wait COM_FAIL_ACT_T in
Hold, WhenConditionClears actions go with their condition, OnModeChangeOrDisarm ones stay until the user
changes mode, and Terminate never clears."""

from __future__ import annotations

from sitl.mock_autopilot.failsafe import (
    Action,
    BatteryWarning,
    Clear,
    FailsafeFramework,
    Rule,
    Takeover,
    battery_rule,
    geofence_rule,
    rc_or_dll_loss_rule,
)

ALWAYS_RUNS = lambda mode: True  # noqa: E731


def framework(delay_s: float = 5.0) -> FailsafeFramework:
    return FailsafeFramework(lambda: delay_s)


def test_the_worst_action_wins_and_a_condition_cleared_action_goes() -> None:
    fs = framework()
    hold = Rule(Action.HOLD, Clear.WHEN_CONDITION_CLEARS, Takeover.ALWAYS, "a")
    land = Rule(Action.LAND, Clear.WHEN_CONDITION_CLEARS, Takeover.ALWAYS, "b")
    assert fs.update(0.01, True, "OFFBOARD", {"a": hold, "b": land}, ALWAYS_RUNS).action is Action.LAND
    assert fs.update(0.01, True, "OFFBOARD", {"a": hold}, ALWAYS_RUNS).action is Action.HOLD
    assert fs.update(0.01, True, "OFFBOARD", {}, ALWAYS_RUNS).action is Action.NONE


def test_return_waits_com_fail_act_t_in_hold_and_stays_after_its_condition_clears() -> None:
    fs = framework(5.0)
    rc_loss = rc_or_dll_loss_rule(2, "rc")  # Return, OnModeChangeOrDisarm, takeover Auto
    selection = fs.update(0.0, True, "OFFBOARD", {"rc": rc_loss}, ALWAYS_RUNS)
    assert (selection.action, selection.delayed) == (Action.HOLD, Action.RTL)
    for _ in range(499):
        selection = fs.update(0.01, True, "OFFBOARD", {"rc": rc_loss}, ALWAYS_RUNS)
    assert selection.action is Action.HOLD
    selection = fs.update(0.011, True, "OFFBOARD", {"rc": rc_loss}, ALWAYS_RUNS)
    assert selection.action is Action.RTL
    assert fs.update(0.01, True, "OFFBOARD", {}, ALWAYS_RUNS).action is Action.RTL  # RC back: still RTL
    selection = fs.update(0.01, True, "HOLD", {}, ALWAYS_RUNS, mode_requested=True)  # the user: Hold
    assert selection.action is Action.NONE


def test_a_mode_switch_takes_over_a_hold_that_allows_it() -> None:
    fs = framework()
    fence = geofence_rule(2)  # Hold, mode switch only
    assert fs.update(0.01, True, "OFFBOARD", {"gf": fence}, ALWAYS_RUNS).action is Action.HOLD
    selection = fs.update(0.01, True, "POSCTL", {"gf": fence}, ALWAYS_RUNS, mode_requested=True)
    assert selection.action is Action.WARN and selection.user_takeover


def test_terminate_never_clears_and_disarmed_selects_nothing() -> None:
    fs = framework()
    assert fs.update(0.01, True, "OFFBOARD", {"t": rc_or_dll_loss_rule(5, "rc")}, ALWAYS_RUNS).action is (
        Action.TERMINATE
    )
    assert fs.update(0.01, True, "HOLD", {}, ALWAYS_RUNS, mode_requested=True).action is Action.TERMINATE
    assert framework().update(0.01, False, "HOLD", {"b": battery_rule(2, BatteryWarning.CRITICAL)},
                              ALWAYS_RUNS).action is Action.NONE  # fmt: skip


def test_a_mode_that_cannot_run_falls_through_to_the_next() -> None:
    fs = framework(0.0)
    rule = Rule(Action.HOLD, Clear.WHEN_CONDITION_CLEARS, Takeover.ALWAYS)
    no_position = lambda mode: mode not in ("HOLD", "RTL", "POSCTL")  # noqa: E731
    assert fs.update(0.01, True, "OFFBOARD", {"x": rule}, no_position).action is Action.LAND
