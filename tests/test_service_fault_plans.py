"""The dry run's named fault plans (``sitl.dryrun.faults.FAULTS``) in process: two guardian services per plan,
two in-process mock PX4 vehicles through real MAVSDK, the scripted world; the outcome judged by the dry run's
own rule (``expected_outcome_met``) on the plan's documented final states and reasons.

Each pair flies as a dry run would up to the plan's trigger (the first guardian in ``trigger_state``, then
``trigger_delay_s``); the take-down is reached by steering the zone both state machines see (the scripted
world's Target 2 stands still, far away; the state machine's entry rules are tests/test_statemachine.py's).
The fault is then injected as ``sitl.dryrun.run.DryRun._inject`` does: the plan's mock faults on the same mock
(``FaultPlan.apply_mock_faults``), a blackout, the motors stopped, the pilot's switch (and the pilot's LAND
``pilot_lands_after_s`` later), the range sensor silenced, or the operator's `abort`. The dry run's operator
rule applies too (a guardian holding in FAILSAFE in the air for ``HOLD_ABORT_AFTER_S`` gets `abort`), and a
service left on the ground (its vehicle failed) once its peer's service has ended is stopped. Checked per
plan: the documented outcome met (both on the ground, each guardian's final state and reason from its flight
log, no interception: the scripted world's Target 2 is never reached), both vehicles disarmed unless the
fault stopped their motors, and for a takeover by the pilot or a GCS the vehicle's tlog shows the mode and
then nothing commanded by the companion (tests/takeover_tlog.py, the check tests/test_dryrun_e2e.py makes).

The plans that need the dry run's full world (the peer relay cut, loss on every link, range outliers with
Target 2 flying in and the interception) stay end to end in tests/test_dryrun_e2e.py, with one takeover in
the take-down; ``IN_PROCESS`` and ``test_dryrun_e2e.E2E_FAULTS`` together cover every plan (checked below).

The services share one interpreter and two cores: the link timeouts and the watchdog's deadline are 1 s, as
in tests/test_service_authority.py (neither is under test here; the faults last 2 s and longer).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from service_harness import (
    KEYS,
    GuardianSlot,
    ScriptedWorld,
    ServiceThread,
    home_for,
    socket_dir,
    steer_facts,
    test_mission,
    wait_for,
)
from takeover_tlog import companion_messages_after_takeover

from companion.core.statemachine import MissionState, VehicleCommand, Zone
from companion.flight.flightlog import read_log
from companion.flight.service import ServiceConfig
from companion.mission import Mission
from sitl.dryrun.faults import FAULTS, HOLD_ABORT_AFTER_S, FaultPlan, Outcome, expected_outcome_met
from sitl.dryrun.report import final_state, state_events
from sitl.dryrun.world import DRY_RUN_PX4_PARAMS
from sitl.mock_autopilot import FlightMode, MockFleet, MockVehicle, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports

pytestmark = pytest.mark.slow

S = MissionState
# every named plan that the scripted world can carry (test_dryrun_e2e.E2E_FAULTS has the others)
IN_PROCESS = (
    "pilot-takeover",
    "range-dropout",
    "autopilot-blackout",
    "guardian-failure",
    "operator-abort",
    "rc-loss",
    "gcs-mode",
    "gcs-land",
    "gcs-mode-in-takedown",
    "gcs-land-in-takedown",
    "geofence-breach",
    "low-battery",
    "position-loss",
)
BATCHES = (IN_PROCESS[0:5], IN_PROCESS[5:9], IN_PROCESS[9:13])  # at most ten services at once
TIMEOUTS = ("failsafe.peer_timeout_s=1.0", "failsafe.range_timeout_s=1.0", "flight.watchdog_deadline_s=1.0")
END_WITHIN_S = 90.0  # from the injection until both services have ended
DOWN_GRACE_S = 1.0  # a service whose vehicle is down (failed) once its peer's service ended is stopped


@dataclass
class Pair:
    """One plan's two services, vehicles and world slots."""

    plan: FaultPlan
    mission: Mission
    client_ports: tuple[int, int]
    vehicle_ids: tuple[int, int]
    tlogs: tuple[Path, Path]
    logs: tuple[Path, Path]
    slots: list[GuardianSlot] = field(default_factory=list)
    guardians: list[ServiceThread] = field(default_factory=list)
    steer: dict[str, object] = field(default_factory=dict)
    injected: bool = False
    aborts_sent: set[int] = field(default_factory=set)
    notes: list[str] = field(default_factory=list)
    timeline: list[tuple[str, float]] = field(default_factory=list)  # (what, s after `start`), printed

    def vehicle(self, drone: int) -> MockVehicle:
        return self.slots[drone - 1].vehicle

    def states(self) -> list[MissionState]:
        return [g.state for g in self.guardians]


def make_pair(name: str, index: int, ports: list[int], out: Path) -> Pair:
    links, clients = ports[:6], ports[6:8]
    return Pair(
        FAULTS[name],
        test_mission(*TIMEOUTS, ports=links),
        (clients[0], clients[1]),
        (2 * index + 1, 2 * index + 2),
        (out / f"{name}-1.tlog", out / f"{name}-2.tlog"),
        (out / f"{name}-1.jsonl", out / f"{name}-2.jsonl"),
    )


async def abort(pair: Pair, drone: int) -> None:
    """The operator's `abort`, once per guardian (as the dry run sends it)."""
    if drone in pair.aborts_sent:
        return
    pair.aborts_sent.add(drone)
    assert (await pair.guardians[drone - 1].command("abort"))["ok"]


async def inject(pair: Pair) -> None:
    """The plan's fault, as sitl.dryrun.run.DryRun._inject applies it (the world's parts in the scripted
    world: the range sensor silenced)."""
    plan = pair.plan
    pair.injected = True
    if plan.range_silence_drone is not None:
        slot = pair.slots[plan.range_silence_drone - 1]
        slot.faults.range_silent = True
        asyncio.get_running_loop().call_later(
            plan.range_silence_s, lambda: setattr(slot.faults, "range_silent", False)
        )
    if plan.autopilot_blackout_drone is not None:
        vehicle = pair.vehicle(plan.autopilot_blackout_drone)
        now_s = vehicle.now_s()
        vehicle.faults.blackouts_s.append((now_s, now_s + plan.autopilot_blackout_s))
    if plan.takeover_drone is not None:
        vehicle = pair.vehicle(plan.takeover_drone)
        vehicle.faults.takeover_at_s = vehicle.now_s()
        asyncio.get_running_loop().call_later(plan.pilot_lands_after_s, pilot_lands, vehicle)
    if plan.failure_drone is not None:
        vehicle = pair.vehicle(plan.failure_drone)
        vehicle.faults.vehicle_failure_at_s = vehicle.now_s()
    if plan.abort_drone is not None:
        await abort(pair, plan.abort_drone)
    if plan.mock_drone is not None:
        plan.apply_mock_faults(pair.vehicle(plan.mock_drone), plan.mock_inject)


def pilot_lands(vehicle: MockVehicle) -> None:
    """The pilot, having taken over, switches to LAND (sitl.dryrun.run: ``pilot_lands_after_s``)."""
    now_s = vehicle.now_s()
    vehicle.commander.set_mode(FlightMode.LAND, now_s, vehicle.airframe, vehicle.conditions(now_s))


async def fly(pair: Pair) -> None:
    """Start both, reach the plan's trigger, inject, then the dry run's operator until both have ended."""
    plan = pair.plan
    for g in pair.guardians:
        assert (await g.command("start"))["ok"]

    def describe() -> object:
        return [g.service.status() for g in pair.guardians]

    both_protect = lambda: all(  # noqa: E731
        g.state is S.PROTECT and s.vehicle.truth().mode is FlightMode.OFFBOARD
        for g, s in zip(pair.guardians, pair.slots, strict=True)
    )
    t0 = time.monotonic()
    await wait_for(both_protect, 60.0, f"{plan.name}: both in PROTECT, OFFBOARD", describe)
    pair.timeline.append(("PROTECT", time.monotonic() - t0))
    trigger = S[plan.trigger_state]
    if trigger is S.TAKEDOWN:
        pair.steer["zone"] = Zone.TAKEDOWN
    await wait_for(lambda: trigger in pair.states(), 20.0, f"{plan.name}: {trigger.name}", describe)
    await asyncio.sleep(plan.trigger_delay_s)
    await inject(pair)
    pair.timeline.append(("injected", time.monotonic() - t0))
    loop = asyncio.get_running_loop()
    deadline = loop.time() + END_WITHIN_S
    hold_since: list[float | None] = [None, None]
    down_since: list[float | None] = [None, None]
    while any(g.alive for g in pair.guardians):
        if loop.time() > deadline:
            raise AssertionError(f"{plan.name}: not ended {END_WITHIN_S} s after the fault: {describe()}")
        now = time.monotonic()
        for i, g in enumerate(pair.guardians):
            truth = pair.vehicle(i + 1).truth()
            d = g.service.decision
            holding = (
                g.alive and d is not None and d.state is S.FAILSAFE and d.command is VehicleCommand.HOLD
                and not truth.landed and not truth.failed
            )  # fmt: skip
            hold_since[i] = (hold_since[i] or now) if holding else None
            if hold_since[i] is not None and now - hold_since[i] >= HOLD_ABORT_AFTER_S:
                pair.notes.append(f"guardian {i + 1} holds in FAILSAFE: the operator aborts it")
                await abort(pair, i + 1)
            down = truth.landed and (not truth.armed or truth.failed)
            down_since[i] = (down_since[i] or now) if down else None
            peer_ended = not pair.guardians[1 - i].alive
            if g.alive and peer_ended and down_since[i] is not None and now - down_since[i] > DOWN_GRACE_S:
                why = "failed" if truth.failed else "disarmed"
                pair.notes.append(f"guardian {i + 1} down ({why}), its peer's service ended: stopped")
                await asyncio.to_thread(g.stop)
        await asyncio.sleep(0.1)
        for i, g in enumerate(pair.guardians):
            if not g.alive and f"ended {i + 1}" not in dict(pair.timeline):
                pair.timeline.append((f"ended {i + 1}", time.monotonic() - t0))


def check(pair: Pair) -> list[str]:
    """The plan's documented outcome, as the dry run judges it, plus the tlog of a takeover."""
    plan = pair.plan
    logs = [list(read_log(path)) for path in pair.logs]
    truths = [pair.vehicle(n).truth() for n in (1, 2)]
    finals = [final_state(log) for log in logs]
    reasons = [str((state_events(log) or [{}])[-1].get("reason", "")) for log in logs]
    outcome = Outcome(
        intercepted=False,  # the scripted world's Target 2 stands still 86 m away: never reached
        final_states=(finals[0], finals[1]),
        on_ground=(bool(truths[0].landed), bool(truths[1].landed)),
        injected=frozenset({plan.name} if pair.injected else ()),
        reasons=(reasons[0], reasons[1]),
    )
    problems = []
    met, why = expected_outcome_met([plan], outcome)
    if not met:
        problems.append(f"{plan.name}: {why} ({finals}, {reasons}; {pair.notes})")
    for n, t in zip((1, 2), truths, strict=True):
        if t.armed and not t.failed:
            problems.append(f"{plan.name}: guardian {n} still armed ({t.mode.name})")
    for g in pair.guardians:
        if g.error is not None:
            problems.append(f"{plan.name}: guardian {g.config.drone_id}'s service raised {g.error!r}")
    if plan.taken_over is not None:
        drone, mode = plan.taken_over
        takeover_s, late = companion_messages_after_takeover(
            pair.tlogs[drone - 1], pair.vehicle_ids[drone - 1], mode
        )
        if takeover_s == float("inf"):
            problems.append(f"{plan.name}: the tlog shows no {mode}")
        elif late:
            problems.append(f"{plan.name}: commanded after the takeover: {late[:10]}")
    return problems


@pytest.mark.parametrize("names", BATCHES, ids=lambda names: ",".join(names))
async def test_fault_plans_end_in_their_documented_safe_state(names: tuple[str, ...], tmp_path) -> None:
    n = len(names)
    ports = free_udp_ports(8 * n)  # one call: every port distinct
    pairs = [make_pair(name, i, ports[8 * i : 8 * i + 8], tmp_path) for i, name in enumerate(names)]
    configs = []
    for pair in pairs:
        homes = (home_for(pair.mission, (0.0, -4.0)), home_for(pair.mission, (0.0, 4.0)))
        for k in (0, 1):
            config = VehicleConfig(
                instance=pair.vehicle_ids[k] - 1,
                home=homes[k],
                bind_port=0,
                remote_port=pair.client_ports[k],
                params=dict(DRY_RUN_PX4_PARAMS),
                tlog_path=str(pair.tlogs[k]),
            )
            configs.append(config)
    with socket_dir() as sockets:
        async with MockFleet(configs) as fleet:
            for pair in pairs:
                pair.slots = [
                    GuardianSlot(k + 1, pair.mission, fleet.vehicle(pair.vehicle_ids[k]), echo_peer=False)
                    for k in (0, 1)
                ]
                if pair.plan.mock_drone is not None:  # from boot (an RC link), as the dry run does
                    pair.plan.apply_mock_faults(pair.vehicle(pair.plan.mock_drone), pair.plan.mock_setup)
            world = await ScriptedWorld([s for p in pairs for s in p.slots], KEYS).start()
            for pair in pairs:
                for k in (0, 1):
                    url = f"udpin://127.0.0.1:{pair.client_ports[k]}"
                    directory = sockets / pair.plan.name
                    config = ServiceConfig(pair.mission, k + 1, url, KEYS, directory, pair.logs[k])
                    pair.guardians.append(ServiceThread(config))
                    steer_facts(pair.guardians[k].service, pair.steer)
            try:
                for pair in pairs:
                    for g in pair.guardians:
                        g.start()
                services = [g for p in pairs for g in p.guardians]
                await wait_for(lambda: all(g.service.ticks > 0 for g in services), 30.0, "services ticking")
                flown = await asyncio.gather(*(fly(p) for p in pairs), return_exceptions=True)
            finally:
                for pair in pairs:
                    for g in pair.guardians:
                        await asyncio.to_thread(g.stop)
                await world.stop()
    problems = []
    for pair, outcome in zip(pairs, flown, strict=True):
        print(pair.plan.name, ", ".join(f"{what} {t:.1f} s" for what, t in pair.timeline), pair.notes)
        problems += [f"{pair.plan.name}: {outcome!r}"] if isinstance(outcome, BaseException) else check(pair)
    assert not problems, "\n".join(problems)


def test_every_named_plan_is_checked_in_process_or_end_to_end() -> None:
    from test_dryrun_e2e import E2E_FAULTS

    assert sorted(IN_PROCESS + E2E_FAULTS) == sorted(FAULTS)
    assert sum(len(b) for b in BATCHES) == len(IN_PROCESS) and set(sum(BATCHES, ())) == set(IN_PROCESS)
