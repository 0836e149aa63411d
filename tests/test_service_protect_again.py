"""after_interception = "protect" in the service: the mission maps to the machine, and entering INTERCEPTED
forgets the intercepted Target 2 (pure: the service is built, nothing is opened)."""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.core.statemachine import MissionState
from companion.flight.service import GuardianService, ServiceConfig, state_machine_config
from companion.links import LinkKeys
from companion.mission import load_mission

KEYS = LinkKeys.single(bytes(range(32)))


def test_state_machine_config_carries_after_interception_and_the_duration() -> None:
    soak = state_machine_config(load_mission("soak"))
    assert (soak.after_interception, soak.mission_duration_s) == ("protect", 1800.0)
    assert state_machine_config(load_mission("dryrun")).after_interception == "return"


def test_entering_intercepted_resets_the_per_target_core_state_only() -> None:
    service = GuardianService(ServiceConfig(load_mission("soak"), 1, "udpin://127.0.0.1:1", KEYS))
    assert MissionState.INTERCEPTED in service._core_states
    s = service.core_state
    est = dataclasses.replace(
        s.estimator,
        initialised=np.array([True]),
        position_ned_m=np.array([[40.0, 20.0, -15.0]]),
        rejected_count=np.array([7]),
    )
    command = np.full((1, 2, 3), 1.5)
    service.core_state = dataclasses.replace(
        s, estimator=est, zone=np.array([3]), flown_zone=np.array([3]), r3_m=np.array([0.7]),
        target1_prev_ned_m=np.array([[5.0, 1.0, 0.0]]), has_target1_prev=np.array([True]),
        velocity_cmd_ned_m_s=command,
    )  # fmt: skip
    service.range_check.check(2.0, 100.0, 90)
    service._new_target()
    after = service.core_state
    assert not after.estimator.initialised[0] and after.estimator.rejected_count[0] == 0
    assert after.zone[0] == 1 and after.flown_zone[0] == 1 and after.r3_m[0] == service.core_params.r2_m
    np.testing.assert_array_equal(after.velocity_cmd_ned_m_s, command)  # the acceleration limit's start
    np.testing.assert_array_equal(after.target1_prev_ned_m, [[5.0, 1.0, 0.0]])
    assert after.has_target1_prev[0]
    assert np.isnan(service.range_check.last_range_m)  # a new target's first range is not a jump


def test_return_mode_service_does_not_run_the_core_in_intercepted() -> None:
    service = GuardianService(ServiceConfig(load_mission("dryrun"), 1, "udpin://127.0.0.1:1", KEYS))
    assert MissionState.INTERCEPTED not in service._core_states
