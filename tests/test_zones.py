"""Zone decision: paper boundaries, hysteresis, dwell and the take-down latch (companion.core.zones)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.zones import MONITOR, PROTECT, TAKEDOWN, ZoneParams, decide_zone, raw_zone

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


@settings(max_examples=300, deadline=None)
@given(
    d=st.lists(
        st.one_of(
            st.floats(-5.0, 30.0), st.sampled_from([12.0, 20.0, np.nextafter(12.0, 0.0), np.nan, np.inf])
        ),
        min_size=1,
        max_size=6,
    )
)
def test_raw_zone_is_one_plus_the_boundaries_beyond_the_distance(d) -> None:
    # the search gives exactly 1 + [d < z3] + [d < z2] (int64), on the boundaries, for NaN and infinities
    distance = np.array(d)
    expected = 1 + (distance < P.z3_m).astype(np.int64) + (distance < P.z2_m)
    zone = raw_zone(distance, P)
    np.testing.assert_array_equal(zone, expected)
    assert zone.dtype == np.int64
    np.testing.assert_array_equal(raw_zone(-distance, P), 1 + (-distance < P.z3_m) + (-distance < P.z2_m))


def test_zone_boundaries_out_of_order_are_refused() -> None:
    with pytest.raises(ValueError, match="z2_m"):
        ZoneParams(4.0, 20.0, 12.0, 1.0, 5, True)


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


def _decide_zone_reference(params, previous, steps, d, valid):
    """The rules in one formula for every row: escalate at once, de-escalate to the zone of d less the
    hysteresis after the dwell, Omega3 final with the latch, Omega1 without an estimate."""
    d = np.where(valid, d, np.inf)
    escalated = 1 + (d < params.z3_m).astype(np.int64) + (d < params.z2_m)
    d_less = d - params.hysteresis_m
    relaxed = 1 + (d_less < params.z3_m).astype(np.int64) + (d_less < params.z2_m)
    may_leave = (steps >= params.min_dwell_steps) & ~(params.latch_takedown & (previous == TAKEDOWN))
    zone = np.maximum(escalated, np.where(may_leave, np.minimum(relaxed, previous), previous))
    return zone, (steps + 1) * (zone == previous)


@settings(max_examples=400, deadline=None)
@given(
    rows=st.lists(
        st.tuples(
            st.sampled_from([PROTECT, MONITOR, TAKEDOWN]),
            st.integers(0, 8),
            st.one_of(st.floats(0.0, 25.0), st.sampled_from([12.0, 13.0, 20.0, 21.0, np.nan])),
            st.booleans(),
        ),
        min_size=1,
        max_size=4,
    ),
    latch=st.booleans(),
)
def test_the_zone_decision_shortcuts_give_the_rules_for_every_row(rows, latch) -> None:
    # the shortcuts (Omega3 latched everywhere, no row changing zone, none de-escalating) and the full
    # path alike give the rules' zone and dwell count (int64) in every row
    params = ZoneParams(4.0, 12.0, 20.0, 1.0, 5, latch)
    previous, steps, d, valid = (np.array(column) for column in zip(*rows, strict=True))
    previous, steps = previous.astype(np.int64), steps.astype(np.int64)
    zone, new_steps = decide_zone(params, previous, steps, d, valid)
    expected_zone, expected_steps = _decide_zone_reference(params, previous, steps, d, valid)
    np.testing.assert_array_equal(zone, expected_zone)
    np.testing.assert_array_equal(new_steps, expected_steps)
    assert zone.dtype == new_steps.dtype == np.int64
