"""The layout by layer (docs/architecture.md): imports only go down.

commands -> ops -> flight -> links -> core -> mission. The core does no I/O: nothing of asyncio, sockets,
subprocesses or MAVLink. ``companion`` imports ``sitl`` only inside the CLI commands' handlers (lazily), so
an installed service never loads the simulator.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COMPANION = ROOT / "companion"

# Lower number = lower layer. A module may import its own layer and the layers below it.
LAYER_RANK = {"mission": 0, "core": 1, "links": 2, "flight": 3, "ops": 4, "commands": 5}
# What the pure core must never import (I/O, concurrency, the autopilot's protocol).
CORE_FORBIDDEN = ("asyncio", "socket", "selectors", "subprocess", "threading", "mavsdk", "pymavlink", "sitl")


def _layer_of(module: str) -> str | None:
    """The layer of a dotted ``companion`` module name, None for the package's own top level."""
    parts = module.split(".")
    if parts[0] != "companion" or len(parts) < 2:
        return None
    if parts[1] in ("mission", "missions"):
        return "mission"
    return parts[1] if parts[1] in LAYER_RANK else None


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """(imported module, line, at module level) for every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top_level = {id(node) for node in tree.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno, id(node) in top_level) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "companion":  # ``from companion import x``: x is the module
                top = id(node) in top_level
                found += [(f"companion.{alias.name}", node.lineno, top) for alias in node.names]
            else:
                found.append((node.module, node.lineno, id(node) in top_level))
    return found


SOURCES = sorted(COMPANION.rglob("*.py"))


def test_every_companion_module_sits_in_a_layer() -> None:
    homeless = [
        str(p.relative_to(ROOT)) for p in SOURCES
        if _layer_of(_module_name(p)) is None and p.parent != COMPANION
    ]
    top = sorted(p.name for p in SOURCES if p.parent == COMPANION)
    assert not homeless, f"modules outside the layers: {homeless}"
    assert top == ["__init__.py", "__main__.py", "mission.py"], f"loose modules at companion/: {top}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_only_go_down(path: Path) -> None:
    own = _layer_of(_module_name(path))
    if own is None:
        return  # companion/__init__.py, __main__.py: the package's entry points
    upward = []
    for module, line, _ in _imports(path):
        target = _layer_of(module)
        if target is not None and LAYER_RANK[target] > LAYER_RANK[own]:
            upward.append(f"line {line}: {own} imports {module} ({target})")
    assert not upward, "\n".join(upward)


@pytest.mark.parametrize(
    "path", sorted((COMPANION / "core").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT))
)
def test_core_does_no_io(path: Path) -> None:
    bad = [
        f"line {line}: {module}" for module, line, _ in _imports(path)
        if module.split(".")[0] in CORE_FORBIDDEN
    ]
    assert not bad, f"the pure core imports I/O: {bad}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_companion_imports_sitl_only_lazily_from_commands(path: Path) -> None:
    in_commands = path.parent == COMPANION / "commands"
    for module, line, at_top in _imports(path):
        if module.split(".")[0] != "sitl":
            continue
        assert in_commands, f"{path.relative_to(ROOT)} line {line} imports {module}: only CLI commands may"
        assert not at_top, f"{path.relative_to(ROOT)} line {line} imports {module} at module level"
