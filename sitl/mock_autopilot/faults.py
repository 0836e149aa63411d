"""Fault injection settings (pure data + the decisions they imply). Set them at start through
``VehicleConfig.faults`` or at run time by assigning fields of ``vehicle.faults``.

Times (``*_at_s``, blackout spans) are on the vehicle's clock: seconds since the vehicle started.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

# The mode names a fault may name (the commander's FlightMode members; kept here to stay free of imports).
MODE_NAMES = ("MANUAL", "ALTCTL", "POSCTL", "STABILIZED", "TAKEOFF", "HOLD", "MISSION", "RTL", "LAND",
              "OFFBOARD")  # fmt: skip


@dataclass
class Faults:
    """Every fault the mock can inject; the defaults inject nothing."""

    drop_in_fraction: float = 0.0  # share of received datagrams discarded
    drop_out_fraction: float = 0.0  # share of sent datagrams discarded
    latency_s: float = 0.0  # added one-way delay, both directions
    jitter_s: float = 0.0  # uniform extra delay in [0, jitter_s]
    blackouts_s: list[tuple[float, float]] = field(default_factory=list)  # (start, end): nothing in or out
    deny_arming: bool = False
    reject_offboard: bool = False  # DO_SET_MODE to OFFBOARD is DENIED
    never_ack: set[int] = field(default_factory=set)  # MAV_CMD ids never acknowledged (and not executed)
    never_ack_all: bool = False
    ack_second_try: set[int] = field(default_factory=set)  # MAV_CMD ids ignored on the first try
    ack_second_try_all: bool = False
    takeover_at_s: float | None = None  # the pilot switches the mode at this time
    takeover_mode: str = "POSCTL"  # "POSCTL" or "HOLD"
    battery_fraction: float | None = None  # force the battery level (0..1), e.g. 0.1 for low battery
    battery_unknown: bool = False  # battery_remaining -1 (unknown) in SYS_STATUS and BATTERY_STATUS
    position_lost_at_s: float | None = None  # the position estimate is lost from this time on
    vehicle_failure_at_s: float | None = None  # motors stop: falls, and goes silent once on the ground
    # --- PX4 modes and failsafes (issue 18) ---
    rc_present: bool = False  # an RC (manual control) link from boot; absent: PX4 without RC
    rc_mode: str | None = None  # the mode the RC mode switch selects (a FlightMode name; None: no slot)
    rc_lost_at_s: float | None = None  # the RC link is lost from this time ...
    rc_regained_at_s: float | None = None  # ... until this time (None: for good)
    gcs_mode_at_s: float | None = None  # a GCS asks for gcs_mode at this time
    gcs_mode: str = "HOLD"
    gcs_lost_at_s: float | None = None  # the GCS's heartbeats stop reaching the vehicle from this time on
    geofence_breach_at_s: float | None = None  # the geofence reports a breach from this time on
    battery_low_at_s: float | None = None  # the battery drops to battery_low_fraction at this time
    battery_low_fraction: float = 0.06  # below BAT_CRIT_THR (0.07) by default

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the field and value that are out of range."""
        for name in ("drop_in_fraction", "drop_out_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise ValueError(f"faults.{name}: {value!r} is not in [0, 1]")
        for name in ("latency_s", "jitter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 60.0):
                raise ValueError(f"faults.{name}: {value!r} is not in [0, 60] s")
        for start, end in self.blackouts_s:
            if not end >= start:
                raise ValueError(f"faults.blackouts_s: span ({start!r}, {end!r}) ends before it starts")
        if self.takeover_mode not in ("POSCTL", "HOLD"):
            raise ValueError(f"faults.takeover_mode: {self.takeover_mode!r} is not POSCTL or HOLD")
        if self.battery_fraction is not None and not 0.0 <= self.battery_fraction <= 1.0:
            raise ValueError(f"faults.battery_fraction: {self.battery_fraction!r} is not in [0, 1]")
        if not 0.0 <= self.battery_low_fraction <= 1.0:
            raise ValueError(f"faults.battery_low_fraction: {self.battery_low_fraction!r} is not in [0, 1]")
        for name in ("rc_mode", "gcs_mode"):
            value = getattr(self, name)
            if value is not None and value not in MODE_NAMES:
                raise ValueError(f"faults.{name}: {value!r} is not one of {', '.join(MODE_NAMES)}")
        lost, regained = self.rc_lost_at_s, self.rc_regained_at_s
        if regained is not None and (lost is None or not regained >= lost):
            raise ValueError(
                f"faults.rc_regained_at_s: {regained!r} without an earlier rc_lost_at_s ({lost!r})"
            )

    def in_blackout(self, now_s: float) -> bool:
        return any(start <= now_s < end for start, end in self.blackouts_s)

    def drops(self, fraction: float, rng: random.Random) -> bool:
        return fraction > 0.0 and rng.random() < fraction

    def delay_s(self, rng: random.Random) -> float:
        return self.latency_s + (rng.uniform(0.0, self.jitter_s) if self.jitter_s > 0.0 else 0.0)

    def gcs_link_lost(self, now_s: float) -> bool:
        """The GCS link is cut: its heartbeats are not heard (PX4 sees the GCS connection lost after
        COM_DL_LOSS_T)."""
        return self.gcs_lost_at_s is not None and now_s >= self.gcs_lost_at_s

    def position_lost(self, now_s: float) -> bool:
        return self.position_lost_at_s is not None and now_s >= self.position_lost_at_s

    def rc_signal(self, now_s: float, loss_timeout_s: float = 0.0) -> bool:
        """PX4's manual control input is valid now: RC present, and not lost, i.e. not inside
        [rc_lost_at_s + loss_timeout_s, rc_regained_at_s) (COM_RC_LOSS_T: no input for that long)."""
        if not self.rc_present:
            return False
        lost, regained = self.rc_lost_at_s, self.rc_regained_at_s
        if lost is None or now_s < lost + loss_timeout_s:
            return True
        return regained is not None and now_s >= regained

    def geofence_breached(self, now_s: float) -> bool:
        return self.geofence_breach_at_s is not None and now_s >= self.geofence_breach_at_s

    def forced_battery_fraction(self, now_s: float) -> float | None:
        """The level a fault forces now (None: the vehicle's own)."""
        if self.battery_low_at_s is not None and now_s >= self.battery_low_at_s:
            return self.battery_low_fraction
        return self.battery_fraction

    def vehicle_failed(self, now_s: float) -> bool:
        return self.vehicle_failure_at_s is not None and now_s >= self.vehicle_failure_at_s

    def withholds_ack(self, command_id: int) -> bool:
        return self.never_ack_all or command_id in self.never_ack

    def wants_second_try(self, command_id: int) -> bool:
        return self.ack_second_try_all or command_id in self.ack_second_try
