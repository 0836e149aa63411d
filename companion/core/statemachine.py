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
  (a) range collapse, then loss: the closest fresh valid range of the two guardians to Target 2 stays at
      or below ``capture_radius_m`` for ``capture_ticks`` consecutive ticks, and then neither sensor
      reports a return for ``capture_ticks`` consecutive ticks. A collapse alone is not enough (a frozen
      or spoofed sensor, or a target that flies on after a near pass, a return above the radius clearing
      the collapse); the service passes only corroborated ranges (``companion.core.interception``); or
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
PILOT_TAKEOVER         the authority rule (below): a reported mode we did   RELEASE   every state where we
                       not command and see confirmed (the pilot's RC,       (stop     command the vehicle
                       a GCS, PX4's own failsafe): stop commanding, never   command-
                       re-enter OFFBOARD (latched until the next `start`)   ing)
WATCHDOG_TRIPPED       the service's setpoint watchdog fired (the loop      HOLD [3]  every state where we
                       missed its deadline); its HOLD is our own doing,     (already  command the vehicle
                       so it is not a takeover                              held)
WATCHDOG_LOST          the watchdog thread is dead (the service's           HOLD      every state where we
                       supervisor checks it every tick)                               command the vehicle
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

Authority (``is_takeover``, the one rule; ``_taken_over`` applies it): in every state in which the service
commands the vehicle (TAKEOFF..RETURN, and ABORT/FAILSAFE while they command something), a mode the
vehicle reports (``Facts.flight_mode``) is a takeover unless it is the mode of the command the service
applies (``Facts.applied_command``: the service's staggered-return HOLD counts), the mode it last
commanded and saw confirmed, or a mode it commanded since (a change asked for, and superseded before
telemetry showed it, is still on its way: INTERCEPTED's HOLD, then RETURN's RTL). The mode reported from
`start` to the last PREFLIGHT tick is the baseline, confirmed until the first command is seen: an RC
switch in Position at boot (POSCTL) is not a takeover. PX4's own HOLD after a completed take-off and our
own watchdog's HOLD are not takeovers; nor is anything while the vehicle is landed and disarmed, nor a
missing report. On a takeover the machine releases the vehicle for the sortie (RELEASE: the service stops
its offboard stream and sends no mode command; ``Decision.takeover_mode`` names the mode). Generated from
``is_takeover`` by ``authority_table()`` ("release": a takeover; "-": the service's own mode; a test keeps
this copy exact)::

    ====================== ======= ======= ======= ========== ======= ================ ======= ========
    state                  POSCTL  ALTCTL  MANUAL  STABILIZED HOLD    RETURN_TO_LAUNCH LAND    OFFBOARD
    ====================== ======= ======= ======= ========== ======= ================ ======= ========
    TAKEOFF, climbing      release release release release    release release          release release
    TAKEOFF, at altitude   release release release release    -       release          release release
    PROTECT                release release release release    release release          release -
    MONITOR                release release release release    release release          release -
    TAKEDOWN               release release release release    release release          release -
    INTERCEPTED            release release release release    -       release          release release
    RETURN                 release release release release    release -                release release
    RETURN, staggered hold release release release release    -       release          release release
    ABORT/FAILSAFE, RTL    release release release release    release -                release release
    ABORT/FAILSAFE, LAND   release release release release    release release          -       release
    ABORT/FAILSAFE, HOLD   release release release release    -       release          release release
    ====================== ======= ======= ======= ========== ======= ================ ======= ========

A pilot who selects the very mode the service commands (HOLD while it holds, RTL while it returns) is not
visible in the reported mode, so it is not a takeover: the vehicle does what the pilot asked for either
way, and a later command of the service (e.g. RTL after the INTERCEPTED hold) still goes out.

Commands: `abort` wins over everything latched in the same tick (`start` and `engage` are then not taken).
A refused `start` (in ABORT or FAILSAFE while flying) changes nothing but the reason text;
``Decision.started`` says when `start` began a sortie, for the service to reset its own sortie state.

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


# The flight mode (MAVSDK's FlightMode name, as telemetry reports it) each command asks PX4 for.
MODE_OF_COMMAND: dict[VehicleCommand, str] = {
    VehicleCommand.TAKEOFF: "TAKEOFF",
    VehicleCommand.HOLD: "HOLD",
    VehicleCommand.OFFBOARD: "OFFBOARD",
    VehicleCommand.LAND: "LAND",
    VehicleCommand.RTL: "RETURN_TO_LAUNCH",
}
# PX4 moves on by itself from TAKEOFF to HOLD at the take-off altitude (navigator's takeoff ends in a loiter)
TAKEOFF_DONE_MODE = "HOLD"
UNKNOWN_MODES = frozenset({"UNKNOWN"})  # MAVSDK's name for a mode it cannot map: no report
# The modes a pilot (RC switch), a GCS or PX4's own failsafes switch to, as the takeover matrix tests them
TAKEOVER_MODES = ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "HOLD", "RETURN_TO_LAUNCH", "LAND")


def is_takeover(
    reported_mode: str | None,
    command: VehicleCommand,
    confirmed_mode: str | None,
    *,
    pending_modes: frozenset[str] = frozenset(),
    watchdog_tripped: bool = False,
    takeoff_altitude_reached: bool = False,
) -> bool:
    """The authority rule: while the service commands the vehicle, a reported mode is a takeover unless
    it is the mode of the current ``command``, the mode last commanded and confirmed (``confirmed_mode``;
    the baseline mode before the first confirmation), a mode commanded since then (``pending_modes``: a
    change asked for and superseded before telemetry showed it is still on its way), PX4's own HOLD
    after a completed take-off, or the HOLD of our own tripped watchdog. No report is no takeover."""
    if reported_mode is None or reported_mode in UNKNOWN_MODES:
        return False
    if reported_mode in (MODE_OF_COMMAND.get(command), confirmed_mode) or reported_mode in pending_modes:
        return False
    if confirmed_mode == MODE_OF_COMMAND[VehicleCommand.TAKEOFF] and reported_mode == TAKEOFF_DONE_MODE:
        return not takeoff_altitude_reached
    return not (watchdog_tripped and reported_mode == MODE_OF_COMMAND[VehicleCommand.HOLD])


class FailsafeReason(Enum):
    WATCHDOG_TRIPPED = "control loop missed its deadline"
    WATCHDOG_LOST = "setpoint watchdog thread not running"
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
    FailsafeReason.WATCHDOG_LOST: VehicleCommand.HOLD,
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
    # the flight mode telemetry reports (MAVSDK FlightMode names: "OFFBOARD", "POSCTL"...); None: no report
    flight_mode: str | None = None
    # the command the service applied on the previous tick (its staggered-return HOLD instead of RTL);
    # None: the machine's own last command
    applied_command: VehicleCommand | None = None
    offboard_active: bool = False  # only when flight_mode is None: the mode is OFFBOARD
    pilot_mode: bool = False  # only when flight_mode is None and not offboard_active: the mode is POSCTL
    watchdog_tripped: bool = False  # the service's setpoint watchdog held the vehicle
    watchdog_alive: bool = True  # the watchdog thread is running (the service's supervisor checks it)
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

    @property
    def reported_mode(self) -> str | None:
        """The mode the vehicle reports (``flight_mode``, else what the two flags say; None: unknown)."""
        if self.flight_mode is not None:
            return self.flight_mode
        if self.offboard_active:
            return MODE_OF_COMMAND[VehicleCommand.OFFBOARD]
        return "POSCTL" if self.pilot_mode else None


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
    started: bool = False  # `start` began a new sortie this tick (the service resets its sortie state)
    takeover_mode: str | None = None  # the mode that took the vehicle from us (latched for the sortie)


@dataclass
class _Memory:
    ready: bool = False  # PREFLIGHT checks passed once (latched until the next start)
    at_altitude: bool = False
    engaged: bool = False
    released: bool = False  # a pilot took over: never command again until the next start
    baseline_mode: str | None = None  # the mode reported when `start` was taken (not a takeover)
    confirmed_mode: str | None = None  # the mode last commanded and seen (the baseline until then)
    pending_modes: frozenset[str] = frozenset()  # modes commanded since, not yet seen
    takeover_mode: str | None = None  # the mode reported at the takeover
    capture_count: int = 0
    loss_count: int = 0
    seen_close: bool = False
    collapsed: bool = False  # the range collapsed (rule a); interception once the target is then lost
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
                self.mem.seen_close = self.mem.collapsed = False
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

    def _commanding(self) -> bool:
        """The states in which the service commands the vehicle (the authority rule applies)."""
        s, mem = self.state, self.mem
        commanding = s in FLYING_STATES or (
            s in SAFETY_STATES and mem.safety_command is not VehicleCommand.NONE
        )
        return commanding and not mem.released

    def _taken_over(self, f: Facts) -> bool:
        """The one authority rule (``is_takeover``), and the bookkeeping of the confirmed mode."""
        mem = self.mem
        reported = f.reported_mode
        if self.state is MissionState.PREFLIGHT or self.state in GROUND_STATES:
            mem.baseline_mode = mem.confirmed_mode = reported  # before we command: the pilot's mode
            return False
        if not self._commanding() or not self._flying(f):
            return False  # not ours to fly, or landed and disarmed: nobody is flying it
        command = f.applied_command if f.applied_command is not None else self._command
        target = MODE_OF_COMMAND.get(command)
        if target is not None:
            mem.pending_modes = mem.pending_modes | {target}
        takeoff_done = (
            mem.confirmed_mode == MODE_OF_COMMAND[VehicleCommand.TAKEOFF]
            and reported == TAKEOFF_DONE_MODE
            and f.takeoff_altitude_reached
        )
        if (reported is not None and reported == target) or takeoff_done:
            mem.confirmed_mode, mem.pending_modes = reported, frozenset()
        if is_takeover(
            reported,
            command,
            mem.confirmed_mode,
            pending_modes=mem.pending_modes,
            watchdog_tripped=f.watchdog_tripped,
            takeoff_altitude_reached=f.takeoff_altitude_reached,
        ):
            mem.takeover_mode = reported
            return True
        return False

    def _vehicle_trigger(self, f: Facts) -> FailsafeReason | None:
        s, cfg = self.state, self.config
        if self._taken_over(f):
            return FailsafeReason.PILOT_TAKEOVER
        if self._commanding() and f.watchdog_tripped:
            return FailsafeReason.WATCHDOG_TRIPPED
        if self._commanding() and not f.watchdog_alive:
            return FailsafeReason.WATCHDOG_LOST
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
        why = reason.value
        if reason is FailsafeReason.PILOT_TAKEOVER:
            mem.released = True
            why = f"{why} (takeover: the vehicle reports {mem.takeover_mode}; released for this sortie)"
        mem.failsafe = reason
        mem.safety_command = command
        mem.engaged = False
        self._enter(MissionState.FAILSAFE, f, f"failsafe: {why} -> {command.value}")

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
        if mem.released:
            why = f"{why} (after a takeover: the vehicle reported {mem.takeover_mode})"
        self._enter(MissionState.ABORT, f, f"{why} -> {command.value}")

    def _start(self, f: Facts) -> None:
        mode = f.reported_mode
        self.mem = _Memory(
            engaged=self.config.engagement_mode == "auto", baseline_mode=mode, confirmed_mode=mode
        )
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
        if not f.watchdog_alive:
            blockers.append("setpoint watchdog not running")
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
        # abort wins over everything latched in the same tick: start and engage are then not taken
        if f.engage and not f.abort and self.engage_allowed():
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
        started = False
        if f.start and f.abort:
            self._reason = f"{self._reason} (`start` refused: `abort` in the same tick)"
        elif f.start and self.state in (MissionState.IDLE, MissionState.LANDED, *SAFETY_STATES):
            if self.state in SAFETY_STATES and self._flying(f):  # refused: nothing else changes
                self._reason = f"{self._reason} (`start` refused: land and disarm first)"
            else:
                self._start(f)
                started = True
        self._advance(f)
        return self._decide(f, previous, started)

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
        if mem.collapsed and agreed in TRACKING_STATES:
            radius_m = self.config.capture_radius_m
            why += f"; range collapsed to <= {radius_m} m: waiting for the target to be lost"
        self._enter(agreed, f, why)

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
            if r > cfg.capture_radius_m:
                mem.collapsed = False  # a near miss: the target flies on
            elif mem.capture_count >= cfg.capture_ticks and not mem.collapsed:
                mem.collapsed = True
            return False
        mem.capture_count = 0
        mem.loss_count = mem.loss_count + 1 if mem.seen_close else 0
        if mem.collapsed and mem.loss_count >= cfg.capture_ticks:
            self._enter(
                MissionState.INTERCEPTED,
                f,
                f"intercepted: range <= {cfg.capture_radius_m} m for {cfg.capture_ticks} ticks, "
                f"then no return for {cfg.capture_ticks} ticks",
            )
            return True
        if mem.loss_count >= cfg.loss_ticks:
            self._enter(
                MissionState.INTERCEPTED,
                f,
                f"intercepted: target lost within {cfg.loss_radius_m} m for {cfg.loss_ticks} ticks",
            )
            return True
        return False

    def _decide(self, f: Facts, previous: MissionState, started: bool = False) -> Decision:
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
            started=started,
            takeover_mode=mem.takeover_mode if mem.released else None,
        )


# (row label, the command the service applies, the mode it has seen confirmed, at take-off altitude)
AUTHORITY_ROWS: tuple[tuple[str, VehicleCommand, bool], ...] = (
    ("TAKEOFF, climbing", VehicleCommand.TAKEOFF, False),
    ("TAKEOFF, at altitude", VehicleCommand.HOLD, True),
    ("PROTECT", VehicleCommand.OFFBOARD, True),
    ("MONITOR", VehicleCommand.OFFBOARD, True),
    ("TAKEDOWN", VehicleCommand.OFFBOARD, True),
    ("INTERCEPTED", VehicleCommand.HOLD, True),
    ("RETURN", VehicleCommand.RTL, True),
    ("RETURN, staggered hold", VehicleCommand.HOLD, True),
    ("ABORT/FAILSAFE, RTL", VehicleCommand.RTL, True),
    ("ABORT/FAILSAFE, LAND", VehicleCommand.LAND, True),
    ("ABORT/FAILSAFE, HOLD", VehicleCommand.HOLD, True),
)
AUTHORITY_COLUMNS = (*TAKEOVER_MODES, "OFFBOARD")


def authority_table() -> str:
    """The (state x reported mode) -> action table of ``is_takeover``, as the module docstring shows it
    (a test checks that the docstring holds exactly this text). "release": a takeover; "-": ours."""
    label_w = max(len(label) for label, _, _ in AUTHORITY_ROWS)
    widths = [max(len(c), len("release")) for c in AUTHORITY_COLUMNS]
    rule = " ".join(["=" * label_w, *("=" * w for w in widths)])
    lines = [
        rule,
        " ".join(
            ["state".ljust(label_w), *(c.ljust(w) for c, w in zip(AUTHORITY_COLUMNS, widths, strict=True))]
        ).rstrip(),
        rule,
    ]
    for label, command, at_altitude in AUTHORITY_ROWS:
        confirmed = MODE_OF_COMMAND[command]
        cells = [
            (
                "release"
                if is_takeover(mode, command, confirmed, takeoff_altitude_reached=at_altitude)
                else "-"
            )
            for mode in AUTHORITY_COLUMNS
        ]
        row = " ".join([label.ljust(label_w), *(c.ljust(w) for c, w in zip(cells, widths, strict=True))])
        lines.append(row.rstrip())
    lines.append(rule)
    return "\n".join(lines)
