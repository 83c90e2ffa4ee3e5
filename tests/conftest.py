"""Shared fixtures. Keep tests fast and deterministic; figures go in benchmarks/."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

# tests/ is on sys.path (pyproject: pythonpath = [".", "tests"]).
from sshd_server import SshdServer, SshdUnavailable, start_sshd


@pytest.fixture(scope="session")
def sshd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SshdServer]:
    """A real OpenSSH server on 127.0.0.1 for the whole test session; see
    tests/sshd_server.py for its API (url(), run(), client(), known_hosts, ...).
    Skips without an sshd binary unless RIG_REQUIRE_SSHD=1 (CI), which fails."""
    try:
        server = start_sshd(tmp_path_factory.mktemp("sshd"))
    except SshdUnavailable as e:
        if os.environ.get("RIG_REQUIRE_SSHD") == "1":
            pytest.fail(f"RIG_REQUIRE_SSHD=1 but no OpenSSH server is usable: {e}")
        pytest.skip(f"no OpenSSH server: {e}")
    try:
        yield server
    finally:
        server.stop()
