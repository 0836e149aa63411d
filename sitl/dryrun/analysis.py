"""After a dry run: load what it wrote, compute the report (``report.summarise``), compare Ω2's
estimation error with ``guardian sim`` on the same mission and seed, decide the outcome and the exit
status, and write ``summary.json``, ``report.txt`` and ``plot.png`` to the run's directory."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.flight.flightlog import to_jsonable
from companion.mission import Mission
from sitl.dryrun.faults import FaultPlan, Outcome, expected_outcome_met
from sitl.dryrun.records import read_jsonl, read_setpoint_receipts
from sitl.dryrun.report import format_report, state_events, summarise

EXIT_SUCCESS = 0
EXIT_FAILED = 1
EXIT_SAFE_STATE = 3  # a --fault run without interception that ended in its documented safe state
SIM_RUNS = 100  # `guardian sim`'s default
# The rehearsal of the operator's abort (issue 17): `guardian abort` from another terminal, not sent by the
# dry run, ends a run (no --fault) in this state, with EXIT_SAFE_STATE.
OPERATOR_ABORT_SAFE_STATE = "both guardians ABORT (operator abort / peer aborted), landed and disarmed"


@dataclass
class RunFacts:
    mission: Mission
    mission_name: str
    seed: int
    out_dir: Path
    plans: list[FaultPlan]
    t0_wall_s: float
    wall_s: float
    hit: dict[str, Any] | None
    story_start_wall_s: float | None
    final_truth: list[Any]  # VehicleTruth of guardian 1 and 2 at the end
    exit_statuses: list[int | None]
    stop_signals: list[list[str]]
    service_last_lines: list[str]
    statuses: list[dict[str, Any] | None]
    world_links: dict[str, dict[str, int]]
    notes: list[str]
    end_reason: str
    injected: list[str]  # the faults that were injected (a timed fault needs its trigger state)
    service_pids: list[int]
    ports: list[int]  # every port the services were given (all free again at the end)
    hits_total: int = 0  # every hit; more than one only when Target 2 re-spawns (sim.target2_respawn_s)
    hits_inside_z1: int = 0
    aborts_sent: list[int] = field(default_factory=list)  # guardians the dry run itself sent `abort` to


def sim_reference(mission: Mission, seed: int, runs: int = SIM_RUNS) -> dict[str, Any]:
    """`guardian sim MISSION --seed SEED --runs RUNS` in this process (one worker)."""
    from sitl.sim.montecarlo import run_montecarlo
    from sitl.sim.montecarlo import summarise as sim_summarise

    metrics, _trace, elapsed = run_montecarlo(mission, runs, seed, workers=1)
    return sim_summarise(metrics, mission, seed, elapsed)


def _last_reason(log: list[dict[str, Any]]) -> str:
    events = state_events(log)
    return str(events[-1].get("reason", "")) if events else ""


def decide(facts: RunFacts, final_states: list[str | None], reasons: list[str]) -> tuple[int, str, dict]:
    """(exit status, one-line result, fault outcome fields)."""
    truths = facts.final_truth
    down = [bool(t.landed) for t in truths]
    landed = [bool(t.landed and not t.armed) for t in truths]
    hit = facts.hit
    intercepted = hit is not None
    fault_fields: dict[str, Any] = {}
    met, why = True, ""
    if facts.plans:
        met, why = expected_outcome_met(
            facts.plans,
            Outcome(
                intercepted,
                (final_states[0], final_states[1]),
                (down[0], down[1]),
                frozenset(facts.injected),
                (reasons[0], reasons[1]),
            ),
        )
        fault_fields = {"fault_outcome_met": met, "fault_outcome_why": why}
    completed = all(state == "LANDED" for state in final_states)  # the mission's own end, no failsafe
    if intercepted and not hit["inside_z1"] and all(landed) and completed:
        return EXIT_SUCCESS, (
            f"ok: Target 2 intercepted by guardian {hit['guardian']} {hit['target2_to_target1_m']:.1f} m "
            f"from Target 1 (outside z1), both guardians landed"
        ), fault_fields
    problems = []
    if not intercepted:
        problems.append("Target 2 not intercepted")
    elif hit["inside_z1"]:
        problems.append(f"Target 2 intercepted inside z1 ({hit['target2_to_target1_m']:.1f} m)")
    if intercepted and not completed:
        problems.append("the mission did not end in LANDED (a failsafe or an abort)")
    for i in range(2):
        if not landed[i]:
            what = "failed" if truths[i].failed else truths[i].mode.name
            problems.append(f"guardian {i + 1} not landed ({what})")
    states = "; ".join(f"guardian {i + 1} {final_states[i]} ({reasons[i]})" for i in range(2))
    end = f" [{facts.end_reason}]" if facts.end_reason else ""
    text = f"{', '.join(problems)}: {states}{end}"
    external = [  # aborted by an operator command the dry run did not send (another terminal)
        i + 1
        for i in range(2)
        if final_states[i] == "ABORT"
        and reasons[i].startswith("operator abort")
        and i + 1 not in facts.aborts_sent
    ]
    if external and not facts.plans:
        who = " and ".join(f"guardian {n}" for n in external)
        if all(state == "ABORT" for state in final_states) and all(landed):
            return EXIT_SAFE_STATE, (
                f"aborted by the operator (`guardian abort` to {who}): ended in the documented safe state, "
                f"{OPERATOR_ABORT_SAFE_STATE}: {states}"
            ), fault_fields
        unsafe = f"aborted by the operator (`guardian abort` to {who}): NOT the documented safe state: {text}"
        return EXIT_FAILED, unsafe, fault_fields
    if facts.plans:
        names = ", ".join(p.name for p in facts.plans)
        if met:
            return EXIT_SAFE_STATE, f"fault {names}: ended in the documented safe state: {text}", fault_fields
        return EXIT_FAILED, f"fault {names}: NOT the documented safe state ({why}): {text}", fault_fields
    return EXIT_FAILED, f"failed: {text}", fault_fields


def analyse(facts: RunFacts, sim_runs: int = SIM_RUNS) -> dict[str, Any]:
    out = facts.out_dir
    truth = read_jsonl(out / "world.jsonl")
    logs = [read_jsonl(out / f"guardian-{n}.jsonl") for n in (1, 2)]
    receipts = [read_setpoint_receipts(out / f"guardian-{n}.tlog") for n in (1, 2)]
    summary = summarise(
        mission=facts.mission,
        truth_records=truth,
        logs=logs,
        receipts=receipts,
        statuses=facts.statuses,
        t0_s=facts.t0_wall_s,
        hit=facts.hit,
    )
    sim = sim_reference(facts.mission, facts.seed, sim_runs)
    dry_omega2 = summary["t2_error_rmse_m"]["monitor"]
    sim_omega2 = sim["t2_error_rmse_m"]["monitor"]
    final_states = [g["final_state"] for g in summary["guardians"]]
    reasons = [_last_reason(log) for log in logs]
    exit_status, result, fault_fields = decide(facts, final_states, reasons)
    for i, g in enumerate(summary["guardians"]):
        t = facts.final_truth[i]
        g["exit_status"] = facts.exit_statuses[i]
        g["stop_signals"] = facts.stop_signals[i]
        g["service_last_line"] = facts.service_last_lines[i]
        g["final_reason"] = reasons[i]
        g["vehicle_end"] = {"mode": t.mode.name, "armed": t.armed, "landed": t.landed, "failed": t.failed}
    summary.update(
        {
            "mission": facts.mission_name,
            "seed": facts.seed,
            "wall_s": facts.wall_s,
            "t0_s": facts.t0_wall_s,
            "story_start_s": (
                None if facts.story_start_wall_s is None else facts.story_start_wall_s - facts.t0_wall_s
            ),
            "z1_m": facts.mission.zones.z1_m,
            "interception": facts.hit,
            "interceptions_total": facts.hits_total,
            "interceptions_inside_z1": facts.hits_inside_z1,
            "sim": {
                "runs": sim["runs"],
                "t2_error_rmse_m": sim["t2_error_rmse_m"],
                "tracking_error_rmse_m": sim["tracking_error_rmse_m"],
                "time_to_capture_s": sim["time_to_capture_s"],
                "success_rate": sim["success_rate"],
            },
            "omega2_ratio": (dry_omega2 / sim_omega2) if dry_omega2 is not None and sim_omega2 else None,
            "faults": [
                {"name": p.name, "summary": p.summary, "safe_state": p.safe_state} for p in facts.plans
            ],
            **fault_fields,
            "world_links": facts.world_links,
            "notes": facts.notes,
            "service_pids": facts.service_pids,
            "ports": facts.ports,
            "exit_status": exit_status,
            "result": result,
        }
    )
    report = format_report(summary)
    if facts.notes:
        report += "\nwhat the dry run did:\n" + "\n".join(f"  {n}" for n in facts.notes)
    summary["report"] = report
    try:
        from sitl.dryrun.plot import plot_dry_run

        plot_dry_run(truth, logs, facts.mission, facts.hit, out / "plot.png")
        summary["plot"] = str(out / "plot.png")
    except Exception as err:  # the figure is a by-product: report, never fail the run on it
        summary["plot"] = None
        summary["plot_error"] = f"{type(err).__name__}: {err}"
    (out / "summary.json").write_text(json.dumps(to_jsonable(summary), indent=1, allow_nan=False) + "\n")
    (out / "report.txt").write_text(report + "\n")
    return summary
