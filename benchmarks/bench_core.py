"""Benchmark the control step and the Monte Carlo simulator; prints what it measured.

    python benchmarks/bench_core.py [--section step,montecarlo] [--steps 5000] [--runs 2000] [--workers 2]
                                    [--repeat 3] [--idle-ms 20] [--idle-steps 300] [--reference DIR]
    python benchmarks/bench_core.py --section calls [--calls-steps 200] [--by-line]
    python benchmarks/bench_core.py --section stalls [--seconds 2] [--gap-us 5]

``--section`` (comma-separated; default ``step,montecarlo``):

1. ``step``: one control step (estimator + zone + AS law + safety filter = ``companion.core.step.core_step``)
   for a batch of one, per estimator: p50/p99 in microseconds over ``--steps`` ticks of a closed loop, each
   figure the median over ``--repeat`` repetitions (interleaved). Wall-clock p99 is the figure the target
   is judged on; the on-CPU p99 beside it (``time.thread_time_ns``) leaves out the time the scheduler gave
   to other processes, i.e. what the code itself costs in its slow ticks on this shared machine.
   Garbage collection stays on, as in the flight service (which does not freeze or disable it); no
   collection happens inside a step (the step's records are freed by reference counting).
   Also the numpy calls per step (the ``calls`` section's count; deterministic). ``--idle-ms`` (20 by
   default; 0 skips it): the kf step and the baseline again with that idle before each step, as in the
   flight service, which steps once per range datagram and sleeps in between.
   Baseline, measured in the same run: a plain-numpy step with the same arithmetic core for one
   scenario (a 6-state Kalman update on varpi, the AS law for two guardians, a speed clip) written
   inline without dataclasses, zones, hysteresis or the full safety filter: a floor for numpy at B = 1.
2. ``montecarlo``: full runs of 1000 steps each (``paper`` mission, kf, 100 s at 10 Hz, never stopping
   early), batched and spread over ``--workers`` processes: runs per second (median of ``--repeat``).
   Baseline, same run: the same simulator driven one scenario at a time (batch of one, plain numpy loop
   per run).
3. ``calls``: the numpy calls and the Python function calls one control step makes, per estimator (a
   deterministic cost figure: timings on a shared machine scatter, the count does not, and at a batch of
   one each numpy call costs ~0.1-1 us of fixed overhead). ``sys.setprofile`` does not see ufuncs (they
   are not builtin functions), so the step runs on arrays of an ``ndarray`` subclass that counts every
   ufunc call (operators included), every ``__array_function__`` call (np.where, np.linalg.solve, ...),
   indexing, item assignment, the methods the core calls (``copy``, ``astype``, ``swapaxes``, ``take``,
   ``searchsorted``, ``repeat``, ``reshape``, ``diagonal``), the array constructors the core calls
   (np.array, np.zeros, ...) and ``companion.core.geometry``'s direct count_nonzero, and passes plain
   arrays on, so the maths is unchanged. The state, the inputs and the derived arrays of the parameters
   (their 0-d constants included) are counted arrays, so a method of a parameter array called on the
   state is seen as well. Operations on Python floats are not numpy calls and are not counted, nor are
   the calls of the compiled kernels (companion/core/cv_filter.py, companion/core/safety_kernels.py,
   companion/core/encirclement.py). Python function calls (numpy's own Python layers included) are
   counted with ``sys.setprofile`` on a plain step. ``--by-line`` lists where the numpy calls are made.
4. ``stalls``: how often, and for how long, a busy thread on this machine is stalled (timer ticks, the
   host's own work): spins on ``time.perf_counter_ns`` for ``--seconds`` and counts every gap between two
   readings longer than ``--gap-us``, what a short computation (the control step, ~100 us) loses now and
   then whatever its code does. Prints the stalls per second with their median, p90 and largest length,
   and the local timer interrupts per second of each CPU meanwhile (``/proc/interrupts``, where
   readable). A step of length T is hit by a stall with probability about T x (stalls per second); when
   that exceeds 1 %, the step's p99 is a step plus a stall (the ``step`` section's p99 against its p50).

``--reference DIR``: a checkout of another commit (e.g. ``git worktree add /tmp/old <commit>``); its
``core_step`` and simulator are measured the same way in subprocesses, alternating with this tree's.
Targets from the issue: p99 <= 200 us; >= 1000 full runs per second on 2 cores.
"""

from __future__ import annotations

import argparse
import collections
import copy
import dataclasses
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
_CODE_DIR = sys.argv[sys.argv.index("--code-dir") + 1] if "--code-dir" in sys.argv else str(HERE.parents[1])
sys.path.insert(0, _CODE_DIR)

from companion.core import geometry  # noqa: E402
from companion.core.step import CoreInputs, core_step, make_core_params, make_initial_state  # noqa: E402
from companion.mission import load_mission  # noqa: E402
from sitl.sim.montecarlo import run_montecarlo, simulate_batch  # noqa: E402

KINDS = ("kf", "tpe", "ekf", "imm")
SECTIONS = ("step", "montecarlo", "calls", "stalls")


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


# ----- section calls: numpy calls per step ---------------------------------------------------------
_CONSTRUCTORS = ("array", "asarray", "zeros", "ones", "empty", "full", "eye")


def _counted_method(name: str):
    """``ndarray.<name>`` as a counted method: one numpy call, plain arrays in, counted arrays out."""

    def method(self, *args, **kwargs):
        _count()
        return _wrap(getattr(self.view(np.ndarray), name)(*_plain_tree(args), **_plain_tree(kwargs)))

    method.__name__ = name
    return method


class _Counted(np.ndarray):
    """An ndarray that counts the numpy calls made on it (the counters live on the class)."""

    calls = 0
    by_line: collections.Counter | None = None  # "file:function:line" -> calls, when asked for

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        _count()
        return _wrap(getattr(ufunc, method)(*(_plain(x) for x in inputs), **_plain_tree(kwargs)))

    def __array_function__(self, func, types, args, kwargs):
        _count()
        return _wrap(func(*_plain_tree(args), **_plain_tree(kwargs)))

    def __getitem__(self, index):
        _count()
        return _wrap(np.ndarray.__getitem__(self.view(np.ndarray), _plain_tree(index)))

    def __setitem__(self, index, value):
        _count()
        np.ndarray.__setitem__(self.view(np.ndarray), _plain_tree(index), _plain(value))

    # the methods the core calls, each one numpy call
    copy, astype, swapaxes = _counted_method("copy"), _counted_method("astype"), _counted_method("swapaxes")
    take, searchsorted = _counted_method("take"), _counted_method("searchsorted")
    repeat, reshape = _counted_method("repeat"), _counted_method("reshape")
    diagonal = _counted_method("diagonal")


def _count() -> None:
    _Counted.calls += 1
    if _Counted.by_line is not None:
        frame = sys._getframe(2)
        while frame is not None and "/numpy/" in frame.f_code.co_filename:
            frame = frame.f_back
        if frame is not None:
            code = frame.f_code
            _Counted.by_line[f"{Path(code.co_filename).name}:{code.co_name}:{frame.f_lineno}"] += 1


def _plain(x):
    return x.view(np.ndarray) if isinstance(x, _Counted) else x


def _plain_tree(x):
    if isinstance(x, tuple):
        return tuple(_plain_tree(v) for v in x)
    if isinstance(x, list):
        return [_plain_tree(v) for v in x]
    if isinstance(x, dict):
        return {k: _plain_tree(v) for k, v in x.items()}
    return _plain(x)


def _wrap(x):
    if isinstance(x, tuple):
        return tuple(_wrap(v) for v in x)
    if type(x) is np.ndarray:
        return x.view(_Counted)
    return x


def _wrap_tree(obj):
    """Counted copies of the arrays inside (nested frozen) dataclasses."""
    if isinstance(obj, np.ndarray):
        return obj.view(_Counted)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: _wrap_tree(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
        return dataclasses.replace(obj, **fields)
    return obj


def _wrap_params(obj):
    """A copy of (nested frozen) parameter dataclasses with every array counted, the derived (init=False)
    fields and their caches included (after the warm-up, so the caches are filled)."""
    if isinstance(obj, np.ndarray):
        return obj.view(_Counted)
    if isinstance(obj, tuple):
        return tuple(_wrap_params(v) for v in obj)
    if isinstance(obj, dict):
        return {k: _wrap_params(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        new = copy.copy(obj)
        for f in dataclasses.fields(obj):
            object.__setattr__(new, f.name, _wrap_params(getattr(obj, f.name)))
        return new
    return obj


def _unwrap_tree(obj):
    if isinstance(obj, np.ndarray):
        return _plain(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: _unwrap_tree(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
        return dataclasses.replace(obj, **fields)
    return obj


def _counting_constructor(make):
    def constructor(*args, **kwargs):
        _count()
        return _wrap(make(*_plain_tree(args), **_plain_tree(kwargs)))

    return constructor


def count_calls(kind: str, steps: int, mission_name: str = "realistic") -> tuple[float, float]:
    """(numpy calls, Python function calls) per core_step, mean over ``steps`` ticks of the step section's
    closed loop."""
    mission = load_mission(mission_name, [f"estimator.kind={kind}"])
    params = make_core_params(mission)
    state = make_initial_state(params, 1)
    p = np.array([mission.guardians.start_ned_m], dtype=float)
    t1 = np.zeros((1, 3))
    t2 = np.array([[20.0, 10.0, -8.0]])  # as bench_core_step: inside z3
    valid = np.ones((1, 2), dtype=bool)
    authorised = np.ones(1, dtype=bool)

    def inputs(k: int) -> CoreInputs:
        ranges = np.linalg.norm(p - t2[:, None, :], axis=-1)
        return CoreInputs(k, p, ranges, valid, t1, authorised)

    for k in range(500):  # as bench_core_step: warm up past the start-up transients
        state, out = core_step(params, state, inputs(k))
        p = p + params.dt_s * out.velocity_setpoint_ned_m_s
    numpy_calls = python_calls = 0
    saved = {name: getattr(np, name) for name in _CONSTRUCTORS}
    python_count = [0]

    def profiler(frame, event, arg):
        if event == "call":
            python_count[0] += 1

    count_nonzero = getattr(geometry, "_count_nonzero", None)  # the C function: no dispatch to count
    counted_params = _wrap_params(params)
    for k in range(500, 500 + steps):
        counted_state = _wrap_tree(state)
        counted_inputs = _wrap_tree(inputs(k))
        for name in _CONSTRUCTORS:
            setattr(np, name, _counting_constructor(saved[name]))
        if count_nonzero is not None:
            geometry._count_nonzero = _counting_constructor(count_nonzero)
        _Counted.calls = 0
        try:
            new_state, out = core_step(counted_params, counted_state, counted_inputs)
        finally:
            for name, make in saved.items():
                setattr(np, name, make)
            if count_nonzero is not None:
                geometry._count_nonzero = count_nonzero
        numpy_calls += _Counted.calls
        python_count[0] = 0
        sys.setprofile(profiler)
        core_step(params, state, inputs(k))
        sys.setprofile(None)
        python_calls += python_count[0] - 1  # less the setprofile(None) call itself
        state, out = _unwrap_tree(new_state), _unwrap_tree(out)
        p = p + params.dt_s * out.velocity_setpoint_ned_m_s
    return numpy_calls / steps, python_calls / steps


# ----- section stalls: a busy thread's stalls on this machine -----------------------------------------
def timer_interrupts() -> list[int] | None:
    """The LOC (local timer) counts per CPU, or None where /proc/interrupts has none."""
    try:
        for line in Path("/proc/interrupts").read_text().splitlines():
            fields = line.split()
            if fields and fields[0] == "LOC:":
                return [int(f) for f in fields[1:] if f.isdigit()]
    except OSError:
        return None
    return None


def stalls_ns(seconds: float, gap_ns: int) -> list[int]:
    """The gaps longer than ``gap_ns`` in a tight loop of ``seconds``, sorted."""
    previous = time.perf_counter_ns()
    end = previous + int(seconds * 1e9)
    gaps = []
    while previous < end:
        now = time.perf_counter_ns()
        if now - previous > gap_ns:
            gaps.append(now - previous)
        previous = now
    return sorted(gaps)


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


def section_step(args: argparse.Namespace, reps: int) -> None:
    print(
        f"\ncontrol step, batch of one (realistic mission, closed loop, {args.steps} steps), microseconds;"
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
        calls_text = f"   {count_calls(kind, 100)[0]:5.1f} numpy calls"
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


def section_montecarlo(args: argparse.Namespace, reps: int) -> None:
    print("\nMonte Carlo, full runs of 1000 steps (paper mission, kf, never stopping early)")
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


def section_calls(args: argparse.Namespace) -> None:
    if args.by_line:
        _Counted.by_line = collections.Counter()
    print("\ncalls per core_step, batch of one (realistic mission, the step section's closed loop)")
    for kind in KINDS:
        numpy_calls, python_calls = count_calls(kind, args.calls_steps)
        print(f"   estimator={kind:<4} numpy calls {numpy_calls:6.1f}   Python calls {python_calls:6.1f}")
        if _Counted.by_line is not None:
            for where, calls in sorted(_Counted.by_line.items(), key=lambda item: -item[1]):
                print(f"      {calls / args.calls_steps:5.1f}  {where}")
            _Counted.by_line.clear()
    _Counted.by_line = None


def section_stalls(args: argparse.Namespace) -> None:
    print(f"\nstalls of a busy thread ({args.seconds:g} s spinning on perf_counter_ns)")
    before = timer_interrupts()
    gaps = stalls_ns(args.seconds, int(args.gap_us * 1000))
    after = timer_interrupts()
    if before and after:
        rates = ", ".join(f"{(b - a) / args.seconds:.0f}" for a, b in zip(before, after, strict=True))
        print(f"   local timer interrupts per second, per CPU: {rates}")
    if not gaps:
        print(f"   no stall longer than {args.gap_us:g} us in {args.seconds:g} s")
        return
    per_s = len(gaps) / args.seconds
    print(
        f"   stalls > {args.gap_us:g} us: {per_s:.0f}/s, median {statistics.median(gaps) / 1e3:.1f} us, "
        f"p90 {gaps[int(0.9 * len(gaps))] / 1e3:.1f} us, max {gaps[-1] / 1e3:.1f} us; a 100 us step is hit "
        f"about {100e-6 * per_s * 100:.1f} % of the time"
    )


def _sections(text: str) -> list[str]:
    chosen = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in chosen if name not in SECTIONS]
    if unknown or not chosen:
        raise argparse.ArgumentTypeError(
            f"--section {text!r}: unknown section {', '.join(unknown) or '(none)'}; "
            f"choose from {', '.join(SECTIONS)}"
        )
    return chosen


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--section",
        type=_sections,
        default=["step", "montecarlo"],
        help=f"comma-separated, from {', '.join(SECTIONS)} (default: step,montecarlo)",
    )
    step = parser.add_argument_group("step and montecarlo sections")
    step.add_argument("--steps", type=int, default=5000)
    step.add_argument("--runs", type=int, default=2000)
    step.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    step.add_argument("--repeat", type=int, default=3, help="repetitions; medians are printed")
    step.add_argument(
        "--idle-ms",
        type=float,
        default=20.0,
        help="also time the kf step and the baseline with this idle before each step (0 = skip)",
    )
    step.add_argument("--idle-steps", type=int, default=300)
    step.add_argument("--reference", metavar="DIR", help="also measure the code of another checkout")
    calls = parser.add_argument_group("calls section")
    calls.add_argument("--calls-steps", type=int, default=200, help="steps counted per estimator")
    calls.add_argument("--by-line", action="store_true", help="numpy calls per step by source line")
    stalls = parser.add_argument_group("stalls section")
    stalls.add_argument("--seconds", type=float, default=2.0, help="spinning time")
    stalls.add_argument("--gap-us", type=float, default=5.0, help="a gap longer than this is a stall")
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
    for name in args.section:
        if name == "step":
            section_step(args, reps)
        elif name == "montecarlo":
            section_montecarlo(args, reps)
        elif name == "calls":
            section_calls(args)
        else:
            section_stalls(args)
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
