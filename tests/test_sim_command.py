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
