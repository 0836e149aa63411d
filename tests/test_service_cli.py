"""`guardian run`: bad input is one line and exit 2 (nothing connects); SIGTERM in flight leaves the
vehicle holding and exits 1 (a real subprocess against the mock, through MAVSDK)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys

import pytest
from service_harness import (
    KEY,
    KEYS,
    TEST_OVERRIDES,
    GuardianSlot,
    ScriptedWorld,
    home_for,
    socket_dir,
    test_mission,
    wait_for,
)

from companion.commands.cli import main
from companion.links.operator_socket import OperatorError, send_command, socket_path
from sitl.mock_autopilot import FlightMode, MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "link.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    return path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--mission", "nope"], "guardian run: mission 'nope': no such file or shipped mission"),
        (["--mission", "realistic", "--set", "failsafe.peer_timeout_s=-1"], "failsafe.peer_timeout_s = -1"),
        (
            ["--mission", "realistic", "--autopilot", "udpin://127.0.0.1:99999"],
            "port 99999 is not in 1..65535",
        ),
        (["--mission", "realistic", "--autopilot", "http://x"], "--autopilot 'http://x': expected udpin://"),
        (["--mission", "paper"], "mission.purpose = 'simulation': for guardian sim only"),
        (["--mission", "realistic", "--set", "safety.min_separation_m=0"], "safety.min_separation_m = 0"),
        (["--mission", "realistic", "--ground-listen", "h:1"], "--ground-listen and --operator-key go"),
        (
            ["--mission", "realistic", "--ground-listen", "0.0.0.0:0", "--operator-key", "k"],
            "--ground-listen '0.0.0.0:0': expected HOST:PORT, PORT in 1..65535",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, message, key_file, capsys) -> None:
    assert main(["run", "--drone", "1", "--key", str(key_file), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_unsafe_key_file_is_refused(key_file, capsys) -> None:
    key_file.chmod(0o644)
    assert main(["run", "--drone", "1", "--mission", "realistic", "--key", str(key_file)]) == 2
    assert "group/other must have no access" in capsys.readouterr().err


@pytest.mark.slow
async def test_sigterm_in_flight_leaves_the_vehicle_holding(key_file, tmp_path) -> None:
    overrides = list(TEST_OVERRIDES)
    ports = free_udp_ports(7)  # one call: all distinct
    mission = test_mission(*overrides, ports=ports[:6])
    links = mission.links
    overrides += [
        f"links.peer_ports=[{links.peer_ports[0]},{links.peer_ports[1]}]",
        f"links.range_ports=[{links.range_ports[0]},{links.range_ports[1]}]",
        f"links.target1_ports=[{links.target1_ports[0]},{links.target1_ports[1]}]",
    ]
    port = ports[6]
    config = VehicleConfig(instance=0, home=home_for(mission, (0.0, 0.0)), bind_port=0, remote_port=port)
    with socket_dir() as sockets:
        async with MockFleet([config]) as fleet:
            vehicle = fleet.vehicle(1)
            world = await ScriptedWorld([GuardianSlot(1, mission, vehicle, echo_peer=True)], KEYS).start()
            command = [
                sys.executable,
                "-m",
                "companion",
                "run",
                "--mission",
                "realistic",
                "--drone",
                "1",
                "--autopilot",
                f"udpin://127.0.0.1:{port}",
                "--key",
                str(key_file),
                "--socket-dir",
                str(sockets),
                "--log",
                str(tmp_path / "g1.jsonl"),
            ]
            for o in overrides:
                command += ["--set", o]
            proc = await asyncio.create_subprocess_exec(
                *command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ}
            )
            path = socket_path(sockets, 1)

            async def ask(what: str) -> dict:
                return await asyncio.to_thread(send_command, path, what, 1)

            async def state() -> str:
                try:
                    return (await ask("status"))["result"]["state"]
                except OperatorError:
                    return "not running"

            try:
                for _ in range(200):
                    if await state() == "IDLE":
                        break
                    await asyncio.sleep(0.1)
                assert (await ask("start"))["ok"]
                for _ in range(300):
                    if await state() == "PROTECT" and vehicle.truth().mode is FlightMode.OFFBOARD:
                        break
                    await asyncio.sleep(0.1)
                assert vehicle.truth().mode is FlightMode.OFFBOARD
                proc.send_signal(signal.SIGTERM)
                _, err = await asyncio.wait_for(proc.communicate(), 20.0)
                assert proc.returncode == 1, err
                lines = [line for line in err.decode().splitlines() if line.startswith("guardian run:")]
                assert len(lines) == 1 and "stopped by SIGTERM" in lines[0] and "HOLD" in lines[0], lines
                await wait_for(lambda: vehicle.truth().mode is FlightMode.HOLD, 3.0, "HOLD")
                assert vehicle.truth().armed  # left holding in the air, not flying an old setpoint
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
                await world.stop()


class _NotTheMock:
    """An autopilot adapter stand-in whose parameter read fails (as PX4 answers for GDN_MOCK)."""

    async def get_param_int(self, name: str) -> int:
        from companion.flight.autopilot import AutopilotError

        raise AutopilotError(f"reading parameter {name} failed: DOES_NOT_EXIST")


def test_auto_engagement_on_an_autopilot_that_is_not_the_mock_is_refused_and_logged(tmp_path) -> None:
    import json

    from companion.flight.autopilot import AutopilotError
    from companion.flight.flightlog import FlightLog
    from companion.flight.service import GuardianService, ServiceConfig

    mission = test_mission()  # engagement = "auto"
    for allowed in (False, True):
        service = GuardianService(
            ServiceConfig(mission, 1, "udpin://127.0.0.1:1", KEYS, allow_auto_engagement=allowed)
        )
        service.adapter = _NotTheMock()  # type: ignore[assignment]
        path = tmp_path / f"log-{allowed}.jsonl"
        service.log = FlightLog(path, {"drone": 1})
        if allowed:
            asyncio.run(service._check_flyable())
        else:
            refused = r"mission\.engagement = 'auto'.*--allow-auto-engagement"
            with pytest.raises(AutopilotError, match=refused):
                asyncio.run(service._check_flyable())
        service.log.close()
        events = [json.loads(line) for line in path.read_text().splitlines()]
        logged = [e for e in events if e.get("event") == "engagement_auto"]
        assert len(logged) == 1 and logged[0]["allowed"] is allowed


async def test_under_the_units_environment_the_cli_finds_the_service(key_file, monkeypatch, capsys) -> None:
    """`guardian run` as systemd starts it (deploy/guardian@.service): no XDG_RUNTIME_DIR, its
    RuntimeDirectory (mode 0700, owned by the service user) passed in RUNTIME_DIRECTORY, no --socket-dir.
    The CLI, given nothing either, finds the socket at the unit's location and its replies are trusted."""
    import companion.links.operator_socket as operator_socket

    ports = free_udp_ports(7)
    mission = test_mission(ports=ports[:6])
    links = mission.links
    overrides = [
        *TEST_OVERRIDES,
        f"links.peer_ports=[{links.peer_ports[0]},{links.peer_ports[1]}]",
        f"links.range_ports=[{links.range_ports[0]},{links.range_ports[1]}]",
        f"links.target1_ports=[{links.target1_ports[0]},{links.target1_ports[1]}]",
    ]
    config = VehicleConfig(instance=0, home=home_for(mission, (0.0, 0.0)), bind_port=0, remote_port=ports[6])
    with socket_dir() as base:
        root = base.parent / "run-guardian"  # stands for /run/guardian
        runtime_directory = root / "1"  # RuntimeDirectory=guardian/%i, RuntimeDirectoryMode=0700
        runtime_directory.mkdir(parents=True)
        runtime_directory.chmod(0o700)
        env = {k: v for k, v in os.environ.items() if k not in ("XDG_RUNTIME_DIR", "GUARDIAN_SOCKET_DIR")}
        env["RUNTIME_DIRECTORY"] = str(runtime_directory)
        # the ground link as /etc/guardian/drone<N>.env enables it (the unit's EnvironmentFile)
        operator_key = key_file.with_name("operator.key")
        operator_key.write_text(bytes(range(60, 92)).hex() + "\n")
        operator_key.chmod(0o600)
        ground_port = free_udp_ports(1)[0]
        env["GUARDIAN_GROUND_LISTEN"] = f"127.0.0.1:{ground_port}"
        env["GUARDIAN_OPERATOR_KEY"] = str(operator_key)
        ground = key_file.with_name("ground.toml")
        drone = f'[[drones]]\nid = 1\naddress = "127.0.0.1"\nport = {ground_port}\n'
        ground.write_text(f'key_file = "operator.key"\n{drone}')
        command = [sys.executable, "-m", "companion", "run", "--mission", "realistic", "--drone", "1"]
        command += ["--autopilot", f"udpin://127.0.0.1:{ports[6]}", "--key", str(key_file)]
        for o in overrides:
            command += ["--set", o]
        monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
        monkeypatch.delenv("GUARDIAN_SOCKET_DIR", raising=False)
        monkeypatch.setattr(operator_socket, "SYSTEM_RUNTIME_ROOT", root)
        async with MockFleet([config]) as fleet:
            proc = await asyncio.create_subprocess_exec(
                *command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
            )
            try:
                path = runtime_directory / "guardian-1.sock"
                await wait_for(path.exists, 30.0, "the service's socket in its RuntimeDirectory")
                capsys.readouterr()
                assert await asyncio.to_thread(main, ["status", "--drone", "1"]) == 0
                assert capsys.readouterr().out.startswith("drone 1: status state IDLE")
                for _ in range(50):  # what `status --watch` shows, once the battery has been reported
                    assert await asyncio.to_thread(main, ["status", "--drone", "1", "--json"]) == 0
                    result = json.loads(capsys.readouterr().out)["result"]
                    if result["battery_fraction"] is not None:
                        break
                    await asyncio.sleep(0.1)
                assert result["estimate_ned_m"] is None and 0.0 < result["battery_fraction"] <= 1.0
                assert {"position", "peer", "range", "target1"} <= set(result["input_ages_s"])
                assert await asyncio.to_thread(main, ["status", "--all", "--ground", str(ground)]) == 0
                assert capsys.readouterr().out.startswith("drone 1: status state IDLE")  # the ground link
                assert await asyncio.to_thread(main, ["engage", "--all", "--ground", str(ground)]) == 1
                assert "drone 1: engage REFUSED state IDLE" in capsys.readouterr().out  # IDLE: refused
                assert await asyncio.to_thread(main, ["abort", "--all"]) == 0
                assert "drone 1: abort accepted" in capsys.readouterr().out
                # the state change reaches the autopilot as a STATUSTEXT (for QGroundControl), a WARNING
                texts = fleet.vehicle(1).status_texts_received
                await wait_for(lambda: any(t.startswith("G1 ABORT") for _, t in texts), 5.0, "STATUSTEXT")
                (abort,) = [(severity, t) for severity, t in texts if t.startswith("G1 ABORT")]
                assert abort[0] == 4 and abort[1].startswith("G1 ABORT: operator abort"), texts  # WARNING
                assert all(t for _, t in texts), texts  # one STATUSTEXT per message, no empty chunk
            finally:
                if proc.returncode is None:
                    proc.send_signal(signal.SIGTERM)
                    try:
                        await asyncio.wait_for(proc.wait(), 20.0)
                    except TimeoutError:
                        proc.kill()
                        await proc.wait()
        assert not path.exists()  # removed by the service on the way out


def test_the_link_key_is_refused_as_the_operator_key(key_file, capsys) -> None:
    args = ["run", "--drone", "1", "--mission", "realistic", "--key", str(key_file)]
    assert main([*args, "--ground-listen", "127.0.0.1:15631", "--operator-key", str(key_file)]) == 2
    err = capsys.readouterr().err
    assert "--operator-key holds a link key: the ground link needs a key of its own" in err
    assert err.count("\n") == 1
