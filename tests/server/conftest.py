"""Fixtures of the live-server tests: one real ``emns serve`` per module (``tests/harness.py``)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.harness import Server


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``emns serve`` on the twin (twin pose, fault injection on, claim timeout 5 s, no viser)."""
    s = Server(tmp_path_factory.mktemp("srv"))
    try:
        yield s
    finally:
        s.stop()
