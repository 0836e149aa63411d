"""Orchestration of one dry run: the world (mocks, targets, sensors, relay) in this process, two
``guardian run`` services as processes, the operator's commands, the named faults, the live line, the
end conditions and a shutdown that leaves no process and no bound port behind; then the report.

``await run_dry_run(DryRunConfig(...))`` -> ``DryRunResult``. Cancelling it (Ctrl-C) stops everything
it started before the cancellation propagates.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from companion.links.keys import load_keys
from companion.links.operator_socket import OperatorError
from companion.mission import Mission
from sitl.dryrun.analysis import RunFacts, analyse
from sitl.dryrun.faults import FAULTS, HOLD_ABORT_AFTER_S, FaultPlan
from sitl.dryrun.keyfile import write_key_file
from sitl.dryrun.logfollow import LogFollower
from sitl.dryrun.ports import PortReservation, ServicePorts, service_overrides, write_ground_config
from sitl.dryrun.progress import ProgressLine, format_progress
from sitl.dryrun.supervisor import (
    DEFAULT_SERVICE_COMMAND,
    ServiceProcess,
    claim_socket_dir,
    operator_command,
    run_argv,
    wait_for_operator,
)
from sitl.dryrun.world import World, WorldOptions
from sitl.mock_autopilot import FlightMode

EXIT_FAILED = 1  # when the run could not be analysed (see sitl.dryrun.analysis for the others)
STATUS_PERIOD_S = 1.0
LOOP_PERIOD_S = 0.1
RETURN_MARGIN_S = 60.0  # after the mission's duration: time to intercept, return and land
LANDED_GRACE_S = 10.0  # a service whose vehicle is down this long, with its peer gone, is stopped


@dataclass(frozen=True)
class DryRunConfig:
    mission_name: str
    mission: Mission
    overrides: tuple[str, ...] = ()
    seed: int = 0
    out_dir: Path | None = None
    faults: tuple[str, ...] = ()
    engage: bool = False
    service_command: tuple[str, ...] = DEFAULT_SERVICE_COMMAND
    startup_timeout_s: float = 40.0
    timeout_s: float | None = None  # default: startup + mission duration + RETURN_MARGIN_S
    abort_wait_s: float = 45.0  # after the timeout's abort: time to land before the services are stopped
    progress: bool = True
    analyse: bool = True
    battery_drain_per_s: float | None = None  # None: the mock's 20-minute pack; 0: no drain (soaks)
    socket_dir: Path | None = None  # the operator socket directory to use if free (default: the default)


@dataclass
class DryRunResult:
    exit_status: int
    reason: str
    out_dir: Path
    summary: dict[str, Any] = field(default_factory=dict)
    pids: list[int] = field(default_factory=list)
    ports: list[int] = field(default_factory=list)


def default_out_dir(root: Path = Path("runs")) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    path = root / stamp
    n = 1
    while path.exists():
        n += 1
        path = root / f"{stamp}-{n}"
    return path


class DryRun:
    def __init__(self, cfg: DryRunConfig) -> None:
        self.cfg = cfg
        self.mission = cfg.mission
        self.plans: list[FaultPlan] = [FAULTS[name] for name in cfg.faults]
        self.out_dir = cfg.out_dir or default_out_dir()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if any(self.out_dir.iterdir()):
            raise FileExistsError(f"--out {self.out_dir}: not empty (each run needs a fresh directory)")
        self.key_path = write_key_file(self.out_dir / "link.key")
        # the ground link on loopback too: an operator key of its own and a ground config for the operator
        self.operator_key_path = write_key_file(self.out_dir / "operator.key")
        self._ground_reservation = PortReservation(2)  # held with the services' other ports
        self.ground_ports = list(self._ground_reservation.ports)
        self.ground_config_path = write_ground_config(
            self.out_dir / "ground.toml", self.operator_key_path.name, self.ground_ports
        )
        # the operator's default socket directory when free, so another terminal reaches the services
        self.socket_claim = claim_socket_dir(cfg.socket_dir)
        self.socket_dir = self.socket_claim.path
        self.ports, self._port_reservation = ServicePorts.reserve()
        options = WorldOptions(
            link_loss_fraction=max([p.link_loss_fraction for p in self.plans], default=0.0),
            battery_drain_per_s=cfg.battery_drain_per_s,
        )
        outliers = [p for p in self.plans if p.outlier_probability is not None]
        if outliers:
            options.outlier_probability = outliers[0].outlier_probability
            options.outlier_sigma_m = outliers[0].outlier_sigma_m
        keys = load_keys(self.key_path)
        self.world = World(self.mission, self.ports, keys, self.out_dir, cfg.seed, options)
        self.services: list[ServiceProcess] = []
        self.followers = [LogFollower(self.out_dir / f"guardian-{n}.jsonl") for n in (1, 2)]
        self.statuses: list[dict[str, Any] | None] = [None, None]
        self.notes: list[str] = []  # what the dry run did as the operator / pilot, for the report
        self.t0_wall_s = time.time()
        self.t0_monotonic_s = time.monotonic()
        self._fault_due: dict[str, float] = {}
        self._fault_done: set[str] = set()
        self._hold_since: list[float | None] = [None, None]
        self._abort_sent: set[int] = set()  # guardians the dry run (as operator) sent `abort` to
        self._stopped: set[int] = set()  # services the dry run stopped on purpose
        self._exit_handled: set[int] = set()
        self._pilot_land_at: dict[int, float] = {}
        self._end_reason = ""
        self.progress = ProgressLine() if cfg.progress else None
        self.final_truth: list | None = None
        self.world_links: dict[str, dict[str, int]] = {}

    # --- the whole run ------------------------------------------------------------------------------
    async def run(self) -> DryRunResult:
        world_task: asyncio.Task | None = None
        status_task: asyncio.Task | None = None
        try:
            await self.world.open()
            self._apply_mock_setup()
            world_task = asyncio.create_task(self.world.run(), name="dry-run-world")
            self._start_services()
            try:
                timeout_s = self.cfg.startup_timeout_s
                await asyncio.gather(
                    *(wait_for_operator(s, self.socket_dir, timeout_s) for s in self.services)
                )
            except OperatorError as err:
                self._end_reason = f"start-up failed: {err}"
            else:
                self._announce_console()
                for service in self.services:
                    await self._command(service.drone, "start")
                if self.cfg.engage:
                    for service in self.services:
                        await self._engage(service.drone)
                status_task = asyncio.create_task(self._poll_status(), name="dry-run-status")
                await self._supervise(world_task)
        finally:
            self._port_reservation.release()
            self._ground_reservation.release()
            for task in (status_task, world_task):
                if task is not None:
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await task
            if self.progress is not None:
                self.progress.finish()
            await asyncio.shield(self._shutdown())
        return self._result()

    def _start_services(self) -> None:
        # Compile the control step's kernels here first (or load them: a no-op once cached), so that the
        # two services load them from the cache instead of both compiling them at once on a new checkout.
        import companion.core.step  # noqa: F401

        relay_ports = self.world.relay_ports
        self._port_reservation.release()  # the services bind them next
        self._ground_reservation.release()
        for drone in (1, 2):
            argv = run_argv(
                self.cfg.service_command,
                mission=self.cfg.mission_name,
                drone=drone,
                autopilot_url=self.ports.autopilot_url(drone),
                key_path=self.key_path,
                socket_dir=self.socket_dir,
                log_path=self.out_dir / f"guardian-{drone}.jsonl",
                overrides=[*self.cfg.overrides, *service_overrides(self.ports, drone, relay_ports)],
                ground=(self.ground_ports[drone - 1], self.operator_key_path),
            )
            service = ServiceProcess(drone, argv, self.out_dir / f"guardian-{drone}.out")
            service.start()
            self.services.append(service)

    async def _shutdown(self) -> None:
        await asyncio.gather(*(s.stop() for s in self.services), return_exceptions=True)
        if self.world.fleet is not None:
            self.final_truth = [self.world.vehicle(n).truth() for n in (1, 2)]
            self.world_links = self.world.link_counters()
        await self.world.close()
        self.socket_claim.release()

    def _announce_console(self) -> None:
        """Tell the user how to reach the services from another terminal (the rehearsal of the abort)."""
        claim = self.socket_claim
        why = f" ({claim.why_private})" if claim.private else ""
        line = f"guardian dry-run: operator console{why}: {claim.operator_hint()}"
        print(line, file=sys.stderr, flush=True)
        ground = f"guardian status|engage|abort --all --ground {self.ground_config_path}"
        print(f"guardian dry-run: over the ground link: {ground}", file=sys.stderr, flush=True)

    async def _command(self, drone: int, command: str) -> dict[str, Any] | None:
        try:
            reply = await operator_command(self.socket_dir, drone, command)
        except OperatorError as err:
            self.notes.append(f"operator {command} to guardian {drone} failed: {err}")
            return None
        if command != "status":
            self.notes.append(f"{self._elapsed():.1f} s: operator `{command}` to guardian {drone}")
        return reply

    async def _engage(self, drone: int, timeout_s: float = 10.0) -> None:
        """Authorise engagement once the service has left IDLE (it takes `engage` from PREFLIGHT on)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            reply = await self._command(drone, "status")
            state = (reply or {}).get("result", {}).get("state")
            if state not in (None, "IDLE"):
                break
            await asyncio.sleep(0.1)
        reply = await self._command(drone, "engage")
        result = (reply or {}).get("result", {})
        if reply is not None and result.get("accepted") is False:
            self.notes.append(f"guardian {drone} refused `engage`: {result.get('message')}")

    async def _poll_status(self) -> None:
        while True:
            for service in self.services:
                if service.running():
                    reply = await self._command(service.drone, "status")
                    if reply and reply.get("ok"):
                        self.statuses[service.drone - 1] = reply.get("result")
            await asyncio.sleep(STATUS_PERIOD_S)

    def _elapsed(self) -> float:
        return time.monotonic() - self.t0_monotonic_s

    def _deadline_s(self) -> float:
        if self.cfg.timeout_s is not None:
            return self.cfg.timeout_s
        margin_s = RETURN_MARGIN_S
        if self.mission.mission.after_interception == "protect":
            # the services return at the first moment after duration_s that no target is tracked: an
            # attack that began just before may still take its whole approach
            t2 = self.mission.target2
            approach_m = float(np.linalg.norm(np.subtract(t2.start_ned_m, self.mission.target1.start_ned_m)))
            margin_s += approach_m / max(t2.speed_m_s, 0.1)
        return self.cfg.startup_timeout_s + self.mission.mission.duration_s + margin_s

    # --- supervision loop ---------------------------------------------------------------------------
    async def _supervise(self, world_task: asyncio.Task) -> None:
        timed_out = False
        down_since: list[float | None] = [None, None]
        while True:
            await asyncio.sleep(LOOP_PERIOD_S)
            if world_task.done():
                error = world_task.exception() if not world_task.cancelled() else None
                self._end_reason = f"the world stopped: {error!r}"
                return
            for follower in self.followers:
                follower.poll()
            now = time.monotonic()
            await self._apply_faults(now)
            await self._operator_rules(now)
            self._show_progress()
            if not any(s.running() for s in self.services):
                return
            await self._stop_services_left_on_the_ground(now, down_since)
            await self._abort_the_survivor_of_a_failed_service()
            running = [s for s in self.services if s.running()]
            if not timed_out and self._elapsed() > self._deadline_s():
                timed_out = True
                self._end_reason = f"timed out after {self._deadline_s():.0f} s"
                self.notes.append(f"{self._elapsed():.1f} s: timeout, operator abort to both guardians")
                for s in running:
                    await self._abort(s.drone)
            if timed_out and self._elapsed() > self._deadline_s() + self.cfg.abort_wait_s:
                self.notes.append(
                    f"{self._elapsed():.1f} s: still running {self.cfg.abort_wait_s:.0f} s after the abort: "
                    "stopping the services"
                )
                return

    async def _stop_services_left_on_the_ground(self, now: float, down_since: list[float | None]) -> None:
        """Its peer's service has ended and this vehicle has been down (disarmed, or failed) for
        LANDED_GRACE_S, yet its service still runs (it cannot land a crashed vehicle): stop it."""
        running = [s for s in self.services if s.running()]
        for s in running:
            truth = self.world.vehicle(s.drone).truth()
            down = truth.landed and (not truth.armed or truth.failed)
            i = s.drone - 1
            down_since[i] = (down_since[i] or now) if down else None
            if len(running) == 1 and down_since[i] is not None and now - down_since[i] > LANDED_GRACE_S:
                self.notes.append(
                    f"{self._elapsed():.1f} s: guardian {s.drone}'s vehicle is on the ground "
                    f"({'failed' if truth.failed else 'disarmed'}) and its service still runs: stopped"
                )
                self._stopped.add(s.drone)
                await s.stop()

    async def _abort_the_survivor_of_a_failed_service(self) -> None:
        """A service that exits with an error (not stopped by us) while its peer runs: abort the peer."""
        for gone in self.services:
            if gone.running() or gone.returncode in (0, None) or gone.drone in self._stopped:
                continue
            if gone.drone in self._exit_handled:
                continue
            self._exit_handled.add(gone.drone)
            for survivor in self.services:
                if survivor.running():
                    self.notes.append(
                        f"{self._elapsed():.1f} s: guardian {gone.drone}'s service exited with status "
                        f"{gone.returncode} ({gone.last_output_line()}); aborting guardian {survivor.drone}"
                    )
                    await self._abort(survivor.drone)

    async def _abort(self, drone: int) -> None:
        """Send `abort` once per guardian."""
        if drone in self._abort_sent:
            return
        self._abort_sent.add(drone)
        await self._command(drone, "abort")

    # --- faults and the operator's rules ------------------------------------------------------------
    async def _apply_faults(self, now: float) -> None:
        states = [f.state for f in self.followers]
        for plan in self.plans:
            if plan.name in self._fault_done:
                continue
            if plan.name not in self._fault_due and plan.trigger_state in states:
                self._fault_due[plan.name] = now + plan.trigger_delay_s
            due = self._fault_due.get(plan.name)
            if due is None or now < due:
                continue
            self._fault_done.add(plan.name)
            await self._inject(plan, now)
        for drone, at in list(self._pilot_land_at.items()):
            if now >= at:
                del self._pilot_land_at[drone]
                vehicle = self.world.vehicle(drone)
                v_now = vehicle.now_s()
                conditions = vehicle.conditions(v_now)
                vehicle.commander.set_mode(FlightMode.LAND, v_now, vehicle.airframe, conditions)
                self.notes.append(f"{self._elapsed():.1f} s: guardian {drone}'s pilot switches to LAND")

    def _apply_mock_setup(self) -> None:
        """The mock faults a plan needs from boot (e.g. an RC link present before arming)."""
        for plan in self.plans:
            if plan.mock_drone is not None:
                plan.apply_mock_faults(self.world.vehicle(plan.mock_drone), plan.mock_setup)

    async def _inject(self, plan: FaultPlan, now: float) -> None:
        self.notes.append(f"{self._elapsed():.1f} s: fault {plan.name} injected ({plan.summary})")
        world = self.world
        if plan.peer_cut_s > 0.0:
            world.peer_cut = (now, now + plan.peer_cut_s)
        if plan.range_silence_drone is not None:
            world.range_silenced_until[plan.range_silence_drone - 1] = now + plan.range_silence_s
        v_now = world.vehicle_now_s()
        if plan.autopilot_blackout_drone is not None:
            faults = world.vehicle(plan.autopilot_blackout_drone).faults
            faults.blackouts_s.append((v_now, v_now + plan.autopilot_blackout_s))
        if plan.takeover_drone is not None:
            world.vehicle(plan.takeover_drone).faults.takeover_at_s = v_now
            self._pilot_land_at[plan.takeover_drone] = now + plan.pilot_lands_after_s
        if plan.failure_drone is not None:
            world.vehicle(plan.failure_drone).faults.vehicle_failure_at_s = v_now
        if plan.abort_drone is not None:
            await self._abort(plan.abort_drone)
        if plan.mock_drone is not None:
            plan.apply_mock_faults(world.vehicle(plan.mock_drone), plan.mock_inject)

    async def _operator_rules(self, now: float) -> None:
        """A guardian holding in the air in FAILSAFE for HOLD_ABORT_AFTER_S: the operator aborts it."""
        for i, follower in enumerate(self.followers):
            holding = False
            if follower.state == "FAILSAFE" and follower.state_events:
                command = str(follower.state_events[-1].get("command", "")).lower()
                truth = self.world.vehicle(i + 1).truth()
                holding = command == "hold" and not truth.landed and not truth.failed
            if not holding:
                self._hold_since[i] = None
                continue
            since = self._hold_since[i] = self._hold_since[i] or now
            if now - since >= HOLD_ABORT_AFTER_S and (i + 1) not in self._abort_sent:
                self.notes.append(
                    f"{self._elapsed():.1f} s: guardian {i + 1} holds in FAILSAFE for "
                    f"{HOLD_ABORT_AFTER_S:.0f} s: the operator aborts it (ABORT -> RTL)"
                )
                await self._abort(i + 1)

    def _show_progress(self) -> None:
        if self.progress is None:
            return
        scene = self.world.scene
        error = None
        tick = self.followers[0].last_tick or self.followers[1].last_tick
        if tick is not None:
            estimate = tick.get("target2_estimate_ned_m")
            if isinstance(estimate, list) and len(estimate) == 3 and all(
                isinstance(v, int | float) for v in estimate
            ):
                error = float(np.linalg.norm(np.asarray(estimate) - scene.target2_ned_m))
        states = [f.state for f in self.followers]
        note = "T2 hit" if scene.hit is not None else ""
        line = format_progress(
            self._elapsed(), states, scene.story_time_s, scene.target2_to_target1_m(), error, note
        )
        self.progress.update(line, (*states, note))

    # --- the result ---------------------------------------------------------------------------------
    def _result(self) -> DryRunResult:
        result = DryRunResult(
            exit_status=EXIT_FAILED,
            reason=self._end_reason or "the run ended early",
            out_dir=self.out_dir,
            pids=[s.pid for s in self.services if s.pid is not None],
            ports=[*self.ports.all(), *self.ground_ports],
        )
        if self.cfg.analyse and self.final_truth is not None:
            facts = RunFacts(
                mission=self.mission,
                mission_name=self.cfg.mission_name,
                seed=self.cfg.seed,
                out_dir=self.out_dir,
                plans=self.plans,
                t0_wall_s=self.t0_wall_s,
                wall_s=self._elapsed(),
                hit=self.world.hit_summary(),
                hits_total=len(self.world.scene.hits),
                hits_inside_z1=sum(1 for h in self.world.scene.hits if h.inside_z1),
                story_start_wall_s=self.world.story_start_wall_s,
                final_truth=self.final_truth,
                exit_statuses=[s.returncode for s in self.services],
                stop_signals=[list(s.stop_signals) for s in self.services],
                service_last_lines=[s.last_output_line() for s in self.services],
                statuses=self.statuses,
                world_links=self.world_links,
                notes=self.notes,
                end_reason=self._end_reason,
                injected=sorted(self._fault_done),
                aborts_sent=sorted(self._abort_sent),
                service_pids=result.pids,
                ports=result.ports,
            )
            result.summary = analyse(facts)
            result.exit_status = result.summary["exit_status"]
            result.reason = result.summary["result"]
        return result


async def run_dry_run(cfg: DryRunConfig) -> DryRunResult:
    """Run one dry run; everything it starts is stopped before it returns or raises."""
    return await DryRun(cfg).run()
