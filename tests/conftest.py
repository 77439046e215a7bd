"""Shared fixtures: keep small and general."""

from __future__ import annotations

import shutil
from typing import Iterator

import pytest

from exo_rt.can.netns import NetnsSession


@pytest.fixture
def netns_session() -> Iterator[NetnsSession]:
    """A private network namespace with loopback multicast; every child dies at teardown."""
    if shutil.which("unshare") is None:
        pytest.fail("unshare (util-linux) is missing; run scripts/bootstrap")
    session = NetnsSession()
    try:
        yield session
    finally:
        session.close()
