"""Benchmark the control step and the Monte Carlo simulator; prints what it measured.

    python benchmarks/bench_core.py [--steps 5000] [--runs 2000] [--workers 2]

1. One control step (estimator + zone + AS law + safety filter = ``companion.core.core_step``) for a
   batch of one, per estimator: p50/p99 in microseconds over ``--steps`` ticks of a closed loop.
   Baseline, measured in the same run: a plain-numpy step with the same arithmetic core for one
   scenario (a 6-state Kalman update on varpi, the AS law for two guardians, a speed clip) written
   inline without dataclasses, zones, hysteresis or the full safety filter: a floor for numpy at B = 1.
2. Monte Carlo: full runs of 1000 steps each (``paper`` mission, kf, 100 s at 10 Hz, never stopping
   early), batched and spread over ``--workers`` processes: runs per second. Baseline, same run: the same
   simulator driven one scenario at a time (batch of one, plain numpy loop per run).
Targets from the issue: p99 <= 200 us; >= 1000 full runs per second on 2 cores.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.core import CoreInputs, core_step, make_core_params, make_initial_state
from companion.mission import load_mission
from sitl.montecarlo import run_montecarlo, simulate_batch


def _percentiles_us(samples_ns: list[int]) -> tuple[float, float]:
    arr = np.asarray(samples_ns, dtype=float) / 1000.0
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def bench_core_step(kind: str, steps: int) -> tuple[float, float]:
    mission = load_mission("realistic", [f"estimator.kind={kind}"])
    params = make_core_params(mission)
    state = make_initial_state(params, 1)
    p = np.array([mission.guardians.start_ned_m], dtype=float)
    t1 = np.zeros((1, 3))
    t2 = np.array([[20.0, 10.0, -8.0]])  # inside z3: exercises the Omega2/Omega3 path
    valid = np.ones((1, 2), dtype=bool)
    authorised = np.ones(1, dtype=bool)
    samples = []
    for k in range(steps + 500):
        ranges = np.linalg.norm(p - t2[:, None, :], axis=-1)
        inputs = CoreInputs(k, p, ranges, valid, t1, authorised)
        start = time.perf_counter_ns()
        state, out = core_step(params, state, inputs)
        samples.append(time.perf_counter_ns() - start)
        p = p + params.dt_s * out.velocity_setpoint_ned_m_s
    return _percentiles_us(samples[500:])


def bench_plain_numpy_step(steps: int) -> tuple[float, float]:
    dt, alpha, sigma, r = 0.05, 0.9, 0.05, 4.0
    f = np.eye(6)
    f[:3, 3:] = dt * np.eye(3)
    q = 0.09 * np.kron(np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]), np.eye(3))
    x = np.array([20.0, 10.0, -8.0, 0.0, 0.0, 0.0])
    cov = np.eye(6)
    p = np.array([[0.0, -8.0, -9.4], [0.0, 8.0, -10.6]])
    t2 = np.array([20.0, 10.0, -8.0])
    samples = []
    for k in range(steps + 500):
        d = np.linalg.norm(p - t2, axis=1)
        start = time.perf_counter_ns()
        x = f @ x
        cov = f @ cov @ f.T + q
        q12 = p[0] - p[1]
        h = np.concatenate([-q12, np.zeros(3)])
        w = 0.5 * (d[0] ** 2 - d[1] ** 2 - q12 @ q12)
        s = h @ cov @ h + sigma**2 * (d @ d)
        gain = cov @ h / s
        x = x + gain * (w - q12 @ (p[1] - x[:3]))
        cov = cov - s * np.outer(gain, gain)
        th = 0.25 * math.pi * k * dt
        zeta = r * np.array([math.sin(th), math.cos(th), 0.0])
        th1 = th + 0.25 * math.pi * dt
        zeta1 = r * np.array([math.sin(th1), math.cos(th1), 0.0])
        offs = np.stack([-zeta, zeta])
        offs1 = np.stack([-zeta1, zeta1])
        v = ((alpha - 1) * (p - x[:3]) - alpha * offs + offs1 + dt * x[3:]) / dt
        v = np.clip(v, -10.0, 10.0)
        samples.append(time.perf_counter_ns() - start)
        p = p + dt * v
    return _percentiles_us(samples[500:])


def bench_montecarlo(runs: int, workers: int) -> float:
    mission = load_mission("paper", ["estimator.kind=kf"])
    _, _, elapsed = run_montecarlo(mission, runs, seed=1, workers=workers, run_to_end=True)
    return runs / elapsed


def bench_montecarlo_one_at_a_time(runs: int) -> float:
    mission = load_mission("paper", ["estimator.kind=kf"])
    start = time.perf_counter()
    for i in range(runs):
        simulate_batch(mission, 1, np.random.default_rng(i), run_to_end=True)
    return runs / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    print(
        f"machine: {os.cpu_count()} cores, numpy {np.__version__}, python {sys.version.split()[0]}, "
        f"load average {os.getloadavg()[0]:.2f} (other processes share these cores)"
    )
    print("\n1. control step, batch of one (realistic mission, closed loop), microseconds")
    base50, base99 = bench_plain_numpy_step(args.steps)
    print(f"   plain-numpy baseline (KF + AS law + clip, inline)   p50 {base50:7.1f}   p99 {base99:7.1f}")
    for kind in ("kf", "tpe", "ekf"):
        p50, p99 = bench_core_step(kind, args.steps)
        flag = "meets" if p99 <= 200.0 else "MISSES"
        print(
            f"   core_step estimator={kind:<4}                        p50 {p50:7.1f}   p99 {p99:7.1f}"
            f"   ({p50 / base50:.1f}x baseline p50; {flag} p99 <= 200 us)"
        )
    print("\n2. Monte Carlo, full runs of 1000 steps (paper mission, kf, never stopping early)")
    single = bench_montecarlo_one_at_a_time(20)
    print(f"   baseline: one scenario at a time (batch of one)      {single:8.1f} runs/s")
    one = bench_montecarlo(min(args.runs, 1000), 1)
    print(f"   batched, 1 process                                   {one:8.1f} runs/s")
    many = bench_montecarlo(args.runs, args.workers)
    flag = "meets" if many >= 1000.0 else "MISSES"
    print(
        f"   batched, {args.workers} processes, {args.runs} runs                     {many:8.1f} runs/s"
        f"   ({many / single:.0f}x baseline; {flag} >= 1000 runs/s)"
    )
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
