"""A fresh pre-shared link key for one dry run, in a file only its owner can read."""

from __future__ import annotations

import os
import secrets
from pathlib import Path

KEY_BYTES = 32


def write_key_file(path: str | os.PathLike[str]) -> Path:
    """Create ``path`` (mode 0600, must not exist) holding one random key as hex; return the path."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as handle:
        handle.write("# guardian dry-run link key (one run only)\n")
        handle.write(secrets.token_hex(KEY_BYTES) + "\n")
    return path
