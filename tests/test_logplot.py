"""`guardian plot`: flight logs to a PNG; the estimation error against logged truth; clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.commands.cli import main
from companion.flight.flightlog import FlightLog
from companion.ops.logplot import estimation_error_m, load_series


def _write_log(path, drone: int, with_truth: bool) -> None:
    with FlightLog(path, {"drone": drone}) as log:
        for k in range(50):
            t = 1000.0 + 0.1 * k
            log.tick(
                {
                    "t_s": t,
                    "state": "PROTECT" if k < 25 else "MONITOR",
                    "zone": "PROTECT" if k < 25 else "MONITOR",
                    "position_ned_m": [math.cos(k / 8), math.sin(k / 8) + drone, -5.0],
                    "target1_ned_m": [0.0, 0.0, 0.0],
                    "target2_estimate_ned_m": [20.0 - 0.1 * k + 1.0, 10.0, -8.0] if k > 3 else None,
                }
            )
            if with_truth:
                log.event("truth", t_s=t, target2_truth_ned_m=[20.0 - 0.1 * k, 10.0, -8.0])


def test_error_is_the_distance_to_interpolated_truth() -> None:
    truth = [(0.0, [0.0, 0.0, 0.0]), (2.0, [2.0, 0.0, 0.0])]
    error = estimation_error_m([1.0, 3.0], [[1.0, 3.0, 4.0], [0.0, 0.0, 0.0]], truth)
    assert error[0] == pytest.approx(5.0)
    assert np.isnan(error[1])  # outside the truth's span


def test_plot_two_logs_with_truth(tmp_path, capsys) -> None:
    a, b, out = tmp_path / "g1.jsonl", tmp_path / "g2.jsonl", tmp_path / "fig" / "flight.png"
    _write_log(a, 1, with_truth=True)
    _write_log(b, 2, with_truth=False)
    series, truth = load_series(a)
    assert series.label.startswith("guardian 1") and len(series.t_s) == 50 and len(truth) == 50
    assert main(["plot", str(a), str(b), "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_missing_or_empty_log_is_one_line_exit_2(tmp_path, capsys) -> None:
    assert main(["plot", str(tmp_path / "nope.jsonl"), "-o", str(tmp_path / "x.png")]) == 2
    assert capsys.readouterr().err.strip() == f"guardian plot: log {tmp_path / 'nope.jsonl'}: no such file"
    empty = tmp_path / "empty.jsonl"
    FlightLog(empty).close()
    assert main(["plot", str(empty), "-o", str(tmp_path / "x.png")]) == 2
    assert "no tick with a position" in capsys.readouterr().err
