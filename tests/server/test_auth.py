"""Operator claim: one at a time, tokens checked, timeout release, API key from env or file."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from server.auth import ClaimError, ClaimManager, bearer_token, load_api_key


def test_claim_verify_release_timeout() -> None:
    cm = ClaimManager(claim_timeout_s=0.2)
    c = cm.claim("alice")
    with pytest.raises(ClaimError) as e:
        cm.claim("bob")
    assert e.value.status == 409 and "alice" in e.value.message
    with pytest.raises(ClaimError) as e:
        cm.verify(None)
    assert e.value.status == 401
    with pytest.raises(ClaimError) as e:
        cm.verify(c.token + "x")
    assert e.value.status == 403
    assert cm.verify(c.token) is c
    time.sleep(0.12)
    cm.verify(c.token)          # refresh
    time.sleep(0.12)
    assert cm.expire() is None  # 0.12 s silent < 0.2 s
    time.sleep(0.12)
    assert cm.expire() is c
    with pytest.raises(ClaimError):
        cm.verify(c.token)
    c2 = cm.claim("bob")
    time.sleep(0.12)
    cm.refresh()                # the server was busy for bob: his silence starts again
    time.sleep(0.12)
    assert cm.expire() is None and cm.current is c2
    assert c2.token != c.token
    assert cm.release(c2.token) is c2 and cm.current is None


def test_api_key(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert load_api_key(None, None) is None
    monkeypatch.setenv("EMNS_TEST_KEY", "s3cret")
    assert load_api_key("EMNS_TEST_KEY", None) == "s3cret"
    f = tmp_path / "key"
    f.write_text("filekey\n")
    assert load_api_key(None, f) == "filekey"
    with pytest.raises(ValueError, match="empty"):
        load_api_key("EMNS_UNSET_KEY_XYZ", None)
    cm = ClaimManager(5.0, api_key="s3cret")
    with pytest.raises(ClaimError) as e:
        cm.claim("x")
    assert e.value.status == 401
    with pytest.raises(ClaimError) as e:
        cm.claim("x", api_key="wrong")
    assert e.value.status == 403 and "s3cret" not in e.value.message
    assert cm.claim("x", api_key="s3cret").name == "x"


def test_bearer() -> None:
    assert bearer_token("Bearer abc") == "abc"
    assert bearer_token("bearer  abc ") == "abc"
    assert bearer_token("Basic abc") is None
    assert bearer_token("Bearer ") is None
    assert bearer_token(None) is None
