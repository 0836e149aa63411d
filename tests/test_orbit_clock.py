"""The shared step counter k: both guardians recover the same epoch and count the same k."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.orbit_clock import SharedStepClock


def test_k_counts_from_the_whole_second_of_takeoff() -> None:
    clock = SharedStepClock(20.0)
    assert clock.step(1000.7) == 0  # no epoch yet
    clock.fix(1000.7)
    assert clock.epoch_s == 1000
    assert clock.step(1000.7) == 14 and clock.step(1002.0) == 40
    clock.fix(1005.0)  # already fixed: unchanged
    assert clock.epoch_s == 1000
    clock.reset()
    assert clock.epoch_s is None


@settings(max_examples=300, deadline=None)
@given(
    takeoff_a=st.floats(1e9, 1e9 + 100),
    lag_s=st.floats(0.0, 0.3),  # B enters TAKEOFF up to three link periods later
    delay_s=st.floats(0.0, 0.02),  # signing -> receipt
    rate_hz=st.sampled_from([5.0, 10.0, 20.0, 50.0]),
)
def test_two_guardians_agree_on_the_epoch_whichever_second_they_took_off_in(
    takeoff_a: float, lag_s: float, delay_s: float, rate_hz: float
) -> None:
    a, b = SharedStepClock(rate_hz), SharedStepClock(rate_hz)
    a.fix(takeoff_a)
    b.fix(takeoff_a + lag_s)  # may be the next whole second
    # each sends a PEER_STATE: k computed at signing, header timestamp = signing time
    sign_a = takeoff_a + lag_s + 0.05
    sign_b = takeoff_a + lag_s + 0.08
    b.observe_peer(sign_a, a.step(sign_a))
    a.observe_peer(sign_b, b.step(sign_b))
    assert a.epoch_s == b.epoch_s == math.floor(takeoff_a)
    later = takeoff_a + 10.0 + delay_s
    assert a.step(later) == b.step(later)
