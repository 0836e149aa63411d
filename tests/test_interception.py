"""Interception evidence (companion.core.interception): a range counts as "close" only when the peer's range
or the estimate corroborates it; with the range screens, a false constant range declares no interception."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_statemachine import reach

from companion.core.interception import EvidenceConfig, closest_corroborated_range_m, ranges_agree
from companion.core.statemachine import MissionState, StateMachineConfig
from companion.flight.input_checks import RangePlausibility
from companion.mission import FailsafeSection

SIGMA = 0.05
CFG = EvidenceConfig(SIGMA)
TARGET = np.array([10.0, 0.0, -8.0])
G1 = TARGET + np.array([6.0, 0.0, 0.0])  # guardian 1, 6 m north of Target 2
G2 = TARGET - np.array([6.0, 0.0, 0.0])  # guardian 2, 6 m south (12 m apart: the anti-synchronised orbit)
COV = np.diag([0.2**2] * 3 + [0.5**2] * 3)  # a settled estimate: 0.2 m per axis


def test_two_ranges_agree_when_they_can_come_from_one_point() -> None:
    assert ranges_agree(6.0, 6.0, 12.0, CFG)  # the target between them
    assert ranges_agree(1.0, 11.0, 12.0, CFG)
    assert not ranges_agree(1.0, 6.0, 12.0, CFG)  # 7 m of range cannot span a 12 m baseline
    assert not ranges_agree(1.0, 20.0, 12.0, CFG)  # nor can 19 m of difference


def test_a_range_nothing_corroborates_is_replaced_by_the_estimates_range() -> None:
    # guardian 1 reads 1.0 m (false), guardian 2 reads the truth: the pair disagrees, the estimate too
    got = closest_corroborated_range_m((1.0, 6.0), (G1, G2), TARGET, COV, CFG)
    assert got == pytest.approx(6.0)
    # alone (the peer's range missing), still refused against the estimate
    assert closest_corroborated_range_m((1.0, math.nan), (G1, G2), TARGET, COV, CFG) == pytest.approx(6.0)


def test_a_range_agreeing_with_the_estimate_within_its_covariance_is_evidence() -> None:
    close = TARGET + np.array([0.8, 0.0, 0.0])  # guardian 1 at 0.8 m: a collapse
    got = closest_corroborated_range_m((0.82, math.nan), (close, G2), TARGET, COV, CFG)
    assert got == 0.82
    wide = np.diag([3.0**2] * 3 + [1.0] * 3)  # an unsettled estimate allows more
    assert closest_corroborated_range_m((3.5, math.nan), (G1, G2), TARGET, wide, CFG) == 3.5
    assert closest_corroborated_range_m((3.5, math.nan), (G1, G2), TARGET, COV, CFG) == pytest.approx(6.0)


def test_both_ranges_agreeing_are_evidence_without_the_estimate() -> None:
    g1, g2 = TARGET + np.array([1.0, 0.0, 0.0]), TARGET - np.array([1.0, 0.0, 0.0])
    far_estimate = TARGET + np.array([0.0, 5.0, 0.0])  # a lagging estimate
    assert closest_corroborated_range_m((1.0, 1.02), (g1, g2), far_estimate, COV, CFG) == 1.0


def test_no_return_from_either_guardian_is_nan_and_no_estimate_takes_the_ranges_as_they_are() -> None:
    assert math.isnan(closest_corroborated_range_m((math.nan, math.nan), (G1, G2), TARGET, COV, CFG))
    assert closest_corroborated_range_m((1.0, 6.0), (G1, G2), None, None, CFG) == 1.0


@pytest.mark.parametrize("state", [MissionState.MONITOR, MissionState.TAKEDOWN])
def test_a_false_constant_range_does_not_declare_interception(state: MissionState) -> None:
    """Guardian 1's sensor freezes at 1.0 m (below the 1.5 m capture radius) while Target 2 stays 6 m
    from each guardian; then the false sensor goes silent. The service's chain (range check, evidence,
    state machine) never declares an interception: the range check refuses the repeats, the evidence
    refuses the one 1.0 m return that passes, and the target was never corroborated close before the
    return went, so its loss is not an interception either."""
    h = reach(state)
    cfg = StateMachineConfig()
    check = RangePlausibility(FailsafeSection(), SIGMA)
    rng = np.random.default_rng(3)
    passed = []
    for k in range(10 * cfg.capture_ticks):
        t = 0.1 * k
        reading = 6.0 + SIGMA * rng.standard_normal() if k < 5 else 1.0
        own = reading if check.check(reading, t, 100) else math.nan
        passed.append(own)
        peer = 6.0 + SIGMA * rng.standard_normal()
        closest = closest_corroborated_range_m((own, peer), (G1, G2), TARGET, COV, CFG)
        assert h.tick(closest_range_m=closest).state is state, h.m.reason
    assert sum(1 for r in passed[5:] if r == 1.0) == 1  # one false return passed the range check
    for _ in range(3 * cfg.loss_ticks):  # the false sensor and the peer's go silent
        closest = closest_corroborated_range_m((math.nan, math.nan), (G1, G2), TARGET, COV, CFG)
        assert h.tick(closest_range_m=closest).state is state, h.m.reason


def test_a_corroborated_collapse_then_loss_still_declares_interception() -> None:
    h = reach(MissionState.TAKEDOWN)
    cfg = StateMachineConfig()
    close = TARGET + np.array([1.0, 0.0, 0.0])
    for _ in range(3):
        closest = closest_corroborated_range_m((1.0, 6.0), (close, G2), TARGET, COV, CFG)
        assert closest == 1.0
        h.tick(closest_range_m=closest)
    for _ in range(cfg.loss_ticks + cfg.capture_ticks):
        if h.m.state is MissionState.INTERCEPTED:
            break
        gone = closest_corroborated_range_m((math.nan, math.nan), (close, G2), TARGET, COV, CFG)
        h.tick(closest_range_m=gone)
    assert h.m.state is MissionState.INTERCEPTED


@pytest.mark.parametrize("drone", [1, 2])
def test_the_service_gives_the_state_machine_the_corroborated_range(drone: int) -> None:
    from types import SimpleNamespace

    from service_harness import KEYS, test_mission

    from companion.flight.service import GuardianService, ServiceConfig

    service = GuardianService(ServiceConfig(test_mission(), drone, "udpin://127.0.0.1:1", KEYS))
    service._peer_position_ned_m = G2
    out = SimpleNamespace(
        target2=SimpleNamespace(valid=np.array([True]), position_ned_m=TARGET[None], covariance=COV[None])
    )
    inp = {"own_range_m": 1.0, "peer_range_m": 6.0, "own_position_ned_m": G1}
    assert service._closest_range_m(inp, out) == pytest.approx(6.0)  # the false 1.0 m is not evidence
    inp = {"own_range_m": math.nan, "peer_range_m": math.nan, "own_position_ned_m": G1}
    assert math.isnan(service._closest_range_m(inp, out))
