"""Zone decision on the estimated target-to-target distance, with hysteresis, dwell and latch (pure).

Paper: Omega1 ``d >= z3`` (protect Target 1), Omega2 ``z2 <= d < z3`` (encircle Target 2),
Omega3 ``z1 <= d < z2`` (take down). The paper leaves the inside of z1 open: it stays Omega3 here.
Without hysteresis the estimate chatters across a boundary 7-21 times per run (paper-notes), so:
- escalation (towards Omega3) happens at once when ``d`` crosses a boundary;
- de-escalation needs ``d >= boundary + hysteresis_m`` and at least ``min_dwell_steps`` in the zone;
- with ``latch_takedown`` Omega3 is final (the radius law is a one-way countdown);
- without a valid estimate the zone is Omega1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.core.geometry import all_true

Array = np.ndarray

PROTECT = 1  # Omega1
MONITOR = 2  # Omega2
TAKEDOWN = 3  # Omega3
ZONE_NAMES: dict[int, str] = {PROTECT: "protect", MONITOR: "monitor", TAKEDOWN: "takedown"}


@dataclass(frozen=True)
class ZoneParams:
    z1_m: float
    z2_m: float
    z3_m: float
    hysteresis_m: float
    min_dwell_steps: int
    latch_takedown: bool
    # the numbers above as arrays (a ufunc with a 0-d array operand costs about half of one with a Python
    # scalar; the zone is decided every tick): [z2, z3] (sorted, (2,)), 1 (a step), Omega1, Omega3
    boundaries_m: Array = field(init=False, repr=False, compare=False)
    one_step: Array = field(init=False, repr=False, compare=False)
    protect: Array = field(init=False, repr=False, compare=False)
    takedown: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.z2_m < self.z3_m:
            raise ValueError(f"zones: z2_m = {self.z2_m} must be less than z3_m = {self.z3_m}")
        set_ = object.__setattr__
        set_(self, "boundaries_m", np.array([self.z2_m, self.z3_m]))
        set_(self, "one_step", np.array(1, dtype=np.int64))
        set_(self, "protect", np.array(PROTECT, dtype=np.int64))
        set_(self, "takedown", np.array(TAKEDOWN, dtype=np.int64))


def raw_zone(distance_m: Array, params: ZoneParams) -> Array:
    """The paper's zone of a distance, without memory: 1 + [d < z3] + [d < z2] (int64), in one search as
    3 - #{boundaries in [z2, z3] at or below d} (NaN sorts beyond both: Omega1, as d < z is false)."""
    return params.takedown - params.boundaries_m.searchsorted(distance_m, side="right")


def decide_zone(
    params: ZoneParams, previous_zone: Array, steps_in_zone: Array, distance_m: Array, estimate_valid: Array
) -> tuple[Array, Array]:
    """Return (zone, steps_in_zone) for this step, both (B,) int64."""
    d = distance_m if all_true(estimate_valid) else np.where(estimate_valid, distance_m, np.inf)
    if params.latch_takedown and all_true(previous_zone == params.takedown):  # Omega3 is final
        return previous_zone, steps_in_zone + params.one_step
    escalated = raw_zone(d, params)  # where d alone puts us
    staying = escalated == previous_zone
    if all_true(staying):  # the common tick: every row's distance puts it in its zone, none changes
        return escalated, steps_in_zone + params.one_step
    if all_true(escalated >= previous_zone):  # no row could de-escalate (the relaxed zone is >= escalated)
        zone = escalated
    else:
        # The zone of d measured against boundaries pushed out by the hysteresis (de-escalation target),
        # never below ``escalated``. "Escalate at once, else leave for the relaxed zone only after the
        # dwell" is then max(escalated, min(previous, relaxed) where the dwell allows it else previous).
        relaxed = raw_zone(d - params.hysteresis_m, params)
        may_leave = steps_in_zone >= params.min_dwell_steps
        if params.latch_takedown:
            may_leave &= previous_zone != TAKEDOWN  # Omega3 is final
        zone = np.maximum(escalated, np.where(may_leave, np.minimum(relaxed, previous_zone), previous_zone))
    steps = (steps_in_zone + params.one_step) * (zone == previous_zone)  # +1, or 0 on a change
    return zone, steps
