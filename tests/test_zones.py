"""Zone decision: paper boundaries, hysteresis, dwell and the take-down latch (companion.zones)."""

from __future__ import annotations

import itertools

import numpy as np

from companion.zones import MONITOR, PROTECT, TAKEDOWN, ZoneParams, decide_zone, raw_zone

P = ZoneParams(z1_m=4.0, z2_m=12.0, z3_m=20.0, hysteresis_m=1.0, min_dwell_steps=5, latch_takedown=True)


def _run(distances, params=P, valid=True):
    zone, steps = np.array([PROTECT]), np.array([0])
    out = []
    for d in distances:
        zone, steps = decide_zone(params, zone, steps, np.array([d]), np.array([valid]))
        out.append(int(zone[0]))
    return out


def test_raw_zone_matches_the_paper_boundaries() -> None:
    d = np.array([25.0, 20.0, 19.99, 12.0, 11.99, 4.0, 1.0])
    assert raw_zone(d, P).tolist() == [1, 1, 2, 2, 3, 3, 3]


def test_noisy_distance_at_a_boundary_does_not_chatter() -> None:
    rng = np.random.default_rng(0)
    d = 20.0 + rng.normal(0.0, 0.3, 500)  # hovering on the z3 boundary
    zones = _run(d)
    switches = sum(a != b for a, b in itertools.pairwise(zones))
    assert switches <= 1
    # without hysteresis and dwell the same input chatters
    bare = ZoneParams(4.0, 12.0, 20.0, 0.0, 0, True)
    bare_zones = _run(d, bare)
    assert sum(a != b for a, b in itertools.pairwise(bare_zones)) > 50


def test_escalation_is_immediate_and_deescalation_needs_margin_and_dwell() -> None:
    zones = _run([25.0, 19.0, 20.5, 20.5, 20.5, 20.5, 20.5, 20.5, 21.5, 21.5])
    assert zones[1] == MONITOR  # at once
    assert zones[2:8] == [MONITOR] * 6  # 20.5 < z3 + hysteresis
    assert zones[8] == PROTECT  # beyond the margin and after the dwell


def test_takedown_latches() -> None:
    zones = _run([25.0, 11.0, 30.0, 30.0, 30.0, 30.0, 30.0, 30.0, 30.0])
    assert zones[1:] == [TAKEDOWN] * 8
    unlatched = ZoneParams(4.0, 12.0, 20.0, 1.0, 0, False)
    assert _run([25.0, 11.0, 30.0], unlatched)[-1] == PROTECT


def test_no_estimate_means_protect() -> None:
    assert _run([1.0, 1.0], valid=False) == [PROTECT, PROTECT]
