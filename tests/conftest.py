"""Every test run gets its own operator socket directory (``$GUARDIAN_SOCKET_DIR``, inherited by the
services and dry runs the tests start), so concurrent test runs on one machine never share the operator's
default directory (``$XDG_RUNTIME_DIR/guardian`` or ``/tmp/guardian-<uid>``) or each other's.

The whole dry runs (tests/test_dryrun_e2e.py) run last: .ci/run flies the Quick start's dry run beside the
first tests, and the tests' dry runs (three at a time) should not fly beside it."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator

import pytest

LAST_MODULES = ("test_dryrun_e2e.py",)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=lambda item: item.path.name in LAST_MODULES)  # stable: the order within is kept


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
