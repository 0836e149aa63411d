"""Key files: unsafe permissions, wrong owner, short or malformed keys are refused with a one-line message."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from companion.links.keys import MIN_KEY_BYTES, KeyFileError, LinkKeys, load_keys

HEX_A = "11" * 32
HEX_B = "22" * 40


def write_key(tmp_path: Path, text: str, mode: int = 0o600) -> Path:
    path = tmp_path / "link.key"
    path.write_text(text)
    path.chmod(mode)
    return path


def test_loads_one_key(tmp_path: Path) -> None:
    keys = load_keys(write_key(tmp_path, f"# guardian link key\n{HEX_A}\n"))
    assert keys.signing_key == bytes.fromhex(HEX_A)
    assert keys.accepted_keys == (bytes.fromhex(HEX_A),)
    assert HEX_A not in repr(keys) and "11" not in repr(keys)


def test_loads_current_and_next_key(tmp_path: Path) -> None:
    keys = load_keys(write_key(tmp_path, f"{HEX_A}\n\n{HEX_B}  # next\n", mode=0o400))
    assert keys.signing_key == bytes.fromhex(HEX_A)
    assert keys.accepted_keys == (bytes.fromhex(HEX_A), bytes.fromhex(HEX_B))


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644, 0o700 | 0o007])
def test_group_or_other_access_is_refused(tmp_path: Path, mode: int) -> None:
    path = write_key(tmp_path, HEX_A, mode)
    with pytest.raises(KeyFileError) as err:
        load_keys(path)
    message = str(err.value)
    assert str(path) in message and f"{mode:04o}" in message and "\n" not in message


def test_file_of_another_user_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_key(tmp_path, HEX_A)
    monkeypatch.setattr(os, "geteuid", lambda: os.stat(path).st_uid + 1)
    with pytest.raises(KeyFileError, match="owned by uid"):
        load_keys(path)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("11" * (MIN_KEY_BYTES - 1), "at least 32"),
        ("zz" * 32, "not a hex"),
        ("abc", "not a hex"),
        ("# only a comment\n", "no key"),
        (f"{HEX_A}\n{HEX_A}\n{HEX_A}\n", "at most 2"),
    ],
)
def test_bad_contents_refused(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(KeyFileError, match=match):
        load_keys(write_key(tmp_path, text))


def test_missing_file_and_directory_refused(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="cannot read"):
        load_keys(tmp_path / "absent.key")
    with pytest.raises(KeyFileError, match="not a regular file"):
        load_keys(tmp_path)


def test_short_in_memory_key_refused() -> None:
    with pytest.raises(KeyFileError, match="at least"):
        LinkKeys.single(b"short")


# --- opened without following symlinks, checked on the handle, and its directory (issue 17, item 6) ------
def test_a_symlink_to_a_good_key_file_is_refused(tmp_path: Path) -> None:
    target = write_key(tmp_path, f"{HEX_A}\n")
    link = tmp_path / "via-symlink.key"
    link.symlink_to(target)
    with pytest.raises(KeyFileError, match="is a symlink; give the file itself"):
        load_keys(link)
    assert load_keys(target).signing_key  # the file itself is fine


@pytest.mark.parametrize("mode", [0o770, 0o757, 0o1777])
def test_a_key_in_a_directory_others_can_write_to_is_refused(tmp_path: Path, mode: int) -> None:
    directory = tmp_path / "keys"
    directory.mkdir()
    path = write_key(directory, f"{HEX_A}\n")
    directory.chmod(mode)
    with pytest.raises(KeyFileError, match=f"its directory {directory} has mode {mode:04o}: group/other"):
        load_keys(path)
    directory.chmod(0o750)  # /etc/guardian as the deployment guide installs it
    assert load_keys(path).signing_key


@pytest.mark.skipif(os.geteuid() != 0, reason="a directory of another uid needs root to make")
def test_a_key_in_another_users_directory_is_refused(tmp_path: Path) -> None:
    directory = tmp_path / "keys"
    directory.mkdir(mode=0o755)
    path = write_key(directory, f"{HEX_A}\n")
    os.chown(directory, 65534, 65534)
    with pytest.raises(KeyFileError, match="owned by uid 65534, not by root or this user"):
        load_keys(path)


def test_a_fifo_or_an_oversized_file_is_refused_without_hanging(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.key"
    os.mkfifo(fifo, 0o600)
    with pytest.raises(KeyFileError, match="not a regular file"):
        load_keys(fifo)  # O_NONBLOCK: opening a FIFO with no writer does not block
    big = write_key(tmp_path, f"{HEX_A}\n" + "# padding\n" * 1000)
    with pytest.raises(KeyFileError, match="larger than 4096 bytes"):
        load_keys(big)
