"""The mission-file reference (``docs/missions.md``), generated from the mission dataclasses.

Every key, its type, unit, default and allowed range come from ``companion.mission``'s dataclasses and their
field metadata; each key's description is the comment written beside (or just above) its field in
``companion/mission.py``, and each section's from its class docstring. So the reference cannot drift from
the schema: ``python -m companion.ops.mission_docs`` rewrites it, ``--check`` fails when it is out of date
(tests/test_mission_docs.py runs the check).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import sys
import tokenize
import typing
from pathlib import Path
from typing import Any

from companion import mission as mission_module

DEFAULT_OUTPUT = Path(__file__).resolve().parents[2] / "docs" / "missions.md"


def _field_comments(cls: type) -> dict[str, str]:
    """Field name -> the comment on its line, or the comment lines right above it."""
    source = inspect.getsource(cls)
    trailing: dict[int, str] = {}  # a comment after code on its line
    alone: dict[int, str] = {}  # a comment line of its own
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            text = token.string.lstrip("#").strip()
            own_line = token.line.strip().startswith("#")
            (alone if own_line else trailing)[token.start[0]] = text
    out: dict[str, str] = {}
    for node in ast.parse(source).body[0].body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            line = node.lineno
            text = trailing.get(node.end_lineno or line, "")
            above: list[str] = []
            probe = line - 1
            while probe in alone and not text:
                above.insert(0, alone[probe])
                probe -= 1
            out[node.target.id] = text or " ".join(above)
    return out


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is tuple:
        items = [_type_name(a) for a in typing.get_args(tp)]
        if len(set(items)) == 1:
            return f"{len(items)} × {items[0]}"
        return "(" + ", ".join(items) + ")"
    names = {float: "number", bool: "boolean", str: "string", int: "integer"}
    if origin is dict:
        return f"table of NAME = {_type_name(typing.get_args(tp)[1])}"
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def _range_text(meta: typing.Mapping[str, Any]) -> str:
    if meta.get("choices"):
        return " / ".join(f"`{c}`" for c in meta["choices"])
    lo, hi = meta.get("min"), meta.get("max")
    if lo is None and hi is None:
        return ""
    bracket = "(" if meta.get("lo_open") else "["
    return f"{bracket}{'' if lo is None else f'{lo:g}'}, {'' if hi is None else f'{hi:g}'}]"


def _default_text(field: dataclasses.Field) -> str:
    if field.default is not dataclasses.MISSING:
        value = field.default
        return f"`{str(value).lower() if isinstance(value, bool) else value}`"
    if field.default_factory is not dataclasses.MISSING:
        return f"`{field.default_factory()}`"
    return "required"


def _section_rows(cls: type, prefix: str, rows: list[str], subsections: list[tuple[str, type]]) -> None:
    hints = typing.get_type_hints(cls)
    comments = _field_comments(cls)
    for field in dataclasses.fields(cls):
        tp = hints[field.name]
        key = f"{prefix}.{field.name}"
        if dataclasses.is_dataclass(tp):
            subsections.append((key, tp))
            rows.append(f"| `{field.name}` | table | | {_default_text(field)} | | see `{key}` below |")
            continue
        cells = (
            f"`{field.name}`",
            _type_name(tp),
            field.metadata.get("unit", ""),
            _default_text(field),
            _range_text(field.metadata),
            comments.get(field.name, ""),
        )
        rows.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")


def render() -> str:
    """The whole reference as Markdown."""
    lines = [
        "# Mission file reference",
        "",
        "Generated from the dataclasses in `companion/mission.py` by `python -m companion.ops.mission_docs`;",
        "do not edit by hand (a test fails when this file is out of date). Units are part of the key names;",
        "ranges are inclusive unless they open with `(`. Unknown keys, wrong types and out-of-range values",
        "are refused with the key path and the value before anything flies.",
        "",
    ]
    doc = inspect.getdoc(mission_module)
    if doc:
        lines += [doc, ""]
    hints = typing.get_type_hints(mission_module.Mission)
    pending: list[tuple[str, type]] = [
        (f.name, hints[f.name]) for f in dataclasses.fields(mission_module.Mission)
    ]
    while pending:
        key, cls = pending.pop(0)
        lines += [f"## `[{key}]`", ""]
        cls_doc = inspect.getdoc(cls)
        if cls_doc and not cls_doc.startswith(f"{cls.__name__}("):
            lines += [cls_doc, ""]
        lines += ["| key | type | unit | default | range | meaning |", "|---|---|---|---|---|---|"]
        nested: list[tuple[str, type]] = []
        _section_rows(cls, key, lines, nested)
        lines.append("")
        pending[0:0] = nested
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m companion.ops.mission_docs", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--output", type=Path, default=DEFAULT_OUTPUT, help="where to write (docs/missions.md)"
    )
    parser.add_argument(
        "--check", action="store_true", help="exit 1 if the file differs from what would be written"
    )
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is out of date: run python -m companion.ops.mission_docs", file=sys.stderr)
            return 1
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text, encoding="utf-8")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
