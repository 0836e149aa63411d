"""What QGroundControl is told: one STATUSTEXT per mission state change and failsafe, with a severity.

The service sends it to the autopilot through MAVSDK's server utility (``AutopilotAdapter.send_status_text``);
PX4 shows it in QGroundControl only if it forwards MAVLink from the companion's link to the ground link:
``MAV_1_FORWARD`` = 1 on the companion's instance (TELEM2) *and* ``MAV_0_FORWARD`` = 1 on the ground
link's instance (TELEM1). PX4 forwards a message received on an instance with forwarding on to every
other instance with forwarding on (``src/modules/mavlink/mavlink_main.cpp``: ``Mavlink::handle_message``
and ``Mavlink::forward_message``).

Severities (MAV_SEVERITY names, as MAVSDK's ``StatusTextType``): FAILSAFE is CRITICAL, ABORT is WARNING,
TAKEDOWN (take-down authorised and flown) is NOTICE, every other state INFO. The text is at most 49
characters, so it goes out as one STATUSTEXT (MAVSDK follows a text of a full 50 characters with an
empty second chunk, seen at the mock): ``G<drone> <STATE>: <reason>``, cut with "...".
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.core.statemachine import Decision, MissionState

MAX_STATUSTEXT_CHARS = 49  # STATUSTEXT holds 50; MAVSDK follows a full 50 with an empty chunk
SEVERITY_OF_STATE = {
    MissionState.FAILSAFE: "CRITICAL",
    MissionState.ABORT: "WARNING",
    MissionState.TAKEDOWN: "NOTICE",
}


@dataclass(frozen=True)
class StatusText:
    severity: str  # DEBUG, INFO, NOTICE, WARNING, ERROR, CRITICAL, ALERT, EMERGENCY
    text: str


def status_text_for(drone_id: int, decision: Decision) -> StatusText | None:
    """The STATUSTEXT for a decision that changed the state, else None."""
    if not decision.changed:
        return None
    severity = SEVERITY_OF_STATE.get(decision.state, "INFO")
    text = f"G{drone_id} {decision.state.name}: {decision.reason}"
    if len(text) > MAX_STATUSTEXT_CHARS:
        text = text[: MAX_STATUSTEXT_CHARS - 3] + "..."
    return StatusText(severity, text)
