"""The dry run's report maths on synthetic logs and truth, and the fault outcome rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mission import load_mission
from sitl.dryrun.faults import FAULTS, Outcome, expected_outcome_met
from sitl.dryrun.report import (
    TruthSeries,
    estimation_errors,
    final_state,
    last_link_counters,
    percentiles_ms,
    rejection_counters,
    separations,
    setpoint_latencies,
    timeline,
    tracking_errors,
)

T0 = 1_765_000_000.0


def _truth(n: int = 101, dt: float = 0.1) -> list[dict]:
    """Target 2 flies north at 1 m/s from (50, 0, -20); guardian 1 circles (r = 4, 20 s period) round it
    horizontally; guardian 2 sits 3 m east of Target 1's virtual point; Target 1 at the origin."""
    out = []
    for k in range(n):
        t = k * dt
        t2 = [50.0 + t, 0.0, -20.0]
        angle = 2 * math.pi * t / 20.0
        g1 = [t2[0] + 4.0 * math.sin(angle), t2[1] + 4.0 * math.cos(angle), -20.0]
        out.append(
            {
                "t_s": T0 + t,
                "story_t_s": t,
                "target1_ned_m": [0.0, 0.0, 0.0],
                "target2_ned_m": t2,
                "guardians": [
                    {"ned_m": g1, "velocity_ned_m_s": [1.0, 0.0, 0.0], "landed": False},
                    {"ned_m": [0.0, 3.0, -10.0], "velocity_ned_m_s": [0.0, 0.0, -2.0], "landed": k < 5},
                ],
            }
        )
    return out


def _tick(t: float, state: str, **kw) -> dict:
    return {"type": "tick", "t_s": T0 + t, "state": state, "zone": state, **kw}


def test_estimation_error_is_counted_per_decided_zone_against_interpolated_truth() -> None:
    truth = TruthSeries(_truth())
    log = [
        {"type": "header"},
        _tick(1.05, "PROTECT", target2_estimate_ned_m=[51.05 + 3.0, 0.0, -20.0]),  # 3 m off (interpolated)
        _tick(2.0, "MONITOR", target2_estimate_ned_m=[52.0, 4.0, -20.0]),  # 4 m off
        _tick(2.5, "MONITOR", zone="TAKEDOWN", target2_estimate_ned_m=[52.5, 0.0, -21.0]),  # Ω3 decided
        _tick(3.0, "MONITOR", target2_estimate_ned_m=None),  # no estimate: not counted
        _tick(4.0, "RETURN", target2_estimate_ned_m=[0.0, 0.0, 0.0]),  # not on the ladder
        _tick(9.0, "MONITOR", target2_estimate_ned_m=[0.0, 0.0, 0.0]),  # after the hit
    ]
    errors = estimation_errors(log, truth, until_t_s=T0 + 5.0)
    assert [e for _, e in errors["PROTECT"]] == pytest.approx([3.0])
    assert [e for _, e in errors["MONITOR"]] == pytest.approx([4.0])
    assert [e for _, e in errors["TAKEDOWN"]] == pytest.approx([1.0])


def test_tracking_error_is_zero_on_the_commanded_circle_and_skips_the_settling_time() -> None:
    m = load_mission("dryrun")  # settle_s = 5
    truth = TruthSeries(_truth())
    circle = [_tick(t, "MONITOR", orbit_radius_m=4.0) for t in np.arange(0.0, 10.01, 0.5)]
    errors, kind = tracking_errors(circle, 1, truth, m, None)
    assert "commanded radius" in kind
    assert len(errors["MONITOR"]) == 11  # t = 5.0 .. 10.0
    assert max(errors["MONITOR"]) == pytest.approx(0.0, abs=0.02)  # interpolation across the arc only
    wide = [_tick(t, "MONITOR", orbit_radius_m=3.0) for t in np.arange(0.0, 10.01, 0.5)]
    assert np.mean(tracking_errors(wide, 1, truth, m, None)[0]["MONITOR"]) == pytest.approx(1.0, abs=0.02)
    nominal = [_tick(t, "MONITOR") for t in np.arange(0.0, 10.01, 0.5)]  # no radius: r2 = 4 from the mission
    errors, kind = tracking_errors(nominal, 1, truth, m, None)
    assert "nominal" in kind and max(errors["MONITOR"]) == pytest.approx(0.0, abs=0.02)


def test_separations_count_only_airborne_samples() -> None:
    truth = TruthSeries(_truth())
    sep = separations(truth)
    # guardian 2 is airborne from k = 5; guardian 1 to T1 is at least 50 - 4 m away horizontally.
    assert sep["guardian2_to_target1_m"] == pytest.approx(math.hypot(3.0, 10.0))
    assert sep["guardian1_to_target1_m"] > 45.0
    assert sep["guardians_m"] == pytest.approx(
        min(
            np.linalg.norm(np.array(r["guardians"][0]["ned_m"]) - np.array(r["guardians"][1]["ned_m"]))
            for r in _truth()[5:]
        )
    )


def test_setpoint_latency_matches_values_not_mavsdk_resends() -> None:
    log = [
        _tick(0.00, "PROTECT", velocity_setpoint_ned_m_s=[1.0, 0.0, 0.0], setpoint_sent_t_s=T0 + 0.000),
        _tick(0.05, "PROTECT", velocity_setpoint_ned_m_s=[2.0, 0.0, 0.0], setpoint_sent_t_s=T0 + 0.050),
        _tick(0.10, "PROTECT", velocity_setpoint_ned_m_s=[3.0, 0.0, 0.0], setpoint_sent_t_s=T0 + 0.100),
        _tick(0.15, "PROTECT", velocity_setpoint_ned_m_s=None, setpoint_sent_t_s=None),
    ]
    receipts = [
        (T0 - 0.010, (1.0, 0.0, 0.0)),  # an older re-send of the same value, before the window
        (T0 + 0.001, (1.0, 0.0, 0.0)),
        (T0 + 0.030, (1.0, 0.0, 0.0)),  # MAVSDK's own re-send of the old value
        (T0 + 0.052, (2.0000001, 0.0, 0.0)),  # float32 on the wire
        # the third setpoint never arrived
    ]
    latencies, unmatched = setpoint_latencies(log, receipts)
    assert latencies == pytest.approx([0.001, 0.002], abs=1e-6)
    assert unmatched == 1
    stats = percentiles_ms(latencies)
    assert stats["median_ms"] == pytest.approx(1.5, abs=1e-3) and stats["count"] == 2
    assert percentiles_ms([])["median_ms"] is None


def test_timeline_final_state_and_rejection_counters() -> None:
    log = [
        {"type": "header"},
        {"type": "event", "event": "state", "wall_time_s": T0 + 1.0, "previous": "IDLE", "state": "PREFLIGHT",
         "reason": "preflight checks"},
        _tick(1.5, "PREFLIGHT", links={"peer": {"accepted": {}, "rejected": {"bad_mac": 2}},
                                       "range": {"accepted": {"RANGE": 4}, "rejected": {}}}),
        {"type": "event", "event": "state", "t_s": T0 + 2.0, "previous": "PREFLIGHT", "state": "TAKEOFF",
         "reason": "both ready"},
        _tick(2.5, "TAKEOFF"),
    ]
    assert timeline(log, T0) == [
        {"t_s": 1.0, "previous": "IDLE", "state": "PREFLIGHT", "reason": "preflight checks"},
        {"t_s": 2.0, "previous": "PREFLIGHT", "state": "TAKEOFF", "reason": "both ready"},
    ]
    assert final_state(log) == "TAKEOFF"
    counters = rejection_counters(last_link_counters(log))
    assert counters == {"links.peer": {"bad_mac": 2}, "links.range": {}}
    assert rejection_counters(None) == {}


def test_fault_outcomes_are_checked_against_the_documented_safe_state() -> None:
    peer_loss = FAULTS["peer-loss"]
    done = frozenset(FAULTS)
    ok = Outcome(
        intercepted=False,
        final_states=("FAILSAFE", "ABORT"),
        on_ground=(True, True),
        injected=done,
        reasons=("failsafe: peer lost -> rtl", "failsafe: peer lost -> rtl (landed and disarmed)"),
    )
    assert expected_outcome_met([peer_loss], ok) == (True, "")
    other = Outcome(False, ("FAILSAFE", "FAILSAFE"), (True, True), done, ("failsafe: range feed lost", ""))
    met, why = expected_outcome_met([peer_loss], other)
    assert not met and "guardian 1 ended for 'failsafe: range feed lost'" in why
    airborne = Outcome(False, ("FAILSAFE", "FAILSAFE"), (True, False), done)
    met, why = expected_outcome_met([peer_loss], airborne)
    assert not met and "guardian 2 not on the ground" in why
    met, why = expected_outcome_met([peer_loss], Outcome(True, ("LANDED", "LANDED"), (True, True), done))
    assert not met and "expected no interception" in why
    aborted = Outcome(False, ("ABORT", "FAILSAFE"), (True, True), done, ("operator abort", "x"))
    met, why = expected_outcome_met([FAULTS["operator-abort"]], aborted)
    assert not met and "guardian 2 ended in FAILSAFE" in why
    landed = Outcome(True, ("LANDED", "LANDED"), (True, True), done)
    assert expected_outcome_met([FAULTS["packet-loss"]], landed)[0]
    # A failsafe for another reason before the fault's trigger is not the fault's safe state.
    early = Outcome(False, ("FAILSAFE", "FAILSAFE"), (True, True), frozenset())
    met, why = expected_outcome_met([FAULTS["guardian-failure"]], early)
    assert not met and "never injected" in why
    assert all(plan.safe_state for plan in FAULTS.values())
    assert len(FAULTS) >= 8


def _facts(hit, plans=(), injected=()):
    from types import SimpleNamespace

    from sitl.dryrun.analysis import RunFacts

    down = SimpleNamespace(landed=True, armed=False, failed=False, mode=SimpleNamespace(name="HOLD"))
    return RunFacts(
        mission=load_mission("dryrun"), mission_name="dryrun", seed=0, out_dir=None, plans=list(plans),
        t0_wall_s=T0, wall_s=1.0, hit=hit, story_start_wall_s=None, final_truth=[down, down],
        exit_statuses=[0, 0], stop_signals=[[], []], service_last_lines=["", ""], statuses=[None, None],
        world_links={}, notes=[], end_reason="", injected=list(injected), service_pids=[], ports=[],
    )


def test_exit_status_needs_a_hit_outside_z1_and_the_mission_ending_in_landed() -> None:
    from sitl.dryrun.analysis import decide

    hit = {"guardian": 1, "target2_to_target1_m": 10.0, "inside_z1": False}
    status, text, _ = decide(_facts(hit), ["LANDED", "LANDED"], ["landed", "landed"])
    assert status == 0 and text.startswith("ok: Target 2 intercepted by guardian 1")
    # A hit while returning in a failsafe is not a completed mission.
    status, text, _ = decide(_facts(hit), ["FAILSAFE", "LANDED"], ["failsafe: peer lost -> rtl", "landed"])
    assert status == 1 and "did not end in LANDED" in text and "peer lost" in text
    inside = {**hit, "inside_z1": True, "target2_to_target1_m": 4.0}
    status, text, _ = decide(_facts(inside), ["LANDED", "LANDED"], ["", ""])
    assert status == 1 and "inside z1 (4.0 m)" in text
    plan = FAULTS["operator-abort"]
    reasons = ["operator abort -> rtl", "peer aborted -> rtl"]
    status, text, fields = decide(_facts(None, [plan], [plan.name]), ["ABORT", "ABORT"], reasons)
    assert status == 3 and fields["fault_outcome_met"] and "documented safe state" in text
    status, text, fields = decide(_facts(None, [plan], []), ["ABORT", "ABORT"], ["x", "y"])
    assert status == 1 and not fields["fault_outcome_met"] and "never injected" in text


def test_an_abort_from_another_terminal_is_the_rehearsal_not_a_failure() -> None:
    """`guardian abort` the dry run did not send (a second terminal): both ABORT and landed is the
    documented safe state (exit 3, a result that says so); the dry run's own aborts do not count."""
    from sitl.dryrun.analysis import OPERATOR_ABORT_SAFE_STATE, decide

    reasons = ["operator abort -> rtl", "peer aborted -> rtl"]
    status, text, _ = decide(_facts(None), ["ABORT", "ABORT"], reasons)
    assert status == 3 and text.startswith("aborted by the operator (`guardian abort` to guardian 1)")
    assert OPERATOR_ABORT_SAFE_STATE in text
    facts = _facts(None)
    facts.aborts_sent.extend([1, 2])  # the dry run's own (timeout) abort: a failed run, as before
    status, text, _ = decide(facts, ["ABORT", "ABORT"], reasons)
    assert status == 1 and text.startswith("failed: Target 2 not intercepted")
    flying = _facts(None)
    down = flying.final_truth[0]
    flying.final_truth[1] = type(down)(landed=False, armed=True, failed=False, mode=down.mode)
    status, text, _ = decide(flying, ["ABORT", "TAKEDOWN"], ["operator abort -> rtl", ""])
    assert status == 1 and "NOT the documented safe state" in text
