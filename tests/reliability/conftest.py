"""Reliability-test fixtures: real ``emns serve`` processes from ``tests/harness.py``.

Every server a test starts is stopped in teardown (SIGINT, then SIGKILL of its process group).
Measured figures are printed and appended to ``tests/_artifacts/reliability_figures.jsonl``
(``record_figure``, gitignored) -- the source of the table in ``docs/reliability.md``; they are
never asserted as hard timings.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.harness import Server


@pytest.fixture
def make_server(tmp_path: Path) -> Iterator[Callable[..., Server]]:
    """Factory of servers for one test; every one is stopped (and its group reaped) in teardown."""
    started: list[Server] = []

    def make(name: str = "srv", **kw: Any) -> Server:
        s = Server(tmp_path / f"{name}{len(started)}", **kw)
        started.append(s)
        return s

    try:
        yield make
    finally:
        for s in started:
            with contextlib.suppress(Exception):
                s.stop()
            s.reap_group()
