"""Two guardians' cores, each on its own (lossy, stale) view, flying lagging vehicles (pure, no I/O).

What the flight service does on each drone, without the processes: guardian i runs ``core_step`` (a batch
of one with both rows) on its own fresh position and the peer's last report (position, velocity, range;
each report lost with ``loss_fraction``, as are its own ranges and its setpoints, after which the vehicle
keeps flying the last setpoint it got), flies its own row, optionally through the service's
non-cooperative separation guard (``companion.core.peer_separation``), on the mock PX4's airframe model
(``sitl.mock_autopilot.dynamics.step_powered``: the shared multicopter model, PX4's velocity controller, as
a batch of one, with the mission's ``[sim.px4]`` parameters) at five substeps a tick. Target 2 follows a
given path; a run ends at the first hit (a guardian within ``capture_radius_m`` of it). Much cheaper than a
dry run for the separation in the take-down: ``benchmarks/hardening_report.py --section separation``
prints the table, tests/test_peer_separation.py asserts on it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from companion.core.peer_separation import PeerReport, peer_separation_velocity_ned_m_s
from companion.core.step import (
    CoreInputs,
    CoreOutputs,
    CoreState,
    core_step,
    make_core_params,
    make_initial_state,
)
from companion.mission import Mission
from sitl.mock_autopilot.dynamics import AirframeState, FlightLimits, VelocityCommand, step_powered
from sitl.multicopter.params import MulticopterParams

SUBSTEPS = 5
Path = Callable[[float], np.ndarray]  # time since start (s) -> Target 2's NED position (3,)


@dataclass(frozen=True)
class TwoCoreResult:
    closest_m: float  # smallest true 3-D distance between the two vehicles
    lowest_m: float  # lowest true height of either vehicle
    hit_s: float | None  # time of the first hit, None if none
    guard_ticks: int  # ticks the peer-separation guard changed a setpoint (both guardians)
    final_m: float  # the true 3-D distance between the vehicles at the end


def parked(position_ned_m: Sequence[float]) -> Path:
    """Target 2 holding still."""
    p = np.array(position_ned_m, dtype=float)
    return lambda t: p


def straight(start_ned_m: Sequence[float], speed_m_s: float, aim_ned_m: Sequence[float]) -> Path:
    """Target 2 flying straight to ``aim_ned_m`` at ``speed_m_s`` and holding there."""
    start, aim = np.array(start_ned_m, dtype=float), np.array(aim_ned_m, dtype=float)
    span = aim - start
    length = float(np.linalg.norm(span))
    return lambda t: start + span * min(1.0, speed_m_s * t / length)


def run_two_cores(
    mission: Mission,
    target2: Path,
    *,
    steps: int,
    seed: int,
    loss_fraction: float,
    peer_guard: bool,
    capture_radius_m: float = 0.6,
    airframe: FlightLimits | None = None,
    on_step: Callable[[CoreState, CoreOutputs], object] | None = None,
    measured_velocities: bool = True,
) -> TwoCoreResult:
    """One run (see the module docstring); Target 1 parked at the origin, engagement authorised.
    ``on_step(state, outputs)`` sees guardian 1's core after each of its steps. ``measured_velocities``:
    each core is given its own vehicle's velocity and the peer's reported one, as the service does (the
    safety filter's lag-predicted separation, companion.core.safety step 4a); False: neither (step 4a off)."""
    rng = np.random.default_rng(seed)
    params = make_core_params(mission)
    dt = params.dt_s
    air = airframe or FlightLimits(MulticopterParams.from_px4(mission.sim.px4, "sim.px4."))
    sigma = mission.sensor.range_sigma_m
    states = [make_initial_state(params, 1), make_initial_state(params, 1)]
    vehicles = [AirframeState(position_ned_m=np.array(p, dtype=float)) for p in mission.guardians.start_ned_m]
    target1 = np.zeros((1, 3))
    heard: list[tuple[np.ndarray, np.ndarray, float | None, int] | None] = [None, None]  # peer's report
    flown = [np.zeros(3), np.zeros(3)]  # the setpoint each vehicle flies
    closest, lowest, hit_s, guard_ticks = np.inf, np.inf, None, 0
    for k in range(steps):
        t2 = target2(k * dt)
        p = np.array([v.position_ned_m for v in vehicles])
        ranges = np.linalg.norm(p - t2[None, :], axis=-1) + rng.normal(0.0, sigma, 2)
        range_arrived = rng.random(2) >= loss_fraction
        for i in range(2):  # guardian 1 - i's report reaches guardian i
            j = 1 - i
            if rng.random() >= loss_fraction:
                heard[i] = (p[j].copy(), vehicles[j].velocity_ned_m_s.copy(),
                            float(ranges[j]) if range_arrived[j] else None, k)
        for i in range(2):
            report = heard[i]
            if report is None:
                continue
            j = 1 - i
            peer_p, peer_v, peer_range, peer_k = report
            positions = np.zeros((1, 2, 3))
            positions[0, i], positions[0, j] = p[i], peer_p
            range_m, valid = np.zeros((1, 2)), np.zeros((1, 2), dtype=bool)
            if range_arrived[i]:
                range_m[0, i], valid[0, i] = ranges[i], True
                if peer_range is not None and peer_k == k:  # the peer's range of this tick
                    range_m[0, j], valid[0, j] = peer_range, True
            # the measured velocities, as the service passes them: its own, the peer's reported one
            velocities = np.zeros((1, 2, 3))
            velocities[0, i], velocities[0, j] = vehicles[i].velocity_ned_m_s, peer_v
            flown_before = states[i].velocity_cmd_ned_m_s[0, i].copy()
            states[i], out = core_step(
                params,
                states[i],
                CoreInputs(
                    step=k,
                    guardian_position_ned_m=positions,
                    range_m=range_m,
                    range_valid=valid,
                    target1_position_ned_m=target1,
                    engagement_authorised=np.array([True]),
                    guardian_velocity_ned_m_s=velocities if measured_velocities else None,
                ),
            )
            if on_step is not None and i == 0:
                on_step(states[i], out)
            v = out.velocity_setpoint_ned_m_s[0, i]
            if peer_guard:
                v, acted = peer_separation_velocity_ned_m_s(
                    params.safety, dt, v, flown_before, p[i], PeerReport(peer_p, peer_v, (k - peer_k) * dt)
                )
                guard_ticks += acted
                commands = states[i].velocity_cmd_ned_m_s.copy()
                commands[0, i] = v
                states[i] = dataclasses.replace(states[i], velocity_cmd_ned_m_s=commands)
            if rng.random() >= loss_fraction:  # the setpoint reaches the vehicle
                flown[i] = v
        for _ in range(SUBSTEPS):
            vehicles = [
                step_powered(v, VelocityCommand(tuple(flown[i])), air, dt / SUBSTEPS)
                for i, v in enumerate(vehicles)
            ]
            q = np.array([v.position_ned_m for v in vehicles])
            closest = min(closest, float(np.linalg.norm(q[0] - q[1])))
            lowest = min(lowest, float(-q[:, 2].min()))
            if hit_s is None and float(np.linalg.norm(q - t2, axis=-1).min()) < capture_radius_m:
                hit_s = (k + 1) * dt
        if hit_s is not None:
            break
    final = float(np.linalg.norm(vehicles[0].position_ned_m - vehicles[1].position_ned_m))
    return TwoCoreResult(closest, lowest, hit_s, guard_ticks, final)
