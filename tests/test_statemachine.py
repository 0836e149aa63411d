"""Mission state machine: transitions, failsafes from every state, abort, pilot takeover, agreement."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core import statemachine
from companion.core.statemachine import (
    AUTHORITY_COLUMNS,
    AUTHORITY_ROWS,
    FAILSAFE_ACTION,
    MODE_OF_COMMAND,
    TAKEOVER_MODES,
    Decision,
    Facts,
    FailsafeReason,
    MissionState,
    MissionStateMachine,
    PeerView,
    StateMachineConfig,
    VehicleCommand,
    Zone,
    authority_table,
    is_takeover,
)

S = MissionState
DT = 0.02


class Harness:
    """One machine with a world that answers like a healthy vehicle and a peer that mirrors our desire."""

    def __init__(self, config: StateMachineConfig | None = None, mirror_peer: bool = True) -> None:
        self.m = MissionStateMachine(config or StateMachineConfig(intercepted_hold_s=0.1))
        self.mirror_peer = mirror_peer
        self.now = 0.0
        self.world: dict[str, object] = dict(
            autopilot_connected=True,
            autopilot_healthy=True,
            peer_age_s=0.05,
            target1_age_s=0.05,
            range_age_s=0.02,
            peer=PeerView(S.IDLE, S.IDLE),
        )
        self.last: Decision | None = None

    def tick(self, **once: object) -> Decision:
        self.now += DT
        facts = Facts(now_s=self.now, **{**self.world, **once})  # type: ignore[arg-type]
        self.last = self.m.step(facts)
        if self.mirror_peer:
            self.world["peer"] = PeerView(self.last.state, self.last.desired_state, self.last.zone)
        self._physics(self.last)
        return self.last

    def _physics(self, d: Decision) -> None:
        """A vehicle that does what it is told: the commanded mode shows in telemetry the next tick."""
        w = self.world
        if d.command is VehicleCommand.TAKEOFF:
            w.update(armed=True, in_air=True, landed=False, takeoff_altitude_reached=True)
        if d.command in MODE_OF_COMMAND:
            w["flight_mode"] = MODE_OF_COMMAND[d.command]

    def set(self, **changes: object) -> None:
        self.world.update(changes)

    def collapse_then_lose(self, range_m: float = 0.5) -> Decision:
        """Interception by rule (a): the range within the capture radius, then no return, to INTERCEPTED."""
        self.set(closest_range_m=range_m)
        for _ in range(self.m.config.capture_ticks):
            self.tick()
        self.set(closest_range_m=math.nan)
        return self.until(S.INTERCEPTED)

    def until(self, state: MissionState, limit: int = 200, **once: object) -> Decision:
        for _ in range(limit):
            d = self.tick(**once)
            once = {}
            if d.state is state:
                return d
        raise AssertionError(f"never reached {state.name}; at {self.m.state.name}: {self.m.reason}")


def reach(state: MissionState) -> Harness:
    """A harness in ``state`` by the nominal path (or by the event that leads there)."""
    h = Harness()
    if state is S.IDLE:
        h.tick()
        return h
    h.tick(start=True)
    if state is S.PREFLIGHT:
        h.set(peer_age_s=math.inf)  # keeps it waiting
        h.tick()
        return h
    if state is S.ABORT:
        h.until(S.PROTECT)
        h.tick(abort=True)
        return h
    if state is S.FAILSAFE:
        h.until(S.PROTECT)
        h.tick(range_age_s=5.0)
        return h
    if state is S.TAKEOFF:
        h.set(takeoff_altitude_reached=False)
        h.world["peer"] = PeerView(S.PREFLIGHT, S.TAKEOFF)
        h.mirror_peer = False
        h.until(S.TAKEOFF)
        h.mirror_peer = True
        return h
    h.until(S.PROTECT)
    if state is S.PROTECT:
        return h
    h.set(zone=Zone.MONITOR)
    h.until(S.MONITOR)
    if state is S.MONITOR:
        return h
    h.set(zone=Zone.TAKEDOWN)
    h.until(S.TAKEDOWN, engage=True)
    if state is S.TAKEDOWN:
        return h
    h.collapse_then_lose()
    if state is S.INTERCEPTED:
        return h
    h.until(S.RETURN)
    if state is S.RETURN:
        return h
    h.set(armed=False, in_air=False, landed=True, flight_mode="HOLD")
    h.until(S.LANDED)
    return h


def test_nominal_sortie_end_to_end() -> None:
    h = Harness()
    assert h.tick().state is S.IDLE
    d = h.tick(start=True)
    assert d.changed and d.previous_state is S.IDLE
    d = h.until(S.TAKEOFF)
    assert d.command is VehicleCommand.TAKEOFF
    d = h.until(S.PROTECT)
    assert (d.command, d.zone) == (VehicleCommand.OFFBOARD, Zone.PROTECT)
    h.set(zone=Zone.MONITOR)
    assert h.until(S.MONITOR).zone is Zone.MONITOR
    h.set(zone=Zone.TAKEDOWN)
    for _ in range(20):
        d = h.tick()
        assert d.state is S.MONITOR and d.command is VehicleCommand.OFFBOARD
    assert "engagement not authorised" in d.reason and not d.engagement_authorised
    d = h.until(S.TAKEDOWN, engage=True)
    assert d.zone is Zone.TAKEDOWN and d.engagement_authorised
    h.set(closest_range_m=1.0)
    for k in range(3 * h.m.config.capture_ticks):  # a collapse alone is not an interception
        d = h.tick()
        assert d.state is S.TAKEDOWN, d.reason
        assert k + 1 < h.m.config.capture_ticks or "waiting for the target to be lost" in d.reason, d.reason
    h.set(closest_range_m=math.nan)
    d = h.until(S.INTERCEPTED)
    assert d.command is VehicleCommand.HOLD and "range <=" in d.reason and "then no return" in d.reason
    d = h.until(S.RETURN)
    assert d.command is VehicleCommand.RTL
    h.set(armed=False, in_air=False, landed=True)
    d = h.until(S.LANDED)
    assert d.command is VehicleCommand.NONE
    assert h.until(S.PREFLIGHT, start=True).state is S.PREFLIGHT  # a new sortie


def test_zone_de_escalation_follows_the_core() -> None:
    h = reach(S.TAKEDOWN)
    h.set(zone=Zone.MONITOR)
    assert h.until(S.MONITOR, limit=3).zone is Zone.MONITOR
    h.set(zone=Zone.PROTECT)
    assert h.until(S.PROTECT, limit=3).zone is Zone.PROTECT
    h.set(zone=Zone.NONE)
    assert h.tick().state is S.PROTECT


def test_preflight_lists_what_it_waits_for_and_times_out() -> None:
    h = Harness(StateMachineConfig(preflight_timeout_s=1.0))
    h.set(peer_age_s=math.inf, range_age_s=math.inf, autopilot_healthy=False)
    d = h.tick(start=True)
    assert d.state is S.PREFLIGHT and d.command is VehicleCommand.NONE
    for text in ("peer link down", "range feed not live", "autopilot not healthy"):
        assert text in d.reason
    d = h.until(S.IDLE)
    assert "preflight timed out" in d.reason


def test_takeoff_needs_both_ready_and_readiness_is_latched() -> None:
    h = Harness(mirror_peer=False)
    h.tick(start=True)
    d = h.tick()
    assert d.state is S.PREFLIGHT and d.desired_state is S.TAKEOFF and "waiting for the peer" in d.reason
    h.set(target1_age_s=math.inf)  # a flicker after readiness does not withdraw it
    assert h.tick().desired_state is S.TAKEOFF
    h.set(peer=PeerView(S.PREFLIGHT, S.TAKEOFF), target1_age_s=0.05)
    assert h.tick().state is S.TAKEOFF


def test_protect_needs_both_at_altitude() -> None:
    h = reach(S.TAKEOFF)
    h.mirror_peer = False
    h.set(peer=PeerView(S.TAKEOFF, S.TAKEOFF), takeoff_altitude_reached=True)
    d = h.tick()
    assert d.state is S.TAKEOFF and d.command is VehicleCommand.HOLD and d.desired_state is S.PROTECT
    h.set(peer=PeerView(S.TAKEOFF, S.PROTECT))
    assert h.tick().state is S.PROTECT


def test_takedown_needs_the_peer_to_want_it_too() -> None:
    h = reach(S.MONITOR)
    h.mirror_peer = False
    h.set(zone=Zone.TAKEDOWN, peer=PeerView(S.MONITOR, S.MONITOR, Zone.MONITOR))
    d = h.tick(engage=True)
    assert d.state is S.MONITOR and d.desired_state is S.TAKEDOWN and "waiting for the peer" in d.reason
    h.set(peer=PeerView(S.MONITOR, S.TAKEDOWN, Zone.MONITOR))
    assert h.tick().state is S.TAKEDOWN


def test_auto_engagement_mode_needs_no_operator() -> None:
    h = Harness(StateMachineConfig(engagement_mode="auto"))
    h.tick(start=True)
    h.until(S.PROTECT)
    h.set(zone=Zone.TAKEDOWN)
    assert h.until(S.TAKEDOWN).engagement_authorised


def test_interception_by_loss_after_takedown() -> None:
    h = reach(S.TAKEDOWN)
    h.set(closest_range_m=3.0)  # close, but outside the capture radius
    for _ in range(10):
        assert h.tick().state is S.TAKEDOWN
    h.set(closest_range_m=math.nan)  # the feed is alive but there is no return any more
    ticks = 0
    while h.tick().state is S.TAKEDOWN:
        ticks += 1
        assert ticks < 100
    assert h.m.state is S.INTERCEPTED and "target lost" in h.m.reason
    assert ticks + 1 == StateMachineConfig().loss_ticks


def test_contact_while_moving_onto_the_monitor_orbit_is_an_interception() -> None:
    h = reach(S.MONITOR)
    cfg = StateMachineConfig()
    h.set(closest_range_m=0.9 * cfg.loss_radius_m)  # last range before a guardian hit it in transit
    assert h.tick().state is S.MONITOR
    h.set(closest_range_m=math.nan)  # and it is gone
    ticks = 0
    while h.tick().state is S.MONITOR:
        ticks += 1
        assert ticks < 100
    assert h.m.state is S.INTERCEPTED and "target lost" in h.m.reason


def test_losing_a_far_target_in_monitor_is_not_an_interception() -> None:
    h = reach(S.MONITOR)
    cfg = StateMachineConfig()
    h.set(closest_range_m=2.0 * cfg.loss_radius_m)  # last seen far away
    assert h.tick().state is S.MONITOR
    h.set(closest_range_m=math.nan)  # e.g. both sensors drop out
    for _ in range(3 * cfg.loss_ticks):
        assert h.tick().state is S.MONITOR


def test_no_interception_from_a_brief_dip_or_a_far_loss() -> None:
    h = reach(S.TAKEDOWN)
    cfg = StateMachineConfig()
    for _ in range(5):
        for _ in range(cfg.capture_ticks - 1):
            assert h.tick(closest_range_m=1.0).state is S.TAKEDOWN
        assert h.tick(closest_range_m=10.0).state is S.TAKEDOWN
    h.set(closest_range_m=math.nan)  # last seen 10 m away: losing it then is not an interception
    for _ in range(3 * cfg.loss_ticks):
        assert h.tick().state is S.TAKEDOWN


def test_a_range_collapse_that_is_never_followed_by_a_loss_is_not_an_interception() -> None:
    """Issue 15: interception needs the target lost afterwards (a frozen sensor, a target still flying)."""
    h = reach(S.TAKEDOWN)
    cfg = StateMachineConfig()
    for _ in range(10 * cfg.loss_ticks):
        assert h.tick(closest_range_m=0.5).state is S.TAKEDOWN
    assert "waiting for the target to be lost" in h.m.reason
    for _ in range(cfg.capture_ticks - 1):  # a dropout shorter than the confirmation
        assert h.tick(closest_range_m=math.nan).state is S.TAKEDOWN
    assert h.tick(closest_range_m=0.5).state is S.TAKEDOWN


def test_a_near_pass_clears_the_collapse() -> None:
    """The range collapses, then grows again: the target flew on; losing it later, far away, is not a hit."""
    h = reach(S.TAKEDOWN)
    cfg = StateMachineConfig()
    for _ in range(2 * cfg.capture_ticks):
        h.tick(closest_range_m=0.5)
    assert h.tick(closest_range_m=2.0 * cfg.loss_radius_m).state is S.TAKEDOWN
    assert "waiting for the target" not in h.m.reason
    for _ in range(3 * cfg.loss_ticks):
        assert h.tick(closest_range_m=math.nan).state is S.TAKEDOWN


def test_dead_range_feed_in_takedown_is_a_failsafe_not_an_interception() -> None:
    h = reach(S.TAKEDOWN)
    h.set(closest_range_m=1.0, range_age_s=2.0)
    d = h.tick()
    assert d.state is S.FAILSAFE and d.failsafe is FailsafeReason.RANGE_LOST


FAILSAFE_FACTS: dict[FailsafeReason, dict[str, object]] = {
    FailsafeReason.AUTOPILOT_LINK_LOST: dict(autopilot_connected=False),
    FailsafeReason.BATTERY_CRITICAL: dict(battery_fraction=0.1),
    FailsafeReason.GEOFENCE_BREACH: dict(inside_geofence=False),
    FailsafeReason.LOW_BATTERY: dict(battery_fraction=0.25),
    FailsafeReason.ESTIMATOR_DIVERGED: dict(estimator_ok=False),
    FailsafeReason.RANGE_LOST: dict(range_age_s=0.8),
    FailsafeReason.RANGE_IMPLAUSIBLE: dict(range_plausible=False),
    FailsafeReason.TARGET1_LOST: dict(target1_age_s=1.5),
    FailsafeReason.PEER_LOST: dict(peer_age_s=0.7),
    FailsafeReason.PEER_FAILSAFE: dict(peer=PeerView(S.FAILSAFE, S.FAILSAFE)),
    FailsafeReason.PILOT_TAKEOVER: dict(flight_mode="POSCTL"),
    FailsafeReason.WATCHDOG_TRIPPED: dict(watchdog_tripped=True),
    FailsafeReason.WATCHDOG_LOST: dict(watchdog_alive=False),
}


def test_watchdog_hold_is_not_taken_for_a_pilot_takeover() -> None:
    h = reach(S.PROTECT)
    h.tick()
    d = h.tick(flight_mode="HOLD", watchdog_tripped=True)  # our watchdog left OFFBOARD, not a pilot
    assert (d.state, d.failsafe) == (S.FAILSAFE, FailsafeReason.WATCHDOG_TRIPPED)
    assert d.command is VehicleCommand.HOLD
    d = h.tick(flight_mode="HOLD", watchdog_tripped=True, abort=True)
    assert d.state is S.ABORT and d.command is VehicleCommand.RTL  # the operator can still bring it home


def test_every_failsafe_reason_has_a_test_case() -> None:
    assert set(FAILSAFE_FACTS) == set(FailsafeReason)


@pytest.mark.parametrize("reason", list(FailsafeReason), ids=lambda r: r.name)
@pytest.mark.parametrize("state", [S.TAKEOFF, S.PROTECT, S.MONITOR, S.TAKEDOWN], ids=lambda s: s.name)
def test_each_failsafe_in_each_mission_state(reason: FailsafeReason, state: MissionState) -> None:
    h = reach(state)
    h.mirror_peer = reason is not FailsafeReason.PEER_FAILSAFE
    h.set(**FAILSAFE_FACTS[reason])
    d = h.tick()
    assert (d.state, d.failsafe) == (S.FAILSAFE, reason), d.reason
    assert d.command is FAILSAFE_ACTION[reason]
    assert reason.value in d.reason and not d.engagement_authorised
    for _ in range(5):  # latched, even when the cause clears
        h.set(**{k: v for k, v in Harness().world.items() if k in FAILSAFE_FACTS[reason]})
        d = h.tick(battery_fraction=1.0, inside_geofence=True, estimator_ok=True)
        assert d.state is S.FAILSAFE and d.command is FAILSAFE_ACTION[reason]


# For every state, a trigger that reaches FAILSAFE from it (ground states: only with the vehicle armed).
TRIGGER_FROM: dict[MissionState, dict[str, object]] = {
    S.IDLE: dict(armed=True, battery_fraction=0.2),
    S.PREFLIGHT: dict(armed=True, battery_fraction=0.1),
    S.TAKEOFF: dict(peer_age_s=5.0),
    S.PROTECT: dict(target1_age_s=5.0),
    S.MONITOR: dict(estimator_ok=False),
    S.TAKEDOWN: dict(range_plausible=False),
    S.INTERCEPTED: dict(inside_geofence=False),
    S.RETURN: dict(battery_fraction=0.1),  # LAND is more severe than RTL
    S.LANDED: dict(armed=True, battery_fraction=0.1),
    S.ABORT: dict(battery_fraction=0.1),  # LAND is more severe than the abort's RTL
    S.FAILSAFE: dict(battery_fraction=0.1),  # RANGE_LOST's RTL upgraded to LAND
}


@pytest.mark.parametrize("state", list(MissionState), ids=lambda s: s.name)
def test_failsafe_reachable_from_every_state(state: MissionState) -> None:
    h = reach(state)
    assert h.m.state is state
    if state is S.ABORT:  # a peer still in ABORT would pull us back into ABORT (keeping the LAND)
        h.mirror_peer = False
        h.set(peer=PeerView(S.PROTECT, S.PROTECT))
    h.set(**TRIGGER_FROM[state])
    d = h.tick()
    assert d.state is S.FAILSAFE, d.reason
    if state in (S.IDLE, S.PREFLIGHT, S.LANDED):
        assert d.command is VehicleCommand.LAND or d.command is VehicleCommand.RTL  # armed: it may fly
    if state in (S.ABORT, S.FAILSAFE):
        assert (d.failsafe, d.command) == (FailsafeReason.BATTERY_CRITICAL, VehicleCommand.LAND)


def test_peer_abort_pulls_a_failsafe_into_abort_keeping_the_more_severe_action() -> None:
    h = reach(S.ABORT)  # the mirrored peer is in ABORT too
    d = h.tick(battery_fraction=0.1)
    assert (d.state, d.failsafe, d.command) == (S.ABORT, FailsafeReason.BATTERY_CRITICAL, VehicleCommand.LAND)
    assert h.tick(battery_fraction=0.1).command is VehicleCommand.LAND


def test_returning_vehicle_ignores_failsafes_no_safer_than_rtl() -> None:
    h = reach(S.RETURN)
    for facts in (dict(battery_fraction=0.25), dict(autopilot_connected=False), dict(inside_geofence=False)):
        d = h.tick(**facts)
        assert (d.state, d.command) == (S.RETURN, VehicleCommand.RTL), facts
    d = h.tick(flight_mode="POSCTL")
    assert (d.state, d.command) == (S.FAILSAFE, VehicleCommand.RELEASE)


def test_failsafe_on_the_ground_commands_nothing() -> None:
    h = reach(S.TAKEOFF)
    h.set(armed=False, in_air=False, landed=True, peer_age_s=5.0)
    d = h.tick()
    assert (d.state, d.command) == (S.FAILSAFE, VehicleCommand.NONE)


@pytest.mark.parametrize("state", list(MissionState), ids=lambda s: s.name)
def test_abort_from_every_state_is_idempotent(state: MissionState) -> None:
    h = reach(state)
    d1 = h.tick(abort=True)
    assert d1.state is S.ABORT
    expected = VehicleCommand.RTL if h.m._flying(Facts(now_s=0, **h.world)) else VehicleCommand.NONE  # type: ignore[arg-type]
    if state is S.FAILSAFE:  # RANGE_LOST's RTL
        expected = VehicleCommand.RTL
    assert d1.command is expected
    for _ in range(3):
        d = h.tick(abort=True)
        assert (d.state, d.command, d.changed) == (S.ABORT, d1.command, False)


def test_abort_keeps_a_land_failsafe_and_start_needs_the_ground() -> None:
    h = reach(S.PROTECT)
    h.set(battery_fraction=0.1)
    assert h.tick().command is VehicleCommand.LAND
    d = h.tick(abort=True)
    assert (d.state, d.command) == (S.ABORT, VehicleCommand.LAND)
    d = h.tick(start=True)
    assert d.state is S.ABORT and "refused" in d.reason
    h.set(armed=False, in_air=False, landed=True, battery_fraction=1.0)
    d = h.tick()
    assert "landed and disarmed" in d.reason and d.command is VehicleCommand.NONE
    assert h.tick(start=True).state is S.PREFLIGHT


def test_pilot_takeover_when_mode_leaves_offboard() -> None:
    h = reach(S.MONITOR)
    for _ in range(3):
        assert h.tick().command is VehicleCommand.OFFBOARD
    h.set(flight_mode="HOLD")  # mode changed under us: the pilot (or PX4) switched
    h._physics = lambda d: None  # type: ignore[method-assign]  # the world no longer follows our commands
    d = h.tick()
    assert (d.state, d.failsafe, d.command) == (
        S.FAILSAFE,
        FailsafeReason.PILOT_TAKEOVER,
        VehicleCommand.RELEASE,
    )
    h.set(flight_mode="OFFBOARD", zone=Zone.PROTECT)
    for _ in range(10):  # never take it back, whatever happens
        assert h.tick().command is VehicleCommand.RELEASE
    d = h.tick(abort=True)
    assert (d.state, d.command) == (S.ABORT, VehicleCommand.RELEASE)
    assert h.tick(battery_fraction=0.05).command is VehicleCommand.RELEASE


def test_offboard_not_yet_active_is_not_a_takeover() -> None:
    h = reach(S.TAKEOFF)
    h.tick()  # the vehicle reports TAKEOFF (confirmed), then PX4's own HOLD at altitude
    h._physics = lambda d: None  # type: ignore[method-assign]  # OFFBOARD takes a while to show in telemetry
    h.set(takeoff_altitude_reached=True, flight_mode="HOLD")
    for _ in range(10):
        d = h.tick()
    assert d.state is S.PROTECT and d.command is VehicleCommand.OFFBOARD


def test_peer_abort_and_peer_interception_are_followed() -> None:
    h = reach(S.MONITOR)
    h.mirror_peer = False
    d = h.tick(peer=PeerView(S.ABORT, S.ABORT))
    assert d.state is S.ABORT and "peer aborted" in d.reason
    h = reach(S.TAKEDOWN)
    h.mirror_peer = False
    h.set(peer=PeerView(S.INTERCEPTED, S.INTERCEPTED))
    assert h.tick().state is S.INTERCEPTED
    h.set(peer=PeerView(S.RETURN, S.RETURN))
    assert h.tick().state is S.RETURN


def test_peer_on_the_ground_during_the_mission_is_a_failsafe() -> None:
    h = reach(S.PROTECT)
    h.mirror_peer = False
    d = h.tick(peer=PeerView(S.IDLE, S.IDLE))
    assert d.failsafe is FailsafeReason.PEER_FAILSAFE


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("engagement_mode", "sometimes", "engagement_mode"),
        ("peer_timeout_s", 0.0, "peer_timeout_s"),
        ("capture_ticks", 0, "capture_ticks"),
        ("critical_battery_fraction", 0.5, "critical_battery_fraction"),
        ("abort_action", VehicleCommand.OFFBOARD, "abort_action"),
        ("after_interception", "land", "after_interception"),
        ("mission_duration_s", 0.0, "mission_duration_s"),
    ],
)
def test_bad_config_names_the_field(field: str, value: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StateMachineConfig(**{field: value})  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------
# Agreement: two machines exchanging their PeerView every link period never disagree for longer than
# one link period (plus one control tick), when the inputs change at most once per three link periods.

LINK_S = 0.1


def simulate(script: list[tuple[int, str]], after_interception: str = "return") -> list[tuple[S, S]]:
    """Run both guardians at 50 Hz; ``script`` holds (side, event), one every 3 link periods.

    Every input change is an event, the take-off altitude being reached ("alt") included.
    """
    config = StateMachineConfig(intercepted_hold_s=0.5, after_interception=after_interception)
    machines = [MissionStateMachine(config) for _ in range(2)]
    worlds = [
        dict(peer_age_s=0.0, target1_age_s=0.05, range_age_s=0.02, zone=Zone.PROTECT, autopilot_healthy=False)
        for _ in range(2)
    ]
    shared = [PeerView(S.IDLE, S.IDLE), PeerView(S.IDLE, S.IDLE)]
    inbox = [PeerView(S.IDLE, S.IDLE), PeerView(S.IDLE, S.IDLE)]
    phases = (0, 2)  # the two link senders are not in phase
    period_ticks = round(LINK_S / DT)
    trace: list[tuple[S, S]] = []
    events_at = {round(30 + i * 3 * period_ticks): e for i, e in enumerate(script)}
    for k in range(len(script) * 3 * period_ticks + 200):
        once: list[dict[str, object]] = [dict(start=k == 1), dict(start=k == 3)]
        for side in _sides(events_at.get(k)):
            event = events_at[k][1]
            w = worlds[side]
            if event.startswith("zone"):
                w["zone"] = Zone(int(event[-1]))
            elif event == "ready":
                w["autopilot_healthy"] = True
            elif event == "range_lost":
                w["range_age_s"] = 9.0
            elif event == "alt":
                w["takeoff_altitude_reached"] = True
            elif event == "capture":
                w["closest_range_m"] = 0.5
            elif event == "clear":
                w["closest_range_m"] = math.nan
            else:
                once[side][event] = True  # engage / abort
        for i in (0, 1):
            w = worlds[i]
            d = machines[i].step(Facts(now_s=k * DT, peer=inbox[i], **w, **once[i]))  # type: ignore[arg-type]
            if d.command is VehicleCommand.TAKEOFF:
                w.update(armed=True, in_air=True, landed=False)
            if d.command is VehicleCommand.OFFBOARD:
                w["offboard_active"] = True
            shared[i] = PeerView(d.state, d.desired_state, d.zone)
        for i in (0, 1):
            if (k - phases[i]) % period_ticks == 0:
                inbox[1 - i] = shared[i]  # a PEER_STATE datagram, delivered within the tick
        trace.append((machines[0].state, machines[1].state))
    return trace


def _sides(event: tuple[int, str] | None) -> tuple[int, ...]:
    if event is None:
        return ()
    return (0, 1) if event[0] == 2 else (event[0],)


def longest_disagreement_s(trace: list[tuple[S, S]]) -> float:
    longest = run = 0
    both_started = False
    for a, b in trace:
        both_started = both_started or (a is not S.IDLE and b is not S.IDLE)
        if not both_started or S.LANDED in (a, b):
            continue
        run = run + 1 if a != b else 0
        longest = max(longest, run)
    return longest * DT


MISSION_EVENTS = ["zone0", "zone1", "zone2", "zone3", "engage", "capture"]
SAFETY_EVENTS = ["abort", "range_lost"]


@st.composite
def scripts(draw: st.DrawFn) -> list[tuple[int, str]]:
    """Both ready and at altitude (in any order), zone changes and engagements, maybe one safety event."""
    side = st.integers(0, 1)
    prefix = draw(st.permutations([(0, "ready"), (1, "ready"), (0, "alt"), (1, "alt")]))
    # side 2: both at once (both cores see the same estimate), so the deeper states are reached often
    body = draw(
        st.lists(st.tuples(st.integers(0, 2), st.sampled_from(MISSION_EVENTS)), min_size=2, max_size=16)
    )
    if draw(st.booleans()):
        body.insert(draw(st.integers(0, len(body))), (draw(side), draw(st.sampled_from(SAFETY_EVENTS))))
    return list(prefix) + body


@settings(max_examples=150, deadline=None)
@given(scripts())
def test_two_guardians_never_disagree_longer_than_one_link_period(script: list[tuple[int, str]]) -> None:
    trace = simulate(script)
    assert longest_disagreement_s(trace) <= LINK_S + DT + 1e-9


@settings(max_examples=100, deadline=None)
@given(scripts(), st.lists(st.sampled_from(["capture", "clear", "zone3", "engage"]), max_size=6))
def test_agreement_bound_holds_when_protecting_again_after_interceptions(
    script: list[tuple[int, str]], more: list[str]
) -> None:
    """after_interception = "protect": INTERCEPTED -> PROTECT and the next engagement stay in step."""
    trace = simulate(script + [(2, e) for e in more], after_interception="protect")
    assert longest_disagreement_s(trace) <= LINK_S + DT + 1e-9


def test_agreement_scenario_reaches_takedown_together() -> None:
    script = [
        (0, "ready"),
        (1, "ready"),
        (1, "alt"),
        (0, "alt"),
        (0, "zone2"),
        (1, "zone2"),
        (0, "zone3"),
        (1, "zone3"),
        (0, "engage"),
        (1, "engage"),
        (1, "zone2"),
        (1, "zone3"),
        (0, "abort"),
    ]
    trace = simulate(script)
    states = {a for a, _ in trace} | {b for _, b in trace}
    assert {S.TAKEOFF, S.PROTECT, S.MONITOR, S.TAKEDOWN, S.ABORT} <= states
    assert trace[-1] == (S.ABORT, S.ABORT)
    assert longest_disagreement_s(trace) <= LINK_S + DT + 1e-9


def test_decision_is_a_plain_dataclass() -> None:
    d = reach(S.PROTECT).last
    assert d is not None and dataclasses.asdict(d)["state"] is S.PROTECT


# ----------------------------------------------------------------------------------------------------
# after_interception = "protect": back to PROTECT after each interception; the mission ends at its duration.

HOLD_S = 0.1


def protecting(mode: str = "auto", duration_s: float = math.inf) -> Harness:
    """A protect-mode harness in TAKEDOWN (Target 2 in Ω3), engagement by ``mode``."""
    h = Harness(
        StateMachineConfig(
            intercepted_hold_s=HOLD_S,
            engagement_mode=mode,
            after_interception="protect",
            mission_duration_s=duration_s,
        )
    )
    h.tick(start=True)
    h.until(S.PROTECT)
    h.set(zone=Zone.TAKEDOWN)
    h.until(S.TAKEDOWN, engage=mode == "operator")
    return h


def intercept(h: Harness) -> Decision:
    """Range collapse in TAKEDOWN, then no return -> INTERCEPTED; Target 2 has fallen (no zone)."""
    d = h.collapse_then_lose()
    h.set(zone=Zone.NONE)
    return d


def test_protect_mode_goes_back_to_protect_after_the_hold_and_engages_again() -> None:
    h = protecting()
    entered = intercept(h)
    assert entered.command is VehicleCommand.HOLD and h.m.interceptions == 1
    held_from = h.now
    d = h.until(S.PROTECT)
    assert h.now - held_from >= HOLD_S - 1e-9
    assert (d.command, d.zone, d.previous_state) == (VehicleCommand.OFFBOARD, Zone.PROTECT, S.INTERCEPTED)
    assert "protecting Target 1 again" in d.reason
    for _ in range(50):  # no next target yet: stays protecting, never returns
        assert h.tick().state is S.PROTECT
    h.set(zone=Zone.MONITOR)  # the next Target 2
    h.until(S.MONITOR)
    h.set(zone=Zone.TAKEDOWN)
    assert h.until(S.TAKEDOWN).engagement_authorised  # auto mode: no operator needed
    intercept(h)
    assert h.until(S.PROTECT).state is S.PROTECT and h.m.interceptions == 2


def test_return_mode_is_unchanged_by_default() -> None:
    h = reach(S.TAKEDOWN)  # StateMachineConfig() defaults: after_interception = "return"
    intercept(h)
    d = h.until(S.RETURN, limit=20)
    assert d.command is VehicleCommand.RTL and d.reason == "interception confirmed: returning"


def test_protect_mode_needs_a_new_engage_for_the_next_target() -> None:
    h = protecting(mode="operator")
    intercept(h)
    d = h.until(S.PROTECT)
    assert not d.engagement_authorised
    h.set(zone=Zone.TAKEDOWN)
    for _ in range(30):
        d = h.tick()
    assert d.state is S.MONITOR and "engagement not authorised" in d.reason
    assert h.until(S.TAKEDOWN, engage=True).engagement_authorised


def test_a_peer_still_holding_our_interception_is_not_a_new_one() -> None:
    h = protecting()
    intercept(h)
    h.mirror_peer = False
    h.set(peer=PeerView(S.INTERCEPTED, S.INTERCEPTED))  # the peer entered a link period after us
    assert h.until(S.PROTECT).state is S.PROTECT
    for _ in range(5):
        assert h.tick().state is S.PROTECT  # still its (our) interception: ignored
    h.set(peer=PeerView(S.PROTECT, S.PROTECT, Zone.PROTECT))
    assert h.tick().state is S.PROTECT
    h.set(peer=PeerView(S.INTERCEPTED, S.INTERCEPTED))  # seen out of it, now in again: a new one
    d = h.tick()
    assert d.state is S.INTERCEPTED and "peer reports interception" in d.reason


def test_peer_interception_while_we_track_is_followed_in_protect_mode() -> None:
    h = protecting()
    h.mirror_peer = False
    h.set(peer=PeerView(S.INTERCEPTED, S.INTERCEPTED))
    assert h.tick().state is S.INTERCEPTED
    assert h.until(S.PROTECT).state is S.PROTECT


def test_protect_mode_returns_when_the_duration_is_up_and_no_target_is_tracked() -> None:
    h = protecting(duration_s=1.0)  # PROTECT was entered a few ticks ago; now in TAKEDOWN
    while h.now < 2.0:  # time is up, but a target is being taken down: carry on
        assert h.tick().state is S.TAKEDOWN
    intercept(h)
    d = h.until(S.RETURN, limit=20)  # the hold ends with the time up: return, not protect
    assert d.command is VehicleCommand.RTL and "mission time is up" in d.reason
    h.set(armed=False, in_air=False, landed=True)
    assert h.until(S.LANDED).command is VehicleCommand.NONE


def test_protect_mode_returns_from_protect_at_the_duration() -> None:
    h = Harness(StateMachineConfig(after_interception="protect", mission_duration_s=1.0))
    h.tick(start=True)
    h.until(S.PROTECT)
    protect_from = h.now
    d = h.until(S.RETURN, limit=100)
    assert h.now - protect_from >= 1.0 - 1e-9
    assert d.command is VehicleCommand.RTL and "mission time is up" in d.reason


def test_protect_mode_follows_a_returning_peer() -> None:
    h = Harness(StateMachineConfig(after_interception="protect"))
    h.tick(start=True)
    h.until(S.PROTECT)
    h.mirror_peer = False
    d = h.tick(peer=PeerView(S.RETURN, S.RETURN))
    assert d.state is S.RETURN and "peer is returning" in d.reason


def test_agreement_scenario_protects_again_after_each_interception_together() -> None:
    engage = [(0, "ready"), (1, "ready"), (0, "alt"), (1, "alt"), (2, "zone3"), (0, "engage"), (1, "engage")]
    again = [(2, "capture"), (2, "clear"), (2, "zone1"), (2, "zone3"), (2, "engage")]  # a new `engage`
    trace = simulate(engage + again + again, after_interception="protect")
    entries = [sum(1 for k in range(1, len(trace)) if trace[k][i] is S.INTERCEPTED
                   and trace[k - 1][i] is not S.INTERCEPTED) for i in (0, 1)]  # fmt: skip
    assert entries == [2, 2]
    assert trace[-1] == (S.TAKEDOWN, S.TAKEDOWN)
    assert longest_disagreement_s(trace) <= LINK_S + DT + 1e-9


# ---- authority: the takeover matrix, the baseline mode, commands ---------------------------------------
MATRIX_STATES = (
    "TAKEOFF",
    "PROTECT",
    "MONITOR",
    "TAKEDOWN",
    "INTERCEPTED",
    "RETURN",
    "STAGGERED_HOLD",
    "ABORT_RTL",
)


def _obeying_modes_only(h: Harness) -> None:
    """The vehicle follows mode commands but stays below the take-off altitude (a climbing TAKEOFF)."""

    def physics(d: Decision) -> None:
        if d.command is VehicleCommand.TAKEOFF:
            h.world.update(armed=True, in_air=True, landed=False)
        if d.command in MODE_OF_COMMAND:
            h.world["flight_mode"] = MODE_OF_COMMAND[d.command]

    h._physics = physics  # type: ignore[method-assign]


def reach_cell(name: str) -> tuple[Harness, dict[str, object]]:
    """A harness flying in the matrix state ``name`` with its mode confirmed; the facts every tick needs."""
    extra: dict[str, object] = {}
    if name == "TAKEOFF":
        h = reach(S.TAKEOFF)
        h.set(takeoff_altitude_reached=False)
        h.m.mem.at_altitude = False
        _obeying_modes_only(h)
    elif name == "STAGGERED_HOLD":  # RETURN, while the service holds drone 1 before its RTL
        h = reach(S.RETURN)
        extra = dict(applied_command=VehicleCommand.HOLD)
        h.set(flight_mode="HOLD")
        h._physics = lambda d: None  # type: ignore[method-assign]  # the service's HOLD, not the RTL
    elif name == "ABORT_RTL":
        h = reach(S.ABORT)
    else:
        h = reach(S[name])
    for _ in range(2):  # the commanded mode shows in telemetry and is confirmed
        h.tick(**extra)
    expected_state = S.ABORT if name == "ABORT_RTL" else S.RETURN if name == "STAGGERED_HOLD" else S[name]
    assert h.m.state is expected_state, h.m.reason
    return h, extra


@pytest.mark.parametrize("mode", TAKEOVER_MODES)
@pytest.mark.parametrize("name", MATRIX_STATES)
def test_takeover_matrix(name: str, mode: str) -> None:
    h, extra = reach_cell(name)
    before = h.last
    assert before is not None
    commanded = VehicleCommand.HOLD if name == "STAGGERED_HOLD" else before.command
    h._physics = lambda d: None  # type: ignore[method-assign]  # the vehicle is no longer ours
    h.set(flight_mode=mode)
    d = h.tick(**extra)
    if mode == MODE_OF_COMMAND.get(commanded):  # the very mode we command: no takeover to see
        assert (d.state, d.command) == (before.state, before.command), d.reason
        return
    # in ABORT the peer's ABORT keeps us there: released all the same
    assert d.state in (S.FAILSAFE, S.ABORT), d.reason
    assert (d.failsafe, d.command) == (FailsafeReason.PILOT_TAKEOVER, VehicleCommand.RELEASE)
    assert d.takeover_mode == mode and "takeover" in d.reason and mode in d.reason
    for facts in (dict(zone=Zone.TAKEDOWN), dict(flight_mode="OFFBOARD"), dict(battery_fraction=0.05)):
        assert h.tick(**facts, **extra).command is VehicleCommand.RELEASE  # never commands again
    assert h.tick(abort=True).command is VehicleCommand.RELEASE


def test_authority_table_in_the_docstring_is_generated_from_the_rule() -> None:
    doc = "\n".join(line[4:] for line in (statemachine.__doc__ or "").splitlines())
    assert authority_table() in doc


def test_the_table_is_the_rule() -> None:
    rows = authority_table().splitlines()[3:-1]
    assert len(rows) == len(AUTHORITY_ROWS)
    for row, (label, command, at_altitude) in zip(rows, AUTHORITY_ROWS, strict=True):
        cells = row[len(label) :].split()
        for cell, mode in zip(cells, AUTHORITY_COLUMNS, strict=True):
            takeover = is_takeover(
                mode, command, MODE_OF_COMMAND[command], takeoff_altitude_reached=at_altitude
            )
            assert cell == ("release" if takeover else "-"), (label, mode)


def test_rc_switch_in_position_at_boot_is_the_baseline() -> None:
    h = Harness()
    h.set(flight_mode="POSCTL")  # PX4 applies the RC switch position at boot
    h._physics = lambda d: None  # type: ignore[method-assign]
    h.tick()
    h.tick(start=True)
    d = h.until(S.TAKEOFF)
    for _ in range(5):  # PX4 is slow to show TAKEOFF: still the baseline, not a takeover
        d = h.tick()
        assert d.state is S.TAKEOFF and d.command is VehicleCommand.TAKEOFF, d.reason
    h.set(flight_mode="TAKEOFF", armed=True, in_air=True, landed=False)
    h.tick()
    h.set(flight_mode="HOLD", takeoff_altitude_reached=True)  # PX4's own HOLD at the altitude
    d = h.until(S.PROTECT)
    assert d.command is VehicleCommand.OFFBOARD
    h.set(flight_mode="OFFBOARD")
    for _ in range(3):
        assert h.tick().state is S.PROTECT
    d = h.tick(flight_mode="POSCTL")  # once we fly, the same POSCTL is the pilot's takeover
    assert (d.failsafe, d.command) == (FailsafeReason.PILOT_TAKEOVER, VehicleCommand.RELEASE)


def test_baseline_follows_the_switch_on_the_ground_until_takeoff() -> None:
    h = Harness()
    h._physics = lambda d: None  # type: ignore[method-assign]
    h.set(flight_mode="HOLD")
    h.tick(start=True)
    h.set(flight_mode="ALTCTL")  # the pilot flips the switch during PREFLIGHT, on the ground
    d = h.until(S.TAKEOFF)
    d = h.tick()
    assert d.state is S.TAKEOFF and d.command is VehicleCommand.TAKEOFF, d.reason


@pytest.mark.parametrize("state", [S.IDLE, S.LANDED, S.FAILSAFE])
def test_start_and_abort_in_one_tick_end_in_abort(state: MissionState) -> None:
    h = reach(state)
    if state is S.FAILSAFE:  # landed and disarmed: a `start` alone would begin a sortie
        h.set(armed=False, in_air=False, landed=True)
        h.tick()
    d = h.tick(start=True, abort=True)
    assert d.state is S.ABORT and not d.started, d.reason
    assert h.tick().state is S.ABORT


def test_engage_with_abort_in_one_tick_is_not_taken() -> None:
    h = reach(S.MONITOR)
    h.m.config = dataclasses.replace(h.m.config, engagement_mode="operator")
    h.m.mem.engaged = False
    d = h.tick(engage=True, abort=True)
    assert d.state is S.ABORT and not d.engagement_authorised


@pytest.mark.parametrize("state", [S.ABORT, S.FAILSAFE])
def test_refused_start_in_the_air_changes_nothing(state: MissionState) -> None:
    h = reach(state)
    h.tick()
    memory = dataclasses.replace(h.m.mem)
    command = h.m._command
    d = h.tick(start=True)
    assert d.state is state and not d.started and "refused" in d.reason
    assert h.m.mem == memory and h.m._command is command


def test_watchdog_thread_dead_blocks_preflight() -> None:
    h = Harness()
    d = h.tick(start=True, watchdog_alive=False)
    assert d.state is S.PREFLIGHT and "watchdog" in d.reason


def test_a_superseded_command_showing_late_is_not_a_takeover() -> None:
    h = reach(S.TAKEDOWN)
    h.tick()
    h._physics = lambda d: None  # type: ignore[method-assign]  # telemetry lags our commands
    h.collapse_then_lose()  # HOLD commanded, the vehicle still shows OFFBOARD
    d = h.until(S.RETURN)  # RTL commanded before the HOLD showed
    d = h.tick(flight_mode="HOLD")  # the HOLD shows now, on its way to RTL
    assert (d.state, d.command) == (S.RETURN, VehicleCommand.RTL), d.reason
    h.tick(flight_mode="RETURN_TO_LAUNCH")
    d = h.tick(flight_mode="HOLD")  # once RTL was seen, HOLD is not ours any more
    assert (d.failsafe, d.command) == (FailsafeReason.PILOT_TAKEOVER, VehicleCommand.RELEASE)
