"""``guardian preflight``: what the deployment guide's checklist lets software check, before flight.

Two halves. The pure half (:func:`evaluate` and the ``check_*`` functions) turns gathered facts into one
:class:`CheckResult` row per check (PASS, FAIL or SKIP with a one-line detail) and does no I/O. The shell
(:func:`gather`) connects to the autopilot and listens on the mission's link ports for a few seconds, and
never arms, changes a mode or writes a parameter: it only reads telemetry and three to six parameters, and
sends PINGs to the peer guardian.

A check that needs something that failed (a mission, the key, the autopilot) is SKIP naming what it
needs; the command exits 0 only when no row is FAIL (a SKIP happens only after a FAIL, except the
companion-link row, which does not apply to a UDP autopilot link). The rules are those of
``docs/deploy.md`` ("Offboard safety" and "Pre-flight checklist").
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from companion.flight.autopilot import AutopilotAdapter, Battery, GlobalPosition, GpsInfo, Health
from companion.flight.frames import MissionFrame
from companion.flight.input_checks import RangePlausibility, inside_geofence, known_battery_fraction
from companion.links import (
    Kind,
    LinkKeys,
    Range,
    Signer,
    ValidatorConfig,
    open_endpoint,
    peer_link_config,
    range_feed_config,
    target1_config,
)
from companion.links.endpoint import LinkEndpoint, Received
from companion.mission import Mission


class Status(Enum):
    PASS = "PASS"
    FAIL = "FAIL"
    SKIP = "SKIP"  # not run: something it needs failed, or it does not apply (the detail says which)


@dataclass(frozen=True)
class CheckResult:
    name: str
    status: Status
    detail: str


# --------------------------------------------------------------------------- PX4 parameter rules


@dataclass(frozen=True)
class ParamRule:
    """One PX4 parameter, how to read it, and the rule a safe value obeys (``docs/deploy.md``)."""

    name: str
    is_int: bool
    rule: str  # the rule in words, printed in a failing row
    ok: Callable[[float], bool]
    unit: str = ""


OBL_ACTIONS = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold",
               6: "Terminate", 7: "Disarm"}  # fmt: skip
RCL_EXCEPT_OFFBOARD_BIT = 4

OFFBOARD_PARAM_RULES: tuple[ParamRule, ...] = (
    ParamRule("COM_OF_LOSS_T", False, "must be > 0 and <= 1.0 s", lambda v: 0.0 < v <= 1.0, " s"),
    ParamRule("COM_OBL_RC_ACT", True, "must be 5 (Hold) or 4 (Land)", lambda v: int(v) in (4, 5)),
    ParamRule(
        "COM_RCL_EXCEPT",
        True,
        "bit 2 (Offboard, value 4) must be clear",
        lambda v: not int(v) & RCL_EXCEPT_OFFBOARD_BIT,
    ),
)

# Companion link on TELEM2 (MAVLink instance 1); checked only when the autopilot URL is a serial port.
MAV_1_CONFIG_TELEM2 = 102
MAV_1_MODE_ONBOARD = 2
COMPANION_LINK_PARAMS: tuple[str, ...] = ("MAV_1_CONFIG", "MAV_1_MODE", "SER_TEL2_BAUD")
SERIAL_URL = re.compile(r"^serial(?:_flowcontrol)?://(?P<device>[^:\s]+)(?::(?P<baud>\d+))?$")


@dataclass(frozen=True)
class ParamReading:
    value: float | None = None
    error: str | None = None  # why it could not be read


def describe_value(rule: ParamRule, value: float) -> str:
    if rule.name == "COM_OBL_RC_ACT":
        return f"{int(value)} ({OBL_ACTIONS.get(int(value), 'unknown')})"
    if rule.is_int:
        return str(int(value))
    return f"{value:g}{rule.unit}"


def check_param(rule: ParamRule, reading: ParamReading | None) -> CheckResult:
    name = f"param {rule.name}"
    if reading is None or reading.value is None:
        why = reading.error if reading is not None and reading.error else "not read"
        return CheckResult(name, Status.FAIL, f"{rule.name}: {why} (rule: {rule.rule})")
    value = reading.value
    shown = describe_value(rule, value)
    if math.isfinite(value) and rule.ok(value):
        return CheckResult(name, Status.PASS, f"{rule.name} = {shown} ({rule.rule.replace('must be', 'is')})")
    return CheckResult(name, Status.FAIL, f"{rule.name} = {shown}: {rule.rule}")


def serial_baud(url: str) -> int | bool | None:
    """For a serial URL, its baud rate (None when the URL gives none); False when not a serial URL."""
    match = SERIAL_URL.match(url)
    if match is None:
        return False
    return int(match.group("baud")) if match.group("baud") else None


def check_companion_link(url: str, readings: Mapping[str, ParamReading]) -> CheckResult:
    """TELEM2 set up for the companion: MAV_1_CONFIG 102, MAV_1_MODE 2 (Onboard), SER_TEL2_BAUD = URL baud."""
    name = "companion link params"
    baud = serial_baud(url)
    if baud is False:
        why = f"{url} is not a serial link: the TELEM2 parameters do not apply"
        return CheckResult(name, Status.SKIP, why)
    values: dict[str, float] = {}
    for param in COMPANION_LINK_PARAMS:
        reading = readings.get(param)
        if reading is None or reading.value is None:
            why = reading.error if reading is not None and reading.error else "not read"
            return CheckResult(name, Status.FAIL, f"{param}: {why}")
        values[param] = reading.value
    problems = []
    if int(values["MAV_1_CONFIG"]) != MAV_1_CONFIG_TELEM2:
        problems.append(f"MAV_1_CONFIG = {int(values['MAV_1_CONFIG'])}: must be 102 (TELEM 2)")
    if int(values["MAV_1_MODE"]) != MAV_1_MODE_ONBOARD:
        problems.append(f"MAV_1_MODE = {int(values['MAV_1_MODE'])}: must be 2 (Onboard)")
    if baud is not None and int(values["SER_TEL2_BAUD"]) != baud:
        problems.append(f"SER_TEL2_BAUD = {int(values['SER_TEL2_BAUD'])}: must equal the URL's baud {baud}")
    if problems:
        return CheckResult(name, Status.FAIL, "; ".join(problems))
    return CheckResult(
        name, Status.PASS, f"MAV_1_CONFIG = 102, MAV_1_MODE = 2 (Onboard), SER_TEL2_BAUD = "
        f"{int(values['SER_TEL2_BAUD'])}",
    )  # fmt: skip


def params_to_read(url: str) -> list[tuple[str, bool]]:
    """(name, is_int) of every parameter preflight reads for this autopilot URL."""
    names = [(r.name, r.is_int) for r in OFFBOARD_PARAM_RULES]
    if serial_baud(url) is not False:
        names += [(n, True) for n in COMPANION_LINK_PARAMS]
    return names


# --------------------------------------------------------------------------- facts


@dataclass(frozen=True)
class AutopilotFacts:
    url: str
    error: str | None = None  # could not connect: why
    system_id: int | None = None
    health: Health | None = None
    gps: GpsInfo | None = None
    position: GlobalPosition | None = None
    battery: Battery | None = None
    params: Mapping[str, ParamReading] = field(default_factory=dict)


@dataclass(frozen=True)
class RangeSample:
    range_m: float
    measured_time_s: float
    valid: bool
    quality: int


@dataclass(frozen=True)
class LinkFacts:
    """What one link endpoint heard during the listening window."""

    address: str  # host:port it listened on
    error: str | None = None  # could not bind: why
    accepted: Mapping[str, int] = field(default_factory=dict)  # per datagram kind name
    rejected: Mapping[str, int] = field(default_factory=dict)  # per rejection reason
    last_age_s: float = math.inf  # age of the newest accepted datagram of the kind that matters
    round_trip_s: float = math.nan  # peer link: best PING/PONG round trip
    ranges: tuple[RangeSample, ...] = ()  # range feed: accepted returns in arrival order


@dataclass(frozen=True)
class PreflightFacts:
    drone_id: int
    listen_s: float
    mission: Mission | None
    mission_error: str | None  # the MissionError line
    key_path: str
    key_error: str | None  # the KeyFileError line
    autopilot: AutopilotFacts | None  # None: not attempted (bad URL given as autopilot.error instead)
    peer: LinkFacts | None = None  # None: not listened (needs mission and key)
    target1: LinkFacts | None = None
    range_feed: LinkFacts | None = None


# --------------------------------------------------------------------------- pure checks


def _skip(name: str, needs: str) -> CheckResult:
    return CheckResult(name, Status.SKIP, f"needs {needs}")


def check_mission(facts: PreflightFacts) -> CheckResult:
    if facts.mission is None:
        return CheckResult("mission file", Status.FAIL, facts.mission_error or "not loaded")
    m = facts.mission
    return CheckResult("mission file", Status.PASS, f"{m.mission.name!r} valid")


def check_key(facts: PreflightFacts) -> CheckResult:
    if facts.key_error is not None:
        return CheckResult("key file", Status.FAIL, facts.key_error)
    return CheckResult("key file", Status.PASS, f"{facts.key_path}: owner-only, key loaded")


def check_autopilot_reachable(ap: AutopilotFacts) -> CheckResult:
    if ap.error is not None:
        return CheckResult("autopilot reachable", Status.FAIL, ap.error)
    return CheckResult("autopilot reachable", Status.PASS, f"system {ap.system_id} on {ap.url}")


GOOD_FIXES = frozenset({"FIX_3D", "FIX_DGPS", "RTK_FLOAT", "RTK_FIXED"})


def check_autopilot_health(ap: AutopilotFacts) -> CheckResult:
    name = "autopilot health"
    h = ap.health
    if h is None:
        return CheckResult(name, Status.FAIL, "no health telemetry (SYS_STATUS) received")
    problems = [
        what
        for ok, what in (
            (h.local_position_ok, "local position not ok"),
            (h.global_position_ok, "global position not ok"),
            (h.home_position_ok, "home position not set"),
            (h.armable, "not armable (pre-arm checks fail)"),
        )
        if not ok
    ]
    gps = ap.gps
    if gps is None:
        problems.append("no GPS telemetry")
    elif gps.fix_type not in GOOD_FIXES:
        problems.append(f"GPS {gps.fix_type}, {gps.num_satellites} satellites (needs a 3D fix)")
    gps_text = f", GPS {gps.fix_type} {gps.num_satellites} sats" if gps is not None else ""
    if problems:
        return CheckResult(name, Status.FAIL, "; ".join(problems))
    return CheckResult(name, Status.PASS, f"position, home, armable{gps_text}")


def check_battery(ap: AutopilotFacts, mission: Mission) -> CheckResult:
    name = "battery"
    low = mission.failsafe.low_battery_fraction
    b = ap.battery
    if b is None:
        return CheckResult(name, Status.FAIL, "no battery telemetry received")
    if not known_battery_fraction(b.remaining_fraction) >= 0.0:  # -1 on MAVLink, or NaN
        return CheckResult(
            name,
            Status.FAIL,
            f"battery level unknown (battery_remaining {b.remaining_fraction:g}, {b.voltage_v:.1f} V): the "
            "failsafes cannot act on it; fix the battery monitoring (PX4 BAT1_* parameters)",
        )
    text = f"{b.remaining_fraction:.0%} ({b.voltage_v:.1f} V)"
    if b.remaining_fraction > low:
        return CheckResult(name, Status.PASS, f"{text} > failsafe.low_battery_fraction {low:.0%}")
    return CheckResult(name, Status.FAIL, f"{text}: must be above failsafe.low_battery_fraction {low:.0%}")


def start_ned_m(position: GlobalPosition, mission: Mission) -> tuple[float, float, float]:
    o = mission.mission.origin
    ned = MissionFrame(o.lat_deg, o.lon_deg, o.alt_m).to_ned_m(
        position.latitude_deg, position.longitude_deg, position.absolute_altitude_m
    )
    return float(ned[0]), float(ned[1]), float(ned[2])


def check_geofence(ap: AutopilotFacts, mission: Mission) -> CheckResult:
    """The vehicle's position now, in the mission frame, inside the mission's geofence cylinder."""
    name = "start inside geofence"
    if ap.position is None:
        return CheckResult(name, Status.FAIL, "no position telemetry received")
    north, east, down = start_ned_m(ap.position, mission)
    f = mission.failsafe
    where = f"start N {north:.1f} E {east:.1f} m, height {-down:.1f} m"
    fence = f"radius {f.geofence_radius_m:g} m, max altitude {f.geofence_max_altitude_m:g} m"
    if all(map(math.isfinite, (north, east, down))) and inside_geofence(np.array([north, east, down]), f):
        return CheckResult(name, Status.PASS, f"{where} ({math.hypot(north, east):.1f} m) inside {fence}")
    return CheckResult(
        name, Status.FAIL, f"{where}: {math.hypot(north, east):.1f} m from the origin, outside the "
        f"geofence ({fence}; failsafe.geofence_*)",
    )  # fmt: skip


def check_altitude_envelope(ap: AutopilotFacts, mission: Mission) -> CheckResult:
    """Heights are metres above the mission origin (``safety.altitude_floor_m``/``ceiling_m``).

    The floor must not lie below the ground the drone starts from (a floor under the ground does not keep
    the drone off it), and the take-off height (start + ``flight.takeoff_altitude_m``) must be under the
    ceiling and the geofence's maximum altitude (the drone climbs there before Guardian's filter acts).
    """
    name = "start altitude envelope"
    if ap.position is None:
        return CheckResult(name, Status.FAIL, "no position telemetry received")
    height_m = -start_ned_m(ap.position, mission)[2]
    s, fl, f = mission.safety, mission.flight, mission.failsafe
    takeoff_m = height_m + fl.takeoff_altitude_m
    top_m = min(s.altitude_ceiling_m, f.geofence_max_altitude_m)
    problems = []
    if not math.isfinite(height_m):
        problems.append("start height is not finite")
    else:
        if height_m > s.altitude_floor_m:
            problems.append(
                f"start height {height_m:.1f} m is above safety.altitude_floor_m {s.altitude_floor_m:g} m "
                "(the floor must not be below the ground; check mission.origin.alt_m)"
            )
        if takeoff_m > top_m:
            problems.append(
                f"take-off height {takeoff_m:.1f} m (start + flight.takeoff_altitude_m) is above the "
                f"ceiling {top_m:g} m (safety.altitude_ceiling_m / failsafe.geofence_max_altitude_m)"
            )
    if problems:
        return CheckResult(name, Status.FAIL, "; ".join(problems))
    return CheckResult(
        name, Status.PASS, f"start height {height_m:.1f} m <= floor {s.altitude_floor_m:g} m; take-off "
        f"height {takeoff_m:.1f} m <= ceiling {top_m:g} m",
    )  # fmt: skip


def _rejections(link: LinkFacts) -> str:
    if not link.rejected:
        return ""
    parts = ", ".join(f"{n} {reason}" for reason, n in sorted(link.rejected.items()))
    return f"; rejected: {parts}"


def check_peer(link: LinkFacts, facts: PreflightFacts, timeout_s: float) -> CheckResult:
    """Reachable = a valid PEER_STATE, or a PONG to our PING, from the other guardian."""
    name = "peer reachable"
    peer_id = 3 - facts.drone_id
    if link.error is not None:
        return CheckResult(name, Status.FAIL, link.error)
    states, pongs = link.accepted.get("PEER_STATE", 0), link.accepted.get("PONG", 0)
    if states and link.last_age_s <= timeout_s:
        return CheckResult(name, Status.PASS, f"{states} PEER_STATE from drone {peer_id}{_rejections(link)}")
    if pongs:
        rtt = f", round trip {link.round_trip_s * 1e3:.1f} ms" if math.isfinite(link.round_trip_s) else ""
        return CheckResult(name, Status.PASS, f"{pongs} PONG from drone {peer_id}{rtt}{_rejections(link)}")
    return CheckResult(
        name, Status.FAIL, f"nothing valid from drone {peer_id} on {link.address} in {facts.listen_s:g} s "
        f"(no PEER_STATE, no PONG){_rejections(link)}",
    )  # fmt: skip


def check_target1(link: LinkFacts, facts: PreflightFacts, timeout_s: float) -> CheckResult:
    name = "Target 1 heard"
    if link.error is not None:
        return CheckResult(name, Status.FAIL, link.error)
    count = link.accepted.get("TARGET1", 0)
    if count and link.last_age_s <= timeout_s:
        return CheckResult(name, Status.PASS, f"{count} TARGET1, last {link.last_age_s:.2f} s ago")
    last = f", last {link.last_age_s:.1f} s ago" if count else ""
    return CheckResult(
        name, Status.FAIL, f"{count} TARGET1 on {link.address} in {facts.listen_s:g} s{last} "
        f"(failsafe.target1_timeout_s {timeout_s:g} s){_rejections(link)}",
    )  # fmt: skip


def check_range_live(link: LinkFacts, facts: PreflightFacts, timeout_s: float) -> CheckResult:
    name = "range feed live"
    if link.error is not None:
        return CheckResult(name, Status.FAIL, link.error)
    count = len(link.ranges)
    if count and link.last_age_s <= timeout_s:
        returns = sum(1 for r in link.ranges if r.valid)
        return CheckResult(
            name, Status.PASS, f"{count} RANGE ({returns} with a return), last {link.last_age_s:.2f} s ago"
        )
    last = f", last {link.last_age_s:.1f} s ago" if count else ""
    return CheckResult(
        name, Status.FAIL, f"{count} RANGE on {link.address} in {facts.listen_s:g} s{last} "
        f"(failsafe.range_timeout_s {timeout_s:g} s){_rejections(link)}",
    )  # fmt: skip


def check_range_plausible(link: LinkFacts, mission: Mission) -> CheckResult:
    """The service's own rule (companion.flight.input_checks.RangePlausibility) over the returns heard.

    FAIL when ``failsafe.implausible_ticks`` returns in a row were implausible (the service would raise
    RANGE_IMPLAUSIBLE) or when the newest return is implausible. No return at all (no Target 2 in
    sight, ``valid`` false) is plausible: the feed is live and reports nothing.
    """
    name = "range feed plausible"
    check = RangePlausibility(mission.failsafe, mission.sensor.range_sigma_m)
    tripped = False
    last_ok = True
    returns = [r for r in link.ranges if r.valid]
    for r in returns:
        last_ok = check.check(r.range_m, r.measured_time_s, r.quality)
        tripped = tripped or not check.plausible
    if not returns:
        return CheckResult(name, Status.PASS, "no return in the window (nothing in range)")
    f = mission.failsafe
    limits = (
        f"max_range_m {f.max_range_m:g}, min_range_quality {f.min_range_quality}, "
        f"max_range_rate_m_s {f.max_range_rate_m_s:g}"
    )
    summary = (
        f"{check.implausible_total} of {len(returns)} returns implausible, last {returns[-1].range_m:.2f} m"
    )
    if tripped or not last_ok:
        return CheckResult(name, Status.FAIL, f"{summary} (failsafe: {limits})")
    return CheckResult(name, Status.PASS, summary)


def evaluate(facts: PreflightFacts) -> list[CheckResult]:
    """Every check's row, in the order the table prints them."""
    rows = [check_mission(facts), check_key(facts)]
    ap, mission = facts.autopilot, facts.mission
    names_needing_ap = ["autopilot health", *(f"param {r.name}" for r in OFFBOARD_PARAM_RULES)]
    if ap is None:
        rows.append(CheckResult("autopilot reachable", Status.FAIL, "not attempted"))
    else:
        rows.append(check_autopilot_reachable(ap))
    ap_ok = ap is not None and ap.error is None
    if ap_ok:
        assert ap is not None
        rows.append(check_autopilot_health(ap))
        rows += [check_param(rule, ap.params.get(rule.name)) for rule in OFFBOARD_PARAM_RULES]
        rows.append(check_companion_link(ap.url, ap.params))
    else:
        rows += [_skip(n, "the autopilot") for n in names_needing_ap]
        rows.append(_skip("companion link params", "the autopilot"))
    for name, check in (
        ("battery", check_battery),
        ("start inside geofence", check_geofence),
        ("start altitude envelope", check_altitude_envelope),
    ):
        if mission is None:
            rows.append(_skip(name, "a valid mission file"))
        elif not ap_ok:
            rows.append(_skip(name, "the autopilot"))
        else:
            assert ap is not None
            rows.append(check(ap, mission))
    link_needs = "a valid mission file" if mission is None else "the key file" if facts.key_error else None
    f = mission.failsafe if mission is not None else None
    for name, link, check_link in (
        ("peer reachable", facts.peer, lambda lk: check_peer(lk, facts, f.peer_timeout_s)),
        ("Target 1 heard", facts.target1, lambda lk: check_target1(lk, facts, f.target1_timeout_s)),
        ("range feed live", facts.range_feed, lambda lk: check_range_live(lk, facts, f.range_timeout_s)),
    ):
        if link_needs is not None or link is None:
            rows.append(_skip(name, link_needs or "the link ports"))
        else:
            rows.append(check_link(link))
    live = rows[-1]
    if live.status is Status.PASS and mission is not None and facts.range_feed is not None:
        rows.append(check_range_plausible(facts.range_feed, mission))
    else:
        rows.append(_skip("range feed plausible", "a live range feed"))
    return rows


def all_passed(rows: Sequence[CheckResult]) -> bool:
    """True when no row failed (SKIPs follow a FAIL, except the not-applicable companion-link row)."""
    return not any(r.status is Status.FAIL for r in rows)


def format_table(rows: Sequence[CheckResult]) -> str:
    width = max(len(r.name) for r in rows)
    lines = [f"{'check':<{width}}  result  detail", f"{'-' * width}  ------  ------"]
    lines += [f"{r.name:<{width}}  {r.status.value:<6}  {r.detail}" for r in rows]
    failed = sum(r.status is Status.FAIL for r in rows)
    lines.append("preflight: all checks passed" if failed == 0 else f"preflight: {failed} check(s) FAILED")
    return "\n".join(lines)


def as_json(rows: Sequence[CheckResult]) -> dict[str, object]:
    return {
        "ok": all_passed(rows),
        "checks": [{"name": r.name, "status": r.status.value, "detail": r.detail} for r in rows],
    }


# --------------------------------------------------------------------------- the asyncio gatherer


@dataclass(frozen=True)
class GatherConfig:
    drone_id: int
    autopilot_url: str
    listen_s: float = 3.0
    connect_timeout_s: float = 10.0
    ping_period_s: float = 0.5


TELEMETRY_GRACE_S = 2.0  # after connecting, wait at least this long for complete, healthy telemetry


async def gather_autopilot(url: str, connect_timeout_s: float, until_monotonic_s: float) -> AutopilotFacts:
    """Connect, read the parameters, and wait for complete, healthy telemetry until the deadline (but at
    least ``TELEMETRY_GRACE_S`` after connecting). Read only: nothing is commanded or written. Any
    failure becomes ``AutopilotFacts.error`` (a row), never an exception."""
    from companion.flight.autopilot import AutopilotAdapter, AutopilotError

    adapter = AutopilotAdapter(url)
    try:
        await adapter.connect(timeout_s=connect_timeout_s)
        return await _query(adapter, until_monotonic_s)
    except AutopilotError as error:
        return AutopilotFacts(url, error=str(error))
    except Exception as error:  # an unexpected MAVSDK failure: still a row, not a traceback
        return AutopilotFacts(url, error=f"querying the autopilot failed: {type(error).__name__}: {error}")
    finally:
        await adapter.close()


async def _query(adapter: AutopilotAdapter, until_monotonic_s: float) -> AutopilotFacts:
    from companion.flight.autopilot import AutopilotError

    system_id = await adapter.system_id()
    params: dict[str, ParamReading] = {}
    for name, is_int in params_to_read(adapter.url):
        try:
            value = await (adapter.get_param_int(name) if is_int else adapter.get_param_float(name))
            params[name] = ParamReading(float(value))
        except AutopilotError as error:
            reason = str(error).replace(f"reading parameter {name} failed: ", "could not read: ")
            params[name] = ParamReading(error=reason)
    tel = adapter.telemetry
    until_monotonic_s = max(until_monotonic_s, time.monotonic() + TELEMETRY_GRACE_S)

    def complete() -> bool:
        have = all(tel.value(k) is not None for k in ("position", "battery", "gps_info", "health"))
        return have and adapter.healthy()

    while not complete() and time.monotonic() < until_monotonic_s:
        await asyncio.sleep(0.05)
    return AutopilotFacts(
        adapter.url,
        system_id=system_id,
        health=tel.value("health"),
        gps=tel.value("gps_info"),
        position=tel.value("position"),
        battery=tel.value("battery"),
        params=params,
    )


async def gather(
    config: GatherConfig,
    mission: Mission | None,
    mission_error: str | None,
    key_path: str,
    keys: LinkKeys | None,
    key_error: str | None,
    url_error: str | None = None,
) -> PreflightFacts:
    """Listen on the links and query the autopilot at the same time (``config.listen_s`` at least).

    ``url_error`` (a malformed ``--autopilot``) is reported as the autopilot's failure without connecting.
    """
    listen_until_s = time.monotonic() + config.listen_s
    ap_task = None
    if url_error is None:
        ap_task = asyncio.create_task(
            gather_autopilot(config.autopilot_url, config.connect_timeout_s, listen_until_s)
        )
    links: dict[str, LinkFacts | None] = {"peer": None, "target1": None, "range_feed": None}
    try:
        if mission is not None and keys is not None:
            links = await _listen(config, mission, keys, listen_until_s)
    except BaseException:
        if ap_task is not None:
            ap_task.cancel()
        raise
    autopilot = AutopilotFacts(config.autopilot_url, error=url_error) if ap_task is None else await ap_task
    return PreflightFacts(
        drone_id=config.drone_id,
        listen_s=config.listen_s,
        mission=mission,
        mission_error=mission_error,
        key_path=key_path,
        key_error=key_error,
        autopilot=autopilot,
        **links,
    )


@dataclass(frozen=True)
class _LinkSpec:
    """One link preflight listens on: this drone's port for it, who may send, what counts as heard."""

    name: str  # key in PreflightFacts
    port: int
    config: ValidatorConfig
    heard_kind: Kind  # the datagram kind whose age is reported
    signer: Signer | None = None  # the peer link only: preflight PINGs the peer
    remote: tuple[str, int] | None = None


def _link_specs(config: GatherConfig, mission: Mission, keys: LinkKeys) -> list[_LinkSpec]:
    from companion.flight.service import RANGE_SENDER_BASE, TARGET1_SENDER_ID  # the service's sender ids

    links, row = mission.links, config.drone_id - 1
    return [
        _LinkSpec(
            "peer",
            links.peer_ports[row],
            peer_link_config(keys, 3 - config.drone_id),
            Kind.PEER_STATE,
            Signer(config.drone_id, keys),
            (links.peer_host, links.peer_ports[1 - row]),
        ),
        _LinkSpec("target1", links.target1_ports[row], target1_config(keys, TARGET1_SENDER_ID), Kind.TARGET1),
        _LinkSpec(
            "range_feed",
            links.range_ports[row],
            range_feed_config(keys, RANGE_SENDER_BASE + config.drone_id),
            Kind.RANGE,
        ),
    ]


async def _listen(
    config: GatherConfig, mission: Mission, keys: LinkKeys, until_monotonic_s: float
) -> dict[str, LinkFacts | None]:
    """Bind this drone's three link ports, PING the peer, and report what each heard until the deadline."""
    host = mission.links.bind_host
    ranges: list[RangeSample] = []

    def on_range(received: Received) -> None:
        r = received.payload
        if isinstance(r, Range):
            ranges.append(RangeSample(r.range_m, r.measured_time_s, r.valid, r.quality))

    specs = _link_specs(config, mission, keys)
    endpoints: dict[str, LinkEndpoint] = {}
    out: dict[str, LinkFacts | None] = {}
    for spec in specs:
        try:
            endpoints[spec.name] = await open_endpoint(
                (host, spec.port),
                spec.config,
                spec.signer,
                remote=spec.remote,
                on_datagram=on_range if spec.heard_kind is Kind.RANGE else None,
            )
        except OSError as error:
            out[spec.name] = LinkFacts(
                f"{host}:{spec.port}",
                error=f"cannot listen on {host}:{spec.port} ({error.strerror or error}): stop this drone's "
                f"guardian service first (systemctl stop guardian@{config.drone_id})",
            )
    try:
        peer = endpoints.get("peer")
        while time.monotonic() < until_monotonic_s:
            if peer is not None:
                peer.send_ping()
            await asyncio.sleep(min(config.ping_period_s, max(0.0, until_monotonic_s - time.monotonic())))
        await asyncio.sleep(0.05)  # let the answer to the last PING arrive
    finally:
        for endpoint in endpoints.values():
            endpoint.close()
    for spec in specs:
        endpoint = endpoints.get(spec.name)
        if endpoint is None:
            continue
        counters = endpoint.validator.counters()
        best = endpoint.clock_offset(3 - config.drone_id).best() if spec.name == "peer" else None
        out[spec.name] = LinkFacts(
            f"{host}:{spec.port}",
            accepted=counters["accepted"],
            rejected=counters["rejected"],
            last_age_s=endpoint.age_s(spec.heard_kind),
            round_trip_s=best.delay_s if best is not None else math.nan,
            ranges=tuple(ranges) if spec.heard_kind is Kind.RANGE else (),
        )
    return out
