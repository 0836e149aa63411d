"""The PX4 faults and fidelity options from the mock's command line (``guardian mock-autopilot``), and the
bad input it refuses (an unknown parameter with the nearest names, a value with its range, a bad mode)."""

from __future__ import annotations

import pytest

from companion.commands import cli
from companion.commands.mock_autopilot import build_configs
from sitl.mock_autopilot.params import ParamError, ParameterStore


def _configs(*argv: str):
    parser = cli.build_parser()
    return build_configs(parser.parse_args(["mock-autopilot", *argv]))


def test_every_px4_fault_and_option_reaches_the_vehicle_config() -> None:
    (config,), _ = _configs(
        "--rc-mode", "POSCTL", "--rc-lost-at", "5", "--rc-regained-at", "8", "--gcs-mode-at", "3",
        "--gcs-mode", "RTL", "--geofence-breach-at", "9", "--battery-low-at", "4", "--battery-low-level",
        "0.04", "--battery-unknown", "--estimator-converge-s", "2", "--serial-baud", "57600",
        "--temporarily-rejected",
    )
    f = config.faults
    assert f.rc_present and f.rc_mode == "POSCTL" and (f.rc_lost_at_s, f.rc_regained_at_s) == (5.0, 8.0)
    assert (f.gcs_mode_at_s, f.gcs_mode, f.geofence_breach_at_s) == (3.0, "RTL", 9.0)
    assert (f.battery_low_at_s, f.battery_low_fraction, f.battery_unknown) == (4.0, 0.04, True)
    assert config.estimator_converge_s == 2.0 and config.serial_baud == 57600
    assert config.refusals_temporarily_rejected
    (plain,), _ = _configs("--rc")
    assert plain.faults.rc_present and plain.faults.rc_mode is None
    (default,), _ = _configs()
    assert not default.faults.rc_present and default.serial_baud is None


@pytest.mark.parametrize(("argv", "names"), [
    (["--rc-mode", "ACRO"], ["faults.rc_mode", "'ACRO'", "POSCTL"]),
    (["--gcs-mode", "FLY"], ["faults.gcs_mode", "'FLY'"]),
    (["--rc-regained-at", "3"], ["faults.rc_regained_at_s", "3.0"]),
    (["--serial-baud", "12"], ["serial_baud", "12"]),
])  # fmt: skip
def test_bad_options_are_refused_naming_the_field(
    argv: list[str], names: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["mock-autopilot", *argv]) == 2
    err = capsys.readouterr().err
    assert all(n in err for n in names), err


def test_unknown_parameter_names_the_nearest_and_a_bad_value_its_range(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(ParamError, match=r"'NAV_RCL_AC'.*nearest: NAV_RCL_ACT"):
        ParameterStore().set("NAV_RCL_AC", 1)
    with pytest.raises(ParamError, match=r"GF_ACTION.*9.*outside \[0, 5\]"):
        ParameterStore().set("GF_ACTION", 9)
    assert cli.main(["mock-autopilot", "--param", "COM_RCL_EXEPT=4", "--bind-port-base", "0"]) == 2
    assert "nearest: COM_RCL_EXCEPT" in capsys.readouterr().err


def test_the_fault_mode_names_are_the_commanders_modes() -> None:
    from sitl.mock_autopilot import FlightMode
    from sitl.mock_autopilot.faults import MODE_NAMES

    assert set(MODE_NAMES) <= set(FlightMode.__members__)
