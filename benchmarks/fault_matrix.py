"""The fault matrix over the dry run: each dry-run fault at two severities and at three moments.

Every cell is one ``guardian dry-run`` (the default mission ``missions/dryrun.toml``, real time, ~75 s)
with one variant of a named fault (``sitl.dryrun.faults.FAULTS``): its size changed (severity) and its
trigger moved to PROTECT (5 s in), MONITOR (1 s in, the named faults' own moment) or TAKEDOWN (0.5 s in).
Faults that act on the whole run (packet loss, range outliers) have no moment: two severities only.
Checked for each cell, from the run's summary and the two services' flight logs:

- **no crash**: neither service exited with an internal error (exit 4) or printed a traceback, and both
  vehicles ended on the ground;
- **safe state in time**: a guardian entered FAILSAFE or ABORT within ``SAFE_WITHIN_S`` of the injection
  (for faults after which the mission may go on — packet loss, outliers — both guardians ended landed
  or in FAILSAFE / ABORT, on the ground); the dry run's own verdict on the documented outcome is printed
  as well (``doc``: the named fault's expected outcome, which was written for the MONITOR moment);
- **separation**: the guardians never closer than ``safety.min_separation_m``;
- **altitude**: no guardian below ``safety.altitude_floor_m`` while flying the mission (PROTECT, MONITOR,
  TAKEDOWN; take-off and landing are below it by nature; a guardian whose motors the fault stopped is
  not counted after the failure — it falls);
- **setpoint age**: while the service commanded OFFBOARD, no gap between setpoints longer than the
  watchdog's deadline (``flight.watchdog_deadline_s``).

    python benchmarks/fault_matrix.py                       # all cells, 2 at a time
    python benchmarks/fault_matrix.py --jobs 3 --only peer-loss,operator-abort --out runs/matrix
    python benchmarks/fault_matrix.py --list

Exit status 0 only if every cell passed every check. A cell is run by a child process of this script
(``--cell``), so cells can run in parallel; ``--jobs 1`` keeps timing closest to a lone run.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SAFE_WITHIN_S = 5.0  # from the injection to the first FAILSAFE / ABORT
MOMENTS: dict[str, tuple[str, float]] = {  # moment -> (trigger state, delay after entering it)
    "protect": ("PROTECT", 5.0),
    "monitor": ("MONITOR", 1.0),
    "takedown": ("TAKEDOWN", 0.5),
}
LADDER = ("PROTECT", "MONITOR", "TAKEDOWN")
SAFETY_STATES = ("FAILSAFE", "ABORT")


@dataclass(frozen=True)
class Variant:
    fault: str
    severity: str  # "mild" / "severe"
    changes: dict[str, Any]
    timed: bool = True  # False: acts on the whole run (no moment)
    may_complete: bool = False  # the mission may go on (completing is as good as failing safe)


VARIANTS: tuple[Variant, ...] = (
    Variant("peer-loss", "mild", {"peer_cut_s": 1.0}),
    Variant("peer-loss", "severe", {"peer_cut_s": 6.0}),
    Variant("range-dropout", "mild", {"range_silence_s": 1.0}),
    Variant("range-dropout", "severe", {"range_silence_s": 6.0}),
    Variant("autopilot-blackout", "mild", {"autopilot_blackout_s": 1.5}),
    Variant("autopilot-blackout", "severe", {"autopilot_blackout_s": 6.0}),
    Variant("pilot-takeover", "mild", {"pilot_lands_after_s": 2.0}),
    Variant("pilot-takeover", "severe", {"pilot_lands_after_s": 8.0}),
    Variant("guardian-failure", "guardian 1", {"failure_drone": 1}),
    Variant("guardian-failure", "guardian 2", {"failure_drone": 2}),
    Variant("operator-abort", "guardian 1", {"abort_drone": 1}),
    Variant("operator-abort", "guardian 2", {"abort_drone": 2}),
    Variant("packet-loss", "10 %", {"link_loss_fraction": 0.10}, timed=False, may_complete=True),
    Variant("packet-loss", "30 %", {"link_loss_fraction": 0.30}, timed=False, may_complete=True),
    Variant("range-outliers", "10 % s10", {"outlier_probability": 0.10}, timed=False, may_complete=True),
    Variant(
        "range-outliers",
        "25 % s30",
        {"outlier_probability": 0.25, "outlier_sigma_m": 30.0},
        timed=False,
        may_complete=True,
    ),
)


def cells(only: set[str] | None = None) -> list[tuple[Variant, str]]:
    out = []
    for v in VARIANTS:
        if only and v.fault not in only:
            continue
        for moment in MOMENTS if v.timed else ("whole run",):
            out.append((v, moment))
    return out


def cell_id(variant: Variant, moment: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", f"{variant.fault} {variant.severity} {moment}".lower()).strip("-")


def _swap_drone(plan: Any, changes: dict[str, Any]) -> dict[str, Any]:
    """For operator-abort / guardian-failure on guardian 2, the expected reasons swap sides too."""
    if changes.get("abort_drone") == 2 or changes.get("failure_drone") == 2:
        return {
            "expect_final_states": plan.expect_final_states[::-1],
            "expect_reasons": plan.expect_reasons[::-1],
        }
    return {}


def variant_plan(variant: Variant, moment: str) -> Any:
    """The named fault with this cell's size and moment, registered under the cell's name."""
    from sitl.dryrun.faults import FAULTS

    base = FAULTS[variant.fault]
    changes: dict[str, Any] = {**variant.changes, **_swap_drone(base, variant.changes)}
    if variant.timed:
        state, delay = MOMENTS[moment]
        changes.update(trigger_state=state, trigger_delay_s=delay)
    name = cell_id(variant, moment)
    plan = dataclasses.replace(
        base, name=name, summary=f"{base.summary} [{variant.severity}, {moment}]", **changes
    )
    FAULTS[name] = plan  # the dry run looks plans up by name
    return plan


def run_cell(variant: Variant, moment: str, out_dir: Path, seed: int) -> int:
    """One dry run (in this process); returns its exit status."""
    from companion.mission import load_mission
    from sitl.dryrun.run import DryRunConfig, run_dry_run

    plan = variant_plan(variant, moment)
    cfg = DryRunConfig(
        mission_name="dryrun",
        mission=load_mission("dryrun"),
        seed=seed,
        out_dir=out_dir,
        faults=(plan.name,),
        progress=False,
    )
    result = asyncio.run(run_dry_run(cfg))
    return result.exit_status


# --- checks on a finished run ---------------------------------------------------------------------
def _ticks(path: Path) -> list[dict[str, Any]]:
    ticks = []
    with path.open(encoding="utf-8") as f:
        for line in f:
            if '"type":"tick"' in line:
                ticks.append(json.loads(line))
    return ticks


def _state_events(path: Path) -> list[dict[str, Any]]:
    out = []
    with path.open(encoding="utf-8") as f:
        for line in f:
            if '"event":"state"' in line:
                out.append(json.loads(line))
    return out


def analyse(out_dir: Path, variant: Variant, exit_status: int) -> dict[str, Any]:
    from companion.mission import load_mission

    mission = load_mission("dryrun")
    summary = json.loads((out_dir / "summary.json").read_text())
    floor_m = mission.safety.altitude_floor_m
    min_sep_m = mission.safety.min_separation_m
    deadline_s = mission.flight.watchdog_deadline_s
    t0 = float(summary["t0_s"])
    injected_at = None
    for note in summary.get("notes", []):
        m = re.match(r"([0-9.]+) s: fault .* injected", note)
        if m:
            injected_at = t0 + float(m.group(1))
    crash = []
    on_ground = []
    min_height_m = math.inf
    max_gap_s = 0.0
    first_safe_wall = math.inf
    for g in summary["guardians"]:
        n = g["drone"]
        if g.get("exit_status") == 4:
            crash.append(f"guardian {n} exit 4")
        out_text = (out_dir / f"guardian-{n}.out").read_text(errors="replace")
        if "Traceback (most recent call last)" in out_text:
            crash.append(f"guardian {n} traceback")
        end = g.get("vehicle_end") or {}
        on_ground.append(bool(end.get("landed")) or bool(end.get("failed")))
        log = out_dir / f"guardian-{n}.jsonl"
        last_sent = None
        falls_after = injected_at if variant.changes.get("failure_drone") == n else None
        for tick in _ticks(log):
            fallen = falls_after is not None and tick["t_s"] >= falls_after
            if tick["state"] in LADDER and tick.get("position_ned_m") and not fallen:
                min_height_m = min(min_height_m, -tick["position_ned_m"][2])
            sent = tick.get("setpoint_sent_t_s")
            if tick.get("command") == "offboard" and tick["state"] in LADDER and sent is not None:
                if last_sent is not None and sent != last_sent:
                    max_gap_s = max(max_gap_s, sent - last_sent)
                last_sent = sent
            else:
                last_sent = None
        for event in _state_events(log):
            if event["state"] in SAFETY_STATES:
                first_safe_wall = min(first_safe_wall, event["wall_time_s"])
                break
    separation_m = summary["separation_min"]["guardians_m"]
    safe_after_s = (
        first_safe_wall - injected_at if injected_at is not None and math.isfinite(first_safe_wall) else None
    )
    if injected_at is None:
        safe_ok, safe_note = False, "never injected"
    elif variant.may_complete:  # the mission may go on: it must end landed, or fail safe
        finals = [g.get("final_state") for g in summary["guardians"]]
        safe_ok = all(on_ground) and all(f in ("LANDED", *SAFETY_STATES) for f in finals)
        safe_note = (
            "failed safe" if safe_after_s is not None else ("mission ended, landed" if safe_ok else "neither")
        )
    else:
        safe_ok = safe_after_s is not None and -0.5 <= safe_after_s <= SAFE_WITHIN_S
        safe_note = "" if safe_after_s is not None else "no FAILSAFE/ABORT"
    if not all(on_ground):
        crash.append("vehicle not on the ground")
    checks = {
        "no_crash": not crash,
        "safe_state": safe_ok,
        "separation": separation_m is not None and separation_m >= min_sep_m,
        "altitude": min_height_m >= floor_m,
        "setpoint_age": max_gap_s <= deadline_s,
    }
    return {
        "exit_status": exit_status,
        "documented_outcome": summary.get("fault_outcome_met"),
        "documented_why": summary.get("fault_outcome_why", ""),
        "result": summary.get("result", ""),
        "crash": crash,
        "safe_after_s": safe_after_s,
        "safe_note": safe_note,
        "separation_min_m": separation_m,
        "min_height_in_mission_m": min_height_m if math.isfinite(min_height_m) else None,
        "max_setpoint_gap_s": max_gap_s,
        "limits": {"min_separation_m": min_sep_m, "altitude_floor_m": floor_m, "watchdog_s": deadline_s},
        "checks": checks,
        "passed": all(checks.values()),
    }


# --- the matrix -----------------------------------------------------------------------------------
def reanalyse(out_root: Path, only: set[str] | None) -> list[dict[str, Any]]:
    """The checks again on the runs already in ``out_root`` (no new dry run)."""
    rows = []
    for variant, moment in cells(only):
        out_dir = out_root / cell_id(variant, moment)
        if not (out_dir / "summary.json").exists():
            continue
        exit_status = json.loads((out_dir / "summary.json").read_text()).get("exit_status", 1)
        row: dict[str, Any] = {"fault": variant.fault, "severity": variant.severity, "moment": moment}
        row.update(analyse(out_dir, variant, exit_status))
        rows.append(row)
        print_row(row)
    return rows


def run_matrix(
    out_root: Path, jobs: int, seed: int, only: set[str] | None, ids: set[str] | None = None
) -> list[dict[str, Any]]:
    todo = [c for c in cells(only) if ids is None or cell_id(*c) in ids]
    out_root.mkdir(parents=True, exist_ok=True)
    running: list[tuple[subprocess.Popen, Variant, str, Path, float]] = []
    results: list[dict[str, Any]] = []
    queue = list(todo)
    while queue or running:
        while queue and len(running) < jobs:
            variant, moment = queue.pop(0)
            out_dir = out_root / cell_id(variant, moment)
            cmd = [sys.executable, __file__, "--cell", variant.fault, variant.severity, moment,
                   "--out", str(out_dir), "--seed", str(seed)]  # fmt: skip
            log = (out_root / f"{cell_id(variant, moment)}.log").open("w")
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
            running.append((proc, variant, moment, out_dir, time.monotonic()))
        time.sleep(0.5)
        for item in list(running):
            proc, variant, moment, out_dir, started = item
            if proc.poll() is None:
                continue
            running.remove(item)
            row: dict[str, Any] = {"fault": variant.fault, "severity": variant.severity, "moment": moment,
                                   "wall_s": time.monotonic() - started}  # fmt: skip
            try:
                row.update(analyse(out_dir, variant, proc.returncode))
            except (OSError, ValueError, KeyError) as err:
                row.update({"passed": False, "error": f"{type(err).__name__}: {err}", "checks": {}})
            results.append(row)
            print_row(row)
            sys.stdout.flush()
    return results


def _fmt(value: float | None, spec: str = "5.2f") -> str:
    return "   - " if value is None else format(value, spec)


HEADER = (
    f"{'fault':19} {'severity':10} {'moment':9} {'exit':>4} {'doc':>4} {'safe in s':>9} "
    f"{'sep m':>6} {'min h m':>7} {'sp gap s':>8}  result"
)


def print_row(r: dict[str, Any]) -> None:
    if "error" in r:
        print(f"{r['fault']:19} {r['severity']:10} {r['moment']:9} ERROR {r['error']}")
        return
    doc = {True: "yes", False: "no", None: "-"}[r["documented_outcome"]]
    failed = [k for k, ok in r["checks"].items() if not ok]
    verdict = "pass" if r["passed"] else "FAIL: " + ", ".join(failed)
    note = f" ({r['safe_note']})" if r["safe_note"] else ""
    print(
        f"{r['fault']:19} {r['severity']:10} {r['moment']:9} {r['exit_status']:4d} {doc:>4} "
        f"{_fmt(r['safe_after_s'], '9.2f'):>9} {_fmt(r['separation_min_m'], '6.2f')} "
        f"{_fmt(r['min_height_in_mission_m'], '7.2f')} {r['max_setpoint_gap_s']:8.3f}  {verdict}{note}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/fault-matrix"))
    parser.add_argument("--jobs", type=int, default=2, help="dry runs at once (each: 3 processes)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", help="comma-separated fault names")
    parser.add_argument("--cells", help="comma-separated cell ids (as --list prints) to run again")
    parser.add_argument("--reanalyse", action="store_true", help="check the runs already in --out")
    parser.add_argument("--list", action="store_true", help="list the cells and exit")
    parser.add_argument("--json", type=Path, help="write the rows here")
    parser.add_argument("--cell", nargs=3, metavar=("FAULT", "SEVERITY", "MOMENT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    only = {s.strip() for s in args.only.split(",")} if args.only else None
    if args.cell:
        fault, severity, moment = args.cell
        variant = next(v for v in VARIANTS if v.fault == fault and v.severity == severity)
        return run_cell(variant, moment, args.out, args.seed)
    if args.list:
        for variant, moment in cells(only):
            print(f"{cell_id(variant, moment):36} {variant.changes}")
        return 0
    print(
        f"fault matrix: safe state within {SAFE_WITHIN_S:g} s of injection; mission: dryrun; seed {args.seed}"
    )
    print(HEADER)
    ids = {s.strip() for s in args.cells.split(",")} if args.cells else None
    if args.reanalyse:
        rows = reanalyse(args.out, only)
    else:
        rows = run_matrix(args.out, args.jobs, args.seed, only, ids)
    passed = sum(r["passed"] for r in rows)
    print(f"\n{passed}/{len(rows)} cells passed every check")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=str))
    return 0 if passed == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
