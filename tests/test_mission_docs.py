"""docs/missions.md is generated from the mission dataclasses and must be up to date."""

from __future__ import annotations

import dataclasses
import typing

from companion import mission
from companion.ops import mission_docs


def test_reference_is_up_to_date() -> None:
    assert mission_docs.main(["--check"]) == 0, "run: python -m companion.ops.mission_docs"


def test_every_key_of_every_section_is_documented() -> None:
    text = mission_docs.render()
    pending = [("", mission.Mission)]
    while pending:
        prefix, cls = pending.pop()
        hints = typing.get_type_hints(cls)
        for field in dataclasses.fields(cls):
            key = f"{prefix}.{field.name}" if prefix else field.name
            if dataclasses.is_dataclass(hints[field.name]):
                assert f"## `[{key}]`" in text
                pending.append((key, hints[field.name]))
            else:
                assert f"| `{field.name}` |" in text


def test_check_fails_on_a_stale_file(tmp_path) -> None:
    stale = tmp_path / "missions.md"
    stale.write_text("# old\n")
    assert mission_docs.main(["--check", "--output", str(stale)]) == 1
