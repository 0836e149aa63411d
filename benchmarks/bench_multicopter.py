"""Benchmark the multicopter model (sitl.multicopter) and the Monte Carlo on it; prints what it measured.

    python benchmarks/bench_multicopter.py [--runs 2000] [--workers 2] [--repeat 3]

1. One model step (PX4's velocity controller + airframe), microseconds per call: ``sitl.multicopter.model
   .step`` for a batch of one (the mock autopilot's case, also through ``sitl.mock_autopilot.dynamics``) and
   for 1000 runs x 2 guardians; ``MulticopterFleet.fly`` for 1000 runs x 2 guardians, 5 substeps a call with
   the guardian gap (guardian sim's case, per substep); medians of ``--repeat``.
2. Monte Carlo speed: full runs of 1000 steps (``paper`` mission, kf, 100 s at 10 Hz, never stopping
   early, as ``benchmarks/bench_core.py`` measures it), ``--workers`` processes, with
   ``sim.vehicle_model = "ideal"`` (the paper's kinematics) and ``"px4"`` (5 substeps a tick), the two
   alternating so that both see the same load; runs/s, medians of ``--repeat``, each with the load average
   (1 min) when it ended, and their ratio. The issue asks >= 1000 runs/s with the PX4 model on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from companion.mission import load_mission
from sitl.mock_autopilot.dynamics import AirframeState, FlightLimits, VelocityCommand, step_powered
from sitl.multicopter.model import MAX_STEP_S, MulticopterFleet, make_state, step
from sitl.multicopter.params import MulticopterParams
from sitl.sim.montecarlo import run_montecarlo


def time_model_step_us(batch_shape: tuple[int, ...], calls: int) -> float:
    params = MulticopterParams.from_px4()
    state = make_state(np.broadcast_to(np.array([0.0, 0.0, -10.0]), (*batch_shape, 3)), params)
    command = np.broadcast_to(np.array([2.0, 1.0, -0.5]), (*batch_shape, 3)).copy()
    state = step(state, command, params, MAX_STEP_S)  # compiled already at import; warm the caches
    start = time.perf_counter()
    for _ in range(calls):
        state = step(state, command, params, MAX_STEP_S)
    return (time.perf_counter() - start) / calls * 1e6


def time_fleet_substep_us(runs: int, substeps: int, calls: int) -> float:
    params = MulticopterParams.from_px4()
    start_ned_m = np.broadcast_to(np.array([0.0, 0.0, -10.0]), (runs, 2, 3))
    fleet = MulticopterFleet.of(make_state(start_ned_m, params))
    command = np.broadcast_to(np.array([2.0, 1.0, -0.5]), (runs, 2, 3)).copy()
    dt = MAX_STEP_S / 5
    fleet.fly(command, params, dt, substeps, attitude=False, pair_gap=True)
    start = time.perf_counter()
    for _ in range(calls):
        fleet.fly(command, params, dt, substeps, attitude=False, pair_gap=True)
    return (time.perf_counter() - start) / (calls * substeps) * 1e6


def time_mock_step_us(calls: int) -> float:
    limits = FlightLimits()
    state = AirframeState(position_ned_m=np.array([0.0, 0.0, -10.0]), on_ground=False)
    command = VelocityCommand((2.0, 1.0, -0.5), yaw_rad=0.3)
    state = step_powered(state, command, limits, 0.01)
    start = time.perf_counter()
    for _ in range(calls):
        state = step_powered(state, command, limits, 0.01)
    return (time.perf_counter() - start) / calls * 1e6


def runs_per_s(model: str, runs: int, workers: int) -> float:
    mission = load_mission("paper", ["estimator.kind=kf", f'sim.vehicle_model="{model}"'])
    _, _, elapsed = run_montecarlo(mission, runs, seed=1, workers=workers, run_to_end=True)
    return runs / elapsed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    reps = max(1, args.repeat)
    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load average {load:.2f} (shared with other processes)")
    print("1. model step, microseconds per call (median of repetitions)")
    one = float(np.median([time_model_step_us((1,), 2000) for _ in range(reps)]))
    mock = float(np.median([time_mock_step_us(2000) for _ in range(reps)]))
    big = float(np.median([time_model_step_us((1000, 2), 200) for _ in range(reps)]))
    fleet = float(np.median([time_fleet_substep_us(1000, 5, 100) for _ in range(reps)]))
    print(f"   batch of one (sitl.multicopter.model.step)            {one:8.1f} us")
    print(f"   batch of one through the mock (dynamics.step_powered)  {mock:8.1f} us")
    print(f"   1000 runs x 2 guardians (model.step)                   {big:8.1f} us")
    print(f"   1000 runs x 2 guardians in place (fleet, per substep)  {fleet:8.1f} us")
    print(f"2. Monte Carlo, {args.runs} full runs of 1000 steps (paper, kf), {args.workers} processes")
    each: dict[str, list[float]] = {"ideal": [], "px4": []}
    loads: dict[str, list[float]] = {"ideal": [], "px4": []}
    for _ in range(reps):
        for model in each:
            each[model].append(runs_per_s(model, args.runs, args.workers))
            loads[model].append(os.getloadavg()[0])
    figures = {model: float(np.median(values)) for model, values in each.items()}
    for model, values in each.items():
        figure = figures[model]
        verdict = "" if model == "ideal" else f"  ({'meets' if figure >= 1000 else 'MISSES'} >= 1000 runs/s)"
        runs = " ".join(f"{v:.0f} (load {load:.2f})" for v, load in zip(values, loads[model], strict=True))
        print(f"   sim.vehicle_model = {model:<5}  {figure:8.1f} runs/s  (each: {runs}){verdict}")
    print(f"   px4 / ideal: {figures['px4'] / figures['ideal']:.2f}")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
