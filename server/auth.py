"""Operator claim and tokens (docs/architecture.md §6): one operator at a time, everyone else read-only.

``claim(name)`` hands out a ``secrets.token_urlsafe`` bearer token; control calls present it
as ``Authorization: Bearer <token>`` (WebSockets: ``?token=`` or a first ``{"type": "auth"}``
message) and are checked with ``hmac.compare_digest``.  Every authenticated request or message
refreshes the claim; after ``claim_timeout_s`` of silence :meth:`ClaimManager.expire` releases
it (the server then tells the loop ``claim owner None`` and the deadman zeroes the currents).
An optional API key (environment variable or file; never logged) guards the claim itself.
E-stop needs no token: stopping is always allowed to anyone who can reach the console.
"""

from __future__ import annotations

import hmac
import os
import secrets
import threading
import time
from dataclasses import dataclass
from pathlib import Path


class ClaimError(Exception):
    """Claim refused or token wrong; ``status`` is the HTTP status to answer with."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass(frozen=True)
class Claim:
    token: str
    name: str
    since_s: float          # time.time() of the claim


def load_api_key(env_name: str | None, key_file: Path | None) -> str | None:
    """The configured API key (env variable first, then file), or None when none is configured."""
    if env_name:
        v = os.environ.get(env_name)
        if v:
            return v.strip()
        if key_file is None:
            raise ValueError(f"server.api_key_env names {env_name!r} but that environment variable is empty")
    if key_file is not None:
        try:
            v = Path(key_file).read_text().splitlines()[0].strip()
        except (OSError, IndexError) as exc:
            raise ValueError(f"server.api_key_file {key_file}: cannot read a key ({type(exc).__name__})") from None
        if not v:
            raise ValueError(f"server.api_key_file {key_file} is empty")
        return v
    return None


def bearer_token(header: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header (None if absent/other scheme)."""
    if not header:
        return None
    scheme, _, value = header.partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        return None
    return value.strip()


class ClaimManager:
    """The single operator claim (thread-safe; monotonic clock for the timeout)."""

    def __init__(self, claim_timeout_s: float, api_key: str | None = None) -> None:
        if not claim_timeout_s > 0:
            raise ValueError("claim_timeout_s must be > 0")
        self.claim_timeout_s = float(claim_timeout_s)
        self._api_key = api_key
        self._lock = threading.Lock()
        self._claim: Claim | None = None
        self._last_seen = 0.0

    @property
    def api_key_required(self) -> bool:
        return self._api_key is not None

    def check_api_key(self, presented: str | None) -> None:
        if self._api_key is None:
            return
        if presented is None:
            raise ClaimError(401, "missing X-API-Key header (an API key is configured)")
        if not hmac.compare_digest(presented.encode(), self._api_key.encode()):
            raise ClaimError(403, "wrong API key")

    def claim(self, name: str, api_key: str | None = None) -> Claim:
        self.check_api_key(api_key)
        with self._lock:
            if self._claim is not None:
                raise ClaimError(409, f"the console is claimed by operator {self._claim.name!r}; "
                                      "wait for release or the claim timeout")
            self._claim = Claim(secrets.token_urlsafe(32), name, time.time())
            self._last_seen = time.monotonic()
            return self._claim

    def verify(self, token: str | None) -> Claim:
        """The current claim if ``token`` is its token (refreshes the claim); else ClaimError 401/403."""
        if token is None:
            raise ClaimError(401, "missing operator token (Authorization: Bearer <token>); claim first")
        with self._lock:
            c = self._claim
            if c is None or not hmac.compare_digest(token.encode(), c.token.encode()):
                raise ClaimError(403, "wrong or expired operator token")
            self._last_seen = time.monotonic()
            return c

    def refresh(self) -> None:
        """Restart the silence clock of the current claim (the server was busy on its behalf)."""
        with self._lock:
            if self._claim is not None:
                self._last_seen = time.monotonic()

    def release(self, token: str | None) -> Claim:
        c = self.verify(token)
        with self._lock:
            if self._claim is c:
                self._claim = None
        return c

    def force_release(self) -> Claim | None:
        with self._lock:
            c, self._claim = self._claim, None
            return c

    def expire(self) -> Claim | None:
        """Release the claim if it has been silent for ``claim_timeout_s``; returns the released claim."""
        with self._lock:
            if self._claim is not None and time.monotonic() - self._last_seen > self.claim_timeout_s:
                c, self._claim = self._claim, None
                return c
        return None

    @property
    def current(self) -> Claim | None:
        return self._claim

    def idle_s(self) -> float | None:
        with self._lock:
            return None if self._claim is None else time.monotonic() - self._last_seen
