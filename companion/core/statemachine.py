"""The mission state machine: pure (no I/O, no clock of its own), one ``step(facts)`` per control tick.

States::

    IDLE -> PREFLIGHT -> TAKEOFF -> PROTECT (Ω1) <-> MONITOR (Ω2) <-> TAKEDOWN (Ω3)
         -> INTERCEPTED -> RETURN -> LANDED
    ABORT (operator `abort`, from every state)      FAILSAFE (a failsafe reason, see the table)

Each tick returns a ``Decision``: the state, the state this guardian *wants* (``desired_state``, shared on
the peer link), the zone whose controller to fly, the vehicle command for the service and a reason string.

Agreement between the two guardians (each shares ``state``, ``desired_state`` and ``zone`` on the peer link):

* Moves toward engagement need both. In PREFLIGHT/TAKEOFF/PROTECT/MONITOR/TAKEDOWN (the "ladder", ordered
  in that sequence) a guardian goes to ``min(own desired, peer's desired)``: take-off needs both ready,
  PROTECT needs both at take-off altitude, MONITOR needs both to see Ω2 (or Ω3), TAKEDOWN needs both to
  see Ω3 *and* both to be authorised (`engage` on each, or ``engagement_mode = "auto"``).
* Moves toward safety are taken by either: a lower desire on either side lowers both (de-escalation);
  the peer in ABORT puts us in ABORT (from FAILSAFE too, keeping a more severe action); the peer in
  FAILSAFE puts a flying guardian in FAILSAFE (``PEER_FAILSAFE``); the
  peer in INTERCEPTED or RETURN brings us there too. Readiness and take-off altitude, once reached, are
  latched, so a flickering check cannot leave one guardian in the air and the other on the ground.
* Bound (tested in tests/test_statemachine.py): when the inputs of the two guardians change at most once
  per three link periods, the two states never differ for longer than one link period plus one control
  tick, with no datagram lost (each lost PEER_STATE adds one link period). Faster-changing inputs delay
  agreement by as much as they keep changing (the core's zone hysteresis prevents that). Touch-down
  (RETURN -> LANDED) is each vehicle's own physical event and is not compared.

Interception (decided here, in MONITOR and TAKEDOWN): either of
  (a) range collapse: the closest fresh valid range of the two guardians to Target 2 stays at or below
      ``capture_radius_m`` for ``capture_ticks`` consecutive ticks; or
  (b) loss after take-down: the target was last seen within ``loss_radius_m`` and then neither sensor
      reports a return (the feed is alive but says "no return") for ``loss_ticks`` consecutive ticks.
      This holds in MONITOR too (a guardian may hit Target 2 while moving onto the Ω2 orbit); the
      evidence carries over between MONITOR and TAKEDOWN. Both sensors silent for ``loss_ticks`` while
      the target was that close means it is down (or both sensors failed: either way the guardians
      return, the same action as the failsafe would take).
A dead range feed is not interception: it is the ``RANGE_LOST`` failsafe, checked first.
INTERCEPTED holds position for ``intercepted_hold_s``, then RETURN (RTL) until landed and disarmed.

After an interception (``after_interception``): ``"return"`` (the default) ends the mission as above.
``"protect"`` keeps protecting Target 1 against the next Target 2:

* INTERCEPTED holds for ``intercepted_hold_s`` and then goes back to PROTECT (Ω1). Engagement is
  authorised again only by a new `engage` (or by ``engagement_mode = "auto"``); the service resets the
  core's per-target state (estimator, zone, r3) when INTERCEPTED is entered.
* Both guardians still agree: the peer's INTERCEPTED brings us there (the same rule as above), except
  the interception we have just held ourselves: after leaving INTERCEPTED, a peer still in it is
  ignored until it has been seen out of it (it is then one link period behind, not a new interception).
* The mission ends by RETURN (-> LANDED) once ``mission_duration_s`` has passed since PROTECT was first
  entered, at a moment this guardian is not tracking a target (its own desire is PROTECT, or at the end
  of an INTERCEPTED hold); a guardian whose peer is in RETURN returns too. An operator `abort` ends it
  at any moment, as always. (With ``"return"``, ``mission_duration_s`` is not used.)

Failsafes (``FailsafeReason``; listed from the highest priority; severity RELEASE > LAND > RTL > HOLD; in
FAILSAFE, ABORT and RETURN only an action more severe than the current one takes over):

=====================  ==================================================  ========  =====================
reason                 trigger                                             action    checked in
=====================  ==================================================  ========  =====================
WATCHDOG_TRIPPED       the service's setpoint watchdog fired (the loop      HOLD [3]  every state where we
                       missed its deadline); the mode left OFFBOARD by      (already  command the vehicle
                       our own doing, so this is not a pilot takeover       held)
PILOT_TAKEOVER         mode left OFFBOARD without our asking, or a          RELEASE   every state where we
                       pilot mode (manual/position/altitude) while we       (stop     command the vehicle
                       command: stop commanding, never re-enter OFFBOARD    command-
                       ourselves (latched until the next `start`)           ing)
AUTOPILOT_LINK_LOST    no telemetry within the service's timeout            HOLD [1]  flying states
BATTERY_CRITICAL       battery <= critical_battery_fraction                 LAND      every state [2]
GEOFENCE_BREACH        own position outside the mission geofence            HOLD      flying states
LOW_BATTERY            battery <= low_battery_fraction                      RTL       every state [2]
ESTIMATOR_DIVERGED     covariance or innovation out of bounds (the core)    RTL       TAKEOFF..TAKEDOWN
RANGE_LOST             range feed older than range_timeout_s                RTL       TAKEOFF..TAKEDOWN
RANGE_IMPLAUSIBLE      the core rejects the range (jump/gate)               RTL       TAKEOFF..TAKEDOWN
TARGET1_LOST           Target-1 broadcast older than target1_timeout_s      RTL       TAKEOFF..TAKEDOWN
PEER_LOST              peer link older than peer_timeout_s                  RTL       TAKEOFF..TAKEDOWN
PEER_FAILSAFE          peer in FAILSAFE, or no longer flying the mission    RTL       TAKEOFF..RETURN
=====================  ==================================================  ========  =====================

[1] nothing reaches the vehicle while the link is down; PX4's own offboard-loss failsafe acts
    (COM_OF_LOSS_T, COM_OBL_RC_ACT); the service sends HOLD when the link returns.
[2] in IDLE, PREFLIGHT and LANDED only while the vehicle is armed or in the air; the action is then the
    one in the table. Whenever the vehicle is landed and disarmed every failsafe action is NONE. In
    PREFLIGHT the other conditions are readiness checks (they block take-off), not failsafes.

[3] the watchdog thread has already zeroed the setpoint and commanded HOLD; the machine keeps HOLD
    until the operator aborts (RTL/LAND) or lands the vehicle.

ABORT commands ``abort_action`` (RTL by default), or LAND if a LAND failsafe was active, or RELEASE after
a pilot takeover; `abort` from ABORT changes nothing. ABORT and FAILSAFE are left only by `start` once
the vehicle is landed and disarmed (a new sortie via PREFLIGHT).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum


class MissionState(IntEnum):
    IDLE = 0
    PREFLIGHT = 1
    TAKEOFF = 2
    PROTECT = 3
    MONITOR = 4
    TAKEDOWN = 5
    INTERCEPTED = 6
    RETURN = 7
    LANDED = 8
    ABORT = 9
    FAILSAFE = 10


class Zone(IntEnum):
    """The core's zone decision: NONE (no estimate of Target 2), Ω1, Ω2, Ω3."""

    NONE = 0
    PROTECT = 1
    MONITOR = 2
    TAKEDOWN = 3


class VehicleCommand(Enum):
    NONE = "none"  # command nothing (on the ground, or not our vehicle to fly)
    TAKEOFF = "takeoff"  # arm and take off to the mission altitude, then hold
    HOLD = "hold"
    OFFBOARD = "offboard"  # fly the core's setpoint for ``Decision.zone``
    LAND = "land"
    RTL = "rtl"
    RELEASE = "release"  # stop commanding: a pilot has the vehicle; never re-enter OFFBOARD


SEVERITY = {
    VehicleCommand.NONE: 0,
    VehicleCommand.TAKEOFF: 0,
    VehicleCommand.OFFBOARD: 0,
    VehicleCommand.HOLD: 1,
    VehicleCommand.RTL: 2,
    VehicleCommand.LAND: 3,
    VehicleCommand.RELEASE: 4,
}


class FailsafeReason(Enum):
    WATCHDOG_TRIPPED = "control loop missed its deadline"
    PILOT_TAKEOVER = "pilot takeover"
    AUTOPILOT_LINK_LOST = "autopilot link lost"
    BATTERY_CRITICAL = "battery critical"
    GEOFENCE_BREACH = "geofence breach"
    LOW_BATTERY = "low battery"
    ESTIMATOR_DIVERGED = "estimator diverged"
    RANGE_LOST = "range feed lost"
    RANGE_IMPLAUSIBLE = "range implausible"
    TARGET1_LOST = "Target 1 lost"
    PEER_LOST = "peer lost"
    PEER_FAILSAFE = "peer in failsafe"


FAILSAFE_ACTION: dict[FailsafeReason, VehicleCommand] = {
    FailsafeReason.WATCHDOG_TRIPPED: VehicleCommand.HOLD,
    FailsafeReason.PILOT_TAKEOVER: VehicleCommand.RELEASE,
    FailsafeReason.AUTOPILOT_LINK_LOST: VehicleCommand.HOLD,
    FailsafeReason.BATTERY_CRITICAL: VehicleCommand.LAND,
    FailsafeReason.GEOFENCE_BREACH: VehicleCommand.HOLD,
    FailsafeReason.LOW_BATTERY: VehicleCommand.RTL,
    FailsafeReason.ESTIMATOR_DIVERGED: VehicleCommand.RTL,
    FailsafeReason.RANGE_LOST: VehicleCommand.RTL,
    FailsafeReason.RANGE_IMPLAUSIBLE: VehicleCommand.RTL,
    FailsafeReason.TARGET1_LOST: VehicleCommand.RTL,
    FailsafeReason.PEER_LOST: VehicleCommand.RTL,
    FailsafeReason.PEER_FAILSAFE: VehicleCommand.RTL,
}

LADDER = (
    MissionState.PREFLIGHT,
    MissionState.TAKEOFF,
    MissionState.PROTECT,
    MissionState.MONITOR,
    MissionState.TAKEDOWN,
)
MISSION_LADDER = (MissionState.PROTECT, MissionState.MONITOR, MissionState.TAKEDOWN)
GROUND_STATES = frozenset({MissionState.IDLE, MissionState.PREFLIGHT, MissionState.LANDED})
MISSION_INPUT_STATES = frozenset({MissionState.TAKEOFF, *MISSION_LADDER})
FLYING_STATES = frozenset(
    {MissionState.TAKEOFF, *MISSION_LADDER, MissionState.INTERCEPTED, MissionState.RETURN}
)
SAFETY_STATES = frozenset({MissionState.ABORT, MissionState.FAILSAFE})
TRACKING_STATES = frozenset({MissionState.MONITOR, MissionState.TAKEDOWN})  # Target 2 is being tracked
ZONE_OF_STATE = {
    MissionState.PROTECT: Zone.PROTECT,
    MissionState.MONITOR: Zone.MONITOR,
    MissionState.TAKEDOWN: Zone.TAKEDOWN,
}
STATE_OF_ZONE = {
    Zone.NONE: MissionState.PROTECT,
    Zone.PROTECT: MissionState.PROTECT,
    Zone.MONITOR: MissionState.MONITOR,
    Zone.TAKEDOWN: MissionState.TAKEDOWN,
}
ENGAGEMENT_MODES = ("operator", "auto")
AFTER_INTERCEPTION = ("return", "protect")
ABORT_ACTIONS = (VehicleCommand.RTL, VehicleCommand.LAND, VehicleCommand.HOLD)


@dataclass(frozen=True)
class StateMachineConfig:
    engagement_mode: str = "operator"  # "auto" only in missions meant for dry runs
    peer_timeout_s: float = 0.5
    target1_timeout_s: float = 1.0
    range_timeout_s: float = 0.5
    low_battery_fraction: float = 0.30
    critical_battery_fraction: float = 0.15
    capture_radius_m: float = 1.5
    capture_ticks: int = 5
    loss_radius_m: float = 5.0
    loss_ticks: int = 25
    intercepted_hold_s: float = 3.0
    preflight_timeout_s: float = 60.0
    abort_action: VehicleCommand = VehicleCommand.RTL
    after_interception: str = "return"  # "protect": back to PROTECT after the hold (see the module doc)
    mission_duration_s: float = math.inf  # "protect" only: return this long after the first PROTECT

    def __post_init__(self) -> None:
        if self.engagement_mode not in ENGAGEMENT_MODES:
            raise ValueError(
                f"engagement_mode must be one of {ENGAGEMENT_MODES}, got {self.engagement_mode!r}"
            )
        if self.after_interception not in AFTER_INTERCEPTION:
            raise ValueError(
                f"after_interception must be one of {AFTER_INTERCEPTION}, got {self.after_interception!r}"
            )
        if not self.mission_duration_s > 0:  # inf: no limit
            raise ValueError(f"mission_duration_s must be > 0, got {self.mission_duration_s!r}")
        if self.abort_action not in ABORT_ACTIONS:
            raise ValueError(
                f"abort_action must be one of {[a.value for a in ABORT_ACTIONS]}, got {self.abort_action!r}"
            )
        for name in (
            "peer_timeout_s",
            "target1_timeout_s",
            "range_timeout_s",
            "capture_radius_m",
            "loss_radius_m",
            "preflight_timeout_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not (math.isfinite(self.intercepted_hold_s) and self.intercepted_hold_s >= 0):
            raise ValueError(f"intercepted_hold_s must be >= 0, got {self.intercepted_hold_s!r}")
        for name in ("capture_ticks", "loss_ticks"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if not 0 <= self.critical_battery_fraction <= self.low_battery_fraction <= 1:
            raise ValueError(
                "need 0 <= critical_battery_fraction <= low_battery_fraction <= 1, got "
                f"{self.critical_battery_fraction!r} and {self.low_battery_fraction!r}"
            )


@dataclass(frozen=True)
class PeerView:
    """What the peer shared on the link (its PEER_STATE), valid while ``Facts.peer_age_s`` is fresh."""

    state: MissionState
    desired_state: MissionState
    zone: Zone = Zone.NONE

    @classmethod
    def from_wire(cls, mission_state: int, desired_state: int, zone: int) -> PeerView:
        """From a PEER_STATE's codes (the link validator has checked their range)."""
        return cls(MissionState(mission_state), MissionState(desired_state), Zone(zone))


@dataclass(frozen=True)
class Facts:
    """Everything the state machine needs for one tick; the service fills it from its caches."""

    now_s: float  # monotonic clock
    autopilot_connected: bool = True
    autopilot_healthy: bool = True  # armable, position estimate good
    armed: bool = False
    in_air: bool = False
    landed: bool = True  # landed state says on ground
    offboard_active: bool = False  # the telemetry flight mode is OFFBOARD (the truth, not MAVSDK's flag)
    watchdog_tripped: bool = False  # the service's setpoint watchdog held the vehicle
    pilot_mode: bool = False  # the telemetry flight mode is a pilot mode (manual, altitude, position...)
    takeoff_altitude_reached: bool = False
    battery_fraction: float = 1.0  # 0..1; NaN when unknown (not a failsafe by itself)
    inside_geofence: bool = True
    estimator_ok: bool = True
    peer_age_s: float = math.inf
    target1_age_s: float = math.inf
    range_age_s: float = math.inf
    range_plausible: bool = True
    zone: Zone = Zone.NONE  # the core's zone decision for this tick
    peer: PeerView | None = None
    closest_range_m: float = (
        math.nan
    )  # smallest fresh valid range to Target 2 of both guardians; NaN: no return
    start: bool = False  # operator commands received since the previous tick
    abort: bool = False
    engage: bool = False


@dataclass(frozen=True)
class Decision:
    state: MissionState
    desired_state: MissionState  # share on the peer link
    zone: Zone  # the orbit to fly when command is OFFBOARD (Zone.NONE otherwise)
    command: VehicleCommand
    reason: str
    failsafe: FailsafeReason | None  # in FAILSAFE, and in an ABORT that took over a failsafe's action
    engagement_authorised: bool
    changed: bool  # the state changed this tick (log an event)
    previous_state: MissionState


@dataclass
class _Memory:
    ready: bool = False  # PREFLIGHT checks passed once (latched until the next start)
    at_altitude: bool = False
    engaged: bool = False
    released: bool = False  # a pilot took over: never command again until the next start
    offboard_seen: bool = False
    capture_count: int = 0
    loss_count: int = 0
    seen_close: bool = False
    failsafe: FailsafeReason | None = None
    safety_command: VehicleCommand = VehicleCommand.NONE
    entered_s: float = 0.0
    protect_since_s: float | None = None  # first PROTECT of this sortie (the mission clock)
    held_interception: bool = False  # "protect": left INTERCEPTED, the peer not yet seen out of it
    interceptions: int = 0  # INTERCEPTED entries this sortie


class MissionStateMachine:
    def __init__(self, config: StateMachineConfig | None = None) -> None:
        self.config = config or StateMachineConfig()
        self.state = MissionState.IDLE
        self.mem = _Memory()
        self._reason = "waiting for `start`"
        self._command = VehicleCommand.NONE

    # --- helpers --------------------------------------------------------------------------------
    def _enter(self, state: MissionState, f: Facts, reason: str) -> None:
        if state != self.state:
            self.mem.entered_s = f.now_s
            if state is MissionState.PROTECT and self.mem.protect_since_s is None:
                self.mem.protect_since_s = f.now_s
            if state is MissionState.INTERCEPTED:
                self.mem.interceptions += 1
            if state not in TRACKING_STATES:  # the interception evidence carries over MONITOR <-> TAKEDOWN
                self.mem.capture_count = self.mem.loss_count = 0
                self.mem.seen_close = False
        self.state = state
        self._reason = reason

    @property
    def _keeps_protecting(self) -> bool:
        return self.config.after_interception == "protect"

    def _time_up(self, f: Facts) -> bool:
        """With after_interception "protect": ``mission_duration_s`` has passed since the first PROTECT."""
        since = self.mem.protect_since_s
        return since is not None and f.now_s - since >= self.config.mission_duration_s

    @property
    def interceptions(self) -> int:
        """How many times this sortie entered INTERCEPTED."""
        return self.mem.interceptions

    def _flying(self, f: Facts) -> bool:
        return f.armed or f.in_air or not f.landed

    def _peer_fresh(self, f: Facts) -> bool:
        return f.peer is not None and f.peer_age_s <= self.config.peer_timeout_s

    def _vehicle_trigger(self, f: Facts) -> FailsafeReason | None:
        s, cfg, mem = self.state, self.config, self.mem
        commanding = s in FLYING_STATES or (
            s in SAFETY_STATES and mem.safety_command is not VehicleCommand.NONE
        )
        if commanding and not mem.released and f.watchdog_tripped:
            return FailsafeReason.WATCHDOG_TRIPPED
        if commanding and not mem.released:
            left_offboard = (
                self._command is VehicleCommand.OFFBOARD and mem.offboard_seen and not f.offboard_active
            )
            if f.pilot_mode or left_offboard:
                return FailsafeReason.PILOT_TAKEOVER
        if s in GROUND_STATES and not (f.armed or f.in_air):
            return None
        flying_checks = s not in GROUND_STATES
        if flying_checks and not f.autopilot_connected:
            return FailsafeReason.AUTOPILOT_LINK_LOST
        if f.battery_fraction <= cfg.critical_battery_fraction:
            return FailsafeReason.BATTERY_CRITICAL
        if flying_checks and not f.inside_geofence:
            return FailsafeReason.GEOFENCE_BREACH
        if f.battery_fraction <= cfg.low_battery_fraction:
            return FailsafeReason.LOW_BATTERY
        return None

    def _mission_trigger(self, f: Facts) -> FailsafeReason | None:
        cfg = self.config
        if self.state in MISSION_INPUT_STATES:
            if not f.estimator_ok:
                return FailsafeReason.ESTIMATOR_DIVERGED
            if not f.range_age_s <= cfg.range_timeout_s:
                return FailsafeReason.RANGE_LOST
            if not f.range_plausible:
                return FailsafeReason.RANGE_IMPLAUSIBLE
            if not f.target1_age_s <= cfg.target1_timeout_s:
                return FailsafeReason.TARGET1_LOST
            if not f.peer_age_s <= cfg.peer_timeout_s or f.peer is None:
                return FailsafeReason.PEER_LOST
        if self.state in FLYING_STATES and self._peer_fresh(f):
            assert f.peer is not None
            peer_state = f.peer.state
            if peer_state is MissionState.FAILSAFE:
                return FailsafeReason.PEER_FAILSAFE
            on_ground = peer_state in (MissionState.IDLE, MissionState.LANDED) or (
                peer_state is MissionState.PREFLIGHT and self.state is not MissionState.TAKEOFF
            )
            if on_ground and self.state is not MissionState.RETURN:
                return FailsafeReason.PEER_FAILSAFE
        return None

    def _failsafe_command(self, reason: FailsafeReason, f: Facts) -> VehicleCommand:
        action = FAILSAFE_ACTION[reason]
        if action is VehicleCommand.RELEASE:
            return action
        return action if self._flying(f) else VehicleCommand.NONE

    def _enter_failsafe(self, reason: FailsafeReason, f: Facts) -> None:
        mem = self.mem
        command = self._failsafe_command(reason, f)
        if self.state in SAFETY_STATES and SEVERITY[command] <= SEVERITY[mem.safety_command]:
            return  # already doing something at least as safe
        if self.state is MissionState.RETURN and SEVERITY[command] <= SEVERITY[VehicleCommand.RTL]:
            return  # already returning
        if reason is FailsafeReason.PILOT_TAKEOVER:
            mem.released = True
        mem.failsafe = reason
        mem.safety_command = command
        mem.engaged = False
        self._enter(MissionState.FAILSAFE, f, f"failsafe: {reason.value} -> {command.value}")

    def _enter_abort(self, f: Facts, why: str) -> None:
        mem = self.mem
        if self.state is MissionState.ABORT:
            return  # idempotent
        if mem.released:
            command = VehicleCommand.RELEASE
        elif not self._flying(f):
            command = VehicleCommand.NONE
        else:
            command = self.config.abort_action
            if self.state is MissionState.FAILSAFE and SEVERITY[mem.safety_command] > SEVERITY[command]:
                command = mem.safety_command
        mem.safety_command = command
        mem.engaged = False
        self._enter(MissionState.ABORT, f, f"{why} -> {command.value}")

    def _start(self, f: Facts) -> None:
        self.mem = _Memory(engaged=self.config.engagement_mode == "auto")
        self._enter(MissionState.PREFLIGHT, f, "preflight checks")
        self.mem.entered_s = f.now_s

    def _preflight_blockers(self, f: Facts) -> list[str]:
        cfg = self.config
        blockers = []
        if not f.autopilot_connected:
            blockers.append("autopilot not connected")
        elif not f.autopilot_healthy:
            blockers.append("autopilot not healthy")
        if not self._peer_fresh(f):
            blockers.append("peer link down")
        if not f.target1_age_s <= cfg.target1_timeout_s:
            blockers.append("Target 1 not heard")
        if not f.range_age_s <= cfg.range_timeout_s:
            blockers.append("range feed not live")
        if f.battery_fraction <= cfg.low_battery_fraction:
            blockers.append(f"battery low ({f.battery_fraction:.0%})")
        if not f.inside_geofence:
            blockers.append("outside the geofence")
        if not f.estimator_ok:
            blockers.append("estimator not ok")
        return blockers

    def _peer_desired(self, f: Facts) -> MissionState:
        """The peer's desire on the ladder; IDLE (below everything) when it is not on the ladder."""
        if f.peer is None:
            return MissionState.IDLE
        desired = f.peer.desired_state
        return desired if desired in LADDER and f.peer.state in LADDER else MissionState.IDLE

    @property
    def reason(self) -> str:
        """Why the machine is in its state (the latest ``Decision.reason``)."""
        return self._reason

    def engage_allowed(self) -> bool:
        """An operator `engage` is taken in PREFLIGHT..TAKEDOWN (latched until abort, failsafe or landing)."""
        return self.state in LADDER

    # --- the tick -------------------------------------------------------------------------------
    def step(self, f: Facts) -> Decision:
        previous = self.state
        mem = self.mem
        if f.engage and self.engage_allowed():
            mem.engaged = True
        trigger = self._vehicle_trigger(f) or self._mission_trigger(f)
        if trigger is not None:
            self._enter_failsafe(trigger, f)
        if f.abort:
            self._enter_abort(f, "operator abort")
        elif self.state not in (
            MissionState.ABORT,
            MissionState.IDLE,
            MissionState.LANDED,
        ) and self._peer_fresh(f):
            assert f.peer is not None
            if f.peer.state is MissionState.ABORT:
                self._enter_abort(f, "peer aborted")
        if f.start and self.state in (MissionState.IDLE, MissionState.LANDED, *SAFETY_STATES):
            if self.state in SAFETY_STATES and self._flying(f):
                self._reason = f"{self._reason} (`start` refused: land and disarm first)"
            else:
                self._start(f)
        self._advance(f)
        return self._decide(f, previous)

    def _advance(self, f: Facts) -> None:
        s, cfg, mem = self.state, self.config, self.mem
        if s is MissionState.PREFLIGHT:
            blockers = self._preflight_blockers(f)
            if not blockers:
                mem.ready = True
            if not mem.ready:
                if f.now_s - mem.entered_s > cfg.preflight_timeout_s:
                    self._enter(MissionState.IDLE, f, "preflight timed out: " + ", ".join(blockers))
                else:
                    self._reason = "preflight waiting for: " + ", ".join(blockers)
            elif self._peer_fresh(f) and self._peer_desired(f) >= MissionState.TAKEOFF:
                self._enter(MissionState.TAKEOFF, f, "both guardians ready: taking off")
            else:
                self._reason = "ready; waiting for the peer to be ready"
        elif s is MissionState.TAKEOFF:
            if f.takeoff_altitude_reached:
                mem.at_altitude = True
            if mem.at_altitude and self._peer_desired(f) >= MissionState.PROTECT:
                self._enter(MissionState.PROTECT, f, "both at take-off altitude: protecting Target 1")
            elif mem.at_altitude:
                self._reason = "at take-off altitude; waiting for the peer"
        elif s in MISSION_LADDER:
            self._mission_ladder(f)
        elif s is MissionState.INTERCEPTED:
            peer_returning = (
                self._peer_fresh(f) and f.peer is not None and f.peer.state is MissionState.RETURN
            )
            held = f.now_s - mem.entered_s >= cfg.intercepted_hold_s
            again = self._keeps_protecting and not self._time_up(f)
            if held and again and not peer_returning:
                mem.engaged = cfg.engagement_mode == "auto"  # a new target needs a new authorisation
                mem.held_interception = True
                self._enter(MissionState.PROTECT, f, "interception confirmed: protecting Target 1 again")
            elif peer_returning:
                self._enter(MissionState.RETURN, f, "interception confirmed: returning")
            elif held:
                why = "" if not self._keeps_protecting else "mission time is up: "
                self._enter(MissionState.RETURN, f, f"interception confirmed: {why}returning")
        elif s is MissionState.RETURN:
            if f.landed and not f.armed:
                self._enter(MissionState.LANDED, f, "landed")
        elif s in SAFETY_STATES and f.landed and not f.armed and not f.in_air:
            if mem.safety_command is not VehicleCommand.RELEASE:
                mem.safety_command = VehicleCommand.NONE  # on the ground: nothing left to command
            self._reason = self._reason.split(" (landed")[0] + " (landed and disarmed; `start` to fly again)"

    def _own_desire(self, f: Facts) -> tuple[MissionState, str]:
        want = STATE_OF_ZONE[f.zone]
        if want is MissionState.TAKEDOWN and not self.mem.engaged:
            return MissionState.MONITOR, "holding the Ω2 orbit: engagement not authorised (send `engage`)"
        return want, ""

    def _mission_ladder(self, f: Facts) -> None:
        mem = self.mem
        assert f.peer is not None  # PEER_LOST would have fired
        peer_state = f.peer.state
        if mem.held_interception and peer_state is not MissionState.INTERCEPTED:
            mem.held_interception = False  # the peer has left the interception we held together
        if self._keeps_protecting and peer_state is MissionState.RETURN:
            self._enter(MissionState.RETURN, f, "peer is returning: returning")
            return
        if peer_state in (MissionState.INTERCEPTED, MissionState.RETURN) and not mem.held_interception:
            self._enter(MissionState.INTERCEPTED, f, "peer reports interception")
            return
        if self.state in TRACKING_STATES and self._intercepted(f):
            return
        want, why = self._own_desire(f)
        if self._keeps_protecting and want is MissionState.PROTECT and self._time_up(f):
            self._enter(MissionState.RETURN, f, "mission time is up, no target tracked: returning")
            return
        peer_want = min(max(self._peer_desired(f), MissionState.PROTECT), MissionState.TAKEDOWN)
        agreed = min(want, peer_want)
        if agreed < want:
            why = f"waiting for the peer (it wants {MissionState(peer_want).name})"
        elif not why:
            why = {
                MissionState.PROTECT: "protecting Target 1 (Ω1)",
                MissionState.MONITOR: "monitoring Target 2 (Ω2)",
                MissionState.TAKEDOWN: "taking Target 2 down (Ω3)",
            }[agreed]
        self._enter(agreed, f, why)
        if f.offboard_active:
            mem.offboard_seen = True

    def _intercepted(self, f: Facts) -> bool:
        cfg, mem = self.config, self.mem
        r = f.closest_range_m
        # A target last seen within loss_radius_m and then gone was taken down, in TAKEDOWN or in MONITOR
        # (a guardian can touch it while moving onto the Omega2 orbit at several m/s; the last range seen
        # before the hit is then up to a tick's travel, ~0.5 m, above the capture radius).
        if math.isfinite(r):
            mem.loss_count = 0
            mem.seen_close = r <= cfg.loss_radius_m
            mem.capture_count = mem.capture_count + 1 if r <= cfg.capture_radius_m else 0
            if mem.capture_count >= cfg.capture_ticks:
                self._enter(
                    MissionState.INTERCEPTED,
                    f,
                    f"intercepted: range <= {cfg.capture_radius_m} m for {cfg.capture_ticks} ticks",
                )
                return True
        else:
            mem.capture_count = 0
            mem.loss_count = mem.loss_count + 1 if mem.seen_close else 0
            if mem.loss_count >= cfg.loss_ticks:
                self._enter(
                    MissionState.INTERCEPTED,
                    f,
                    f"intercepted: target lost within {cfg.loss_radius_m} m for {cfg.loss_ticks} ticks",
                )
                return True
        return False

    def _decide(self, f: Facts, previous: MissionState) -> Decision:
        s, mem = self.state, self.mem
        zone = Zone.NONE
        if s in MISSION_LADDER:
            command, zone = VehicleCommand.OFFBOARD, ZONE_OF_STATE[s]
            desired = self._own_desire(f)[0]
        elif s is MissionState.TAKEOFF:
            command = VehicleCommand.HOLD if mem.at_altitude else VehicleCommand.TAKEOFF
            desired = MissionState.PROTECT if mem.at_altitude else MissionState.TAKEOFF
        elif s is MissionState.PREFLIGHT:
            command = VehicleCommand.NONE
            desired = MissionState.TAKEOFF if mem.ready else MissionState.PREFLIGHT
        elif s is MissionState.INTERCEPTED:
            command, desired = VehicleCommand.HOLD, s
        elif s is MissionState.RETURN:
            command, desired = VehicleCommand.RTL, s
        elif s in SAFETY_STATES:
            command, desired = mem.safety_command, s
        else:
            command, desired = VehicleCommand.NONE, s
        if mem.released and command is not VehicleCommand.NONE:
            command = VehicleCommand.RELEASE
        if command is not self._command:
            mem.offboard_seen = False
        self._command = command
        return Decision(
            state=s,
            desired_state=desired,
            zone=zone,
            command=command,
            reason=self._reason,
            failsafe=mem.failsafe if s in SAFETY_STATES else None,
            engagement_authorised=mem.engaged,
            changed=s != previous,
            previous_state=previous,
        )
