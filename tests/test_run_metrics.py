"""sitl.sim.run_metrics: the Monte Carlo's per-step bookkeeping equals, bit for bit, the numpy operations
``simulate_batch`` did before it was compiled (written out here as the reference), on random runs with
every zone, inactive runs, captures, NaN and infinite values."""

from __future__ import annotations

import numpy as np

from sitl.sim.run_metrics import account_estimate, account_flight


def _sq(a: np.ndarray) -> np.ndarray:
    return np.vecdot(a, a)


def _reference_estimate(k, zone, prev_zone, first_takedown, active, est, t2, m) -> np.ndarray:
    first_takedown = np.where((first_takedown < 0) & (zone == 3), k, first_takedown)
    err_sq = _sq(est - t2)
    in_phase = (zone[:, None] == np.array([1, 2, 3])) & active[:, None]
    m["est_sq_sum"] = m["est_sq_sum"] + in_phase * err_sq[:, None]
    m["est_count"] = m["est_count"] + in_phase
    m["zone_switches"] = m["zone_switches"] + (active & (zone != prev_zone))
    speed_sq = _sq(m["v"])
    speed = np.sqrt(np.maximum(speed_sq[:, 0], speed_sq[:, 1]))
    m["max_speed"] = np.where(active, np.maximum(m["max_speed"], speed), m["max_speed"])
    return first_takedown


def _reference_flight(
    k, dt, settle, h, z1, radius, flown, prev_flown, since, active, p, gap_sq, s1, t2, off, m
):
    closest = np.minimum(m["min_sep"], np.sqrt(gap_sq))
    m["min_sep"] = np.where(active, closest, m["min_sep"])
    since = np.where(flown == prev_flown, since + 1, 0)
    virtual_t1 = s1.copy()
    virtual_t1[:, 2] -= h
    centre = np.where((flown == 1)[:, None], virtual_t1, t2)
    trk_sq = _sq(p - centre[:, None, :] - off)
    trk_sq = (trk_sq[:, 0] + trk_sq[:, 1]) / 2.0
    counted = active & (since >= settle)
    around = ((flown == 1)[:, None] == np.array([True, False])) & counted[:, None]
    m["trk_sq_sum"] = m["trk_sq_sum"] + around * trk_sq[:, None]
    m["trk_count"] = m["trk_count"] + around
    miss_sq = _sq(p - t2[:, None, :])
    caught = active & (np.sqrt(np.minimum(miss_sq[:, 0], miss_sq[:, 1])) <= radius)
    d12 = np.sqrt(_sq(t2 - virtual_t1))
    m["captured"] = m["captured"] | caught
    m["success"] = m["success"] | (caught & (d12 >= z1))
    m["capture_time"] = np.where(caught, (k + 1) * dt, m["capture_time"])
    m["t2_to_t1"] = np.where(caught, d12, m["t2_to_t1"])
    return since, active & ~caught


def test_bookkeeping_equals_the_numpy_operations_bit_for_bit() -> None:
    rng = np.random.default_rng(11)
    b = 400
    ref = {
        "est_sq_sum": np.zeros((b, 3)), "est_count": np.zeros((b, 3), dtype=np.int64),
        "zone_switches": np.zeros(b, dtype=np.int64), "max_speed": np.zeros(b),
        "min_sep": np.full(b, np.inf), "trk_sq_sum": np.zeros((b, 2)),
        "trk_count": np.zeros((b, 2), dtype=np.int64), "captured": np.zeros(b, dtype=bool),
        "success": np.zeros(b, dtype=bool), "capture_time": np.full(b, np.nan),
        "t2_to_t1": np.full(b, np.nan),
    }
    got = {name: value.copy() for name, value in ref.items()}
    first_ref = np.full(b, -1, dtype=np.int64)
    first_got = first_ref.copy()
    prev_zone_ref = np.ones(b, dtype=np.int64)
    prev_zone_got = prev_zone_ref.copy()
    prev_flown_ref = np.ones(b, dtype=np.int64)
    prev_flown_got = prev_flown_ref.copy()
    since_ref = np.zeros(b, dtype=np.int64)
    since_got = since_ref.copy()
    active_ref = np.ones(b, dtype=bool)
    active_got = active_ref.copy()
    for k in range(60):
        zone = rng.integers(1, 4, b)
        flown = np.where(rng.random(b) < 0.8, prev_flown_ref, rng.integers(1, 4, b))
        est, t2, s1 = (rng.normal(0.0, 20.0, (b, 3)) for _ in range(3))
        est[rng.random(b) < 0.02] = np.nan  # an estimator that lost the target
        v = rng.normal(0.0, 5.0, (b, 2, 3))
        v[rng.random(b) < 0.01, 0, 1] = np.inf
        p = t2[:, None, :] + rng.normal(0.0, 4.0, (b, 2, 3))  # some within the capture radius
        off = rng.normal(0.0, 3.0, (b, 2, 3))
        gap_sq = _sq(p[:, 0] - p[:, 1]) * rng.uniform(0.5, 1.0, b)
        gap_sq[rng.random(b) < 0.01] = np.nan
        ref["v"] = v
        first_ref = _reference_estimate(k, zone, prev_zone_ref, first_ref, active_ref, est, t2, ref)
        prev_zone_ref = zone
        account_estimate(
            k, zone, prev_zone_got, first_got, active_got, est, t2, got["est_sq_sum"], got["est_count"],
            got["zone_switches"], v, got["max_speed"],
        )
        args = (k, 0.1, 20, 4.0, 30.0, 1.5)
        since_ref, active_ref = _reference_flight(
            *args, flown, prev_flown_ref, since_ref, active_ref, p, gap_sq, s1, t2, off, ref
        )
        prev_flown_ref = flown
        account_flight(
            *args, flown, prev_flown_got, since_got, active_got, p, gap_sq, s1, t2, off, got["min_sep"],
            got["trk_sq_sum"], got["trk_count"], got["captured"], got["success"], got["capture_time"],
            got["t2_to_t1"],
        )
        for name, value in got.items():
            np.testing.assert_array_equal(value, ref[name], err_msg=f"{name}, step {k}")
        for mine, theirs in ((first_got, first_ref), (prev_zone_got, prev_zone_ref), (since_got, since_ref),
                             (prev_flown_got, prev_flown_ref), (active_got, active_ref)):
            np.testing.assert_array_equal(mine, theirs, err_msg=f"step {k}")
    assert 0 < ref["captured"].sum() < b and ref["success"].any() and not ref["success"].all()
    assert np.isnan(ref["est_sq_sum"]).any() and np.isinf(ref["max_speed"]).any()
