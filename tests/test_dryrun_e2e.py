"""CI dry runs: the default mission end to end, and one run per named fault, each asserting the outcome
its report states (exit status, interception, each guardian's final state, the fault's documented safe
state) and that nothing is left running or bound afterwards.

The runs are whole `guardian dry-run` processes (as a user runs them). They start together at the first
of these tests and run ``PARALLEL_RUNS`` at a time (each needs ~0.3 of a core); each test waits for its
own run.

The default run is the deployment's case: Guardian installed NON-editable (as a wheel would be) into an
environment of its own, and ``guardian dry-run`` started from the repository root. The services it starts
must import the installed package, not the source tree in the current directory (which has no
``companion.missions``: the missions are mapped in only by the installer).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import tempfile
import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

from sitl.dryrun.faults import FAULTS
from sitl.dryrun.supervisor import live_group_members

PARALLEL_RUNS = 3
RUN_TIMEOUT_S = 240.0
RUNS = ("default", *FAULTS)

pytestmark = pytest.mark.slow


RUN_MARKER = "GUARDIAN_TEST_DRY_RUN"  # set in each run's environment; every process it starts inherits it
ROOT = Path(__file__).resolve().parents[1]


def install_non_editable(into: Path) -> Path:
    """A virtual environment at ``into`` with Guardian installed from ROOT as a regular (non-editable)
    package, its dependencies taken from this environment (offline: a .pth line adds this environment's
    site-packages, whose editable-install hook is not run from there). Returns its ``guardian`` script."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(into)], check=True)
    python = into / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()
    Path(purelib, "guardian-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    # built from a copy of the tree: ROOT gets no build/, and no stale build/ leaks into the package
    with tempfile.TemporaryDirectory() as copy:
        source = Path(copy, "guardian")
        files = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout.splitlines()
        for name in files:
            if (ROOT / name).is_file():
                (source / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ROOT / name, source / name)
        subprocess.run(
            [sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
             "--no-build-isolation", "--no-cache-dir", str(source)],
            check=True, capture_output=True, text=True,
        )
    return into / "bin" / "guardian"


def _dry_run(name: str, out: Path) -> tuple[int, dict, str]:
    if name == "default":  # installed non-editable, run from the repository root
        argv = [str(install_non_editable(out.parent / "installed-venv")), "dry-run"]
    else:
        argv = [sys.executable, "-m", "companion", "dry-run", "--fault", name]
    argv += ["--json", "--out", str(out)]
    marker = f"{name}-{uuid.uuid4().hex}"
    env = {**os.environ, RUN_MARKER: marker}
    done = subprocess.run(
        argv, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, check=False, env=env, cwd=ROOT
    )
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if summary:
        summary["test_marker"] = marker
        summary["test_out_dir"] = str(out)
    return done.returncode, summary, done.stderr[-3000:]


def test_a_dry_run_aborted_from_a_second_terminal_ends_safe(tmp_path) -> None:
    """The rehearsal of the operator's abort: the dry run prints the command for another terminal and its
    services listen in the operator's default socket directory (this run's own, through
    $GUARDIAN_SOCKET_DIR); a second process runs `guardian abort --all` once both fly the protect orbit.
    The run ends in the documented safe state (both ABORT, landed and disarmed) within 60 s of the abort,
    exits non-zero (3) and its last line says it was aborted."""
    import time

    from sitl.dryrun.analysis import OPERATOR_ABORT_SAFE_STATE

    env = {**os.environ, "GUARDIAN_SOCKET_DIR": str(tmp_path / "sockets"), RUN_MARKER: uuid.uuid4().hex}
    dry_run = subprocess.Popen(
        [sys.executable, "-m", "companion", "dry-run", "--out", str(tmp_path / "run")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
    )  # fmt: skip
    terminal = [sys.executable, "-m", "companion"]

    def second_terminal(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*terminal, *args], capture_output=True, text=True, env=env, timeout=30)

    try:
        assert dry_run.stderr is not None
        console = dry_run.stderr.readline()
        while "operator console" not in console and console:
            console = dry_run.stderr.readline()
        assert console.strip().endswith("operator console: guardian status|engage|abort --all"), console
        ground_line = dry_run.stderr.readline().strip()  # and the same over the ground link, on loopback
        ground_config = ground_line.rsplit("--ground ", 1)[-1]
        assert ground_line.startswith("guardian dry-run: over the ground link: guardian status|engage|abort")
        deadline = time.monotonic() + 120.0
        states: list[str] = []
        while time.monotonic() < deadline:
            status = second_terminal("status", "--all", "--json")
            if status.returncode == 0:
                states = [r["result"]["state"] for r in json.loads(status.stdout)]
                if states == ["PROTECT", "PROTECT"]:
                    break
            time.sleep(0.5)
        assert states == ["PROTECT", "PROTECT"], states
        over_ground = second_terminal("status", "--all", "--ground", ground_config, "--json")
        assert over_ground.returncode == 0, over_ground.stderr
        assert [r["result"]["state"] for r in json.loads(over_ground.stdout)] == ["PROTECT", "PROTECT"]
        abort = second_terminal("abort", "--all")
        aborted_at = time.monotonic()
        assert abort.returncode == 0, abort.stderr
        assert abort.stdout.count("abort accepted") == 2, abort.stdout
        _out, err = dry_run.communicate(timeout=120)
        ended_s = time.monotonic() - aborted_at
    finally:
        if dry_run.poll() is None:
            dry_run.send_signal(2)
            dry_run.wait(60)
    last = err.strip().splitlines()[-1]
    print(f"abort -> dry run ended: {ended_s:.1f} s; last line: {last}")
    assert dry_run.returncode == 3, err[-2000:]
    assert last.startswith("guardian dry-run: aborted by the operator (`guardian abort` to guardian 1 and")
    assert OPERATOR_ABORT_SAFE_STATE in last
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [g["final_state"] for g in summary["guardians"]] == ["ABORT", "ABORT"]
    assert all(g["vehicle_end"]["landed"] and not g["vehicle_end"]["armed"] for g in summary["guardians"])
    assert ended_s <= 60.0, f"the dry run took {ended_s:.1f} s after the abort to end"


@pytest.fixture(scope="module")
def dry_runs(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("dry-runs")
    pool = ThreadPoolExecutor(max_workers=PARALLEL_RUNS)
    futures: dict[str, Future] = {name: pool.submit(_dry_run, name, root / name) for name in RUNS}
    yield futures
    pool.shutdown(wait=True, cancel_futures=True)


def _result(dry_runs: dict[str, Future], name: str) -> tuple[int, dict, str]:
    status, summary, stderr = dry_runs[name].result(timeout=RUN_TIMEOUT_S * len(RUNS))
    assert summary, f"{name}: no summary.json (exit {status}): {stderr}"
    return status, summary, stderr


def _udp_port_holders(port: int) -> list[int]:
    """Pids of the processes holding a UDP socket bound to ``port`` (IPv4), from /proc (Linux)."""
    inodes = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].rsplit(":", 1)[1], 16) == port:
            inodes.add(f"socket:[{fields[9]}]")
    holders = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if any(os.readlink(fd) in inodes for fd in (entry / "fd").iterdir()):
                holders.append(int(entry.name))
        except OSError:  # gone, or not ours to read
            continue
    return holders


def _run_marker(pid: int) -> str | None:
    try:
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return None
    prefix = f"{RUN_MARKER}=".encode()
    return next((v[len(prefix) :].decode() for v in environ if v.startswith(prefix)), None)


def _assert_cleaned_up(summary: dict) -> None:
    """Nothing of this run is left running or bound. A port may be bound again by the next dry run
    (they run two at a time and pick from the same range), so a bound port fails the check only if a
    process of this run holds it (it carries this run's marker in its environment)."""
    for pid in summary["service_pids"]:
        assert not live_group_members(pid), f"service process group {pid} still alive"
    for port in summary["ports"]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(("127.0.0.1", port))
                continue
            except OSError:
                if not Path("/proc/net/udp").exists():
                    raise
        ours = [pid for pid in _udp_port_holders(port) if _run_marker(pid) == summary["test_marker"]]
        assert not ours, f"port {port} still bound by this run's process(es) {ours}"


def test_default_dry_run_intercepts_outside_z1_and_lands_both(dry_runs) -> None:
    """The default mission, from a non-editable install started in the repository root."""
    status, summary, stderr = _result(dry_runs, "default")
    print(summary.get("report", ""))
    assert status == 0, f"{summary.get('result')} / {stderr}"
    hit = summary["interception"]
    assert hit is not None and not hit["inside_z1"]
    assert [g["final_state"] for g in summary["guardians"]] == ["LANDED", "LANDED"]
    assert [g["exit_status"] for g in summary["guardians"]] == [0, 0]
    assert summary["t2_error_rmse_m"]["monitor"] is not None
    assert summary["sim"]["t2_error_rmse_m"]["monitor"] is not None
    assert summary["setpoint_latency"]["count"] > 100
    for g in summary["guardians"]:
        assert {"links.peer", "links.range", "links.target1"} <= set(g["rejections"])
    _assert_cleaned_up(summary)
    assert os.path.exists(summary["plot"])


MODE_COMMANDS = frozenset({17, 20, 21, 22, 176})  # LOITER_UNLIM, RTL, LAND, TAKEOFF, DO_SET_MODE
TAKEOVER_SEEN_WITHIN_S = 2.0  # PX4's HEARTBEAT comes at 1 Hz; then a tick, and what was already on its way


def companion_messages_after_takeover(tlog: Path, system_id: int, mode: str) -> tuple[float, list[str]]:
    """From a mock's tlog: when the vehicle first reported ``mode`` (the pilot's switch or the GCS's
    command), and every mode command or setpoint the companion sent it more than TAKEOVER_SEEN_WITHIN_S
    after that."""
    from pymavlink import mavutil

    from sitl.mock_autopilot.commander import FlightMode
    from sitl.mock_autopilot.mavlink import mavlink2  # noqa: F401  (MAVLink 2 before pymavlink)

    wanted = FlightMode[mode]
    link = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    takeover_s, late = math.inf, []
    try:
        while (msg := link.recv_match(blocking=False)) is not None:
            kind, t = msg.get_type(), float(msg._timestamp)
            if msg.get_srcSystem() == system_id:
                if kind == "HEARTBEAT" and math.isinf(takeover_s):
                    main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
                    if FlightMode.from_main_sub(main, sub) is wanted:
                        takeover_s = t
                continue
            if t <= takeover_s + TAKEOVER_SEEN_WITHIN_S:
                continue
            if kind == "SET_POSITION_TARGET_LOCAL_NED" or kind == "SET_MODE" or (
                kind in ("COMMAND_LONG", "COMMAND_INT") and msg.command in MODE_COMMANDS
            ):
                late.append(f"{t - takeover_s:.2f} s: {kind} {getattr(msg, 'command', '')}")
    finally:
        link.close()
    return takeover_s, late


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_ends_in_its_documented_safe_state(dry_runs, name: str) -> None:
    status, summary, _stderr = _result(dry_runs, name)
    print(summary.get("report", ""))
    plan = FAULTS[name]
    assert summary["faults"][0]["safe_state"] == plan.safe_state
    assert summary["fault_outcome_met"], f"{summary['fault_outcome_why']}: {summary['result']}"
    if plan.expect_intercepted is False:
        assert status == 3 and summary["interception"] is None, summary["result"]
    elif plan.expect_intercepted is None and summary["interception"] is not None:
        assert status == 0, summary["result"]
    states = [g["final_state"] for g in summary["guardians"]]
    for i, accepted in enumerate(plan.expect_final_states):
        assert states[i] in accepted, (i + 1, states, summary["result"])
    assert any(note.startswith(f"{name}") or f"fault {name}" in note for note in summary["notes"])
    if plan.taken_over is not None:  # the tlog: released, nothing commanded after the pilot's or GCS's mode
        drone, mode = plan.taken_over
        tlog = Path(summary["test_out_dir"]) / f"guardian-{drone}.tlog"
        takeover_s, late = companion_messages_after_takeover(tlog, drone, mode)
        assert math.isfinite(takeover_s), f"the tlog shows no {mode}"
        assert not late, late[:10]
    _assert_cleaned_up(summary)
