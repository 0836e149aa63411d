"""Clock-offset estimator against a simulated offset with asymmetric, jittery delays."""

from __future__ import annotations

import math
import random

from companion.links.clock import ClockOffsetEstimator


def exchange(true_offset_s: float, t1: float, up_s: float, turn_s: float, down_s: float) -> tuple[float, ...]:
    """One PING/PONG: our clock t1/t4, the peer's clock = ours + true_offset_s."""
    t2 = t1 + up_s + true_offset_s
    t3 = t2 + turn_s
    t4 = t1 + up_s + turn_s + down_s
    return t1, t2, t3, t4


def test_symmetric_delay_gives_the_exact_offset() -> None:
    est = ClockOffsetEstimator()
    est.add(*exchange(0.25, 100.0, 0.003, 0.0005, 0.003))
    assert math.isclose(est.offset_s(), 0.25, abs_tol=1e-9)
    assert math.isclose(est.uncertainty_s(), 0.003, abs_tol=1e-9)


def test_min_rtt_filter_beats_the_mean_under_asymmetric_jitter() -> None:
    rng = random.Random(5)
    true_offset = -0.17
    est = ClockOffsetEstimator(window=16)
    naive = []
    t = 1000.0
    for _ in range(16):
        up = 0.001 + rng.expovariate(1 / 0.02)  # queueing on the way out (asymmetric: heavier)
        down = 0.001 + rng.expovariate(1 / 0.004)
        sample = est.add(*exchange(true_offset, t, up, 0.0002, down))
        assert sample is not None
        naive.append(sample.offset_s)
        t += 1.0
    error = abs(est.offset_s() - true_offset)
    assert error <= est.uncertainty_s() + 1e-12  # the bound the estimator reports holds
    assert error < abs(sum(naive) / len(naive) - true_offset)
    assert error < 0.005


def test_error_bound_holds_for_every_sample() -> None:
    rng = random.Random(9)
    est = ClockOffsetEstimator()
    for i in range(50):
        up, down = rng.uniform(0, 0.05), rng.uniform(0, 0.05)
        s = est.add(*exchange(0.3, float(i), up, rng.uniform(0, 0.01), down))
        assert s is not None and abs(s.offset_s - 0.3) <= s.delay_s / 2 + 1e-12
        assert math.isclose(s.offset_s - 0.3, (up - down) / 2, abs_tol=1e-9)


def test_inconsistent_exchange_ignored_and_nothing_known_before_first() -> None:
    est = ClockOffsetEstimator()
    assert est.offset_s() is None and est.uncertainty_s() == math.inf
    assert est.peer_to_local_s(12.0) == 12.0
    assert est.add(10.0, 10.0, 10.0, 9.0) is None  # negative round trip
    assert est.add(math.nan, 1.0, 1.0, 1.0) is None
    assert est.offset_s() is None


def test_peer_time_converted_to_ours_and_old_samples_expire() -> None:
    est = ClockOffsetEstimator(max_sample_age_s=10.0)
    est.add(*exchange(0.2, 0.0, 0.001, 0.0, 0.001))
    assert math.isclose(est.peer_to_local_s(52.0), 51.8)
    assert est.offset_s(now_s=5.0) is not None
    assert est.offset_s(now_s=100.0) is None


def test_pairing_moves_the_peer_range_time_onto_our_clock() -> None:
    from companion.links.clock import pair_ranges

    est = ClockOffsetEstimator()
    est.add(*exchange(0.4, 50.0, 0.002, 0.0, 0.002))  # peer clock 0.4 s ahead of ours
    pair = pair_ranges(30.0, 100.00, 31.0, 100.37, est)  # peer measured at 100.37 on its clock
    assert math.isclose(pair.peer_time_s, 99.97) and math.isclose(pair.skew_s, 0.03)
    assert (pair.own_range_m, pair.peer_range_m) == (30.0, 31.0) and math.isclose(pair.uncertainty_s, 0.002)
    unknown = pair_ranges(30.0, 100.0, 31.0, 100.37, ClockOffsetEstimator())
    assert unknown.uncertainty_s == math.inf and math.isclose(unknown.skew_s, -0.37)


def test_best_is_the_first_minimum_delay_recent_sample_whatever_was_asked_before() -> None:
    """``best`` keeps its choice for the same samples and ``now_s`` (a tick asks twice): it must still
    be the plain definition after adds, other times, ageing out and a changed ``max_sample_age_s``."""
    rng = random.Random(11)
    est = ClockOffsetEstimator(window=6, max_sample_age_s=5.0)

    def plain(now_s: float | None):  # the definition: first of the minimum delay among the recent
        recent = [s for s in est._samples if now_s is None or now_s - s.measured_at_s <= est.max_sample_age_s]
        return min(recent, key=lambda s: s.delay_s) if recent else None

    for i in range(200):
        if rng.random() < 0.3:
            delay = rng.choice((0.002, 0.004, 0.004, 0.01))  # ties: the first of equals is kept
            t1 = float(i // 4)
            est.add(t1, t1 + 0.5, t1 + 0.5, t1 + delay)
        if i == 120:
            est.max_sample_age_s = 2.0
        now = rng.choice((None, i / 4.0, i / 4.0 + 3.0, i / 4.0 - 1.0))
        for _ in range(2):
            assert est.best(now) is plain(now)


# --- what is trusted (issue 17, item 6) ---------------------------------------------------------------------
def test_the_delayed_pong_attack_is_refused() -> None:
    """The issue's attack: every PONG held back 0.9 s on its way (inside the 1 s age window) would move
    the offset by 0.45 s. Those samples are refused, so nothing pairs on them."""
    est = ClockOffsetEstimator()
    for i in range(16):
        assert est.add(*exchange(0.0, float(i), 0.002, 0.0005, 0.002 + 0.9)) is None
    assert est.refused_round_trip == 16 and est.best() is None
    assert est.peer_to_local_checked(100.0) is None and not est.usable()


def test_a_delayed_pong_among_good_ones_changes_nothing() -> None:
    est = ClockOffsetEstimator()
    est.add(*exchange(0.1, 0.0, 0.003, 0.0005, 0.003))
    assert est.add(*exchange(0.1, 1.0, 0.001, 0.0005, 0.001 + 0.9)) is None
    assert math.isclose(est.offset_s(), 0.1, abs_tol=1e-9)
    assert math.isclose(est.peer_to_local_checked(100.1), 100.0)


def test_a_delay_under_the_round_trip_cap_shifts_at_most_the_uncertainty_it_reports() -> None:
    """An attacker who holds every PONG back just under the cap: the offset moves by half of it, and its
    uncertainty says so; above max_uncertainty_s it no longer pairs ranges or corrects times."""
    est = ClockOffsetEstimator()
    for i in range(16):
        assert est.add(*exchange(0.0, float(i), 0.001, 0.0, 0.001 + 0.19)) is not None
    assert abs(est.offset_s()) <= est.uncertainty_s() + 1e-12
    assert est.uncertainty_s() > est.max_uncertainty_s and est.peer_to_local_checked(5.0) is None
    small = ClockOffsetEstimator()
    small.add(*exchange(0.0, 0.0, 0.001, 0.0, 0.001 + 0.09))
    local = small.peer_to_local_checked(5.0)
    assert local is not None and abs(local - 5.0) <= small.max_uncertainty_s


def test_an_offset_beyond_the_sync_tolerance_is_refused() -> None:
    from companion.links.clock import SYNC_TOLERANCE_S
    from companion.links.validate import ValidatorConfig

    est = ClockOffsetEstimator()
    assert est.max_offset_s == SYNC_TOLERANCE_S == ValidatorConfig.max_future_s == 0.5
    assert est.add(*exchange(0.7, 0.0, 0.001, 0.0, 0.001)) is None and est.refused_offset == 1
    assert est.add(*exchange(-0.45, 0.0, 0.001, 0.0, 0.001)) is not None
    assert not ClockOffsetEstimator().usable()  # nothing known yet: not usable
