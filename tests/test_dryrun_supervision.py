"""The dry run's process supervision and orchestration, against a stand-in service
(tests/dryrun_fake_service.py): start, operator commands, feeds reaching the services' ports, and a
shutdown that leaves no process and no bound port on success, failure, timeout and cancellation
(Ctrl-C cancels the main task)."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from companion.mission import load_mission
from sitl.dryrun.records import read_jsonl
from sitl.dryrun.run import DryRunConfig, run_dry_run
from sitl.dryrun.supervisor import ServiceProcess, claim_socket_dir, live_group_members

FAKE = (sys.executable, str(Path(__file__).with_name("dryrun_fake_service.py")))


def _pid_alive(pid: int) -> bool:
    """Alive and not a zombie waiting for its reaper."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _group_alive(pgid: int) -> bool:
    return bool(live_group_members(pgid))


def _assert_ports_free(ports: list[int]) -> None:
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", port))  # raises if anything still holds it


async def test_stop_escalates_to_sigterm_and_leaves_no_process_in_the_group(tmp_path) -> None:
    script = tmp_path / "stubborn.py"
    script.write_text(
        "import signal, subprocess, time\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "child = subprocess.Popen(['sleep', '600'])\n"
        "print('child', child.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    service = ServiceProcess(1, [sys.executable, str(script)], tmp_path / "out.txt")
    service.start()
    for _ in range(100):
        if "child" in service.last_output_line():
            break
        await asyncio.sleep(0.05)
    child_pid = int(service.last_output_line().split()[1])
    status = await service.stop(grace_s=0.5, kill_after_s=2.0)
    assert service.stop_signals[:2] == ["SIGINT", "SIGTERM"]
    assert status is not None and status != 0
    assert not service.group_alive()
    assert not _pid_alive(child_pid)


def _config(tmp_path: Path, **kw) -> DryRunConfig:
    options = {
        "mission_name": "dryrun",
        "mission": load_mission("dryrun"),
        "out_dir": tmp_path / "run",
        "service_command": FAKE,
        "progress": False,
        "timeout_s": 3.0,
        "abort_wait_s": 1.0,
        **kw,
    }
    return DryRunConfig(**options)


@pytest.mark.slow
async def test_a_run_that_times_out_reports_why_and_cleans_up(tmp_path) -> None:
    result = await run_dry_run(_config(tmp_path, engage=True))
    assert result.exit_status == 1
    assert "Target 2 not intercepted" in result.reason and "timed out" in result.reason
    for pid in result.pids:
        assert not _group_alive(pid)
    _assert_ports_free(result.ports)
    out = result.out_dir
    written = ("world.jsonl", "guardian-1.tlog", "guardian-2.tlog", "summary.json", "report.txt", "plot.png")
    for name in written:
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_status"] == 1 and summary["interception"] is None
    assert any("operator `start` to guardian 1" in n for n in summary["notes"])
    assert any("operator `engage` to guardian 2" in n for n in summary["notes"])  # after it left IDLE
    assert any("timeout, operator abort" in n for n in summary["notes"])
    for n in (1, 2):
        ticks = [r for r in read_jsonl(out / f"guardian-{n}.jsonl") if r.get("type") == "tick"]
        links = ticks[-1]["links"]
        # The world's range sensor and Target-1 broadcast reach the service's ports and validate.
        assert links["range"]["accepted"].get("RANGE", 0) > 20, links
        assert links["target1"]["accepted"].get("TARGET1", 0) > 20, links
        assert links["range"]["rejected"] == {} and links["target1"]["rejected"] == {}
        g = summary["guardians"][n - 1]
        assert g["rejections"]["links.range"] == {}
        assert g["final_state"] == "ABORT"  # the fake takes the timeout's abort
    assert "interception: none" in summary["report"]


@pytest.mark.slow
async def test_a_service_that_fails_gets_its_peer_aborted(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("FAKE_FAIL_DRONE", "1")
    result = await run_dry_run(_config(tmp_path, timeout_s=20.0, analyse=True))
    notes = result.summary["notes"]
    assert any("guardian 1's service exited with status 4" in n and "aborting guardian 2" in n for n in notes)
    assert result.summary["guardians"][0]["exit_status"] == 4
    assert result.summary["guardians"][1]["final_state"] == "ABORT"
    for pid in result.pids:
        assert not _group_alive(pid)
    _assert_ports_free(result.ports)


@pytest.mark.slow
async def test_cancelling_the_run_like_ctrl_c_stops_everything(tmp_path) -> None:
    cfg = _config(tmp_path, timeout_s=60.0, analyse=False)
    task = asyncio.create_task(run_dry_run(cfg))
    log = cfg.out_dir / "guardian-2.jsonl"
    for _ in range(300):  # up to 30 s for both fakes to start and take `start`
        if any(r.get("state") == "PREFLIGHT" for r in read_jsonl(log)):
            break
        await asyncio.sleep(0.1)
    else:
        pytest.fail("the fake services never took `start`")
    pids = _children_of_run(cfg.out_dir)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert pids
    for pid in pids:
        assert not _group_alive(pid)


def _processes_of_run(out_dir: Path, is_service: Callable[[list[bytes]], bool]) -> list[int]:
    """Pids of the processes whose command line names ``out_dir`` and passes ``is_service``, from the
    process table (the run's own bookkeeping is inside the run)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(str(out_dir).encode() in part for part in cmdline) and is_service(cmdline):
            pids.append(int(entry))
    return pids


def _children_of_run(out_dir: Path) -> list[int]:
    """The stand-in services of a run."""
    return _processes_of_run(out_dir, lambda argv: any(b"dryrun_fake_service.py" in part for part in argv))


@pytest.mark.slow
def test_sigterm_to_guardian_dry_run_stops_its_services_too(tmp_path) -> None:
    # `kill`, `timeout` and CI runners send SIGTERM: the run must stop its services as on Ctrl-C.
    import signal
    import subprocess
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "dry-run", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not _service_pids(out):
            time.sleep(0.2)
        services = _service_pids(out)
        assert services, "the dry run never started its services"
        time.sleep(2.0)  # let them take `start`
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "interrupted" in stderr
    for pid in services:
        assert not _pid_alive(pid), f"service {pid} outlived the dry run"


def _service_pids(out_dir: Path) -> list[int]:
    """The `guardian run` processes of the dry run writing to ``out_dir``."""
    return _processes_of_run(out_dir, lambda argv: b"run" in argv)


async def test_the_dry_run_takes_the_default_socket_directory_only_when_free(tmp_path) -> None:
    from companion.links.operator_socket import LatchedCommands, OperatorServer

    default = tmp_path / "default"
    first = claim_socket_dir(default)
    try:
        assert first.path == default and not first.private
        assert first.operator_hint() == "guardian status|engage|abort --all"
        second = claim_socket_dir(default)  # another dry run at the same time: its own directory
        assert second.private and "another dry run uses" in second.why_private
        assert second.operator_hint().endswith(f"--socket-dir {second.path}")
        second.release()
        assert not second.path.exists()
    finally:
        first.release()
    assert default.exists()  # the operator's directory is left in place
    server = OperatorServer(LatchedCommands(dict), 2, default)  # a service already runs there
    await server.start()
    try:
        busy = claim_socket_dir(default)
        assert busy.private and "a guardian 2 service already listens" in busy.why_private
        busy.release()
    finally:
        await server.close()
    default.chmod(0o755)
    unsafe = claim_socket_dir(default)
    assert unsafe.private and "mode 0755" in unsafe.why_private
    unsafe.release()
