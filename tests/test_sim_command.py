"""``guardian sim`` end to end: JSON keys, table, plot, and clean errors (companion.commands.sim)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from companion.commands import cli

KEYS = {
    "runs",
    "success_rate",
    "capture_rate",
    "t2_error_rmse_m",
    "tracking_error_rmse_m",
    "time_to_capture_s",
    "t2_to_t1_at_capture_m",
    "max_speed_command_m_s",
    "zone_switches",
}


def test_json_output_has_the_listed_keys(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["sim", "paper", "--runs", "4", "--seed", "1", "--json", "--set", "estimator.kind=kf"])
    captured = capsys.readouterr()
    assert code == 0
    summary = json.loads(captured.out)
    assert set(summary) >= KEYS
    assert set(summary["t2_error_rmse_m"]) == {"protect", "monitor", "takedown"}
    assert set(summary["tracking_error_rmse_m"]) == {"t1", "t2"}
    assert summary["runs"] == 4 and summary["estimator"] == "kf"
    assert "100.0%" in captured.err  # the progress bar went to stderr


def test_table_and_plot(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    plot = tmp_path / "run.png"
    code = cli.main(
        ["sim", "realistic", "--runs", "2", "--plot", str(plot), "--set", "mission.duration_s=20"]
    )
    out = capsys.readouterr().out
    assert code == 0
    assert "success rate" in out and "T2 error RMSE monitor" in out
    assert plot.stat().st_size > 10_000


def test_bad_mission_input_is_one_clear_line_without_a_traceback() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "sim", "paper", "--set", "control.alpha=2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "control.alpha = 2" in proc.stderr and "out of range" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "sim", "nowhere", "--runs", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "must be at least 1" in proc.stderr and "Traceback" not in proc.stderr


FAST_SIM = ["--runs", "2", "--seed", "3", "--workers", "1", "--set", "mission.duration_s=15"]


def test_sweep_runs_the_grid_in_order_and_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    sweeps = ["--sweep", "target2.speed_m_s=1,2", "--sweep", "estimator.kind=kf,ekf"]
    code = cli.main(["sim", "paper", *FAST_SIM, *sweeps, "--json"])
    result = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [a["key"] for a in result["axes"]] == ["target2.speed_m_s", "estimator.kind"]
    assert [c["values"] for c in result["cells"]] == [
        {"target2.speed_m_s": 1, "estimator.kind": "kf"},
        {"target2.speed_m_s": 1, "estimator.kind": "ekf"},
        {"target2.speed_m_s": 2, "estimator.kind": "kf"},
        {"target2.speed_m_s": 2, "estimator.kind": "ekf"},
    ]
    assert [c["estimator"] for c in result["cells"]] == ["kf", "ekf", "kf", "ekf"]  # the cell's mission ran
    assert all(c["runs"] == 2 and set(c) >= KEYS for c in result["cells"])


def test_sweep_table_markdown_and_heat_map(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    plot = tmp_path / "grid.png"
    sweeps = ["--sweep", "target2.speed_m_s=1,2", "--sweep", "target2.mode=straight,evasive"]
    assert cli.main(["sim", "paper", *FAST_SIM, *sweeps, "--plot", str(plot)]) == 0
    table = capsys.readouterr().out
    assert "target2.speed_m_s" in table and "success" in table and len(table.splitlines()) == 6
    assert plot.stat().st_size > 10_000
    assert cli.main(["sim", "paper", *FAST_SIM, *sweeps, "--markdown"]) == 0
    markdown = capsys.readouterr().out
    assert "| success: target2.mode \\ target2.speed_m_s | 1 | 2 |" in markdown
    assert "| evasive |" in markdown


@pytest.mark.parametrize(
    ("sweep", "message"),
    [
        ("target2.speed=1,2", "target2.speed = 1: unknown key"),
        ("target2.speed_m_s=1,-3", "target2.speed_m_s = -3: out of range"),
        ("estimator.kind=kf,imm2", "estimator.kind = 'imm2': must be one of"),
        ("target2.speed_m_s", "expected dotted.key=v1,v2,..."),
        ("target2.speed_m_s=1,,2", "an empty value"),
    ],
)
def test_bad_sweep_is_one_clear_error_before_anything_runs(
    sweep: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["sim", "paper", "--runs", "1000000", "--sweep", sweep]) == 2  # refused, not run
    err = capsys.readouterr().err
    assert message in err and err.startswith("guardian sim: error: --sweep")


def test_sweep_values_keep_arrays_whole() -> None:
    from sitl.sim.sweep import parse_sweep

    axis = parse_sweep("target2.start_ned_m=[75, 40, -25],[60.0, 30, -20]")
    assert axis.values == ([75, 40, -25], [60.0, 30, -20])
    assert parse_sweep("target2.mode='straight',evasive").values == ("straight", "evasive")
