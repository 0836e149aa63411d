"""The deployment guide, the systemd unit and the PX4 SITL scripts agree with each other and with the CLI.

Static checks only (no process is started): the guide's links resolve, the unit runs `guardian run`
with exactly the flags the CLI has, and the commands and PX4 values the guide gives are the ones the
unit and the scripts use.
"""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from companion.commands.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "deploy.md"
UNIT = ROOT / "deploy" / "guardian@.service"
SITL_README = ROOT / "sitl" / "px4" / "README.md"
SITL_LIB = ROOT / "sitl" / "px4" / "lib.sh"
DRY_RUN = ROOT / "sitl" / "px4" / "dry-run.sh"


def cli_flags(sub: str) -> set[str]:
    """The long options of ``guardian SUB`` as its parser defines them."""
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    actions = subparsers.choices[sub]._actions
    return {o for a in actions for o in a.option_strings if o.startswith("--")} - {"--help"}


# The CLI of the service (issue 5, issue 8): sub-commands and the flags each takes.
RUN_FLAGS = {"--mission", "--drone", "--autopilot", "--key"}
CLI_FLAGS = {
    "run": RUN_FLAGS,
    "preflight": cli_flags("preflight"),
    "start": {"--drone", "--all", "--json", "--ground"},
    "abort": {"--drone", "--all", "--json", "--ground"},
    "engage": {"--drone", "--all", "--json", "--ground"},
    "status": {"--drone", "--all", "--json", "--ground", "--watch", "--interval"},
}
INSTALLED_COMMAND = "/opt/guardian/venv/bin/guardian"

# Documents written in other branches of the same release. A link to one of them is checked as soon
# as the file exists; until then the test for that link is skipped and says so.
LANDS_WITH_OTHER_BRANCHES = {Path("docs/range-feed.md")}

LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")


def github_anchor(heading: str) -> str:
    """The id GitHub gives a Markdown heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors_of(markdown_file: Path) -> set[str]:
    headings = re.findall(r"^#{1,6} (.+)$", markdown_file.read_text(), flags=re.M)
    return {github_anchor(h) for h in headings}


def readme_sections(*titles: str) -> str:
    text = (ROOT / "README.md").read_text()
    parts = []
    for title in titles:
        assert f"\n## {title}\n" in text, f"README.md has no '## {title}' section"
        parts.append(text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0])
    return "\n".join(parts)


def links_in(source: Path, text: str) -> list[tuple[Path, str]]:
    return [(source, target) for target in LINK.findall(text) if not re.match(r"[a-z]+:", target)]


def all_links() -> list[tuple[Path, str]]:
    return (
        links_in(GUIDE, GUIDE.read_text())
        + links_in(SITL_README, SITL_README.read_text())
        + links_in(ROOT / "README.md", readme_sections("Deployment", "SITL"))
    )


@pytest.mark.parametrize(
    ("source", "target"),
    all_links(),
    ids=lambda value: str(value.relative_to(ROOT)) if isinstance(value, Path) else value,
)
def test_link_resolves_to_a_file_in_the_repository(source: Path, target: str) -> None:
    path_part, _, anchor = target.partition("#")
    resolved = (source.parent / path_part).resolve() if path_part else source
    assert resolved.is_relative_to(ROOT), f"{source.name}: link {target!r} leaves the repository"
    relative = resolved.relative_to(ROOT)
    if not resolved.exists() and relative in LANDS_WITH_OTHER_BRANCHES:
        pytest.skip(f"{relative} is written in another branch of this release; link not checked yet")
    assert resolved.exists(), f"{source.relative_to(ROOT)}: link {target!r} -> {relative} does not exist"
    if anchor:
        assert resolved.suffix == ".md", f"{source.name}: anchor on a non-Markdown target {target!r}"
        assert anchor in anchors_of(resolved), f"{source.name}: no heading for #{anchor} in {relative}"


def test_the_guide_links_what_it_must() -> None:
    targets = {target for _, target in links_in(GUIDE, GUIDE.read_text())}
    assert "../deploy/guardian@.service" in targets
    assert "range-feed.md" in targets
    assert any(t.startswith("../sitl/px4/") for t in targets)
    assert "docs/deploy.md" in {t for _, t in links_in(ROOT / "README.md", readme_sections("Deployment"))}


def unit_sections() -> dict[str, list[tuple[str, str]]]:
    """The unit as {section: [(key, value), ...]} (systemd allows repeated keys)."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current = None
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
            sections.setdefault(current, [])
            continue
        assert current is not None, f"{UNIT.name}: {line!r} before any section"
        assert not line.endswith("\\"), f"{UNIT.name}: keep each setting on one line: {line!r}"
        key, sep, value = line.partition("=")
        assert sep, f"{UNIT.name}: not a key=value line: {line!r}"
        sections[current].append((key.strip(), value.strip()))
    return sections


def unit_values(section: str, key: str) -> list[str]:
    return [v for k, v in unit_sections().get(section, []) if k == key]


def exec_start_tokens() -> list[str]:
    (exec_start,) = unit_values("Service", "ExecStart")
    return shlex.split(exec_start)


def flag_values(tokens: list[str]) -> dict[str, str]:
    flags = {}
    for flag, value in zip(tokens[::2], tokens[1::2], strict=True):
        assert flag.startswith("--"), f"expected a --flag, got {flag!r}"
        assert not value.startswith("--"), f"{flag} has no value"
        assert flag not in flags, f"{flag} given twice"
        flags[flag] = value
    return flags


def test_unit_runs_guardian_run_with_exactly_the_cli_flags() -> None:
    tokens = exec_start_tokens()
    assert tokens[:2] == [INSTALLED_COMMAND, "run"]
    flags = flag_values(tokens[2:])
    assert set(flags) == RUN_FLAGS
    assert flags["--mission"] == "/etc/guardian/mission.toml"
    assert flags["--drone"] == "%i"
    assert flags["--key"] == "/etc/guardian/key"
    assert flags["--autopilot"] == "${GUARDIAN_AUTOPILOT}"


def test_unit_has_a_default_autopilot_url_and_a_per_drone_override() -> None:
    (default,) = [line for line in unit_values("Service", "Environment") if line.startswith("GUARDIAN_")]
    name, _, url = default.partition("=")
    assert name == "GUARDIAN_AUTOPILOT"
    assert re.fullmatch(r"serial:///dev/tty\w+:921600", url), url
    assert unit_values("Service", "EnvironmentFile") == ["-/etc/guardian/drone%i.env"]
    guide = GUIDE.read_text()
    assert f"`{url}`" in guide and "/etc/guardian/drone<N>.env" in guide


def test_unit_starts_at_boot_with_restart_limits_and_journal_logging() -> None:
    assert unit_values("Install", "WantedBy") == ["multi-user.target"]
    (interval,) = unit_values("Unit", "StartLimitIntervalSec")
    (burst,) = unit_values("Unit", "StartLimitBurst")
    assert int(interval) > 0 and int(burst) > 0
    assert unit_values("Service", "Restart") == ["on-failure"]
    assert unit_values("Service", "StandardOutput") == ["journal"]
    assert unit_values("Service", "StandardError") == ["journal"]


def test_unit_runs_unprivileged_and_hardened() -> None:
    expected = {
        "User": "guardian",
        "NoNewPrivileges": "yes",
        "ProtectSystem": "strict",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "CapabilityBoundingSet": "",
    }
    for key, value in expected.items():
        assert unit_values("Service", key) == [value], key
    assert "dialout" in unit_values("Service", "SupplementaryGroups")
    # The UART must stay visible to the service.
    assert unit_values("Service", "PrivateDevices") in ([], ["no"])


def test_unit_runs_the_service_round_robin_real_time_and_the_process_cannot_change_it() -> None:
    """The deployed scheduling that benchmarks/bench_service.py --realtime-priority 10 --realtime-policy rr
    measures (set by systemd before the exec, inherited by every thread; children get SCHED_OTHER)."""
    assert unit_values("Service", "CPUSchedulingPolicy") == ["rr"]
    assert unit_values("Service", "CPUSchedulingPriority") == ["10"]
    assert unit_values("Service", "CPUSchedulingResetOnFork") == ["yes"]
    assert unit_values("Service", "RestrictRealtime") == ["yes"]


def test_unit_gives_the_compiled_kernels_a_writable_cache() -> None:
    """ProtectSystem=strict and ProtectHome=yes leave numba no cache directory of its own: without one it
    would compile the control step's kernels on every start, or refuse to import."""
    assert unit_values("Service", "CacheDirectory") == ["guardian"]
    assert "NUMBA_CACHE_DIR=/var/cache/guardian" in unit_values("Service", "Environment")


def guardian_commands(text: str, *, markdown: bool = True) -> list[list[str]]:
    """Every `guardian SUB ...` command line: in a Markdown file's code spans and blocks, or anywhere in a
    shell script (continuation lines joined, comments dropped)."""
    if markdown:
        blocks = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
        text = "\n".join(blocks + re.findall(r"`([^`\n]+)`", text))
    text = text.replace("\\\n", " ")
    subs = "|".join(CLI_FLAGS)
    commands = []
    for match in re.finditer(rf"(?:^|[\s;(/])guardian ((?:{subs})(?=\s|$)[^;|\n`]*)", text, flags=re.M):
        commands.append(match.group(1).split(" #", 1)[0].split())
    return commands


def test_every_guardian_command_in_the_docs_uses_the_cli_as_it_will_be() -> None:
    texts = [GUIDE.read_text(), SITL_README.read_text()]
    commands = [command for text in texts for command in guardian_commands(text)]
    commands += guardian_commands(DRY_RUN.read_text(), markdown=False)
    assert len(commands) > 10
    for sub, *args in commands:
        used = {re.match(r"--[a-z-]*", a).group() for a in args if a.startswith("--")}
        assert used <= CLI_FLAGS[sub], f"guardian {sub} {' '.join(args)}: unknown {used - CLI_FLAGS[sub]}"
    subs = {sub for sub, *_ in commands}
    assert subs == set(CLI_FLAGS), f"the guide should show every sub-command: missing {set(CLI_FLAGS) - subs}"


def test_dry_run_script_calls_the_world_feed_as_agreed() -> None:
    assert '-m sitl.world.px4_feed --mission "$mission"' in DRY_RUN.read_text()


def sitl_params() -> dict[str, float]:
    block = re.search(r"GUARDIAN_SITL_PARAMS=\((.*?)\)", SITL_LIB.read_text(), flags=re.S)
    assert block, "GUARDIAN_SITL_PARAMS not found in lib.sh"
    pairs = re.findall(r'"(\w+) ([-\d.]+)"', block.group(1))
    return {name: float(value) for name, value in pairs}


def test_sitl_sets_offboard_safety_values_the_guide_requires() -> None:
    params = sitl_params()
    # The guide's rules ("required" column of the offboard-safety table):
    assert 0 < params["COM_OF_LOSS_T"] <= 1.0
    assert params["COM_OBL_RC_ACT"] in (4, 5)
    assert int(params["COM_RCL_EXCEPT"]) & 4 == 0
    guide = GUIDE.read_text()
    rules = ("greater than 0 and at most 1.0 s", "5 (Hold) or 4 (Land)", "bit 2 (Offboard, value 4) clear")
    for rule in rules:
        assert rule in guide, rule
    readme = SITL_README.read_text()
    for name, value in params.items():
        assert f"| `{name}` | {value:g} |" in readme, f"sitl/px4/README.md does not list {name} = {value:g}"


def test_guide_states_the_companion_link_parameters() -> None:
    guide = GUIDE.read_text()
    rows = (
        "| `MAV_1_CONFIG` | 102 (TELEM 2) |",
        "| `MAV_1_MODE` | 2 (Onboard) |",
        "| `SER_TEL2_BAUD` | 921600 |",
    )
    for row in rows:
        assert row in guide, row
    assert "`MAV_1_RATE`" in guide


def test_unit_and_cli_agree_on_the_control_socket_location() -> None:
    """The unit's RuntimeDirectory is where the CLI looks first, with the mode both sides insist on."""
    from companion.links.operator_socket import SYSTEM_RUNTIME_ROOT, system_socket_dir

    assert unit_values("Service", "RuntimeDirectory") == ["guardian/%i"]
    assert unit_values("Service", "RuntimeDirectoryMode") == ["0700"]
    assert Path("/run") / "guardian" == SYSTEM_RUNTIME_ROOT
    assert system_socket_dir(2) == Path("/run/guardian/2")
    assert "/run/guardian/<N>/guardian-<N>.sock" in GUIDE.read_text()
