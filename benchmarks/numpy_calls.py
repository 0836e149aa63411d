"""Count the numpy calls and the Python function calls one control step makes (a deterministic cost figure).

    python benchmarks/numpy_calls.py [--steps 200] [--by-line]

Timings on a shared 2-core machine scatter; the number of numpy calls per step does not, and at a batch of
one each costs ~0.1-1 us of fixed overhead, so it is the figure to drive the step's latency down with.
``sys.setprofile`` does not see ufuncs (they are not builtin functions), so the step runs on arrays of an
``ndarray`` subclass that counts every ufunc call (operators included), every ``__array_function__`` call
(np.where, np.linalg.solve, ...), indexing, item assignment, the methods the core calls (``copy``,
``astype``, ``swapaxes``, ``take``, ``searchsorted``, ``repeat``, ``reshape``, ``diagonal``), the array
constructors the core calls (np.array, np.zeros, ...) and ``companion.core.geometry``'s direct count_nonzero,
and passes plain arrays on, so the maths is unchanged. The state, the inputs and the derived arrays of the
parameters (their 0-d constants included) are counted arrays, so a method of a parameter array called on
the state is seen as well. Operations on Python floats are not numpy calls and are not counted, nor are the
calls of the compiled kernels (companion/core/cv_filter.py, companion/core/safety_kernels.py: 1-3 us each).
Python
function calls (numpy's own Python layers included) are counted with ``sys.setprofile`` on a plain step.
``--by-line`` lists where the numpy calls are made.
"""

from __future__ import annotations

import argparse
import collections
import copy
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.core import geometry
from companion.core.step import CoreInputs, core_step, make_core_params, make_initial_state
from companion.mission import load_mission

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
    """(numpy calls, Python function calls) per core_step, mean over ``steps`` ticks of bench_core's loop."""
    mission = load_mission(mission_name, [f"estimator.kind={kind}"])
    params = make_core_params(mission)
    state = make_initial_state(params, 1)
    p = np.array([mission.guardians.start_ned_m], dtype=float)
    t1 = np.zeros((1, 3))
    t2 = np.array([[20.0, 10.0, -8.0]])  # as bench_core: inside z3
    valid = np.ones((1, 2), dtype=bool)
    authorised = np.ones(1, dtype=bool)

    def inputs(k: int) -> CoreInputs:
        ranges = np.linalg.norm(p - t2[:, None, :], axis=-1)
        return CoreInputs(k, p, ranges, valid, t1, authorised)

    for k in range(500):  # as bench_core: warm up past the start-up transients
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--by-line", action="store_true", help="numpy calls per step by source line")
    args = parser.parse_args()
    if args.by_line:
        _Counted.by_line = collections.Counter()
    print("calls per core_step, batch of one (realistic mission, bench_core's closed loop)")
    for kind in ("kf", "tpe", "ekf"):
        numpy_calls, python_calls = count_calls(kind, args.steps)
        print(f"   estimator={kind:<4} numpy calls {numpy_calls:6.1f}   Python calls {python_calls:6.1f}")
        if _Counted.by_line is not None:
            for where, calls in sorted(_Counted.by_line.items(), key=lambda item: -item[1]):
                print(f"      {calls / args.steps:5.1f}  {where}")
            _Counted.by_line.clear()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
