"""Benchmark the control step and the Monte Carlo simulator; prints what it measured.

    python benchmarks/bench_core.py [--steps 5000] [--runs 2000] [--workers 2] [--repeat 3]
                                    [--idle-ms 20] [--idle-steps 300] [--reference DIR]

1. One control step (estimator + zone + AS law + safety filter = ``companion.core.step.core_step``) for a
   batch of one, per estimator: p50/p99 in microseconds over ``--steps`` ticks of a closed loop, each
   figure the median over ``--repeat`` repetitions (interleaved). Wall-clock p99 is the figure the target
   is judged on; the on-CPU p99 beside it (``time.thread_time_ns``) leaves out the time the scheduler gave
   to other processes, i.e. what the code itself costs in its slow ticks on this shared machine.
   Garbage collection stays on, as in the flight service (which does not freeze or disable it); no
   collection happens inside a step (the step's records are freed by reference counting).
   Also the numpy calls per step (``benchmarks/numpy_calls.py``; deterministic). ``--idle-ms`` (20 by
   default; 0 skips it): the kf step and the baseline again with that idle before each step, as in the
   flight service, which steps once per range datagram and sleeps in between. On this shared VM a step
   after 20 ms idle took 5.2x its back-to-back time (588 against 113 us, 2026-12-13, quiet machine), and
   spinning instead of sleeping did not change it, so it is not the CPU's idle state; the likeliest cause
   is the host's other work evicting the caches in between.
   Baseline, measured in the same run: a plain-numpy step with the same arithmetic core for one
   scenario (a 6-state Kalman update on varpi, the AS law for two guardians, a speed clip) written
   inline without dataclasses, zones, hysteresis or the full safety filter: a floor for numpy at B = 1.
2. Monte Carlo: full runs of 1000 steps each (``paper`` mission, kf, 100 s at 10 Hz, never stopping
   early), batched and spread over ``--workers`` processes: runs per second (median of ``--repeat``).
   Baseline, same run: the same simulator driven one scenario at a time (batch of one, plain numpy loop
   per run).
``--reference DIR``: a checkout of another commit (e.g. ``git worktree add /tmp/old <commit>``); its
``core_step`` and simulator are measured the same way in subprocesses, alternating with this tree's.
Targets from the issue: p99 <= 200 us; >= 1000 full runs per second on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
_CODE_DIR = sys.argv[sys.argv.index("--code-dir") + 1] if "--code-dir" in sys.argv else str(HERE.parents[1])
sys.path.insert(0, _CODE_DIR)

from companion.core.step import CoreInputs, core_step, make_core_params, make_initial_state  # noqa: E402
from companion.mission import load_mission  # noqa: E402
from sitl.sim.montecarlo import run_montecarlo, simulate_batch  # noqa: E402

KINDS = ("kf", "tpe", "ekf")


def _percentiles_us(samples_ns: list[int]) -> tuple[float, float]:
    arr = np.asarray(samples_ns, dtype=float) / 1000.0
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def bench_core_step(
    kind: str, steps: int, idle_s: float = 0.0, warmup: int = 500
) -> tuple[float, float, float]:
    """(p50, p99 wall, p99 on-CPU) in microseconds of core_step over ``steps`` closed-loop ticks; with
    ``idle_s`` the loop sleeps that long before each step (the flight service's situation: one step per
    range datagram, idle in between)."""
    mission = load_mission("realistic", [f"estimator.kind={kind}"])
    params = make_core_params(mission)
    state = make_initial_state(params, 1)
    p = np.array([mission.guardians.start_ned_m], dtype=float)
    t1 = np.zeros((1, 3))
    t2 = np.array([[20.0, 10.0, -8.0]])  # inside z3: exercises the Omega2/Omega3 path
    valid = np.ones((1, 2), dtype=bool)
    authorised = np.ones(1, dtype=bool)
    wall, cpu = [], []
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for k in range(steps + warmup):
        ranges = np.linalg.norm(p - t2[:, None, :], axis=-1)
        inputs = CoreInputs(k, p, ranges, valid, t1, authorised)
        if idle_s:
            time.sleep(idle_s)
        cpu_start = cpu_clock()
        start = clock()
        state, out = core_step(params, state, inputs)
        end = clock()
        cpu.append(cpu_clock() - cpu_start)
        wall.append(end - start)
        p = p + params.dt_s * out.velocity_setpoint_ned_m_s
    p50, p99 = _percentiles_us(wall[warmup:])
    return p50, p99, _percentiles_us(cpu[warmup:])[1]


def bench_plain_numpy_step(steps: int, idle_s: float = 0.0, warmup: int = 500) -> tuple[float, float]:
    dt, alpha, sigma, r = 0.05, 0.9, 0.05, 4.0
    f = np.eye(6)
    f[:3, 3:] = dt * np.eye(3)
    q = 0.09 * np.kron(np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]), np.eye(3))
    x = np.array([20.0, 10.0, -8.0, 0.0, 0.0, 0.0])
    cov = np.eye(6)
    p = np.array([[0.0, -8.0, -9.4], [0.0, 8.0, -10.6]])
    t2 = np.array([20.0, 10.0, -8.0])
    samples = []
    for k in range(steps + warmup):
        d = np.linalg.norm(p - t2, axis=1)
        if idle_s:
            time.sleep(idle_s)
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
    return _percentiles_us(samples[warmup:])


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


def _numpy_calls(kind: str) -> float | None:
    """numpy calls per step of this tree's core_step (benchmarks/numpy_calls.py), None if not available."""
    sys.path.insert(0, str(HERE.parent))
    try:
        from numpy_calls import count_calls
    except ImportError:  # pragma: no cover
        return None
    return count_calls(kind, 100)[0]


def _reference(directory: str, what: str, args: argparse.Namespace) -> list[float]:
    """Run one measurement of ``what`` ('step:KIND' or 'mc') on the tree at ``directory`` in a subprocess."""
    command = [sys.executable, str(HERE), "--code-dir", directory, "--only", what, "--steps", str(args.steps)]
    command += ["--runs", str(args.runs), "--workers", str(args.workers)]
    done = subprocess.run(command, capture_output=True, text=True, check=True, cwd=directory)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _only(what: str, args: argparse.Namespace) -> int:
    """Subprocess mode for --reference: one measurement, printed as a JSON list."""
    if what == "mc":
        print(json.dumps([bench_montecarlo(args.runs, args.workers)]))
    else:
        print(json.dumps(list(bench_core_step(what.split(":", 1)[1], args.steps))))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--repeat", type=int, default=3, help="repetitions; medians are printed")
    parser.add_argument(
        "--idle-ms",
        type=float,
        default=20.0,
        help="also time the kf step and the baseline with this idle before each step (0 = skip)",
    )
    parser.add_argument("--idle-steps", type=int, default=300)
    parser.add_argument("--reference", metavar="DIR", help="also measure the code of another checkout")
    parser.add_argument("--code-dir", help=argparse.SUPPRESS)  # read before the imports above
    parser.add_argument("--only", help=argparse.SUPPRESS)  # subprocess mode for --reference
    args = parser.parse_args()
    if args.only:
        return _only(args.only, args)
    reps = max(1, args.repeat)
    print(
        f"machine: {os.cpu_count()} cores, numpy {np.__version__}, python {sys.version.split()[0]}, "
        f"load average {os.getloadavg()[0]:.2f} (other processes share these cores)"
    )
    print(
        f"\n1. control step, batch of one (realistic mission, closed loop, {args.steps} steps), microseconds;"
        f" medians of {reps} repetitions"
    )
    base = [bench_plain_numpy_step(args.steps) for _ in range(reps)]
    base50, base99 = (float(np.median(col)) for col in zip(*base, strict=True))
    print(f"   plain-numpy baseline (KF + AS law + clip, inline)   p50 {base50:7.1f}   p99 {base99:7.1f}")
    step: dict[str, list[tuple[float, float, float]]] = {kind: [] for kind in KINDS}
    ref_step: dict[str, list[list[float]]] = {kind: [] for kind in KINDS}
    for _ in range(reps):  # interleaved, so a burst of load hits every estimator (and the reference) alike
        for kind in KINDS:
            step[kind].append(bench_core_step(kind, args.steps))
            if args.reference:
                ref_step[kind].append(_reference(args.reference, f"step:{kind}", args))
    for kind in KINDS:
        p50, p99, cpu99 = (float(np.median(col)) for col in zip(*step[kind], strict=True))
        flag = "meets" if p99 <= 200.0 else "MISSES"
        calls = _numpy_calls(kind)
        calls_text = "" if calls is None else f"   {calls:5.1f} numpy calls"
        print(
            f"   core_step estimator={kind:<4}                        p50 {p50:7.1f}   p99 {p99:7.1f}"
            f"   (on-CPU p99 {cpu99:6.1f}; {p50 / base50:.1f}x baseline p50; {flag} p99 <= 200 us)"
            f"{calls_text}"
        )
        if args.reference:
            r50, r99, rcpu99 = (float(np.median(col)) for col in zip(*ref_step[kind], strict=True))
            print(
                f"     reference {args.reference}: p50 {r50:7.1f}   p99 {r99:7.1f}"
                f"   (on-CPU p99 {rcpu99:6.1f})"
            )
    if args.idle_ms > 0:
        idle_s, n = args.idle_ms / 1000.0, args.idle_steps
        cold_base = bench_plain_numpy_step(n, idle_s, warmup=50)
        cold_kf = bench_core_step("kf", n, idle_s, warmup=50)
        warm = float(np.median([s[0] for s in step["kf"]]))
        print(f"   after {args.idle_ms:g} ms idle before each step ({n} steps; the service's case at 50 Hz):")
        print(
            f"   plain-numpy baseline                               p50 {cold_base[0]:7.1f}"
            f"   p99 {cold_base[1]:7.1f}   ({cold_base[0] / base50:.1f}x back-to-back)"
        )
        print(
            f"   core_step estimator=kf                          p50 {cold_kf[0]:7.1f}"
            f"   p99 {cold_kf[1]:7.1f}   ({cold_kf[0] / warm:.1f}x back-to-back;"
            f" on-CPU p99 {cold_kf[2]:6.1f})"
        )
    print("\n2. Monte Carlo, full runs of 1000 steps (paper mission, kf, never stopping early)")
    single = bench_montecarlo_one_at_a_time(20)
    print(f"   baseline: one scenario at a time (batch of one)      {single:8.1f} runs/s")
    one = bench_montecarlo(min(args.runs, 1000), 1)
    print(f"   batched, 1 process                                   {one:8.1f} runs/s")
    many_all, ref_all = [], []
    for _ in range(reps):
        many_all.append(bench_montecarlo(args.runs, args.workers))
        if args.reference:
            ref_all.append(_reference(args.reference, "mc", args)[0])
    many = float(np.median(many_all))
    flag = "meets" if many >= 1000.0 else "MISSES"
    runs_text = " ".join(f"{v:.0f}" for v in many_all)
    print(
        f"   batched, {args.workers} processes, {args.runs} runs                     {many:8.1f} runs/s"
        f"   ({many / single:.0f}x baseline; {flag} >= 1000 runs/s; each: {runs_text})"
    )
    if args.reference:
        ref_text = " ".join(f"{v:.0f}" for v in ref_all)
        print(f"     reference {args.reference}: {float(np.median(ref_all)):8.1f} runs/s (each: {ref_text})")
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
