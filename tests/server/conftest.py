"""Fixtures of the server tests: one real ``emns serve`` per module (``tests/harness.py``), and the
app in process without a loop (``TestClient``) for routing-only tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.config import load_app_config
from tests.harness import Server

ROUTING_MAX_BODY_B = 4096


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``emns serve`` on the twin (twin pose, fault injection on, claim timeout 5 s, no viser)."""
    s = Server(tmp_path_factory.mktemp("srv"))
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    """The app in this process with no loop process (``start_loop=False``): routing, validation,
    auth and the body guard; a call that reaches the loop answers 409 (not running).  Bodies are
    limited to ``ROUTING_MAX_BODY_B``; nothing is recorded; no viser."""
    cfg = load_app_config(extra={"server": {"record_dir": str(tmp_path), "viser_enabled": False,
                                            "record_live": False, "max_body_bytes": ROUTING_MAX_BODY_B}})
    with TestClient(create_app(cfg, start_loop=False)) as c:
        yield c
