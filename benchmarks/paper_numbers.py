"""Monte Carlo figures for the issue's numbers: reproduce the paper, then try to beat it.

    python benchmarks/paper_numbers.py [--runs 1000] [--seed 1] [--only NAME ...]

Each line is one configuration of a shipped mission plus ``--set`` overrides (exactly what
``guardian sim MISSION --set ...`` would run) with its success rate and T2 error in Omega2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.mission import load_mission
from sitl.sim.montecarlo import run_montecarlo, summarise

S01 = ["sensor.range_sigma_m=0.01", "estimator.range_sigma_m=0.01"]
S05 = ["sensor.range_sigma_m=0.05", "estimator.range_sigma_m=0.05"]
FAST = ["target2.speed_m_s=2.0", "estimator.v_check_m_s=4.0"]
# Weaving target: weave 1 m at 6 s (RMS acceleration 0.78 m/s^2) plus white acceleration 0.25 m/s^2 per
# axis and step at 10 Hz: about the RMS 0.9 m/s^2 of paper-notes' weaving target. The random acceleration
# is now an OU diffusion (sitl/world/model.py): 0.08 is the same process as the 0.25 per step at 10 Hz.
EVASIVE = [
    "target2.mode=evasive",
    "target2.weave_amplitude_m=1.0",
    "target2.weave_period_s=6.0",
    "target2.accel_sigma_m_s2=0.08",
    "target2.accel_correlation_s=2.0",
    "target2.max_speed_m_s=3.0",
    "estimator.v_check_m_s=6.0",
]
EKF_90 = ["estimator.kind=ekf", "control.formation_phase_deg=90", "estimator.ekf_switch_sigma_m=3.0"]
# the best evasive configuration of issue 3 (68.9 %): striker take-down, iota 1.0 m/s, q = 1.0 m/s^2
EVASIVE_BEST = ["estimator.process_accel_m_s2=1.0", "control.takedown_mode=striker", "control.iota_m_s=1.0"]
E_BEST = [*S05, *EVASIVE, *EKF_90, *EVASIVE_BEST]
REALISTIC_EVASIVE_TUNED = ["estimator.process_accel_m_s2=1.0", "estimator.gate_sigma=0"]
G2_1 = "control.vertical_amplitude_target2=1.0"
STRIKER = "control.takedown_mode=striker"
EVASIVE_SHAPE = [G2_1, "control.r2_m=4.0", "control.r_bar_m=0.05"]

CONFIGS: list[tuple[str, str, list[str]]] = [
    # reproduction (paper-notes table)
    ("paper tpe s=0", "paper", ["sensor.range_sigma_m=0.0", "estimator.range_sigma_m=0.001"]),
    ("paper tpe s=0.01", "paper", S01),
    ("paper tpe s=0.05", "paper", S05),
    ("paper kf s=0.01", "paper", [*S01, "estimator.kind=kf"]),
    ("paper kf s=0.05", "paper", [*S05, "estimator.kind=kf"]),
    ("paper ekf s=0.05", "paper", [*S05, "estimator.kind=ekf"]),
    # beyond the paper: T2 at 2 m/s, sigma = 0.05
    ("v2 kf", "paper", [*S05, *FAST, "estimator.kind=kf"]),
    ("v2 ekf", "paper", [*S05, *FAST, "estimator.kind=ekf"]),
    ("v2 ekf q=0.3", "paper", [*S05, *FAST, "estimator.kind=ekf", "estimator.process_accel_m_s2=0.3"]),
    ("v2 ekf phase 90", "paper", [*S05, *FAST, "estimator.kind=ekf", "control.formation_phase_deg=90"]),
    ("v2 ekf iota 0.6", "paper", [*S05, *FAST, "estimator.kind=ekf", "control.iota_m_s=0.6"]),
    ("v2 ekf z2 14", "paper", [*S05, *FAST, "estimator.kind=ekf", "zones.z2_m=14"]),
    ("v2 ekf phase 90 switch 3", "paper", [*S05, *FAST, *EKF_90]),
    ("v2 ekf 90 striker", "paper", [*S05, *FAST, *EKF_90, "control.takedown_mode=striker"]),
    # beyond the paper: evasive target, sigma = 0.05
    ("evasive kf", "paper", [*S05, *EVASIVE, "estimator.kind=kf", "estimator.process_accel_m_s2=1.0"]),
    ("evasive ekf", "paper", [*S05, *EVASIVE, "estimator.kind=ekf", "estimator.process_accel_m_s2=1.0"]),
    ("evasive ekf 90", "paper", [*S05, *EVASIVE, *EKF_90, "estimator.process_accel_m_s2=1.0"]),
    (
        "evasive ekf 90 iota .6",
        "paper",
        [*S05, *EVASIVE, *EKF_90, "estimator.process_accel_m_s2=1.0", "control.iota_m_s=0.6"],
    ),
    (
        "evasive ekf 90 striker",
        "paper",
        [*S05, *EVASIVE, *EKF_90, "estimator.process_accel_m_s2=1.0", "control.takedown_mode=striker"],
    ),
    (
        "evasive ekf 90 strk iota",
        "paper",
        [
            *S05,
            *EVASIVE,
            *EKF_90,
            "estimator.process_accel_m_s2=1.0",
            "control.takedown_mode=striker",
            "control.iota_m_s=0.6",
        ],
    ),
    (
        "evasive ekf 90 strk iota1",
        "paper",
        [
            *S05,
            *EVASIVE,
            *EKF_90,
            "estimator.process_accel_m_s2=1.0",
            "control.takedown_mode=striker",
            "control.iota_m_s=1.0",
        ],
    ),
    # the orbit's shape around Target 2: a larger vertical term g(k) (amplitude as a fraction of r) observes
    # the target's height far better (the orbit around Target 1 keeps the paper's 0.3); a wider r2 keeps
    # guardian 2 observing; a smaller r_bar (radius schedule) closes in
    ("evasive best + g2 0.6", "paper", [*E_BEST, "control.vertical_amplitude_target2=0.6"]),
    ("evasive best + g2 1.0", "paper", [*E_BEST, "control.vertical_amplitude_target2=1.0"]),
    ("evasive best + g2 1.0 r2 4", "paper", [*E_BEST, G2_1, "control.r2_m=4.0"]),
    ("evasive best + g2 1.0 r2 4 rb .05", "paper", [*E_BEST, *EVASIVE_SHAPE]),
    ("evasive best + g2 1.0 r2 5", "paper", [*E_BEST, G2_1, "control.r2_m=5.0"]),
    ("evasive kf + shape", "paper", [*S05, *EVASIVE, "estimator.kind=kf", *EVASIVE_BEST, *EVASIVE_SHAPE]),
    ("v2 ekf 90 striker + shape", "paper", [*S05, *FAST, *EKF_90, STRIKER, *EVASIVE_SHAPE]),
    # the shipped realistic mission (PX4 limits) and its evasive variant
    ("realistic", "realistic", []),
    ("realistic evasive", "realistic", ["target2.mode=evasive"]),
    ("realistic evasive q1 no gate", "realistic", ["target2.mode=evasive", *REALISTIC_EVASIVE_TUNED]),
    (
        "realistic paper-evasive",
        "realistic",
        ["target2.mode=evasive", "target2.weave_amplitude_m=1.0", "target2.accel_sigma_m_s2=0.056"],
    ),
    (
        "realistic evasive ekf 90 strk",
        "realistic",
        [
            "target2.mode=evasive",
            *EKF_90,
            "control.takedown_mode=striker",
            "estimator.process_accel_m_s2=1.0",
        ],
    ),
]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--only", nargs="*", default=None, help="configuration names (substring match)")
    args = parser.parse_args()
    print(
        f"{'configuration':<33} {'success':>8} {'capture':>8} {'T2 err Om2':>11} {'T1 track':>10}  overrides"
    )
    for name, mission_name, overrides in CONFIGS:
        if args.only and not any(o in name for o in args.only):
            continue
        mission = load_mission(mission_name, overrides)
        metrics, _, elapsed = run_montecarlo(mission, args.runs, args.seed)
        s = summarise(metrics, mission, args.seed, elapsed)
        err = s["t2_error_rmse_m"]["monitor"]
        err = float("nan") if err is None else err
        t1 = s["tracking_error_rmse_m"]["t1"]
        t1 = float("nan") if t1 is None else t1
        print(
            f"{name:<33} {100 * s['success_rate']:7.1f}% {100 * s['capture_rate']:7.1f}% "
            f"{err:10.3f}m {t1:9.1e}m"
            f"  {mission_name} {' '.join(overrides)}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
