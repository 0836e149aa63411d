"""The dry run's end report: pure maths on the world's truth, the services' flight logs, the mocks'
setpoint receipts and the services' last `status` replies; and the report's text.

Inputs (all times are wall clock, Unix seconds):

- ``truth``: the world's records, each ``{"t_s", "story_t_s" (None before the story), "target1_ned_m",
  "target2_ned_m", "guardians": [{"ned_m", "velocity_ned_m_s", "mode", "armed", "landed"}, x2]}``
- ``logs[i]``: guardian i+1's flight-log records (``companion.flight.flightlog``: ticks and state events)
- ``receipts[i]``: ``(t_s, (vx, vy, vz))`` of every SET_POSITION_TARGET_LOCAL_NED the mock received

Phases: a tick's phase is the core's decided zone (``zone``: PROTECT/MONITOR/TAKEDOWN = Ω1/Ω2/Ω3) while
the guardian flies the mission ladder, as ``guardian sim`` counts it; estimation error = |estimate - the
world's Target 2 at the tick's time|, counted until the hit (the simulator stops at capture too).
Tracking error: the horizontal orbit-radius error against the true centre (``tracking_errors``); the
simulator's |p - centre - o_i| needs the orbit offset o_i, which the flight log does not carry.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from companion.mission import Mission

PHASES = ("PROTECT", "MONITOR", "TAKEDOWN")
ZONE_CODES = {1: "PROTECT", 2: "MONITOR", 3: "TAKEDOWN"}
LATENCY_MATCH_TOLERANCE_M_S = 1e-3
LATENCY_WINDOW_S = (-0.005, 0.5)  # the receipt may precede the call's return by a little


def ticks(log: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in log if r.get("type") == "tick" and isinstance(r.get("t_s"), int | float)]


def state_events(log: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in log if r.get("type") == "event" and r.get("event") == "state"]


def phase_of(tick: Mapping[str, Any]) -> str | None:
    """The decided zone of a tick flown on the mission ladder, else None."""
    if tick.get("state") not in PHASES:
        return None
    zone = tick.get("zone")
    if isinstance(zone, int) and zone in ZONE_CODES:
        return ZONE_CODES[zone]
    if isinstance(zone, str) and zone in PHASES:
        return zone
    return tick.get("state")


def _vec(value: Any) -> np.ndarray | None:
    if not isinstance(value, list | tuple) or len(value) != 3:
        return None
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in value):
        return None
    return np.asarray(value, dtype=float)


class TruthSeries:
    """The world's records as arrays, interpolated at any wall time."""

    def __init__(self, truth: Sequence[Mapping[str, Any]]) -> None:
        rows = [r for r in truth if isinstance(r.get("t_s"), int | float)]
        self.t_s = np.array([r["t_s"] for r in rows], dtype=float)
        self.target1 = np.array([r["target1_ned_m"] for r in rows], dtype=float).reshape(-1, 3)
        self.target2 = np.array([r["target2_ned_m"] for r in rows], dtype=float).reshape(-1, 3)
        self.guardians = np.array(
            [[g["ned_m"] for g in r["guardians"]] for r in rows], dtype=float
        ).reshape(-1, 2, 3)
        self.velocities = np.array(
            [[g["velocity_ned_m_s"] for g in r["guardians"]] for r in rows], dtype=float
        ).reshape(-1, 2, 3)
        self.airborne = np.array(
            [[not g["landed"] for g in r["guardians"]] for r in rows], dtype=bool
        ).reshape(-1, 2)
        self.story = np.array([r.get("story_t_s") is not None for r in rows], dtype=bool)

    def __len__(self) -> int:
        return len(self.t_s)

    def at(self, series: np.ndarray, t_s: float) -> np.ndarray:
        """Linear interpolation of ``series`` (N,3) at ``t_s`` (clamped to the recorded span)."""
        return np.array([np.interp(t_s, self.t_s, series[:, k]) for k in range(3)])


def rms(values: Sequence[float]) -> float | None:
    return float(math.sqrt(np.mean(np.square(values)))) if len(values) else None


def estimation_errors(
    log: Sequence[Mapping[str, Any]], truth: TruthSeries, until_t_s: float | None
) -> dict[str, list[tuple[float, float]]]:
    """Per phase: (t_s, |estimate - true Target 2|) of every tick with an estimate, before ``until_t_s``."""
    out: dict[str, list[tuple[float, float]]] = {p: [] for p in PHASES}
    for tick in ticks(log):
        t = float(tick["t_s"])
        if until_t_s is not None and t > until_t_s:
            break
        phase, estimate = phase_of(tick), _vec(tick.get("target2_estimate_ned_m"))
        if phase is None or estimate is None or not len(truth):
            continue
        out[phase].append((t, float(np.linalg.norm(estimate - truth.at(truth.target2, t)))))
    return out


def tracking_errors(
    log: Sequence[Mapping[str, Any]],
    drone: int,
    truth: TruthSeries,
    mission: Mission,
    until_t_s: float | None,
) -> tuple[dict[str, list[float]], str]:
    """Per phase horizontal orbit-radius errors of guardian ``drone``: ||p - c|_xy - r| with p and c
    (Target 1's virtual point in Ω1, Target 2 in Ω2/Ω3) from the world's truth and r the tick's commanded
    ``orbit_radius_m`` (r1 / r2 from the mission when the tick has none; then Ω3 is not scored).
    The shape vector's horizontal part has length r exactly, so a perfectly tracking guardian scores 0.
    Ticks within ``sim.settle_s`` of a change of flown state are skipped, as in ``guardian sim``."""
    out: dict[str, list[float]] = {p: [] for p in PHASES}
    h = mission.control.height_above_target1_m
    nominal = {"PROTECT": mission.control.r1_m, "MONITOR": mission.control.r2_m}
    settle_s = mission.sim.settle_s
    kind = "horizontal orbit-radius error, nominal radius"
    previous_state, changed_at = None, -math.inf
    for tick in ticks(log):
        t = float(tick["t_s"])
        if until_t_s is not None and t > until_t_s:
            break
        state = tick.get("state")
        if state != previous_state:
            previous_state, changed_at = state, t
        if state not in PHASES or t - changed_at < settle_s or not len(truth):
            continue
        radius = tick.get("orbit_radius_m")
        if isinstance(radius, int | float) and math.isfinite(radius):
            kind = "horizontal orbit-radius error, commanded radius"
        else:
            radius = nominal.get(state)
            if radius is None:
                continue
        position = truth.at(truth.guardians[:, drone - 1, :], t)
        if state == "PROTECT":
            centre = truth.at(truth.target1, t) - np.array([0.0, 0.0, h])
        else:
            centre = truth.at(truth.target2, t)
        out[state].append(abs(float(np.linalg.norm(position[:2] - centre[:2])) - float(radius)))
    return out, kind


def separations(truth: TruthSeries) -> dict[str, float | None]:
    """Minimum true distances while airborne: guardian to guardian (both up), each guardian to Target 1."""
    if not len(truth):
        return {"guardians_m": None, "guardian1_to_target1_m": None, "guardian2_to_target1_m": None}
    both = truth.airborne.all(axis=1)
    gap = np.linalg.norm(truth.guardians[:, 0, :] - truth.guardians[:, 1, :], axis=1)
    out: dict[str, float | None] = {"guardians_m": float(gap[both].min()) if both.any() else None}
    for i in range(2):
        up = truth.airborne[:, i]
        d = np.linalg.norm(truth.guardians[:, i, :] - truth.target1, axis=1)
        out[f"guardian{i + 1}_to_target1_m"] = float(d[up].min()) if up.any() else None
    return out


def max_speeds(truth: TruthSeries) -> list[float | None]:
    """Each guardian's highest true 3-D speed."""
    if not len(truth):
        return [None, None]
    speed = np.linalg.norm(truth.velocities, axis=2)
    return [float(speed[:, i].max()) for i in range(2)]


def setpoint_latencies(
    log: Sequence[Mapping[str, Any]], receipts: Sequence[tuple[float, Sequence[float]]]
) -> tuple[list[float], int]:
    """(latencies in s, ticks with a setpoint that no receipt matched).

    A tick's setpoint (``velocity_setpoint_ned_m_s`` sent at ``setpoint_sent_t_s``) is matched to the
    first receipt at the mock, inside ``LATENCY_WINDOW_S`` of the send time and not before the previous
    match, whose velocity equals it within ``LATENCY_MATCH_TOLERANCE_M_S`` (the wire carries float32;
    MAVSDK's own 20 Hz re-sends of an older value do not match a new one).
    """
    times = np.array([r[0] for r in receipts], dtype=float)
    values = np.array([r[1] for r in receipts], dtype=float).reshape(-1, 3)
    latencies: list[float] = []
    unmatched = 0
    floor = 0
    for tick in ticks(log):
        sent, setpoint = tick.get("setpoint_sent_t_s"), _vec(tick.get("velocity_setpoint_ned_m_s"))
        if not isinstance(sent, int | float) or setpoint is None:
            continue
        lo = max(floor, int(np.searchsorted(times, sent + LATENCY_WINDOW_S[0])))
        hi = int(np.searchsorted(times, sent + LATENCY_WINDOW_S[1]))
        found = None
        for j in range(lo, hi):
            if np.all(np.abs(values[j] - setpoint) <= LATENCY_MATCH_TOLERANCE_M_S):
                found = j
                break
        if found is None:
            unmatched += 1
            continue
        latencies.append(float(times[found] - sent))
        floor = found
    return latencies, unmatched


def percentiles_ms(latencies: Sequence[float]) -> dict[str, float | None]:
    if not latencies:
        return {"median_ms": None, "p99_ms": None, "count": 0}
    arr = np.asarray(latencies) * 1e3
    return {"median_ms": float(np.median(arr)), "p99_ms": float(np.percentile(arr, 99)), "count": len(arr)}


def timeline(log: Sequence[Mapping[str, Any]], t0_s: float) -> list[dict[str, Any]]:
    """State changes: seconds since ``t0_s``, from, to, reason."""
    out = []
    for event in state_events(log):
        t = event.get("t_s", event.get("wall_time_s"))
        out.append(
            {
                "t_s": float(t) - t0_s if isinstance(t, int | float) else None,
                "previous": event.get("previous"),
                "state": event.get("state"),
                "reason": event.get("reason"),
            }
        )
    return out


def final_state(log: Sequence[Mapping[str, Any]]) -> str | None:
    state = None
    for record in log:
        if record.get("type") == "tick" and isinstance(record.get("state"), str):
            state = record["state"]
        elif record.get("type") == "event" and record.get("event") == "state":
            state = record.get("state", state)
    return state


def last_link_counters(log: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The latest ``links`` counters a tick of the log carries (the service logs them every few ticks)."""
    for record in reversed(log):
        if record.get("type") == "tick" and isinstance(record.get("links"), Mapping):
            return {"links": record["links"]}
    return None


def rejection_counters(status: Mapping[str, Any] | None) -> dict[str, dict[str, int]]:
    """Every ``rejected`` table in a record (a tick's links or a `status` reply), by its path."""
    found: dict[str, dict[str, int]] = {}

    def walk(node: Any, path: str) -> None:
        if isinstance(node, Mapping):
            for key, value in node.items():
                here = f"{path}.{key}" if path else str(key)
                if key == "rejected" and isinstance(value, Mapping):
                    found[path or "rejected"] = {
                        str(k): int(v) for k, v in value.items() if isinstance(v, int)
                    }
                else:
                    walk(value, here)

    walk(status or {}, "")
    return found


def _phase_rms(errors: Mapping[str, Sequence[float]]) -> dict[str, float | None]:
    return {p.lower(): rms(list(errors.get(p, ()))) for p in PHASES}


def summarise(
    *,
    mission: Mission,
    truth_records: Sequence[Mapping[str, Any]],
    logs: Sequence[Sequence[Mapping[str, Any]]],
    receipts: Sequence[Sequence[tuple[float, Sequence[float]]]],
    statuses: Sequence[Mapping[str, Any] | None],
    t0_s: float,
    hit: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """Everything the report prints, JSON-ready."""
    truth = TruthSeries(truth_records)
    until = hit["t_s"] if hit else None
    estimation = [estimation_errors(log, truth, until) for log in logs]
    both = {p: [e for per in estimation for _, e in per[p]] for p in PHASES}
    tracking = [tracking_errors(log, i + 1, truth, mission, until) for i, log in enumerate(logs)]
    latency_all: list[float] = []
    unmatched = 0
    per_drone_latency = []
    for log, rec in zip(logs, receipts, strict=True):
        lat, miss = setpoint_latencies(log, rec)
        latency_all += lat
        unmatched += miss
        per_drone_latency.append(percentiles_ms(lat))
    return {
        "guardians": [
            {
                "drone": i + 1,
                "timeline": timeline(log, t0_s),
                "final_state": final_state(log),
                "t2_error_rmse_m": _phase_rms({p: [e for _, e in estimation[i][p]] for p in PHASES}),
                "tracking_error_rmse_m": _phase_rms(tracking[i][0]),
                "setpoint_latency": per_drone_latency[i],
                "rejections": rejection_counters(last_link_counters(log) or statuses[i]),
            }
            for i, log in enumerate(logs)
        ],
        "t2_error_rmse_m": _phase_rms(both),
        "tracking_error_definition": tracking[0][1] if tracking else "none",
        "separation_min": separations(truth),
        "max_speed_m_s": max_speeds(truth),
        "setpoint_latency": {**percentiles_ms(latency_all), "unmatched": unmatched},
    }


def _f(value: Any, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}g}{' ' + unit if unit else ''}"
    return f"{value}{' ' + unit if unit else ''}"


def format_report(summary: Mapping[str, Any]) -> str:
    """The human report (the JSON summary holds the same numbers)."""
    lines = [
        f"guardian dry-run: {summary['mission']} (seed {summary['seed']}), "
        f"wall time {summary['wall_s']:.1f} s"
    ]
    if summary.get("faults"):
        for fault in summary["faults"]:
            lines.append(f"fault {fault['name']}: {fault['summary']}")
            lines.append(f"  documented safe state: {fault['safe_state']}")
        met = summary["fault_outcome_met"]
        lines.append(f"  reached: {'yes' if met else 'NO - ' + summary['fault_outcome_why']}")
    for g in summary["guardians"]:
        lines.append(
            f"guardian {g['drone']} timeline (s since start; final {g['final_state']}, "
            f"service exit {g['exit_status']}):"
        )
        for e in g["timeline"]:
            t = "   ?  " if e["t_s"] is None else f"{e['t_s']:6.1f}"
            lines.append(f"  {t}  {e['previous']} -> {e['state']}: {e['reason']}")
    e, s = summary["t2_error_rmse_m"], summary["sim"]
    lines.append(
        "T2 estimation error RMSE (both guardians): "
        f"Ω1 {_f(e['protect'], 'm')}, Ω2 {_f(e['monitor'], 'm')}, Ω3 {_f(e['takedown'], 'm')}"
    )
    lines.append(
        f"  guardian sim {summary['mission']} --seed {summary['seed']} --runs {s['runs']} (median): "
        f"Ω1 {_f(s['t2_error_rmse_m']['protect'], 'm')}, Ω2 {_f(s['t2_error_rmse_m']['monitor'], 'm')}, "
        f"Ω3 {_f(s['t2_error_rmse_m']['takedown'], 'm')}; Ω2 ratio dry/sim {_f(summary['omega2_ratio'])}"
    )
    for g in summary["guardians"]:
        t = g["tracking_error_rmse_m"]
        lines.append(
            f"tracking error RMSE guardian {g['drone']} ({summary['tracking_error_definition']}): "
            f"Ω1 {_f(t['protect'], 'm')}, Ω2 {_f(t['monitor'], 'm')}, Ω3 {_f(t['takedown'], 'm')}"
        )
    hit = summary.get("interception")
    if hit:
        lines.append(
            f"interception by guardian {hit['guardian']}: {hit['story_time_s']:.1f} s into the story "
            f"({hit['t_s'] - summary['t0_s']:.1f} s since start); T2 {hit['target2_to_target1_m']:.2f} m "
            f"from Target 1's virtual point ({'INSIDE' if hit['inside_z1'] else 'outside'} z1 = "
            f"{summary['z1_m']} m)"
        )
    else:
        lines.append("interception: none")
    if summary.get("interceptions_total", 0) > 1:
        lines.append(
            f"interceptions (Target 2 re-spawned after each): {summary['interceptions_total']}, "
            f"{summary.get('interceptions_inside_z1', 0)} of them inside z1"
        )
    sep = summary["separation_min"]
    lines.append(
        f"min separation: guardians {_f(sep['guardians_m'], 'm')}, guardian 1 to T1 "
        f"{_f(sep['guardian1_to_target1_m'], 'm')}, guardian 2 to T1 {_f(sep['guardian2_to_target1_m'], 'm')}"
    )
    speeds = summary["max_speed_m_s"]
    lines.append(f"max true speed: guardian 1 {_f(speeds[0], 'm/s')}, guardian 2 {_f(speeds[1], 'm/s')}")
    lat = summary["setpoint_latency"]
    lines.append(
        f"setpoint latency (service call -> mock receipt): median {_f(lat['median_ms'], 'ms')}, "
        f"p99 {_f(lat['p99_ms'], 'ms')} over {lat['count']} setpoints ({lat['unmatched']} unmatched)"
    )
    for g in summary["guardians"]:
        if not g["rejections"]:
            lines.append(f"link rejections guardian {g['drone']}: no counters (no `status` reply)")
        for link, counts in sorted(g["rejections"].items()):
            shown = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()) if v) or "none"
            lines.append(f"link rejections guardian {g['drone']} {link}: {shown}")
    world = summary.get("world_links")
    if world:
        lines.append(
            "world links: "
            + ", ".join(f"{name} sent {c['sent']} dropped {c['dropped']}" for name, c in world.items())
        )
    lines.append(f"result: {summary['result']}")
    return "\n".join(lines)
