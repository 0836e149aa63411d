"""Named ``--fault`` plans for the dry run, what each injects (in the mock or the world) and the safe
state it must end in, from ``companion.core.statemachine``'s failsafe table:

=========================== ==================================================================================
name                        injected
=========================== ==================================================================================
peer-loss                   the peer link (through the world's relay) is cut for ``peer_cut_s``
packet-loss                 20 % of the datagrams on every link lost: range feeds, Target-1 broadcast, the
                            peer relay, and MAVLink in both directions (the mock's drop fractions)
range-dropout               guardian 1's range sensor sends nothing for ``range_silence_s``
range-outliers              both sensors: 10 % gross outliers (sigma 10 m) for the whole run
autopilot-blackout          guardian 1's MAVLink link carries nothing for ``autopilot_blackout_s`` (mock
                            blackout)
pilot-takeover              guardian 2's pilot switches to POSCTL; ``pilot_lands_after_s`` later the pilot
                            lands it
guardian-failure            guardian 1's motors stop (the mock: it falls, its link goes silent on the ground)
operator-abort              the operator sends `abort` to guardian 1 when it enters TAKEDOWN
rc-loss                     guardian 1 flies with an RC link (present from boot) that is lost: PX4's RC-loss
                            failsafe (Hold for COM_FAIL_ACT_T, then NAV_RCL_ACT: Return)
gcs-mode                    a GCS sends guardian 1 home, RTL (a mode change the service did not ask for)
gcs-land                    a GCS lands guardian 1 (LAND)
pilot-takeover-in-takedown  as pilot-takeover, 0.5 s into TAKEDOWN (Ω3) instead of in Ω1
gcs-mode-in-takedown        as gcs-mode, 0.5 s into TAKEDOWN
gcs-land-in-takedown        as gcs-land, 0.5 s into TAKEDOWN
geofence-breach             guardian 1's PX4 geofence reports a breach (GF_ACTION: Hold)
low-battery                 guardian 1's battery drops below BAT_CRIT_THR (PX4: a warning, COM_LOW_BAT_ACT 0)
position-loss               guardian 1's position estimate is lost (PX4: Land, no position messages)
=========================== ==================================================================================

Timed faults start ``trigger_delay_s`` after the first guardian is seen in ``trigger_state`` (its log):
by default 6 s into Ω1 (PROTECT).
A guardian left in a HOLD failsafe in the air (the autopilot-link-lost action) is brought down by the
dry run acting as the operator: `abort` after ``HOLD_ABORT_AFTER_S`` (ABORT -> RTL), as the table's
"ABORT ... left only by the operator" intends; the report says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field

HOLD_ABORT_AFTER_S = 5.0
NOW = "now"  # a mock fault time: the vehicle's clock when the fault is injected
LADDER_STATES = ("PROTECT", "MONITOR", "TAKEDOWN")


@dataclass(frozen=True)
class FaultPlan:
    name: str
    summary: str
    safe_state: str  # the documented end state, for the report
    trigger_state: str = "PROTECT"
    trigger_delay_s: float = 6.0
    link_loss_fraction: float = 0.0
    peer_cut_s: float = 0.0
    range_silence_drone: int | None = None
    range_silence_s: float = 0.0
    outlier_probability: float | None = None
    outlier_sigma_m: float = 10.0
    autopilot_blackout_drone: int | None = None
    autopilot_blackout_s: float = 0.0
    takeover_drone: int | None = None
    pilot_lands_after_s: float = 4.0
    failure_drone: int | None = None
    abort_drone: int | None = None
    # The outcome that counts as "ended in the documented safe state":
    expect_intercepted: bool | None = None  # None: either
    expect_final_states: tuple[frozenset[str], frozenset[str]] = field(
        default=(frozenset({"LANDED"}), frozenset({"LANDED"}))
    )
    # Per guardian, the final state's reason must contain one of these (empty: any reason).
    expect_reasons: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
    # Mock faults (sitl.mock_autopilot.Faults fields) of one guardian: set at boot, and at injection;
    # the value NOW stands for the vehicle's clock at that moment.
    mock_drone: int | None = None
    mock_setup: tuple[tuple[str, object], ...] = ()
    mock_inject: tuple[tuple[str, object], ...] = ()

    @property
    def taken_over(self) -> tuple[int, str] | None:
        """(guardian, PX4 mode) when the plan is a takeover by the pilot or a GCS, else None: the tlog of that
        guardian must show the mode and then nothing commanded by the companion."""
        if self.takeover_drone is not None:
            return self.takeover_drone, "POSCTL"
        gcs_mode = dict(self.mock_inject).get("gcs_mode")
        if self.mock_drone is not None and isinstance(gcs_mode, str):
            return self.mock_drone, gcs_mode
        return None

    def apply_mock_faults(self, vehicle: object, faults: tuple[tuple[str, object], ...]) -> None:
        now_s = vehicle.now_s()  # type: ignore[attr-defined]
        for name, value in faults:
            setattr(vehicle.faults, name, now_s if value is NOW else value)  # type: ignore[attr-defined]


def _states(*names: str) -> frozenset[str]:
    return frozenset(names)


SAFE = _states("FAILSAFE", "ABORT")
LANDED_OR_SAFE = _states("LANDED", "FAILSAFE", "ABORT")
TAKEDOWN_DELAY_S = 0.5  # a fault "in TAKEDOWN" comes this long after the first guardian enters it
_WHEN = {"PROTECT": "6 s into Ω1", "TAKEDOWN": f"{TAKEDOWN_DELAY_S} s into TAKEDOWN (Ω3)"}
_GCS_ACTION = {"RTL": "sends guardian 1 home (RTL)", "LAND": "lands guardian 1 (LAND)"}


def _gcs_mode_plan(name: str, mode: str, state: str) -> FaultPlan:
    """A GCS puts guardian 1 in ``mode`` (a mode change the service did not ask for) in ``state``."""
    return FaultPlan(
        name,
        f"a GCS {_GCS_ACTION[mode]} {_WHEN[state]}",
        f"guardian 1: the service sees it leave OFFBOARD: FAILSAFE (pilot takeover) -> released, PX4's "
        f"{mode} lands it; guardian 2: FAILSAFE (peer in failsafe) -> RTL; both landed and disarmed",
        trigger_state=state,
        trigger_delay_s=6.0 if state == "PROTECT" else TAKEDOWN_DELAY_S,
        mock_drone=1,
        mock_inject=(("gcs_mode", mode), ("gcs_mode_at_s", NOW)),
        expect_intercepted=False,
        expect_final_states=(SAFE, SAFE),
        expect_reasons=(("pilot takeover",), ("peer in failsafe",)),
    )


def _pilot_takeover_plan(name: str, state: str) -> FaultPlan:
    """Guardian 2's pilot switches to POSCTL in ``state`` and lands it ``pilot_lands_after_s`` later."""
    return FaultPlan(
        name,
        f"guardian 2's pilot takes over (POSCTL) {_WHEN[state]} and lands it 4 s later",
        "guardian 2: FAILSAFE (pilot takeover) -> released to the pilot (never re-enters OFFBOARD); "
        "guardian 1: FAILSAFE (peer in failsafe) -> RTL; both landed and disarmed",
        trigger_state=state,
        trigger_delay_s=6.0 if state == "PROTECT" else TAKEDOWN_DELAY_S,
        takeover_drone=2,
        expect_intercepted=False,
        expect_final_states=(SAFE, SAFE),
        expect_reasons=(("peer in failsafe",), ("pilot takeover",)),
    )


FAULTS: dict[str, FaultPlan] = {
    plan.name: plan
    for plan in (
        FaultPlan(
            "peer-loss",
            "peer link cut for 2 s, 6 s into Ω1",
            "both guardians: FAILSAFE (peer lost) -> RTL -> landed and disarmed at home",
            peer_cut_s=2.0,
            expect_intercepted=False,
            expect_final_states=(SAFE, SAFE),
            expect_reasons=(("peer lost",), ("peer lost",)),
        ),
        FaultPlan(
            "packet-loss",
            "20 % loss on every link (range, Target 1, peer, MAVLink both ways) for the whole run",
            "the mission completes (interception, both landed), or a failsafe (an input too old, or the "
            "estimator) -> RTL -> both landed and disarmed; no guardian is left flying",
            trigger_state="PREFLIGHT",
            trigger_delay_s=0.0,
            link_loss_fraction=0.2,
            expect_final_states=(LANDED_OR_SAFE, LANDED_OR_SAFE),
        ),
        FaultPlan(
            "range-dropout",
            "guardian 1's range sensor silent for 2 s, 6 s into Ω1",
            "guardian 1: FAILSAFE (range feed lost) -> RTL; guardian 2: FAILSAFE (peer in failsafe) "
            "-> RTL; both landed and disarmed",
            range_silence_drone=1,
            range_silence_s=2.0,
            expect_intercepted=False,
            expect_final_states=(SAFE, SAFE),
            expect_reasons=(("range feed lost",), ("peer in failsafe", "range feed lost")),
        ),
        FaultPlan(
            "range-outliers",
            "10 % gross range outliers (sigma 10 m) on both sensors for the whole run",
            "the mission completes (interception outside z1, both landed): the estimator's innovation "
            "gate rejects the outliers",
            trigger_state="PREFLIGHT",
            trigger_delay_s=0.0,
            outlier_probability=0.10,
            expect_intercepted=True,
        ),
        FaultPlan(
            "autopilot-blackout",
            "guardian 1's MAVLink link silent for 3 s, 6 s into Ω1",
            "guardian 1: FAILSAFE on the first input that goes stale: estimator diverged (its own "
            "position stops) -> RTL, or autopilot link lost -> HOLD then the operator's abort -> RTL; "
            "PX4's offboard-loss failsafe acts while nothing gets through (COM_OBL_RC_ACT 0 without RC: "
            "Return) and OFFBOARD comes back with the setpoints; guardian 2: FAILSAFE "
            "(estimator diverged: the peer's position stops too, or peer in failsafe) -> RTL; both "
            "landed and disarmed",
            autopilot_blackout_drone=1,
            autopilot_blackout_s=3.0,
            expect_intercepted=False,
            expect_final_states=(SAFE, SAFE),
            expect_reasons=(
                ("estimator diverged", "autopilot link lost", "operator abort"),
                ("estimator diverged", "peer in failsafe", "peer aborted"),
            ),
        ),
        _pilot_takeover_plan("pilot-takeover", "PROTECT"),
        FaultPlan(
            "guardian-failure",
            "guardian 1's motors stop 6 s into Ω1",
            "guardian 1: falls; its service FAILSAFE on the first input that goes wrong (estimator "
            "diverged as it falls, or autopilot link lost once it is silent on the ground), stopped by "
            "the dry run; guardian 2: FAILSAFE (peer in failsafe, or its own estimator) -> RTL -> "
            "landed and disarmed",
            failure_drone=1,
            expect_intercepted=False,
            expect_final_states=(_states("FAILSAFE"), SAFE),
            expect_reasons=(
                ("estimator diverged", "autopilot link lost"),
                ("peer in failsafe", "peer lost", "estimator diverged"),
            ),
        ),
        FaultPlan(
            "operator-abort",
            "the operator aborts guardian 1 0.5 s after it enters TAKEDOWN",
            "both guardians: ABORT (operator abort / peer aborted) -> RTL -> landed and disarmed",
            trigger_state="TAKEDOWN",
            trigger_delay_s=0.5,
            abort_drone=1,
            expect_intercepted=False,
            expect_final_states=(_states("ABORT"), _states("ABORT")),
            expect_reasons=(("operator abort",), ("peer aborted",)),
        ),
        FaultPlan(
            "rc-loss",
            "guardian 1 flies with RC from boot; the RC link is lost 6 s into Ω1",
            "guardian 1: PX4 holds (COM_FAIL_ACT_T) then returns (NAV_RCL_ACT 2); its service sees it leave "
            "OFFBOARD: FAILSAFE (pilot takeover) -> released, PX4's RTL lands it; guardian 2: FAILSAFE "
            "(peer in failsafe) -> RTL; both landed and disarmed",
            mock_drone=1,
            mock_setup=(("rc_present", True),),
            mock_inject=(("rc_lost_at_s", NOW),),
            expect_intercepted=False,
            expect_final_states=(SAFE, SAFE),
            expect_reasons=(("pilot takeover",), ("peer in failsafe",)),
        ),
        _gcs_mode_plan("gcs-mode", "RTL", "PROTECT"),
        _gcs_mode_plan("gcs-land", "LAND", "PROTECT"),
        _pilot_takeover_plan("pilot-takeover-in-takedown", "TAKEDOWN"),
        _gcs_mode_plan("gcs-mode-in-takedown", "RTL", "TAKEDOWN"),
        _gcs_mode_plan("gcs-land-in-takedown", "LAND", "TAKEDOWN"),
        FaultPlan(
            "geofence-breach",
            "guardian 1's PX4 geofence reports a breach 6 s into Ω1 (GF_ACTION 2: Hold)",
            "guardian 1: PX4 holds; the service sees it leave OFFBOARD: FAILSAFE (pilot takeover) -> "
            "released; its setpoints stop, so PX4's offboard-loss fallback (COM_OBL_RC_ACT 0 without RC: "
            "Return) brings it home; guardian 2: FAILSAFE (peer in failsafe) -> RTL; both landed and "
            "disarmed",
            mock_drone=1,
            mock_inject=(("geofence_breach_at_s", NOW),),
            expect_intercepted=False,
            expect_final_states=(SAFE, SAFE),
            expect_reasons=(("pilot takeover",), ("peer in failsafe",)),
        ),
        FaultPlan(
            "low-battery",
            "guardian 1's battery drops to 6 % (below BAT_CRIT_THR) 6 s into Ω1",
            "guardian 1: FAILSAFE (battery critical) -> LAND; guardian 2: FAILSAFE (peer in failsafe) -> "
            "RTL; both landed and disarmed",
            mock_drone=1,
            mock_inject=(("battery_low_fraction", 0.06), ("battery_low_at_s", NOW)),
            expect_intercepted=False,
            expect_final_states=(SAFE, SAFE),
            expect_reasons=(("battery critical",), ("peer in failsafe",)),
        ),
        FaultPlan(
            "position-loss",
            "guardian 1's position estimate is lost 6 s into Ω1",
            "guardian 1: PX4 lands (no position); the service sees it leave OFFBOARD: FAILSAFE (pilot "
            "takeover) -> released; guardian 2: FAILSAFE (peer in failsafe) -> RTL; both landed and disarmed",
            mock_drone=1,
            mock_inject=(("position_lost_at_s", NOW),),
            expect_intercepted=False,
            expect_final_states=(SAFE, SAFE),
            expect_reasons=(("pilot takeover", "estimator diverged"), ("peer in failsafe", "peer lost")),
        ),
    )
}


def fault_names() -> list[str]:
    return list(FAULTS)


@dataclass(frozen=True)
class Outcome:
    intercepted: bool
    final_states: tuple[str | None, str | None]
    on_ground: tuple[bool, bool]
    injected: frozenset[str]  # names of the faults that were actually injected
    reasons: tuple[str, str] = ("", "")  # the reason of each guardian's final state


def expected_outcome_met(plans: list[FaultPlan], outcome: Outcome) -> tuple[bool, str]:
    """Did the run end as the plans document? (True, "") or (False, the first difference)."""
    missing = [p.name for p in plans if p.name not in outcome.injected]
    if missing:
        return False, f"{', '.join(missing)} never injected (the run did not reach its trigger state)"
    if not all(outcome.on_ground):
        airborne = [str(i + 1) for i, ok in enumerate(outcome.on_ground) if not ok]
        return False, f"guardian {', '.join(airborne)} not on the ground at the end"
    for plan in plans:
        if plan.expect_intercepted is not None and outcome.intercepted != plan.expect_intercepted:
            want = "an interception" if plan.expect_intercepted else "no interception"
            return False, f"{plan.name}: expected {want}"
        for i, accepted in enumerate(plan.expect_final_states):
            state = outcome.final_states[i]
            if state not in accepted:
                wanted = " or ".join(sorted(accepted))
                return False, f"{plan.name}: guardian {i + 1} ended in {state}, expected {wanted}"
            reasons = plan.expect_reasons[i]
            if reasons and not any(r in outcome.reasons[i] for r in reasons):
                wanted = " or ".join(repr(r) for r in reasons)
                return False, (
                    f"{plan.name}: guardian {i + 1} ended for {outcome.reasons[i]!r}, expected {wanted}"
                )
    return True, ""
