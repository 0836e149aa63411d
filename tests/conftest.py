"""Every test run gets its own operator socket directory (``$GUARDIAN_SOCKET_DIR``, inherited by the
services and dry runs the tests start), so concurrent test runs on one machine never share the operator's
default directory (``$XDG_RUNTIME_DIR/guardian`` or ``/tmp/guardian-<uid>``) or each other's."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True, scope="session")
def own_operator_socket_dir() -> Iterator[None]:
    base = tempfile.mkdtemp(prefix="gts")  # short: Unix socket paths are limited to 107 bytes
    previous = os.environ.get("GUARDIAN_SOCKET_DIR")
    os.environ["GUARDIAN_SOCKET_DIR"] = os.path.join(base, "sockets")
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("GUARDIAN_SOCKET_DIR", None)
        else:
            os.environ["GUARDIAN_SOCKET_DIR"] = previous
        shutil.rmtree(base, ignore_errors=True)
