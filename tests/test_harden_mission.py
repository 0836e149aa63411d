"""Random edits of the shipped mission files: the loader returns a Mission or raises MissionError naming the
edited key — never another exception (regressions: a huge integer, deeply nested or over-long TOML values,
a file that is not UTF-8)."""

from __future__ import annotations

import copy
import datetime
import math
import tempfile
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mission import (
    Mission,
    MissionError,
    load_mission,
    mission_from_dict,
    parse_override,
    shipped_missions,
)
from sitl.hardening.inputfuzz import CONSISTENCY_MARKERS, fuzz_missions, key_paths, path_text

SHIPPED = {
    name: resources.files("companion.missions").joinpath(f"{name}.toml").read_text()
    for name in shipped_missions()
}


def _parent(raw: dict, path: tuple) -> Any:
    node = raw
    for part in path[:-1]:
        node = node[part]
    return node


ODD_VALUES = st.one_of(
    st.text(max_size=8),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([10**400, -(10**400), 2**63, -1, 0]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(allow_nan=False), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
    st.just(datetime.datetime(1979, 5, 27, 7, 32)),
    st.just([[1.0, 2.0, 3.0]]),
)


def _check_error(err: MissionError, path: str) -> None:
    message = str(err)
    if any(marker in message for marker in CONSISTENCY_MARKERS):
        return  # a cross-key rule: it names the other key of the pair (checked in test_mission.py)
    assert path in message, (path, message)


@settings(max_examples=400, deadline=None)
@given(
    name=st.sampled_from(sorted(SHIPPED)),
    op=st.sampled_from(["delete", "rename", "replace"]),
    pick=st.integers(min_value=0),
    new_name=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789", min_size=1, max_size=12),
    value=ODD_VALUES,
)
def test_random_edits_of_shipped_missions_load_or_name_the_key(
    name: str, op: str, pick: int, new_name: str, value: Any
) -> None:
    raw = tomllib.loads(SHIPPED[name])
    paths = key_paths(raw)
    path = paths[pick % len(paths)]
    parent = _parent(raw, path)
    key = path[-1]
    edited = copy.deepcopy(raw)
    target = _parent(edited, path)
    if op == "delete" and isinstance(parent, dict):
        del target[key]
        shown = path_text(path)
    elif op == "rename" and isinstance(parent, dict) and new_name not in parent:
        target[new_name] = target.pop(key)
        shown = path_text((*path[:-1], new_name))
    else:
        target[key] = value
        shown = path_text(path)
    try:
        mission = mission_from_dict(edited)
    except MissionError as err:
        _check_error(err, shown)
    else:
        assert isinstance(mission, Mission)


@settings(max_examples=150, deadline=None)
@given(
    name=st.sampled_from(sorted(SHIPPED)),
    edits=st.lists(
        st.tuples(st.integers(min_value=0), st.integers(0, 3), st.binary(max_size=6)), min_size=1, max_size=6
    ),
)
def test_junk_edits_of_the_toml_text_load_or_raise_mission_error(name: str, edits: list) -> None:
    data = bytearray(SHIPPED[name].encode())
    for position, action, blob in edits:
        at = position % (len(data) + 1)
        if action == 0:
            del data[at : at + len(blob) + 1]
        elif action == 1:
            data[at:at] = blob
        elif action == 2:
            data[at : at + len(blob)] = blob
        else:
            data[at:at] = b'\n[x]\n"' if blob else b"= = ="
    with tempfile.NamedTemporaryFile(suffix=".toml") as f:
        f.write(bytes(data))
        f.flush()
        try:
            assert isinstance(load_mission(f.name), Mission)
        except MissionError as err:
            assert f.name in str(err)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("control.alpha = 1" + "0" * 400, "control.alpha = 1000"),  # an int beyond the float range
        ("x = " + "9" * 5000, "not valid TOML"),  # longer than int() converts
        ("x = " + "[" * 5000 + "]" * 5000, "nested too deeply"),
        ("x = " + "{a=" * 3000 + "1" + "}" * 3000, "nested too deeply"),
    ],
    ids=["huge-int", "int-too-long", "deep-array", "deep-table"],
)
def test_regression_values_tomllib_or_float_cannot_take_are_mission_errors(text: str, expected: str) -> None:
    base = SHIPPED["paper"]
    if text.startswith("control.alpha"):
        body = base.replace("alpha = ", "alpha_was = ", 1)
        body = body.replace("[control]\n", "[control]\n" + text.split(".", 1)[1] + "\n", 1)
        body = body.replace("alpha_was = ", "# ", 1)
    else:
        body = text + "\n" + base
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.toml"
        path.write_text(body)
        with pytest.raises(MissionError, match=expected.replace("[", r"\[")):
            load_mission(str(path))


def test_regression_a_file_that_is_not_utf8_is_a_mission_error() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.toml"
        path.write_bytes(b"name = '\xff\xfe'\n")
        with pytest.raises(MissionError, match="not UTF-8"):
            load_mission(str(path))


@pytest.mark.parametrize("raw", ["[" * 3000 + "]" * 3000, "9" * 5000])
def test_regression_overrides_tomllib_cannot_take_are_strings_then_refused(raw: str) -> None:
    key, value = parse_override(f"control.alpha={raw}")
    assert (key, value) == ("control.alpha", raw)
    with pytest.raises(MissionError, match=r"control\.alpha"):
        load_mission("paper", [f"control.alpha={raw}"])


def test_regression_huge_integer_in_a_dict_is_refused_with_its_key() -> None:
    raw = tomllib.loads(SHIPPED["paper"])
    raw["control"]["alpha"] = 10**400
    with pytest.raises(MissionError, match=r"control\.alpha = 1000+: too large"):
        mission_from_dict(raw)
    assert math.isfinite(load_mission("paper").control.alpha)


def test_seeded_random_edits_and_garbled_files_never_raise_anything_else() -> None:
    report = fuzz_missions(400, seed=5)
    assert report.violations == []
    assert report.refused > 0 and report.loaded + report.refused == report.edits + report.garbled
