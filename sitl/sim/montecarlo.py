"""Closed-loop Monte Carlo of a whole mission (protect -> monitor -> take-down), batched and parallel.

One scenario per batch row: the world (``sitl.world.model``) moves Target 1 and Target 2 and measures the
ranges, the core (``companion.core.step.core_step``) estimates, decides and commands, and the guardians fly
their filtered commands: with ``sim.vehicle_model = "px4"`` on PX4's velocity controller and a quadrotor
airframe (``sitl.multicopter.model``, substepped to at most ``MAX_STEP_S``, PX4 parameters from
``[sim.px4]``), with ``"ideal"`` exactly (the paper's kinematics ``p+ = p + t u``). A run ends at capture (a
guardian within ``sim.capture_radius_m`` of Target 2); it succeeds when Target 2 was still outside z1 of
Target 1's virtual point at that moment.

Runs are split into an even number of near-equal chunks of at most ``CHUNK_RUNS`` (a function of the
number of runs only) with seeds spawned from one ``SeedSequence``, so the result depends on (mission, runs,
seed) only, never on the number of worker processes.

Metrics (per run, then summarised): T2 estimation error RMSE per decided zone; tracking error RMSE
``|p_i - centre - o_i|`` against the true centre (Target 1's virtual point in Omega1, Target 2 in
Omega2/3), excluding ``sim.settle_s`` after each change of the flown zone; capture, success, time to
capture, Target 2's distance to Target 1 at capture; maximum commanded speed; zone switches;
the least distance between the two guardians.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.core.geometry import sq_norm
from companion.core.step import CoreInputs, core_step, make_core_params, make_initial_state
from companion.core.zones import ZONE_NAMES
from companion.mission import Mission
from sitl.multicopter.model import MAX_STEP_S, MulticopterFleet, make_state
from sitl.multicopter.params import MulticopterParams
from sitl.sim.run_metrics import account_estimate, account_flight
from sitl.world.model import make_target2, measure_ranges, step_target2, target1_position_ned_m

CHUNK_RUNS = 1000
PHASES = ("protect", "monitor", "takedown")


@dataclass
class RunMetrics:
    captured: np.ndarray
    success: np.ndarray
    capture_time_s: np.ndarray
    t2_to_t1_at_capture_m: np.ndarray
    est_sq_sum: np.ndarray  # (B,3) per phase
    est_count: np.ndarray  # (B,3)
    trk_sq_sum: np.ndarray  # (B,2) t1, t2
    trk_count: np.ndarray  # (B,2)
    max_speed_m_s: np.ndarray
    zone_switches: np.ndarray
    min_separation_m: np.ndarray  # least distance between the two guardians while the run was active

    @staticmethod
    def concat(parts: list[RunMetrics]) -> RunMetrics:
        return RunMetrics(
            **{
                name: np.concatenate([getattr(p, name) for p in parts])
                for name in RunMetrics.__dataclass_fields__
            }
        )


@dataclass
class Trace:
    """Time series of the first run of the first chunk (for --plot)."""

    time_s: list[float] = field(default_factory=list)
    zone: list[int] = field(default_factory=list)
    est_error_m: list[float] = field(default_factory=list)
    tracking_error_m: list[float] = field(default_factory=list)
    guardians_ned_m: list[np.ndarray] = field(default_factory=list)
    target1_ned_m: list[np.ndarray] = field(default_factory=list)
    target2_ned_m: list[np.ndarray] = field(default_factory=list)
    estimate_ned_m: list[np.ndarray] = field(default_factory=list)


def vehicle_params(mission: Mission) -> MulticopterParams | None:
    """The guardians' PX4 parameters (``[sim.px4]`` over PX4's defaults), None for ideal vehicles; raises
    ``sitl.multicopter.params.ParamError`` for an unknown name or a value out of PX4's range."""
    if mission.sim.vehicle_model != "px4":
        return None
    return MulticopterParams.from_px4(mission.sim.px4, "sim.px4.")


def simulate_batch(
    mission: Mission,
    batch: int,
    rng: np.random.Generator,
    trace: Trace | None = None,
    on_steps: Callable[[int], None] | None = None,
    run_to_end: bool = False,
) -> RunMetrics:
    """Run ``batch`` scenarios of ``mission``; ``on_steps(n)`` reports progress in run-steps.

    The loop stops once every run has been captured unless ``run_to_end`` (benchmarks: fixed cost).
    """
    params = make_core_params(mission)
    dt = params.dt_s
    n_steps = round(mission.mission.duration_s / dt)
    settle_steps = round(mission.sim.settle_s / dt)
    h = params.height_above_target1_m
    z1 = params.zones.z1_m
    state = make_initial_state(params, batch)
    p = np.broadcast_to(np.asarray(mission.guardians.start_ned_m, dtype=float), (batch, 2, 3)).copy()
    px4 = vehicle_params(mission)
    vehicles = None if px4 is None else MulticopterFleet.of(make_state(p, px4))
    substeps = max(1, math.ceil(dt / MAX_STEP_S - 1e-9))
    t2 = make_target2(mission.target2, batch, rng)
    auto = mission.mission.engagement == "auto"
    operator_delay_steps = round(mission.sim.operator_delay_s / dt)
    first_takedown = np.full(batch, -1, dtype=np.int64)
    active = np.ones(batch, dtype=bool)
    m = RunMetrics(
        captured=np.zeros(batch, dtype=bool),
        success=np.zeros(batch, dtype=bool),
        capture_time_s=np.full(batch, np.nan),
        t2_to_t1_at_capture_m=np.full(batch, np.nan),
        est_sq_sum=np.zeros((batch, 3)),
        est_count=np.zeros((batch, 3), dtype=np.int64),
        trk_sq_sum=np.zeros((batch, 2)),
        trk_count=np.zeros((batch, 2), dtype=np.int64),
        max_speed_m_s=np.zeros(batch),
        zone_switches=np.zeros(batch, dtype=np.int64),
        min_separation_m=np.full(batch, np.inf),
    )
    prev_zone = np.ones(batch, dtype=np.int64)
    prev_flown = np.ones(batch, dtype=np.int64)
    since_flown_change = np.zeros(batch, dtype=np.int64)
    s1 = target1_position_ned_m(mission.target1, 0.0, batch)
    reported = 0
    for k in range(n_steps):
        t = k * dt
        ranges, valid = measure_ranges(mission.sensor, p, t2.position_ned_m, rng)
        authorised = (
            np.ones(batch, dtype=bool)
            if auto
            else ((first_takedown >= 0) & (k - first_takedown >= operator_delay_steps))
        )
        state, out = core_step(
            params,
            state,
            CoreInputs(
                step=k,
                guardian_position_ned_m=p,
                range_m=ranges,
                range_valid=valid,
                target1_position_ned_m=s1,
                engagement_authorised=authorised,
                guardian_velocity_ned_m_s=None if vehicles is None else vehicles.velocity_ned_m_s,
            ),
        )
        account_estimate(
            k, out.zone, prev_zone, first_takedown, active, out.target2.position_ned_m, t2.position_ned_m,
            m.est_sq_sum, m.est_count, m.zone_switches, out.velocity_setpoint_ned_m_s, m.max_speed_m_s,
        )
        if trace is not None:
            err_sq = sq_norm(out.target2.position_ned_m[0] - t2.position_ned_m[0])
        v = out.velocity_setpoint_ned_m_s
        # The world moves one step.
        if vehicles is None:
            p = np.where(active[:, None, None], p + dt * v, p)
            gap_sq = sq_norm(p[:, 0] - p[:, 1])
        else:
            # every substep in one compiled call; the least guardian gap over the substeps
            gap_sq = vehicles.fly(v, px4, dt / substeps, substeps, attitude=False, pair_gap=True)
            p = np.where(active[:, None, None], vehicles.position_ned_m, p)
        t2 = step_target2(mission.target2, t2, s1, t, dt, rng)
        s1 = target1_position_ned_m(mission.target1, t + dt, batch)
        account_flight(
            k, dt, settle_steps, h, z1, mission.sim.capture_radius_m, out.flown_zone, prev_flown,
            since_flown_change, active, p, gap_sq, s1, t2.position_ned_m, out.offset_next_ned_m,
            m.min_separation_m, m.trk_sq_sum, m.trk_count, m.captured, m.success, m.capture_time_s,
            m.t2_to_t1_at_capture_m,
        )
        if trace is not None:
            virtual_t1 = s1[0].copy()
            virtual_t1[2] -= h
            centre = virtual_t1 if out.flown_zone[0] == 1 else t2.position_ned_m[0]
            trk_sq = sq_norm(p[0] - centre - out.offset_next_ned_m[0])
            trace.time_s.append(t)
            trace.zone.append(int(out.zone[0]))
            trace.est_error_m.append(float(math.sqrt(err_sq)))
            trace.tracking_error_m.append(float(math.sqrt((trk_sq[0] + trk_sq[1]) / 2.0)))
            trace.guardians_ned_m.append(p[0].copy())
            trace.target1_ned_m.append(s1[0].copy())
            trace.target2_ned_m.append(t2.position_ned_m[0].copy())
            trace.estimate_ned_m.append(out.target2.position_ned_m[0].copy())
            if not active[0]:
                trace = None
        if on_steps is not None and (k % 50 == 49 or k == n_steps - 1):
            on_steps((k + 1) * batch - reported)
            reported = (k + 1) * batch
        if not run_to_end and trace is None and not active.any():
            break
    if on_steps is not None and reported < n_steps * batch:
        on_steps(n_steps * batch - reported)
    return m


# --------------------------------------------------------------------------- parallel driver


def _chunk_sizes(runs: int) -> list[int]:
    """An even number of near-equal chunks of at most ``CHUNK_RUNS`` runs (a function of runs only)."""
    n_chunks = 1 if runs <= 1 else 2 * math.ceil(runs / (2 * CHUNK_RUNS))
    base, extra = divmod(runs, n_chunks)
    return [base + (1 if i < extra else 0) for i in range(n_chunks)]


def _worker(
    mission: Mission, chunks: list[tuple[int, int, np.random.SeedSequence]], counter, queue, run_to_end: bool
) -> None:
    def bump(n: int) -> None:
        with counter.get_lock():
            counter.value += n

    try:
        for index, size, seed in chunks:
            metrics = simulate_batch(mission, size, np.random.default_rng(seed), None, bump, run_to_end)
            queue.put((index, metrics, None))
    except Exception as exc:  # report to the parent, which raises
        queue.put((-1, None, f"{type(exc).__name__}: {exc}"))


def run_montecarlo(
    mission: Mission,
    runs: int,
    seed: int,
    workers: int | None = None,
    progress: Callable[[float], None] | None = None,
    want_trace: bool = False,
    run_to_end: bool = False,
) -> tuple[RunMetrics, Trace | None, float]:
    """Run ``runs`` scenarios; returns (metrics, trace of run 0 or None, elapsed seconds)."""
    sizes = _chunk_sizes(runs)
    seeds = np.random.SeedSequence(seed).spawn(len(sizes))
    n_steps = round(mission.mission.duration_s * mission.mission.rate_hz)
    total = float(max(1, runs * n_steps))
    workers = max(1, min(workers or os.cpu_count() or 1, len(sizes)))
    trace = Trace() if want_trace else None
    start = time.perf_counter()
    results: dict[int, RunMetrics] = {}
    done = [0]

    def local_progress(n: int) -> None:
        done[0] += n
        if progress:
            progress(done[0] / total)

    # Chunks are dealt round-robin: slot 0 is this process (it runs chunk 0, which carries the trace),
    # slots 1.. are worker processes.
    mine = list(range(0, len(sizes), workers))
    procs: list[mp.Process] = []
    counter = queue = None
    if workers > 1:
        ctx = mp.get_context("fork")
        counter = ctx.Value("q", 0)
        queue = ctx.Queue()
        for slot in range(1, workers):
            job = [(i, sizes[i], seeds[i]) for i in range(slot, len(sizes), workers)]
            proc = ctx.Process(target=_worker, args=(mission, job, counter, queue, run_to_end), daemon=True)
            proc.start()
            procs.append(proc)
    try:
        for i in mine:
            results[i] = simulate_batch(
                mission,
                sizes[i],
                np.random.default_rng(seeds[i]),
                trace if i == 0 else None,
                local_progress,
                run_to_end,
            )
        while len(results) < len(sizes):
            try:
                index, metrics, error = queue.get(timeout=0.1)
            except Exception:  # queue.Empty: refresh the progress bar, check the workers live
                if progress:
                    progress((done[0] + counter.value) / total)
                if not any(p.is_alive() for p in procs) and queue.empty():
                    raise RuntimeError("a Monte Carlo worker died") from None
                continue
            if error is not None:
                raise RuntimeError(f"Monte Carlo worker failed: {error}")
            results[index] = metrics
            if progress:
                progress((done[0] + counter.value) / total)
    finally:
        for proc in procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
    elapsed = time.perf_counter() - start
    return RunMetrics.concat([results[i] for i in range(len(sizes))]), trace, elapsed


def _median(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else None


def summarise(metrics: RunMetrics, mission: Mission, seed: int, elapsed_s: float) -> dict:
    """The JSON summary: medians over runs of per-run RMSEs (runs without samples in a phase skipped)."""
    runs = int(metrics.captured.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        est_rmse = np.sqrt(metrics.est_sq_sum / metrics.est_count)
        trk_rmse = np.sqrt(metrics.trk_sq_sum / metrics.trk_count)
    return {
        "mission": mission.mission.name,
        "estimator": mission.estimator.kind,
        "runs": runs,
        "seed": seed,
        "success_rate": float(np.mean(metrics.success)) if runs else 0.0,
        "capture_rate": float(np.mean(metrics.captured)) if runs else 0.0,
        "t2_error_rmse_m": {name: _median(est_rmse[:, i]) for i, name in enumerate(PHASES)},
        "tracking_error_rmse_m": {"t1": _median(trk_rmse[:, 0]), "t2": _median(trk_rmse[:, 1])},
        "time_to_capture_s": _median(metrics.capture_time_s),
        "t2_to_t1_at_capture_m": _median(metrics.t2_to_t1_at_capture_m),
        "max_speed_command_m_s": float(np.max(metrics.max_speed_m_s)) if runs else 0.0,
        "zone_switches": float(np.mean(metrics.zone_switches)) if runs else 0.0,
        "vehicle_model": mission.sim.vehicle_model,
        "min_guardian_separation_m": float(np.min(metrics.min_separation_m)) if runs else None,
        # (1 um below the limit counts: the filter's own rounding reaches 1e-9 m)
        "runs_under_min_separation": int(
            np.sum(metrics.min_separation_m < mission.safety.min_separation_m - 1e-6)
        ),
        "min_separation_limit_m": mission.safety.min_separation_m,
        "elapsed_s": elapsed_s,
        "runs_per_s": runs / elapsed_s if elapsed_s > 0 else None,
        "statistic": "t2_error_rmse_m, tracking_error_rmse_m, time and distance: medians over runs",
    }


__all__ = [
    "PHASES",
    "ZONE_NAMES",
    "RunMetrics",
    "Trace",
    "run_montecarlo",
    "simulate_batch",
    "summarise",
    "vehicle_params",
]
