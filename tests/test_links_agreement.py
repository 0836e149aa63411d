"""Two state machines sharing their state over real authenticated UDP (127.0.0.1) reach the same states."""

from __future__ import annotations

import asyncio
import math
import time

from links_helpers import KEY

from companion.core.statemachine import Decision, Facts, MissionState, MissionStateMachine, PeerView, Zone
from companion.links.codec import Kind, PeerState
from companion.links.endpoint import LinkEndpoint, PeriodicSender, Signer, local_address, open_endpoint
from companion.links.keys import LinkKeys
from companion.links.validate import peer_link_config

KEYS = LinkKeys.single(KEY)


def peer_state_of(decision: Decision | None) -> PeerState | None:
    if decision is None:
        return None
    return PeerState(
        position_ned_m=(0.0, 0.0, -10.0),
        velocity_ned_m_s=(0.0, 0.0, 0.0),
        attitude_deg=(0.0, 0.0, 0.0),
        range_m=math.nan,
        range_time_s=time.time(),
        orbit_phase_rad=0.0,
        orbit_step=0,
        mission_state=decision.state,
        desired_state=decision.desired_state,
        zone=decision.zone,
        range_valid=False,
        engagement_authorised=decision.engagement_authorised,
    )


def peer_view(endpoint: LinkEndpoint) -> tuple[PeerView | None, float]:
    got = endpoint.latest(Kind.PEER_STATE)
    if got is None:
        return None, math.inf
    p = got.payload
    assert isinstance(p, PeerState)
    return PeerView.from_wire(p.mission_state, p.desired_state, p.zone), endpoint.age_s(Kind.PEER_STATE)


async def test_two_guardians_over_udp_take_off_protect_and_abort_together() -> None:
    a = await open_endpoint(("127.0.0.1", 0), peer_link_config(KEYS, 2), Signer(1, KEYS))
    b = await open_endpoint(("127.0.0.1", 0), peer_link_config(KEYS, 1), Signer(2, KEYS))
    a.default_remote, b.default_remote = local_address(b), local_address(a)
    endpoints = (a, b)
    machines = (MissionStateMachine(), MissionStateMachine())
    decisions: list[Decision | None] = [None, None]
    senders = [
        PeriodicSender(ep, lambda i=i: peer_state_of(decisions[i]), rate_hz=20.0, ping_period_s=0.2)
        for i, ep in enumerate(endpoints)
    ]
    for s in senders:
        s.start()
    seen: list[tuple[MissionState, MissionState]] = []
    try:
        deadline = time.monotonic() + 20.0  # liveness bound only
        tick = 0
        aborted_at = None
        while time.monotonic() < deadline:
            tick += 1
            for i, (ep, machine) in enumerate(zip(endpoints, machines, strict=True)):
                view, age = peer_view(ep)
                airborne = machine.state not in (MissionState.IDLE, MissionState.PREFLIGHT)
                facts = Facts(
                    now_s=time.monotonic(),
                    peer=view,
                    peer_age_s=age,
                    target1_age_s=0.05,
                    range_age_s=0.02,
                    zone=Zone.PROTECT,
                    armed=airborne,
                    in_air=airborne,
                    landed=not airborne,
                    takeoff_altitude_reached=airborne,
                    offboard_active=machine.state is MissionState.PROTECT,
                    start=tick == 1,
                    abort=i == 0 and aborted_at == tick,
                )
                decisions[i] = machine.step(facts)
            seen.append((machines[0].state, machines[1].state))
            if aborted_at is None and seen[-1] == (MissionState.PROTECT, MissionState.PROTECT):
                aborted_at = tick + 10
            if seen[-1] == (MissionState.ABORT, MissionState.ABORT):
                break
            await asyncio.sleep(0.02)
    finally:
        for s in senders:
            await s.stop()
        a.close()
        b.close()
    assert seen[-1] == (MissionState.ABORT, MissionState.ABORT), seen[-1]
    visited = {s for pair in seen for s in pair}
    assert {MissionState.PREFLIGHT, MissionState.TAKEOFF, MissionState.PROTECT} <= visited
    assert b.validator.accepted[Kind.PEER_STATE] > 0 and not b.validator.rejected
    assert a.clock_offset(2).offset_s() is not None  # pings answered on the same link
    assert "peer aborted" in machines[1].reason
