"""Bitwise comparison of this tree's core_step with another checkout's (proof that a refactor kept the maths).

    python benchmarks/core_equivalence.py DIR [--seed 0] [--steps 600] [--tolerance TOL] [--set KEY=VALUE]

DIR is a checkout of another commit (e.g. ``git worktree add /tmp/old <commit>``). Its ``companion``
package is copied to a temporary directory as ``companion_ref`` (imports rewritten) so both run in this
process on the same inputs: 3 missions x 3 estimators x batches of 1 and 7, closed loops with range noise,
dropouts, outliers, late engagement and guardian pairs close enough for the separation limit. Every field
of every state and output record (arrays: shape, dtype and values, NaN equal to NaN) must be identical.
Prints the count of fields compared and of fields that differ, and which zones and safety flags were seen.
``--tolerance TOL``: floating-point fields may differ by TOL (absolute, and relative to the reference's
magnitude) instead of not at all, for a change that reorders the arithmetic (numpy's dot products fuse
multiply-adds, the compiled kernels of companion.core.cv_filter do not); integer and boolean fields (zones,
flags, counts, masks) must still be identical. Prints the largest float difference seen, absolute and
relative. ``--set KEY=VALUE`` (repeatable) overrides both trees' missions, e.g.
``--set failsafe.geofence_radius_m=40`` to bring the guardians to the geofence brake (guard F, issue 15;
the shipped missions' 500 m fence is never reached here, so by default the comparison stays bitwise), and
``--frozen-range`` makes guardian 1's range repeat exactly (a frozen sensor) in steps 300-340 of each run,
which the range screen of a tree with issue 15 refuses.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import importlib
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.core import step as core
from companion.mission import load_mission


def _import_reference(directory: Path, into: Path):
    target = into / "companion_ref"
    shutil.copytree(directory / "companion", target)
    if (directory / "missions").is_dir() and not (target / "missions").exists():
        shutil.copytree(directory / "missions", target / "missions")
    for path in target.rglob("*.py"):
        text = path.read_text()
        text = re.sub(r"\bcompanion\.", "companion_ref.", text)
        text = re.sub(r"\bfrom companion import\b", "from companion_ref import", text)
        path.write_text(text)
    sys.path.insert(0, str(into))
    import companion_ref.mission as ref_mission

    try:
        ref_core = importlib.import_module("companion_ref.core.step")  # the layered layout
    except ModuleNotFoundError:  # a tree from before it: the control step was companion/core.py
        ref_core = importlib.import_module("companion_ref.core")

    return ref_core, ref_mission


def _fields(obj, prefix=""):
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from _fields(getattr(obj, f.name), prefix + f.name + ".")
    else:
        yield prefix, obj


def _same(a, b, tolerance: float, largest: list[float]) -> bool:
    """Identical (NaN equal to NaN); floats within ``tolerance`` when it is not 0. ``largest`` keeps the
    largest float difference seen, [absolute, relative]."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray) or isinstance(a, float):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        if tolerance == 0.0 or a.dtype.kind != "f":
            return np.array_equal(a, b, equal_nan=True)
        if not np.array_equal(np.isnan(a), np.isnan(b)) or not np.array_equal(np.isinf(a), np.isinf(b)):
            return False
        finite = np.isfinite(a)
        if not np.array_equal(a[~finite], b[~finite], equal_nan=True):
            return False
        gap = np.abs(a[finite] - b[finite])
        if gap.size:
            largest[0] = max(largest[0], float(gap.max()))
            largest[1] = max(largest[1], float((gap / np.maximum(np.abs(b[finite]), 1.0)).max()))
        return bool(np.all(gap <= tolerance * np.maximum(np.abs(b[finite]), 1.0)))
    return a == b or (a != a and b != b)


def compare(
    ref_core,
    ref_mission,
    seed: int,
    steps: int,
    tolerance: float = 0.0,
    overrides: tuple[str, ...] = (),
    frozen_range: bool = False,
) -> tuple[int, int, set, set, list[float], collections.Counter, int]:
    rng = np.random.default_rng(seed)
    checked = differ = 0
    largest = [0.0, 0.0]
    by_field: collections.Counter = collections.Counter()  # field name -> steps where it differs
    flag_bits = 0  # the safety-flag bits that differ anywhere
    zones: set[int] = set()
    flags: set[int] = set()
    for mission_name in ("realistic", "paper", "dryrun"):
        for kind in ("kf", "tpe", "ekf"):
            for batch in (1, 7):
                sets = [f"estimator.kind={kind}", *overrides]
                m_new, m_ref = load_mission(mission_name, sets), ref_mission.load_mission(mission_name, sets)
                p_new, p_ref = core.make_core_params(m_new), ref_core.make_core_params(m_ref)
                s_new = core.make_initial_state(p_new, batch)
                s_ref = ref_core.make_initial_state(p_ref, batch)
                p = np.broadcast_to(np.asarray(m_new.guardians.start_ned_m, float), (batch, 2, 3)).copy()
                p += rng.normal(0.0, 0.5, p.shape)
                if batch > 1:  # close pairs: the separation limit acts
                    p[::2, 1] = p[::2, 0] + rng.normal(0.0, 0.4, (len(p[::2]), 3))
                t2 = np.array([30.0, 20.0, -10.0]) + rng.normal(0.0, 5.0, (batch, 3))
                v2 = rng.normal(0.0, 1.0, (batch, 3))
                v2[:, 2] = 0.0
                t1 = np.zeros((batch, 3))
                for k in range(steps):
                    ranges = np.linalg.norm(p - t2[:, None, :], axis=-1) + rng.normal(0.0, 0.05, (batch, 2))
                    valid = rng.random((batch, 2)) > 0.05
                    if k % 97 == 5:
                        valid[:] = False
                    if k % 131 == 7:
                        ranges[0, 0] += 20.0  # an outlier for the gate
                    if frozen_range and 300 <= k < 340:
                        ranges[:, 0] = 3.25  # a frozen sensor: the same reading again and again
                    authorised = rng.random(batch) > 0.3 if k > 200 else np.zeros(batch, bool)
                    t1 = t1 + np.array([0.1, 0.05, 0.0])
                    args = (k, p.copy(), ranges.copy(), valid.copy(), t1.copy(), authorised.copy())
                    s_new, o_new = core.core_step(p_new, s_new, core.CoreInputs(*args))
                    s_ref, o_ref = ref_core.core_step(p_ref, s_ref, ref_core.CoreInputs(*args))
                    new_fields = list(_fields(s_new)) + list(_fields(o_new))
                    ref_fields = list(_fields(s_ref)) + list(_fields(o_ref))
                    for (name_new, a), (name_ref, b) in zip(new_fields, ref_fields, strict=True):
                        checked += 1
                        if name_new != name_ref or not _same(a, b, tolerance, largest):
                            differ += 1
                            by_field[name_new.rstrip(".")] += 1
                            if name_new.rstrip(".") == "safety_flags" and np.shape(a) == np.shape(b):
                                flag_bits |= int(np.bitwise_or.reduce((np.asarray(a) ^ b).ravel()))
                            if differ <= 10:
                                print(f"differs: {mission_name} {kind} B={batch} step {k}: {name_new}")
                    zones |= set(o_new.zone.tolist())
                    flags |= set(o_new.safety_flags.ravel().tolist())
                    p = p + p_new.dt_s * o_new.velocity_setpoint_ned_m_s
                    t2 = t2 + p_new.dt_s * v2
    return checked, differ, zones, flags, largest, by_field, flag_bits


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("reference", type=Path, help="checkout of the other commit")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--tolerance", type=float, default=0.0, help="float fields may differ by this")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--frozen-range", action="store_true", help="a frozen range, steps 300-340")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ref_core, ref_mission = _import_reference(args.reference.resolve(), Path(tmp))
        checked, differ, zones, flags, largest, by_field, flag_bits = compare(
            ref_core,
            ref_mission,
            args.seed,
            args.steps,
            args.tolerance,
            tuple(args.overrides),
            args.frozen_range,
        )
    print(
        f"{checked} fields compared (3 missions x 3 estimators x B in (1, 7) x {args.steps} steps, seed "
        f"{args.seed}{', ' + ' '.join(args.overrides) if args.overrides else ''}"
        f"{', frozen range' if args.frozen_range else ''}): {differ} differ; zones seen {sorted(zones)}, "
        f"safety flag values {sorted(flags)}"
    )
    if args.tolerance:
        print(
            f"tolerance {args.tolerance:g}: largest float difference {largest[0]:.3g} absolute, "
            f"{largest[1]:.3g} relative (to max(|reference|, 1))"
        )
    for name, count in by_field.most_common():
        bits = f" (bits {flag_bits:#x})" if name == "safety_flags" else ""
        print(f"   {name}: differs in {count} steps{bits}")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
