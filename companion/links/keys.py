"""Pre-shared link keys from a file that only its owner can read.

File format: one key per line as hex (at least ``MIN_KEY_BYTES`` bytes, e.g. ``openssl rand -hex 32``);
blank lines and ``#`` comments are ignored. The first key signs; every key in the file is accepted on
receive. Rotation without downtime: deploy ``[old, new]`` everywhere, then ``[new, old]``, then ``[new]``.
"""

from __future__ import annotations

import binascii
import errno
import os
import stat
from dataclasses import dataclass
from pathlib import Path

MIN_KEY_BYTES = 32
MAX_KEYS = 2
MAX_KEY_FILE_BYTES = 4096  # two keys and comments fit many times over


class KeyFileError(ValueError):
    """A key file that is missing, unsafe or malformed; the message is one line naming the path."""


@dataclass(frozen=True)
class LinkKeys:
    signing_key: bytes
    accepted_keys: tuple[bytes, ...]

    @classmethod
    def single(cls, key: bytes) -> LinkKeys:
        check_key(key, "key")
        return cls(signing_key=key, accepted_keys=(key,))

    def __repr__(self) -> str:  # never print key material
        return f"LinkKeys(<{len(self.accepted_keys)} key(s)>)"


def check_key_directory(path: Path) -> None:
    """The key file's directory: a directory owned by us or root and writable by no one else (otherwise
    another user could put their own key file in its place)."""
    directory = path.parent
    try:
        st = os.stat(directory)
    except OSError as err:
        raise KeyFileError(f"key file {path}: its directory {directory}: {err.strerror}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise KeyFileError(f"key file {path}: {directory} is not a directory")
    if st.st_uid not in (0, os.geteuid()):
        raise KeyFileError(
            f"key file {path}: its directory {directory} is owned by uid {st.st_uid}, "
            "not by root or this user"
        )
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o022:
        raise KeyFileError(
            f"key file {path}: its directory {directory} has mode {mode:04o}: group/other may write to it "
            f"(chmod go-w {directory})"
        )


def check_key(key: bytes, where: str) -> None:
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f"{where}: key is {len(key)} bytes, at least {MIN_KEY_BYTES} are required")


def load_keys(path: str | os.PathLike[str]) -> LinkKeys:
    """Read the keys in ``path``: a regular file owned by us, mode 0600 or stricter, in a directory owned
    by us or root that no one else can write to.

    The file is opened without following a symlink (``O_NOFOLLOW``) and checked on the open handle
    (``fstat``), so what is checked is what is read: no swap between a check by name and the read."""
    path = Path(path)
    check_key_directory(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise KeyFileError(f"key file {path}: is a symlink; give the file itself") from None
        raise KeyFileError(f"key file {path}: cannot read it ({err.strerror})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise KeyFileError(f"key file {path}: not a regular file")
    with os.fdopen(fd, "rb") as file:
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise KeyFileError(
                f"key file {path} has mode {mode:04o}: group/other must have no access (chmod 600 {path})"
            )
        if st.st_uid != os.geteuid():
            raise KeyFileError(
                f"key file {path} is owned by uid {st.st_uid}, not by this user ({os.geteuid()})"
            )
        try:
            text = file.read(MAX_KEY_FILE_BYTES + 1).decode("ascii")
        except (OSError, UnicodeDecodeError) as err:
            raise KeyFileError(f"key file {path}: cannot read it as ASCII hex ({err})") from None
    if len(text) > MAX_KEY_FILE_BYTES:
        raise KeyFileError(f"key file {path}: larger than {MAX_KEY_FILE_BYTES} bytes; not a key file")
    keys: list[bytes] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            key = binascii.unhexlify(line)
        except (binascii.Error, ValueError):
            raise KeyFileError(f"key file {path} line {number}: not a hex string") from None
        check_key(key, f"key file {path} line {number}")
        keys.append(key)
    if not keys:
        raise KeyFileError(f"key file {path}: no key in it (expected hex, e.g. `openssl rand -hex 32`)")
    if len(keys) > MAX_KEYS:
        raise KeyFileError(f"key file {path}: {len(keys)} keys, at most {MAX_KEYS} (current and next)")
    return LinkKeys(signing_key=keys[0], accepted_keys=tuple(keys))
