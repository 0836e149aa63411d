"""docs/range-feed.md's worked example matches the codec, and the reference driver forwards ranges."""

from __future__ import annotations

import io
import math
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.links import codec
from companion.links.codec import Kind, Range
from companion.links.endpoint import Clocks, Signer
from companion.links.keys import LinkKeys
from companion.links.range_driver import RangeDriver, RangeLineError, parse_range_line
from companion.links.validate import DatagramValidator, ValidatorConfig

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "range-feed.md").read_text()
DOC_KEY = bytes(range(32))


def test_worked_example_in_the_doc_is_what_the_codec_produces() -> None:
    doc_hex = re.search(r"As one hex string:\n\n```\n([0-9a-f]+)\n```", DOC)
    assert doc_hex, "worked example hex not found"
    expected = codec.encode(
        Range(range_m=37.25, measured_time_s=1765000000.5, valid=True, quality=90),
        sender_id=101,
        sequence=1765000000500001,
        timestamp_s=1765000000.52,
        key=DOC_KEY,
    )
    assert doc_hex.group(1) == expected.hex()
    assert f"Total: **{codec.DATAGRAM_SIZE[Kind.RANGE]} bytes**" in DOC
    v = DatagramValidator(
        ValidatorConfig(LinkKeys.single(DOC_KEY), frozenset({101}), frozenset({Kind.RANGE}))
    )
    got = v.accept(bytes.fromhex(doc_hex.group(1)), 1765000000.6)
    assert got is not None and got.payload.range_m == 37.25  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("12.5", (12.5, True, 100)),
        ("12.5 40", (12.5, True, 40)),
        ("nan", (None, False, 0)),
        ("- 3", (None, False, 0)),
    ],
)
def test_parse_good_lines(line: str, expected: tuple[float | None, bool, int]) -> None:
    r = parse_range_line(line, 5.0)
    assert (None if math.isnan(r.range_m) else r.range_m, r.valid, r.quality) == expected
    assert r.measured_time_s == 5.0


@pytest.mark.parametrize("line", ["abc", "-1", "inf", "1 2 3", "5 101", "5 x", ""])
def test_parse_bad_lines_name_the_text(line: str) -> None:
    with pytest.raises(RangeLineError):
        parse_range_line(line, 0.0)


def test_driver_forwards_valid_lines_and_skips_bad_ones() -> None:
    keys = LinkKeys.single(DOC_KEY)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    try:
        driver = RangeDriver(Signer(101, keys, Clocks()), rx.getsockname())
        errors = io.StringIO()
        driver.forward(["10.0\n", "junk\n", "\n", "none\n", "11.5 80\n"], tx, errors)
        assert (driver.sent, driver.bad_lines) == (3, 1) and "junk" in errors.getvalue()
        v = DatagramValidator(ValidatorConfig(keys, frozenset({101}), frozenset({Kind.RANGE})))
        got = [v.accept(rx.recvfrom(200)[0], time.time()) for _ in range(3)]
    finally:
        rx.close()
        tx.close()
    assert [g.payload.valid for g in got] == [True, False, True]  # type: ignore[union-attr]
    assert got[2].payload.range_m == 11.5 and got[2].payload.quality == 80  # type: ignore[union-attr]


def test_driver_refuses_an_unsafe_key_file_in_one_line(tmp_path: Path) -> None:
    key = tmp_path / "k"
    key.write_text("00" * 32)
    key.chmod(0o644)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.links.range_driver",
            "--key",
            str(key),
            "--to",
            "127.0.0.1:9",
            "--sender-id",
            "101",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "mode 0644" in done.stderr
