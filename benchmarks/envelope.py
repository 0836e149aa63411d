"""docs/envelope.md: where the default configuration and the paper's stop working (issue 16), in one command.

    python benchmarks/envelope.py [--runs 1000] [--ablation-runs 300] [--seed 43] [--workers N] [--out docs]

Every table is a ``guardian sim MISSION --sweep ...`` grid (sitl.sim.sweep, the same code), printed as
Markdown into ``OUT/envelope.md`` with its heat map ``OUT/envelope_<name>.png``:
- the envelope: Target 2's speed x its mode (straight, or evasive: weave 1 m at 8 s, OU random
  acceleration, capped at 3 m/s; as in issue 16's table) for ``realistic`` (the default), the same mission
  with the issue-16 keys put back (the configuration before it: the paper's law under PX4 limits), and
  the paper's mission with its own estimator and with the constant-velocity Kalman filter;
- the ablation: the issue's columns with each issue-16 change added in turn, and each left out; and the
  pieces built for issue 16 that the default does not use (the ``imm`` estimator, the formation-phase law
  from the estimate's uncertainty), each added to the default.
Each mission flies its own ``sim.vehicle_model``: ``realistic`` the PX4 vehicle model (sitl.multicopter),
the paper's mission ideal vehicles; the default's envelope is also given with ideal vehicles (the same grid).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.sim.plot import plot_sweep
from sitl.sim.sweep import format_sweep_markdown, run_sweep, sweep_cells

# realistic.toml's evasive Target 2 with the issue's 1 m weave, spelled out: the paper's mission flies it too
EVASIVE_AS_IN_THE_ISSUE = [
    "target2.weave_amplitude_m=1.0",
    "target2.weave_period_s=8.0",
    "target2.accel_sigma_m_s2=0.112",
    "target2.accel_correlation_s=3.0",
    "target2.max_speed_m_s=3.0",  # the issue's cap (the envelope's grid lifts it: ENVELOPE_CAP)
]
SPEEDS = "target2.speed_m_s=1,2,3,5"
# The world caps Target 2's speed in either mode (realistic.toml: 3 m/s); the envelope lifts it to 6 m/s so
# the 5 m/s column flies at 5 (at 1-2 m/s an evasive target seldom reaches 3). The ablation keeps the cap.
ENVELOPE_CAP = "target2.max_speed_m_s=6.0"
MODES = "target2.mode=straight,evasive"
# The issue-16 keys of realistic.toml, each with the value it had before (the paper's law: off).
CHANGES: list[tuple[str, list[str], list[str]]] = [
    ("v_check 6 m/s", ["estimator.v_check_m_s=6.0"], ["estimator.v_check_m_s=3.0"]),
    ("process noise 0.6", ["estimator.process_accel_m_s2=0.6"], ["estimator.process_accel_m_s2=0.3"]),
    (
        "vertical term 0.15 r at 2.5 s",
        ["control.vertical_amplitude=0.15", "control.vertical_period_s=2.5"],
        ["control.vertical_amplitude=0.08", "control.vertical_period_s=4.0"],
    ),
    ("time-to-go zones (1 m/s)", ["zones.closing_speed_m_s=1.0"], ["zones.closing_speed_m_s=0.0"]),
    ("take-down lead 0.5 s", ["control.takedown_lead_s=0.5"], ["control.takedown_lead_s=0.0"]),
    ("gsf estimator (16 components round the circle)", ["estimator.kind=gsf"], ["estimator.kind=kf"]),
    ("orbit 0.8 r below Target 2", ["control.elevation_target2=-0.8"], ["control.elevation_target2=0.0"]),
    (
        "take-down from z2 20 m on an r2 5 m orbit",
        ["zones.z2_m=20.0", "control.r2_m=5.0"],
        ["zones.z2_m=15.0", "control.r2_m=4.0"],
    ),
]
BEFORE = [o for _, _, before in CHANGES for o in before]
ENVELOPES: list[tuple[str, str, str, list[str]]] = [
    ("realistic", "realistic", "the default: `realistic`", []),
    (
        "realistic_ideal",
        "realistic",
        "the default with ideal vehicles (`sim.vehicle_model=ideal`)",
        ["sim.vehicle_model=ideal"],
    ),
    ("realistic_before", "realistic", "`realistic` before issue 16 (the issue-16 keys off)", BEFORE),
    ("paper_tpe", "paper", "`paper` as shipped (the paper's TPE)", ["estimator.v_check_m_s=10"]),
    (
        "paper_kf",
        "paper",
        "`paper` with `estimator.kind=kf`",
        ["estimator.kind=kf", "estimator.v_check_m_s=10"],
    ),
]
ABLATION_SWEEPS = ["target2.mode=straight,evasive", "target2.speed_m_s=1,2,3"]
# Built for issue 16 and not in the default (each measured added to it; see the report in docs/envelope.md).
NOT_IN_THE_DEFAULT: list[tuple[str, list[str]]] = [
    ("imm estimator (quiet 0.6, manoeuvring 2.0 m/s^2, ring update)", ["estimator.kind=imm"]),
    (
        "imm estimator without the ring update, manoeuvring 1.5 m/s^2",
        ["estimator.kind=imm", "estimator.imm_ring_update=false", "estimator.manoeuvre_accel_m_s2=1.5"],
    ),
    (
        "formation phase from the uncertainty (180 -> 90 deg at 1 m)",
        ["control.formation_phase_law=uncertainty"],
    ),
    (
        "imm + formation phase from the uncertainty",
        ["estimator.kind=imm", "control.formation_phase_law=uncertainty"],
    ),
    ("fixed 90 deg formation", ["control.formation_phase_deg=90"]),
    ("orbit 0.5 r above Target 2 instead of below", ["control.elevation_target2=0.5"]),
]


def _grid(mission: str, overrides: list[str], sweeps: list[str], runs: int, seed: int, workers: int | None):
    axes, cells = sweep_cells(mission, [*EVASIVE_AS_IN_THE_ISSUE, *overrides], sweeps)
    return run_sweep(axes, cells, runs, seed, workers=workers)


def _ablation_row(name: str, result: dict) -> str:
    rates = [f"{100 * c['success_rate']:.1f} %" for c in result["cells"]]
    err = result["cells"][3]["t2_error_rmse_m"]["monitor"]  # evasive, 1 m/s
    return f"| {name} | " + " | ".join(rates) + (" | n/a |" if err is None else f" | {err:.2f} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=1000, help="runs per envelope cell")
    parser.add_argument("--ablation-runs", type=int, default=300, help="runs per ablation cell")
    parser.add_argument("--seed", type=int, default=43)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs"))
    args = parser.parse_args()
    out = Path(args.out)
    started = time.perf_counter()
    command = (
        f"python benchmarks/envelope.py --runs {args.runs} --ablation-runs {args.ablation_runs} "
        f"--seed {args.seed}"
    )
    lines = [
        "# The envelope: where the default configuration and the paper's stop working",
        "",
        f"Generated by `{command}` (issue 16); do not edit by hand. Every table is a `guardian sim MISSION "
        "--sweep ...` grid with the same runs and seed in every cell. Success = a guardian within "
        "`sim.capture_radius_m` of Target 2 while it is still outside z1. Evasive = weave 1 m at 8 s, "
        "Ornstein-Uhlenbeck random acceleration (`target2.accel_sigma_m_s2` 0.112 m/s^2 diffusion, 3 s "
        "correlation: 0.137 m/s stationary per axis), capped at 3 m/s (`--set target2.mode=evasive --set "
        "target2.weave_amplitude_m=1.0` on `realistic`; the envelope lifts the cap to 6 m/s for the 5 m/s "
        "column). Each table says its vehicle model: `px4` is PX4's velocity controller and a quadrotor "
        "airframe with PX4's default parameters (sitl.multicopter, `realistic`'s `sim.vehicle_model`), "
        "`ideal` guardians fly their filtered setpoints exactly (the paper's mission).",
        "",
    ]
    for name, mission, title, envelope_overrides in ENVELOPES:
        overrides = [ENVELOPE_CAP, *envelope_overrides]
        result = _grid(mission, overrides, [MODES, SPEEDS], args.runs, args.seed, args.workers)
        png = out / f"envelope_{name}.png"
        plot_sweep(result, str(png))
        sets = " ".join(f"--set {o}" for o in [*EVASIVE_AS_IN_THE_ISSUE, *overrides])
        lines += [
            f"## {title}",
            "",
            f"`guardian sim {mission} --runs {args.runs} --seed {args.seed} {sets} --sweep {MODES} "
            f"--sweep {SPEEDS} --markdown` (heat map: `{png.name}`)",
            "",
            f"Vehicle model: `{result['cells'][0]['vehicle_model']}`.",
            "",
            format_sweep_markdown(result),
            "",
        ]
        print(f"{name}: done ({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
    header = (
        "| configuration | "
        + " | ".join(f"{m} {s} m/s" for m in ("straight", "evasive") for s in (1, 2, 3))
        + " | T2 err Omega2, evasive 1 m/s (m) |"
    )
    rule = "|" + " --- |" * 8
    lines += [
        "## Ablation: which change earned what",
        "",
        f"`realistic` (PX4 vehicle model), {args.ablation_runs} runs per cell, seed {args.seed}. Added in "
        "turn to `realistic` before issue 16, then each left out of the default, then the pieces built for "
        "issue 16 that the default does not use, each added to it.",
        "",
        header,
        rule,
    ]
    applied = list(BEFORE)
    rows = [("before issue 16", list(applied))]
    for change, new, before in CHANGES:
        applied = [o for o in applied if o not in before] + new
        rows.append((f"+ {change}", list(applied)))
    for change, _, before in CHANGES:
        rows.append((f"default - {change}", list(before)))
    for change, overrides in NOT_IN_THE_DEFAULT:
        rows.append((f"default + {change}", list(overrides)))
    for name, overrides in rows:
        result = _grid("realistic", overrides, ABLATION_SWEEPS, args.ablation_runs, args.seed, args.workers)
        lines.append(_ablation_row(name, result))
        print(f"ablation {name}: done ({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
    lines.append("")
    (out / "envelope.md").write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {out / 'envelope.md'} in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
