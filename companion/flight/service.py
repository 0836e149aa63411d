"""The guardian service: the asyncio shell around the pure core, one per drone.

``GuardianService(config).run()`` connects the autopilot adapter (MAVSDK), opens the three links (peer,
Target-1 receiver, range feed), the operator endpoint, the setpoint watchdog and the flight log, then runs
the control loop until the mission has ended with the vehicle landed and disarmed, or a signal stops it.

One tick (at ``mission.rate_hz``; run by the arrival of a range datagram when the feed is live, inside its
receive callback, so a range goes to the autopilot without waiting for a timer or a task wake-up, at most
once per half period; by the loop's timer otherwise). A tick never awaits:

1. inputs with their ages: own position (global position -> mission frame), velocity, mode, battery from
   the telemetry cache; the peer's PEER_STATE; own RANGE (plausibility-checked); the peer's range, paired
   with ours through the estimated clock offset (unused when further apart than
   ``links.max_range_pair_skew_s``); Target 1 (extrapolated to now by its velocity);
2. from TAKEOFF to TAKEDOWN: ``core_step`` on a batch of one with both guardians' rows; this guardian
   flies its own row (``drone_id - 1``), through the non-cooperative separation guard
   (``companion.core.peer_separation``: the peer's last PEER_STATE extrapolated by its age; the core's own
   guards assume both guardians fly this core's commands, which stale views break). k comes from
   ``companion.core.orbit_clock`` (shared epoch). A Target 2 estimated more than r_bar under the altitude
   floor is out of reach: the core shadows it from above and the status's ``notice`` (and an event
   line) say so;
3. ``Facts`` -> ``MissionStateMachine.step`` -> ``Decision``; the closest range it judges interception by
   is one the peer's range or the estimate corroborates (``companion.core.interception``), and the
   battery level is NaN when unknown (-1);
4. ``VehicleCommander.apply_now``: OFFBOARD streams the safety-filtered velocity setpoint + yaw and kicks
   the watchdog; TAKEOFF/HOLD/LAND/RTL are mode changes (drone 1's RTL waits in HOLD until drone 2 is
   ``RETURN_CLEAR_M`` away, at most ``RETURN_WAIT_MAX_S``: two RTLs started together crossed); RELEASE
   (a takeover: the state machine's authority rule, fed the reported mode and the command applied last
   tick) ends the offboard stream and commands nothing, ever (a "takeover" event line says so, and the
   status's ``takeover``). Every tick also checks the watchdog thread is alive (``watchdog_alive``: a dead
   one is the WATCHDOG_LOST failsafe, HOLD).
   MAVSDK 4 only queues a setpoint (its sender thread sends it), so the tick then yields the CPU once;
5. after the setpoint: a tick line in the flight log (and an event line per state change; with the
   range's kernel receive time ``range_kernel_t_s`` and the per-stage times ``stages_ms`` of that range's
   path to the setpoint call, which ``benchmarks/bench_service.py`` reads); the tick builds the line and
   the log serialises it a quarter period later (``FlightLog.tick_later``), away from the moment the
   setpoint, the peer's tick and the vehicle all want a core; PEER_STATE goes out on the peer link at
   ``links.peer_rate_hz`` and at once after a fresh range, from what this tick decided.

Exit status (``run``): 0 the mission ended with the vehicle landed and disarmed (LANDED after RETURN, or
ABORT/FAILSAFE once landed); 1 stopped by SIGINT/SIGTERM (the vehicle is left holding, landing or
returning, never flying an old setpoint); 3 the autopilot or a link could not be opened; 4 an internal
error (the vehicle is left holding). The reason is in ``ServiceResult.message``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.interception import EvidenceConfig, closest_corroborated_range_m
from companion.core.orbit_clock import SharedStepClock
from companion.core.peer_separation import FLAG_PEER_SEPARATION, PeerReport, peer_separation_velocity_ned_m_s
from companion.core.statemachine import (
    MISSION_INPUT_STATES,
    SAFETY_STATES,
    Decision,
    Facts,
    MissionState,
    MissionStateMachine,
    PeerView,
    StateMachineConfig,
    VehicleCommand,
    Zone,
)
from companion.core.step import (
    SHADOW_DWELL_S,
    CoreInputs,
    CoreOutputs,
    core_step,
    make_core_params,
    make_initial_state,
)
from companion.flight.autopilot import OFFBOARD, AutopilotAdapter, AutopilotError
from companion.flight.flightlog import FlightLog
from companion.flight.frames import MissionFrame
from companion.flight.input_checks import (
    EstimatorHealth,
    RangePlausibility,
    Target1Plausibility,
    inside_geofence,
    known_battery_fraction,
)
from companion.flight.range_history import OwnRangeHistory, RangeSample, pair_ranges, position_at
from companion.flight.statustext import status_text_for
from companion.flight.vehicle_commander import VehicleCommander
from companion.flight.watchdog import SetpointWatchdog
from companion.links import (
    Clocks,
    Kind,
    LinkKeys,
    MissionDigest,
    PeerState,
    PeriodicSender,
    Signer,
    open_endpoint,
    peer_link_config,
    range_feed_config,
    target1_config,
)
from companion.links.codec import FINGERPRINT_SLOTS
from companion.links.endpoint import LinkEndpoint, Received, SequenceStore
from companion.links.ground import GroundServer
from companion.links.operator_socket import LatchedCommands, OperatorError, OperatorServer
from companion.mission import Mission, check_flyable, differing_sections, section_fingerprints

EXIT_LANDED = 0
EXIT_STOPPED = 1
EXIT_SETUP_FAILED = 3
EXIT_INTERNAL_ERROR = 4
LOG_WRITE_DELAY_PERIODS = 0.25  # a tick's flight-log line is written this long after it (< the half-period
# minimum between ticks, so normally before the next tick)
TARGET1_SENDER_ID = 200
RANGE_SENDER_BASE = 100
# Beyond the paper: both guardians' RTLs started together from a few metres apart crossed (0.47 m and 0.90 m
# in packet-loss dry runs): each climbs at the same speed to its own RTL altitude, and the one returning
# lower turns for home while the other is still climbing through that height. So drone 1 (by deployment
# convention the lower RTL_RETURN_ALT, as in the dry run: 12 m vs 18 m) holds until drone 2 is this far away
# or this long has passed, then returns.
RETURN_CLEAR_M = 4.0
RETURN_WAIT_MAX_S = 8.0
MOCK_PARAM = "GDN_MOCK"  # only the mock autopilot (sitl/mock_autopilot) has it
MISSION_DIGEST_RATE_HZ = 1.0  # how often our MissionDigest goes to the peer
# on the ground, the peer's mission must agree with ours (a mismatch keeps the machine from take-off)
PEER_MISSION_CHECKED = frozenset({MissionState.IDLE, MissionState.PREFLIGHT, MissionState.LANDED})
AIRBORNE_LANDED_STATES = frozenset({"IN_AIR", "TAKING_OFF", "LANDING"})
PEER_HAS_EPOCH = frozenset(
    {
        MissionState.TAKEOFF,
        MissionState.PROTECT,
        MissionState.MONITOR,
        MissionState.TAKEDOWN,
        MissionState.INTERCEPTED,
    }
)


def _floats(vector: Any) -> list[float] | None:
    return None if vector is None else [float(x) for x in vector]


def _battery_fraction(battery: Any) -> float | None:
    return None if battery is None else float(battery.remaining_fraction)


@dataclass(frozen=True)
class ServiceConfig:
    mission: Mission
    drone_id: int  # 1 or 2
    autopilot_url: str
    keys: LinkKeys
    socket_dir: Path | None = None
    log_path: Path | None = None
    clocks: Clocks = field(default_factory=Clocks)
    # the peer link's sequence numbers persist here across restarts (links.endpoint.SequenceStore); None:
    # seeded from the wall clock
    sequence_file: Path | None = None
    # the ground link (companion.links.ground): listen here for operator commands signed with these keys;
    # None: no ground link
    ground_listen: tuple[str, int] | None = None
    operator_keys: LinkKeys | None = None
    # the process is this service's (guardian run): once started, move every object so far (modules,
    # MAVSDK, mission) out of the collector's reach (gc.freeze), so a full collection stays short
    freeze_gc_after_start: bool = False
    # engagement = "auto" against an autopilot that is not the mock (SITL): `guardian run
    # --allow-auto-engagement` (companion.mission.check_flyable)
    allow_auto_engagement: bool = False

    def __post_init__(self) -> None:
        if self.drone_id not in (1, 2):
            raise ValueError(f"drone_id must be 1 or 2, got {self.drone_id!r}")

    @property
    def row(self) -> int:
        return self.drone_id - 1

    @property
    def peer_id(self) -> int:
        return 3 - self.drone_id


@dataclass(frozen=True)
class ServiceResult:
    exit_code: int
    message: str


def state_machine_config(mission: Mission) -> StateMachineConfig:
    f, fl = mission.failsafe, mission.flight
    return StateMachineConfig(
        engagement_mode=mission.mission.engagement,
        peer_timeout_s=f.peer_timeout_s,
        target1_timeout_s=f.target1_timeout_s,
        range_timeout_s=f.range_timeout_s,
        low_battery_fraction=f.low_battery_fraction,
        critical_battery_fraction=f.critical_battery_fraction,
        capture_radius_m=fl.interception_radius_m,
        capture_ticks=fl.interception_ticks,
        loss_radius_m=fl.loss_radius_m,
        loss_ticks=fl.loss_ticks,
        intercepted_hold_s=fl.intercepted_hold_s,
        preflight_timeout_s=fl.preflight_timeout_s,
        abort_action=VehicleCommand(fl.abort_action),
        after_interception=mission.mission.after_interception,
        mission_duration_s=mission.mission.duration_s,
    )


def _vec(values: Any) -> list[float]:
    return [float(v) for v in values]


class GuardianService:
    def __init__(self, config: ServiceConfig) -> None:
        self.config = config
        m = config.mission
        self.mission = m
        self.frame = MissionFrame(m.mission.origin.lat_deg, m.mission.origin.lon_deg, m.mission.origin.alt_m)
        self.period_s = 1.0 / m.mission.rate_hz
        self.core_params = make_core_params(m)
        self.core_state = make_initial_state(self.core_params, 1)
        self.machine = MissionStateMachine(state_machine_config(m))
        self._protect_again = m.mission.after_interception == "protect"
        # the states whose tick runs the core; "protect" adds INTERCEPTED so that the estimate of the next
        # Target 2 starts at once and the tick back to PROTECT already has a setpoint
        self._core_states = MISSION_INPUT_STATES | (
            {MissionState.INTERCEPTED} if self._protect_again else set()
        )
        self.step_clock = SharedStepClock(m.mission.rate_hz)
        self.range_check = RangePlausibility(m.failsafe, m.sensor.range_sigma_m)
        self.estimator_health = EstimatorHealth(m.failsafe)
        self._evidence = EvidenceConfig(m.estimator.range_sigma_m)  # interception evidence
        self.commands = LatchedCommands(
            self.status, engage_allowed=self.machine.engage_allowed, on_abort=self._range_event_set
        )
        self.adapter = AutopilotAdapter(config.autopilot_url, clock_s=config.clocks.monotonic_s)
        self.watchdog = SetpointWatchdog(
            m.flight.watchdog_deadline_s,
            self.adapter.emergency_hold_blocking,
            still_needed=self._old_setpoint_may_fly,
        )
        self.commander: VehicleCommander | None = None
        self.log: FlightLog | None = None
        self.peer_link: LinkEndpoint | None = None
        self.range_link: LinkEndpoint | None = None
        self.target1_link: LinkEndpoint | None = None
        self.operator: OperatorServer | None = None
        self.ground: GroundServer | None = None
        self._status_texts: set[asyncio.Task[None]] = set()  # STATUSTEXTs on their way to the autopilot
        self.peer_sender: PeriodicSender | None = None
        self.mission_sender: PeriodicSender | None = None  # our MissionDigest, at MISSION_DIGEST_RATE_HZ
        self._fingerprints = section_fingerprints(m)
        self._peer_mission = "no mission fingerprint from the peer yet"  # "" once the peer's mission agrees
        self.decision: Decision | None = None
        self.ticks = 0
        self.overruns = 0
        self.started_monotonic_s = math.nan
        self.last_tick: dict[str, Any] = {}
        self.tick_hooks: list[Any] = []  # tests: callables(service) run at the end of each tick
        self._stop = asyncio.Event()
        self._stop_reason = ""
        self._range_event = asyncio.Event()
        self._loop_running = False  # the control loop is up: a range datagram may tick in its callback
        self._ticking = False
        self._last_tick_s = -math.inf  # event-loop time the last tick started
        self._tick_error: Exception | None = None  # raised by a tick run from a datagram callback
        self._last_range_seq = -1
        self._own_range_ok = False
        self._position_ned_m = np.full(3, np.nan)
        self._position_finite = False  # all of _position_ned_m is finite
        self._position_sample: Any = None  # the telemetry sample _position_ned_m was converted from
        self._position_wall_s = -math.inf  # local wall time of that telemetry sample
        self._velocity_sample: Any = None  # the telemetry sample _velocity_ned_m_s was made from
        self._own_ranges = OwnRangeHistory()
        self._fresh_own_range = False  # this tick consumed a new own range: tell the peer at once
        self._velocity_ned_m_s = np.zeros(3)
        self._peer_position_ned_m: np.ndarray | None = None
        self._peer_velocity_ned_m_s = np.zeros(3)
        self._peer_payload: PeerState | None = None  # the PEER_STATE those two arrays came from
        self._peer_view_of: tuple[PeerState | None, PeerView | None] = (None, None)  # (payload, its view)
        self._peer_position_wall_s = -math.inf  # local wall time of _peer_position_ned_m
        self._peer_separation_total = 0  # ticks whose setpoint the peer-separation guard changed
        self._notice: str | None = None  # why the guardians do not close in (status "notice"), or None
        self._return_wait_since_s: float | None = None  # drone 1 holding before its RTL (monotonic s)
        self._return_released = False  # drone 1's RTL went out (it is not held again this sortie)
        self._watchdog_reported = False
        self._airborne_seen = False
        self._applied_command: VehicleCommand | None = None  # what the commander applied last tick
        self._takeover_reported = False
        self._battery_unknown = False  # the last battery report said "unknown" (logged on the change)
        self.target1_check = Target1Plausibility(m.failsafe)
        self._target1_ok: Received | None = None  # the last plausible Target-1 datagram
        self._target1_seq = -1  # the sequence number of the last Target-1 datagram checked
        self._target1_refusing = False  # the latest Target-1 fix was refused

    # ---- operator / status ---------------------------------------------------------------------------
    def _old_setpoint_may_fly(self) -> bool:
        """For the watchdog's retries (its thread, the loop maybe frozen): MAVSDK still sees OFFBOARD."""
        return self.adapter.flight_mode_now() in (OFFBOARD, None, "UNKNOWN")

    def _range_event_set(self) -> None:
        self._range_event.set()  # abort: run a tick now

    def status(self) -> dict[str, Any]:
        d = self.decision
        return {
            "drone": self.config.drone_id,
            "state": d.state.name if d else MissionState.IDLE.name,
            "reason": d.reason if d else self.machine.reason,
            "zone": d.zone.name if d else Zone.NONE.name,
            "command": d.command.value if d else VehicleCommand.NONE.value,
            "failsafe": d.failsafe.name if d and d.failsafe else None,
            "engagement_authorised": bool(d.engagement_authorised) if d else False,
            "step": self.step_clock.step(self.config.clocks.wall_s()),
            "ticks": self.ticks,
            "interceptions": self.machine.interceptions,
            "watchdog_tripped": self.watchdog.tripped,
            "takeover": d.takeover_mode if d else None,
            "notice": self._notice,
            "peer_mission": self._peer_mission or "agrees",
            "input_ages_s": {k: (v if math.isfinite(v) else None) for k, v in self._ages().items()},
            # for `guardian status --watch`: Target 2's estimate, its 1-sigma (sqrt trace P_pos), battery
            "estimate_ned_m": _floats(self.last_tick.get("target2_estimate_ned_m")),
            "estimate_sigma_m": self.estimator_health.position_sigma_m,
            "battery_fraction": _battery_fraction(self.adapter.telemetry.value("battery")),
        }

    def stop(self, reason: str = "stopped") -> None:
        """Ask the service to shut down (thread-unsafe; from another thread use ``request_stop``)."""
        self._stop_reason = self._stop_reason or reason
        self._stop.set()
        self._range_event.set()

    def request_stop(self, loop: asyncio.AbstractEventLoop, reason: str = "stopped") -> None:
        loop.call_soon_threadsafe(self.stop, reason)

    def block_event_loop_for_test(self, loop: asyncio.AbstractEventLoop, seconds: float) -> None:
        """Test hook: freeze this service's event loop (as a hung await would) for ``seconds``."""
        loop.call_soon_threadsafe(time.sleep, seconds)

    # ---- life cycle --------------------------------------------------------------------------------
    async def run(self, *, install_signal_handlers: bool = False) -> ServiceResult:
        loop = asyncio.get_running_loop()
        if install_signal_handlers:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, self.stop, f"stopped by {signal.Signals(sig).name}")
        try:
            try:
                await self._open()
            except (AutopilotError, OperatorError, OSError) as error:
                return ServiceResult(EXIT_SETUP_FAILED, f"drone {self.config.drone_id}: {error}")
            if self.config.freeze_gc_after_start:
                gc.collect()
                gc.freeze()
            try:
                code, message = await self._loop()
            except Exception as error:  # a bug must still leave the vehicle safe
                code = EXIT_INTERNAL_ERROR
                message = f"drone {self.config.drone_id}: internal error {type(error).__name__}: {error}"
                if self.log is not None:
                    self.log.event("internal_error", error=message)
            if self.commander is not None and code != EXIT_LANDED:
                left = await self.commander.leave_safe()
                message = f"{message}; vehicle {left}"
            if self.log is not None:
                self.log.event("shutdown", exit_code=code, message=message)
            return ServiceResult(code, message)
        finally:
            await self._close()
            if install_signal_handlers:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    loop.remove_signal_handler(sig)

    async def _open(self) -> None:
        cfg, m = self.config, self.mission
        links = m.links
        if cfg.log_path is not None:
            self.log = FlightLog(
                cfg.log_path,
                {
                    "drone": cfg.drone_id,
                    "mission": m.mission.name,
                    "rate_hz": m.mission.rate_hz,
                    "origin": dataclasses.asdict(m.mission.origin),
                    "autopilot": cfg.autopilot_url,
                },
            )
        await self.adapter.connect(timeout_s=m.flight.autopilot_connect_timeout_s)
        await self._check_flyable()
        row, other = cfg.row, 1 - cfg.row
        store = SequenceStore(cfg.sequence_file) if cfg.sequence_file is not None else None
        signer = Signer(cfg.drone_id, cfg.keys, cfg.clocks, store)
        self.peer_link = await open_endpoint(
            (links.bind_host, links.peer_ports[row]),
            peer_link_config(cfg.keys, cfg.peer_id),
            signer,
            remote=(links.peer_host, links.peer_ports[other]),
            clocks=cfg.clocks,
        )
        self.range_link = await open_endpoint(
            (links.bind_host, links.range_ports[row]),
            range_feed_config(cfg.keys, RANGE_SENDER_BASE + cfg.drone_id),
            clocks=cfg.clocks,
            on_datagram=self._on_range,
            kernel_timestamps=True,  # the flight log's range_kernel_t_s: "range datagram in", exactly
        )
        self.target1_link = await open_endpoint(
            (links.bind_host, links.target1_ports[row]),
            target1_config(cfg.keys, TARGET1_SENDER_ID),
            clocks=cfg.clocks,
        )
        self.operator = OperatorServer(self.commands, cfg.drone_id, cfg.socket_dir)
        await self.operator.start()
        if cfg.ground_listen is not None and cfg.operator_keys is not None:
            self.ground = GroundServer(self.commands, cfg.drone_id, cfg.operator_keys, cfg.ground_listen)
            await self.ground.start()
        self.commander = VehicleCommander(
            self.adapter,
            self.watchdog,
            takeoff_altitude_m=m.flight.takeoff_altitude_m,
            retry_s=m.flight.command_retry_s,
            on_event=self._event,
        )
        self.watchdog.start()
        self.peer_sender = PeriodicSender(self.peer_link, self._peer_state_payload, links.peer_rate_hz)
        self.peer_sender.start()
        digest = MissionDigest(self._fingerprints + (0,) * (FINGERPRINT_SLOTS - len(self._fingerprints)))
        self.mission_sender = PeriodicSender(
            self.peer_link, lambda: digest, MISSION_DIGEST_RATE_HZ, ping_period_s=None
        )
        self.mission_sender.start()
        self._event("started", url=cfg.autopilot_url, socket=str(self.operator.path))

    async def _check_flyable(self) -> None:
        """Refuse (a set-up failure) a mission this autopilot may not fly: ``engagement = "auto"`` only on
        the mock (it has the parameter GDN_MOCK) or with ``allow_auto_engagement``; logged either way."""
        m, cfg = self.mission, self.config
        is_mock = False
        if m.mission.engagement == "auto" and not cfg.allow_auto_engagement:
            with contextlib.suppress(AutopilotError):
                is_mock = await self.adapter.get_param_int(MOCK_PARAM) == 1
        why = check_flyable(m, autopilot_is_mock=is_mock, allow_auto_engagement=cfg.allow_auto_engagement)
        if m.mission.engagement == "auto":
            self._event(
                "engagement_auto",
                allowed=why is None,
                autopilot_is_mock=is_mock,
                allow_auto_engagement=cfg.allow_auto_engagement,
            )
        if why is not None:
            raise AutopilotError(why)

    async def _close(self) -> None:
        self.watchdog.stop()
        if self.peer_sender is not None:
            await self.peer_sender.stop()
        if self.mission_sender is not None:
            await self.mission_sender.stop()
        if self.operator is not None:
            with contextlib.suppress(Exception):
                await self.operator.close()
        if self.ground is not None:
            self.ground.close()
        for link in (self.peer_link, self.range_link, self.target1_link):
            if link is not None:
                link.close()
        await self.adapter.close()
        if self.log is not None:
            self.log.close()

    def _tell_ground_control(self, decision: Decision) -> None:
        """The state change as a STATUSTEXT for QGroundControl (companion.flight.statustext), sent off the
        tick (a task; a failure is an event line, never the tick's)."""
        message = status_text_for(self.config.drone_id, decision)
        if message is None:
            return

        async def send() -> None:
            try:
                await self.adapter.send_status_text(message.severity, message.text)
            except Exception as error:
                self._event("statustext_failed", text=message.text, error=repr(error))

        task = asyncio.get_running_loop().create_task(send())
        self._status_texts.add(task)
        task.add_done_callback(self._status_texts.discard)

    def _event(self, name: str, **fields: Any) -> None:
        if self.log is not None:
            self.log.event(name, **fields)

    # ---- inputs ------------------------------------------------------------------------------------
    def _on_range(self, received: Received) -> None:
        """A range datagram: tick right here, in the receive callback, if the loop allows a tick now (no
        task wake-up between the datagram and its setpoint). The loop does its bookkeeping (end of the
        mission, next deadline) when its timer next fires, half a period later, rather than waking now and
        competing with MAVSDK's sender thread; a range it must hold (too soon after the last tick) or an
        error wakes it at once."""
        if (
            self._loop_running
            and not self._ticking
            and self._tick_error is None
            and not self._stop.is_set()
            and time.monotonic() - self._last_tick_s >= 0.5 * self.period_s
        ):
            try:
                self._tick_now()
                return
            except Exception as error:  # the loop raises it: internal error, vehicle left safe
                self._tick_error = error
        self._range_event.set()

    def _ages(self) -> dict[str, float]:
        now = self.config.clocks.monotonic_s()
        tel = self.adapter.telemetry
        return {
            "position": tel.age_s("position"),
            "velocity": tel.age_s("velocity_ned"),
            "flight_mode": tel.age_s("flight_mode"),
            "battery": tel.age_s("battery"),
            "peer": self.peer_link.age_s(Kind.PEER_STATE, now) if self.peer_link else math.inf,
            "range": self.range_link.age_s(Kind.RANGE, now) if self.range_link else math.inf,
            # of the last plausible fix (companion.flight.input_checks.Target1Plausibility)
            "target1": now - self._target1_ok.received_monotonic_s if self._target1_ok else math.inf,
        }

    def _check_target1(self) -> None:
        """Check each new Target-1 datagram once; keep the last plausible one (logged when a fix is refused,
        once per run of refusals)."""
        rec = self.target1_link.latest(Kind.TARGET1) if self.target1_link else None
        if rec is None or rec.datagram.header.sequence == self._target1_seq:
            return
        self._target1_seq = rec.datagram.header.sequence
        t1 = rec.payload
        if self.target1_check.check(t1.position_ned_m, t1.velocity_ned_m_s, t1.fix_time_s):
            if self._target1_refusing:
                self._event("target1_plausible", refused_total=self.target1_check.implausible_total)
            self._target1_ok, self._target1_refusing = rec, False
        elif not self._target1_refusing:
            self._target1_refusing = True
            why = self.target1_check.last_reason
            self._event("target1_implausible", why=why, position_ned_m=list(t1.position_ned_m))

    def _peer_view(self, peer: PeerState | None) -> PeerView | None:
        """The state machine's view of a PEER_STATE, made once per report (it is immutable)."""
        if peer is None:
            return None
        payload, view = self._peer_view_of
        if payload is not peer:
            view = PeerView.from_wire(peer.mission_state, peer.desired_state, peer.zone)
            self._peer_view_of = (peer, view)
        return view

    def _own_position_at(self, wall_time_s: float) -> np.ndarray:
        """Our position (mission frame) extrapolated from the latest telemetry to ``wall_time_s``."""
        return position_at(self._position_ned_m, self._velocity_ned_m_s, self._position_wall_s, wall_time_s)

    def _peer_state_payload(self) -> PeerState | None:
        """PEER_STATE from this tick's decision; k is computed now so the peer can recover our epoch."""
        if not self._position_finite:
            return None
        d = self.decision
        state = d.state if d else MissionState.IDLE
        desired = d.desired_state if d else MissionState.IDLE
        zone = d.zone if d else Zone.NONE
        own = self.range_link.latest(Kind.RANGE) if self.range_link else None
        valid = own is not None and own.payload.valid and self._own_range_ok
        attitude = self.adapter.attitude()
        range_time_s = float(own.payload.measured_time_s) if own is not None else 0.0
        # our position when that range was measured, so the peer pairs range and position consistently
        position_ned_m = self._own_position_at(range_time_s) if valid else self._position_ned_m
        return PeerState(
            position_ned_m=tuple(_vec(position_ned_m)),
            velocity_ned_m_s=tuple(_vec(self._velocity_ned_m_s)),
            attitude_deg=(attitude.roll_deg, attitude.pitch_deg, attitude.yaw_deg)
            if attitude
            else (0.0, 0.0, 0.0),
            range_m=float(own.payload.range_m) if valid else math.nan,
            range_time_s=range_time_s,
            orbit_phase_rad=float(self.last_tick.get("orbit_phase_rad") or 0.0),
            orbit_step=self.step_clock.step(self.config.clocks.wall_s()),
            mission_state=int(state),
            desired_state=int(desired),
            zone=int(zone),
            range_valid=bool(valid),
            engagement_authorised=bool(d.engagement_authorised) if d else False,
        )

    # ---- the loop ----------------------------------------------------------------------------------
    async def _loop(self) -> tuple[int, str]:
        loop = asyncio.get_running_loop()
        self.started_monotonic_s = loop.time()
        next_deadline = loop.time()
        self._loop_running = True
        try:
            while not self._stop.is_set():
                # A range datagram ticks at once, in its receive callback (at most one tick per half
                # period; one that comes sooner is held here until then); the timer ticks otherwise.
                ticks_seen = self.ticks
                wait_s = max(0.0, next_deadline - loop.time())
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._range_event.wait(), wait_s)
                self._range_event.clear()
                if self._tick_error is not None:
                    raise self._tick_error
                if self._stop.is_set():
                    break
                if self.ticks == ticks_seen:
                    since_s = loop.time() - self._last_tick_s
                    if since_s < 0.5 * self.period_s:
                        await asyncio.sleep(0.5 * self.period_s - since_s)
                    if self.ticks == ticks_seen:  # no range ticked during that sleep
                        self._tick_now()
                next_deadline = self._last_tick_s + (1.5 if self._range_live() else 1.0) * self.period_s
                ended = self._mission_ended()
                if ended:
                    return EXIT_LANDED, ended
        finally:
            self._loop_running = False
        return EXIT_STOPPED, f"drone {self.config.drone_id}: {self._stop_reason or 'stopped'}"

    def _tick_now(self) -> None:
        now = time.monotonic()
        if now - self._last_tick_s > 1.5 * self.period_s and self.ticks > 0:
            self.overruns += 1
        self._last_tick_s = now
        self._ticking = True
        try:
            self.tick()
        finally:
            self._ticking = False

    def _range_live(self) -> bool:
        return self.range_link is not None and self.range_link.age_s(Kind.RANGE) < self.period_s

    def _mission_ended(self) -> str:
        d = self.decision
        if d is None or self.adapter.armed:
            return ""
        landed = self.adapter.telemetry.value("landed_state") == "ON_GROUND"
        if d.state is MissionState.LANDED and landed:
            return f"drone {self.config.drone_id}: mission complete, landed and disarmed"
        if d.state in SAFETY_STATES and landed and self._airborne_seen:
            why = d.failsafe.value if d.failsafe else "abort"
            return f"drone {self.config.drone_id}: ended in {d.state.name} ({why}), landed and disarmed"
        return ""

    def _inputs(self, now_mono: float, now_wall: float) -> dict[str, Any]:
        """Read every cache once; returns what the tick needs (positions, ranges, Target 1, ages)."""
        tel = self.adapter.telemetry
        self._check_target1()
        ages = self._ages()
        position = tel.value("position")
        if position is not None:
            if position is not self._position_sample:  # telemetry comes at ~30 Hz: convert a sample once
                self._position_sample = position
                self._position_ned_m = self.frame.to_ned_m(
                    position.latitude_deg, position.longitude_deg, position.absolute_altitude_m
                )
                north, east, down = self._position_ned_m.tolist()
                self._position_finite = math.isfinite(north) and math.isfinite(east) and math.isfinite(down)
            self._position_wall_s = now_wall - ages["position"]
        velocity = tel.value("velocity_ned")
        if velocity is not None and velocity is not self._velocity_sample:  # likewise, once per sample
            self._velocity_sample = velocity
            self._velocity_ned_m_s = np.array([velocity.north_m_s, velocity.east_m_s, velocity.down_m_s])
        # own range: check each new datagram once; keep it with where we were when it was measured
        own = self.range_link.latest(Kind.RANGE) if self.range_link else None
        self._fresh_own_range = False
        if own is not None and own.datagram.header.sequence != self._last_range_seq:
            self._last_range_seq = own.datagram.header.sequence
            self._fresh_own_range = True
            r = own.payload
            self._own_range_ok = bool(r.valid) and self.range_check.check(
                r.range_m, r.measured_time_s, r.quality
            )
            if self._own_range_ok:
                self._own_ranges.add(
                    RangeSample(r.measured_time_s, float(r.range_m), self._own_position_at(r.measured_time_s))
                )
        own_fresh = own is not None and ages["range"] <= self.mission.failsafe.range_timeout_s
        own_valid = own_fresh and own.payload.valid and self._own_range_ok
        # peer
        peer_rec = self.peer_link.latest(Kind.PEER_STATE) if self.peer_link else None
        peer: PeerState | None = peer_rec.payload if peer_rec is not None else None
        peer_fresh = peer is not None and ages["peer"] <= self.mission.failsafe.peer_timeout_s
        peer_time_s = None  # the peer's range on our clock, when it has a valid one and is heard
        if peer is not None:
            offset = self.peer_link.clock_offset(self.config.peer_id)
            header = peer_rec.datagram.header
            if peer is not self._peer_payload:
                self._peer_payload = peer
                self._peer_position_ned_m = np.array(peer.position_ned_m)
                self._peer_velocity_ned_m_s = np.array(peer.velocity_ned_m_s)
                # the peer's position is where it was at its range's time (or when it sent the report)
                position_time_s = peer.range_time_s if peer.range_valid else header.timestamp_s
                # on our clock through the offset only while it is usable (clock.py), else its arrival
                local_s = offset.peer_to_local_checked(position_time_s, now_wall)
                self._peer_position_wall_s = peer_rec.received_wall_s if local_s is None else local_s
            if peer.mission_state in PEER_HAS_EPOCH:  # an int: MissionState hashes and compares as one
                self.step_clock.observe_peer(header.timestamp_s, peer.orbit_step)
            if peer.range_valid and peer_fresh:  # not paired while the offset is unusable
                peer_time_s = offset.peer_to_local_checked(peer.range_time_s, now_wall)
        # both ranges with the positions they were measured from (companion.flight.range_history)
        max_skew_s = self.mission.links.max_range_pair_skew_s
        pair = pair_ranges(self._own_ranges, own_valid, peer_time_s, now_wall, max_skew_s)
        own_sample = pair.own
        # Target 1, extrapolated to now
        t1_rec = self._target1_ok  # the last plausible fix
        target1 = None
        if t1_rec is not None:
            t1 = t1_rec.payload
            lead_s = min(max(0.0, now_wall - t1.fix_time_s), self.mission.failsafe.target1_timeout_s)
            # on floats: the same products and sums as on arrays, one numpy call instead of four
            (pn, pe, pd), (vn, ve, vd) = t1.position_ned_m, t1.velocity_ned_m_s
            target1 = np.array([pn + lead_s * vn, pe + lead_s * ve, pd + lead_s * vd])
        return {
            "ages": ages,
            "own_range_m": own_sample.range_m if own_sample is not None else math.nan,
            "own_position_ned_m": self._position_ned_m if own_sample is None else own_sample.position_ned_m,
            "peer_range_m": float(peer.range_m) if pair.use_peer and peer is not None else math.nan,
            "range_skew_s": pair.skew_s,
            "peer": peer,
            "peer_fresh": peer_fresh,
            "target1": target1,
        }

    def _run_core(self, step: int, inp: dict[str, Any], engaged: bool) -> CoreOutputs | None:
        if self._peer_position_ned_m is None or inp["target1"] is None:
            return None
        if not self._position_finite:
            return None
        row = self.config.row
        positions = np.zeros((1, 2, 3))
        positions[0, row] = inp["own_position_ned_m"]  # where we were when our range was measured
        positions[0, 1 - row] = self._peer_position_ned_m  # the peer sends its own, likewise
        # the two ranges on floats (a missing one is NaN: invalid, and 0 in range_m)
        own_m, peer_m = inp["own_range_m"], inp["peer_range_m"]
        own_ok, peer_ok = math.isfinite(own_m), math.isfinite(peer_m)
        own_m, peer_m = (own_m if own_ok else 0.0), (peer_m if peer_ok else 0.0)
        # the vehicles' measured velocities (ours from telemetry, the peer's from its report): the safety
        # filter's lag-predicted separation (companion.core.safety, step 4a)
        velocities = np.zeros((1, 2, 3))
        velocities[0, row] = self._velocity_ned_m_s
        velocities[0, 1 - row] = self._peer_velocity_ned_m_s
        inputs = CoreInputs(
            step=step,
            guardian_position_ned_m=positions,
            range_m=np.array([[own_m, peer_m] if row == 0 else [peer_m, own_m]]),
            range_valid=np.array([[own_ok, peer_ok] if row == 0 else [peer_ok, own_ok]]),
            target1_position_ned_m=inp["target1"][None, :],
            engagement_authorised=np.array([engaged]),
            guardian_velocity_ned_m_s=velocities,
        )
        self.core_state, out = core_step(self.core_params, self.core_state, inputs)
        return out

    def _keep_clear_of_peer(self, out: CoreOutputs, flown_before: np.ndarray, now_wall: float) -> CoreOutputs:
        """The non-cooperative separation guard (``companion.core.peer_separation``) on this guardian's row:
        the core's guards hold on the commands of one view, this one on the vehicles whatever the peer's
        core does. The guarded setpoint is what the core's acceleration limit starts from next tick."""
        if self._peer_position_ned_m is None or not self._position_finite:
            return out
        row = self.config.row
        peer = PeerReport(
            self._peer_position_ned_m,
            self._peer_velocity_ned_m_s,
            max(0.0, now_wall - self._peer_position_wall_s),
        )
        velocity, acted = peer_separation_velocity_ned_m_s(
            self.core_params.safety,
            self.core_params.dt_s,
            out.velocity_setpoint_ned_m_s[0, row],
            flown_before,
            self._own_position_at(now_wall),
            peer,
            max_age_s=self.mission.failsafe.peer_timeout_s,
        )
        if not acted:
            return out
        self._peer_separation_total += 1
        setpoints = out.velocity_setpoint_ned_m_s.copy()
        setpoints[0, row] = velocity
        flags = out.safety_flags.copy()
        flags[0, row] |= FLAG_PEER_SEPARATION
        commands = self.core_state.velocity_cmd_ned_m_s.copy()
        commands[0, row] = velocity
        self.core_state = dataclasses.replace(self.core_state, velocity_cmd_ned_m_s=commands)
        return dataclasses.replace(out, velocity_setpoint_ned_m_s=setpoints, safety_flags=flags)

    def _staggered_return(self, command: VehicleCommand, now_mono: float, now_wall: float) -> VehicleCommand:
        """RTL for drone 1 is HOLD until drone 2 is ``RETURN_CLEAR_M`` away (from its last report, plus
        the speed limit times that report's age) or ``RETURN_WAIT_MAX_S`` has passed (see
        RETURN_CLEAR_M); every other command unchanged."""
        if command is not VehicleCommand.RTL or self.config.drone_id != 1:
            if command is not VehicleCommand.RTL:
                self._return_wait_since_s, self._return_released = None, False
            return command
        if self._return_released:
            return command
        if self._return_wait_since_s is None:
            self._return_wait_since_s = now_mono
        clear = self._peer_position_ned_m is None  # never heard of: nothing to wait for
        if not clear and self._position_finite:
            # where the peer was last heard of, and as far as it could have come since (a lost peer too)
            age_s = max(0.0, now_wall - self._peer_position_wall_s)
            room_m = RETURN_CLEAR_M + self.mission.safety.max_speed_xy_m_s * age_s
            gap = self._own_position_at(now_wall) - self._peer_position_ned_m
            clear = float(np.linalg.norm(gap)) >= room_m
        if clear or now_mono - self._return_wait_since_s >= RETURN_WAIT_MAX_S:
            self._return_released = True
            self._event("return_released", waited_s=now_mono - self._return_wait_since_s, peer_clear=clear)
            return command
        return VehicleCommand.HOLD

    def _note_reach(self, out: CoreOutputs | None) -> None:
        """Tell the operator (status "notice", an event line) when Target 2 is out of reach under the
        altitude floor (its estimate more than r_bar under it: the core's ``steps_out_of_reach``) and the
        guardians shadow it from above instead of closing in, and when it is back within reach."""
        notice = None
        if out is not None and int(self.core_state.steps_out_of_reach[0]) > 0:
            height_m = -float(out.target2.position_ned_m[0, 2])
            s, r_bar_m = self.mission.safety, self.mission.control.r_bar_m
            notice = (
                f"Target 2 estimated {height_m:.1f} m high, more than r_bar ({r_bar_m:g} m) under the "
                f"altitude floor ({s.altitude_floor_m:g} m): out of reach, shadowed from above (orbit centre "
                f"held {s.altitude_floor_m + s.shadow_height_m:g} m high; after {SHADOW_DWELL_S:g} s the "
                f"take-down radius widens to {r_bar_m + 0.5 * s.min_separation_m:g} m)"
            )
        if (notice is None) != (self._notice is None):
            if notice is not None:
                self._event("target2_out_of_reach", notice=notice)
            else:
                self._event("target2_within_reach")
        self._notice = notice

    def _fly_from_measured_velocity(self) -> None:
        """Not flying the law: the acceleration limit starts from the vehicles' measured velocities."""
        v = np.zeros((1, 2, 3))
        v[0, self.config.row] = self._velocity_ned_m_s
        v[0, 1 - self.config.row] = self._peer_velocity_ned_m_s
        self.core_state = dataclasses.replace(self.core_state, velocity_cmd_ned_m_s=v)

    def _new_sortie(self) -> None:
        self.core_state = make_initial_state(self.core_params, 1)
        self.step_clock.reset()
        self.range_check.reset()
        self.estimator_health.reset()
        self.watchdog.reset()
        self._watchdog_reported = False
        self._takeover_reported = False

    def _new_target(self) -> None:
        """after_interception = "protect", on entering INTERCEPTED: forget the intercepted Target 2 (the
        core's estimator, zone, dwell and r3; the range and estimator checks) and keep Target 1's history
        and the last command, which the acceleration limit starts from."""
        kept = self.core_state
        self.core_state = dataclasses.replace(
            make_initial_state(self.core_params, 1),
            target1_prev_ned_m=kept.target1_prev_ned_m,
            has_target1_prev=kept.has_target1_prev,
            velocity_cmd_ned_m_s=kept.velocity_cmd_ned_m_s,
        )
        self.range_check.reset()
        self.estimator_health.reset()

    def _closest_range_m(self, inp: dict[str, Any], out: CoreOutputs | None) -> float:
        """The closest range to Target 2 that the peer's range or the estimate corroborates, for the state
        machine's interception rules (companion.core.interception); NaN: neither guardian has a return."""
        own_m, peer_m = inp["own_range_m"], inp["peer_range_m"]
        if not (math.isfinite(own_m) or math.isfinite(peer_m)):
            return math.nan
        peer_ned_m = self._peer_position_ned_m
        if out is None or not bool(out.target2.valid[0]) or peer_ned_m is None:
            estimate_ned_m = covariance = None
            peer_ned_m = peer_ned_m if peer_ned_m is not None else inp["own_position_ned_m"]
        else:
            estimate_ned_m, covariance = out.target2.position_ned_m[0], out.target2.covariance[0]
        row = self.config.row
        ranges_m = (own_m, peer_m) if row == 0 else (peer_m, own_m)
        own_ned_m = inp["own_position_ned_m"]
        guardians = (own_ned_m, peer_ned_m) if row == 0 else (peer_ned_m, own_ned_m)
        return closest_corroborated_range_m(ranges_m, guardians, estimate_ned_m, covariance, self._evidence)

    def _check_peer_mission(self) -> str:
        """Compare the peer's MissionDigest with ours: "" when the missions agree, else why not (naming the
        sections that differ); logged when it changes. Before take-off a peer whose mission is not ours is
        kept from the state machine (it is "not heard": no take-off), see ``tick``."""
        rec = self.peer_link.latest(Kind.MISSION) if self.peer_link else None
        why = self._peer_mission if rec is None else ""
        if rec is not None:
            differ = differing_sections(self._fingerprints, rec.payload.sections)
            if differ:
                why = "the peer's mission differs in " + ", ".join(f"[{name}]" for name in differ)
        if why != self._peer_mission:
            self._peer_mission = why
            self._event("peer_mission", agrees=not why, why=why or None)
        return why

    def _battery_fraction(self, battery: Any) -> float:
        """The battery level for the state machine: NaN when none was received or it is unknown (-1: no
        failsafe acts on it); the flight log says when it becomes unknown and known again."""
        if battery is None:
            return math.nan
        fraction = known_battery_fraction(battery.remaining_fraction)
        unknown = fraction != fraction
        if unknown != self._battery_unknown:
            self._battery_unknown = unknown
            if unknown:
                self._event("battery_unknown", remaining_fraction=battery.remaining_fraction)
            else:
                self._event("battery_known", remaining_fraction=fraction)
        return fraction

    def tick(self) -> None:
        """One control step, synchronous from inputs to setpoint (nothing in it awaits)."""
        tick_start_s = time.monotonic()
        clocks = self.config.clocks
        now_mono, now_wall = clocks.monotonic_s(), clocks.wall_s()
        pending = self.commands.take()
        inp = self._inputs(now_mono, now_wall)
        inputs_done_s = time.monotonic()
        ages = inp["ages"]
        tel = self.adapter.telemetry
        prev = self.decision
        prev_state = prev.state if prev else MissionState.IDLE
        step = self.step_clock.step(now_wall)
        out: CoreOutputs | None = None
        core_s = 0.0
        estimator_ok = True
        if prev_state in self._core_states:
            engaged = prev_state is MissionState.TAKEDOWN
            core_start_s = time.monotonic()
            flown_before = self.core_state.velocity_cmd_ned_m_s[0, self.config.row].copy()
            out = self._run_core(step, inp, engaged)
            core_s = time.monotonic() - core_start_s
            if out is not None:
                out = self._keep_clear_of_peer(out, flown_before, now_wall)
                est = out.target2
                estimator_ok = self.estimator_health.update(
                    bool(est.valid[0]),
                    est.position_ned_m[0],
                    est.covariance[0],
                    int(self.core_state.estimator.refused_in_row[0]),
                )
        self._note_reach(out)
        zone = Zone(int(out.zone[0])) if out is not None and bool(out.target2.valid[0]) else Zone.NONE
        landed_state = tel.value("landed_state")
        battery = tel.value("battery")
        mode = self.adapter.flight_mode
        position = tel.value("position")
        relative_alt_m = position.relative_altitude_m if position is not None else math.nan
        peer = inp["peer"]
        closest_range_m = self._closest_range_m(inp, out)
        if self.watchdog.tripped and not self._watchdog_reported:
            self._watchdog_reported = True
            self._event(
                "watchdog_tripped",
                tripped_at_monotonic_s=self.watchdog.tripped_at_s,
                error=repr(self.watchdog.trip_error) if self.watchdog.trip_error else None,
            )
        peer_view, peer_age_s = self._peer_view(peer), ages["peer"]
        checked = prev_state in PEER_MISSION_CHECKED or pending.start  # this tick may reach TAKEOFF
        mission_mismatch = self._check_peer_mission() if checked else ""
        if mission_mismatch:  # not past PREFLIGHT with a peer whose mission is not ours
            peer_view, peer_age_s = None, math.inf
        facts = Facts(
            now_s=now_mono,
            autopilot_connected=ages["position"] <= self.mission.failsafe.autopilot_timeout_s,
            autopilot_healthy=self.adapter.healthy(),
            armed=self.adapter.armed,
            in_air=landed_state in AIRBORNE_LANDED_STATES,
            landed=landed_state == "ON_GROUND",
            flight_mode=mode,
            applied_command=self._applied_command,
            watchdog_tripped=self.watchdog.tripped,
            watchdog_alive=self.watchdog.alive,
            takeoff_altitude_reached=relative_alt_m
            >= self.mission.flight.takeoff_altitude_m - self.mission.flight.takeoff_tolerance_m,
            battery_fraction=self._battery_fraction(battery),
            inside_geofence=self._position_finite
            and inside_geofence(self._position_ned_m, self.mission.failsafe),
            estimator_ok=estimator_ok,
            peer_age_s=peer_age_s,
            target1_age_s=ages["target1"],
            range_age_s=ages["range"],
            range_plausible=self.range_check.plausible,
            zone=zone,
            peer=peer_view,
            closest_range_m=closest_range_m,
            start=pending.start,
            abort=pending.abort,
            engage=pending.engage,
        )
        decision = self.machine.step(facts)
        if mission_mismatch and decision.state in PEER_MISSION_CHECKED:
            decision = dataclasses.replace(decision, reason=f"{decision.reason} ({mission_mismatch})")
        self.decision = decision
        if decision.started:  # a refused `start` resets nothing (estimator, watchdog trip, clocks)
            self._new_sortie()
        if decision.takeover_mode is not None and not self._takeover_reported:
            self._takeover_reported = True
            self._event(
                "takeover",
                mode=decision.takeover_mode,
                state=decision.previous_state.name,
                action="released: offboard stream stopped, no mode command for the rest of the sortie",
            )
        if decision.changed:
            if decision.state is MissionState.TAKEOFF:
                self.step_clock.fix(now_wall)
            if self.log is not None:
                self.log.state_change(decision, t_s=now_wall, zone=zone)
            self._tell_ground_control(decision)
        self._airborne_seen = self._airborne_seen or facts.in_air
        velocity: tuple[float, float, float] | None = None
        yaw_deg = 0.0
        if out is not None and decision.command is VehicleCommand.OFFBOARD:
            velocity = tuple(out.velocity_setpoint_ned_m_s[0, self.config.row].tolist())  # type: ignore[assignment]
            yaw_deg = float(out.yaw_deg[0, self.config.row])
        elif out is not None:
            self._fly_from_measured_velocity()
        if self._protect_again and decision.changed and decision.state is MissionState.INTERCEPTED:
            self._new_target()
        assert self.commander is not None
        apply_start_s = time.monotonic()
        command = self._staggered_return(decision.command, now_mono, now_wall)
        self._applied_command = command
        sent = self.commander.apply_now(command, velocity, yaw_deg)
        if sent:
            # MAVSDK 4 only queues the setpoint; its sender thread puts it on the wire. On a busy machine
            # that thread may be waiting for this core: give it the core before the post-send work.
            os.sched_yield()
        self.ticks += 1
        timing: dict[str, Any] = {"tick_duration_ms": (time.monotonic() - tick_start_s) * 1e3}
        own = self.range_link.latest(Kind.RANGE) if self.range_link else None
        sent_s = self.commander.last_setpoint_sent_monotonic_s
        if sent and own is not None and sent_s is not None:
            # this guardian's part of "range in -> setpoint out": datagram received -> setpoint call returned
            timing["range_to_setpoint_ms"] = (sent_s - own.received_monotonic_s) * 1e3
            if self._fresh_own_range:
                # where that time went, per stage (ms): benchmarks/bench_service.py prints them
                timing["range_received_t_s"] = own.received_wall_s
                if math.isfinite(own.kernel_received_wall_s):
                    timing["range_kernel_t_s"] = own.kernel_received_wall_s
                timing["stages_ms"] = {
                    "wake": (tick_start_s - own.received_monotonic_s) * 1e3,
                    "inputs": (inputs_done_s - tick_start_s) * 1e3,
                    "core": core_s * 1e3,
                    "decide": (apply_start_s - inputs_done_s - core_s) * 1e3,
                    "setpoint_call": (sent_s - apply_start_s) * 1e3,
                }
        if self._fresh_own_range and self.peer_sender is not None:
            self.peer_sender.send_now()  # the peer gets this range now, not at the next link period
        self._write_tick(now_wall, decision, zone, out, inp, step, sent, estimator_ok, timing)
        for hook in self.tick_hooks:
            hook(self)

    def _write_tick(
        self,
        now_wall: float,
        d: Decision,
        zone: Zone,
        out: CoreOutputs | None,
        inp: dict[str, Any],
        step: int,
        sent: bool,
        estimator_ok: bool,
        timing: dict[str, float],
    ) -> None:
        row = self.config.row
        record: dict[str, Any] = {
            "t_s": now_wall,
            "state": d.state,
            "desired_state": d.desired_state,
            "zone": zone,
            "flown_zone": d.zone,
            "command": d.command.value,
            "reason": d.reason,
            "step": step,
            "position_ned_m": self._position_ned_m,
            "velocity_ned_m_s": self._velocity_ned_m_s,
            "peer_position_ned_m": self._peer_position_ned_m,
            "target1_ned_m": inp["target1"],
            "range_m": inp["own_range_m"],
            "peer_range_m": inp["peer_range_m"],
            "range_skew_s": inp["range_skew_s"],
            "input_ages_s": inp["ages"],
            "estimator_ok": estimator_ok,
            "position_sigma_m": self.estimator_health.position_sigma_m,
            "target2_estimate_ned_m": None,
            "covariance_trace": None,
            "velocity_raw_ned_m_s": None,
            "velocity_setpoint_ned_m_s": None,
            "setpoint_sent_t_s": self.commander.last_setpoint_sent_wall_s
            if sent and self.commander
            else None,
            "orbit_phase_rad": None,
            "mode": self.adapter.flight_mode,
            **timing,
        }
        if out is not None:
            record.update(
                target2_estimate_ned_m=out.target2.position_ned_m[0] if bool(out.target2.valid[0]) else None,
                covariance_trace=float(out.target2.covariance[0].trace()),  # np.trace, without its wrapper
                velocity_raw_ned_m_s=out.velocity_raw_ned_m_s[0, row],
                velocity_setpoint_ned_m_s=out.velocity_setpoint_ned_m_s[0, row],
                orbit_phase_rad=out.orbit_phase_rad,
                orbit_centre_ned_m=out.orbit_centre_ned_m[0],
                orbit_radius_m=float(out.orbit_radius_m[0]),
                safety_flags=int(out.safety_flags[0, row]),
            )
        if self.ticks % 10 == 1:
            record["links"] = {
                "peer": self.peer_link.counters() if self.peer_link else None,
                "range": self.range_link.counters() if self.range_link else None,
                "target1": self.target1_link.counters() if self.target1_link else None,
                "range_implausible_total": self.range_check.implausible_total,
                "peer_separation_total": self._peer_separation_total,
            }
        self.last_tick = record
        if self.log is not None:
            # serialised a quarter period later, off the busy moment of the setpoint (MAVSDK's sender
            # thread, the peer and the vehicle all want a core then); before the next line in any case
            self.log.tick_later(record)
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:  # a tick outside the loop (tests): write it now
                self.log.write_pending()
            else:
                loop.call_later(LOG_WRITE_DELAY_PERIODS * self.period_s, self.log.write_pending)
