"""`guardian run`: bad input is one line and exit 2 (nothing connects); SIGTERM in flight leaves the
vehicle holding and exits 1 (a real subprocess against the mock, through MAVSDK)."""

from __future__ import annotations

import asyncio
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
