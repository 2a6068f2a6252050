"""Request guards and log hygiene (docs/architecture.md §7.3).

:class:`BodyGuard` checks every request body before FastAPI sees it: size limit (413, on
``Content-Length`` and while streaming, never reading past the limit), ``application/json``
only (415) and strict JSON (``NaN``/``Infinity`` literals → 400).  No CORS middleware is
installed on purpose: cross-origin pages cannot call the API.  :class:`RedactSecrets` keeps
tokens and API keys out of the logs.
"""

from __future__ import annotations

import json
import logging
import re
from typing import Any

# --- strict bodies ----------------------------------------------------------------------------


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number literal {name} is not allowed in JSON")


def strict_json_loads(data: bytes | str) -> Any:
    """``json.loads`` that rejects ``NaN``/``Infinity``/``-Infinity`` literals and JSON nested
    too deeply for the parser (``RecursionError`` → ``ValueError``, never a 500)."""
    try:
        return json.loads(data, parse_constant=_reject_constant)
    except RecursionError:
        raise ValueError("JSON nested too deeply") from None


class BodyGuard:
    """ASGI middleware: request-body size limit (413, checked on Content-Length and while
    streaming, never reading past the limit) and strict JSON (400) for every body."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        cl = headers.get(b"content-length")
        if cl is not None:
            if not cl.isdigit():
                await _reply(send, 400, "invalid Content-Length header")
                return
            if int(cl) > self.max_bytes:
                await _reply(send, 413, f"request body of {int(cl)} B exceeds the limit of {self.max_bytes} B")
                return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await _reply(send, 413, f"request body exceeds the limit of {self.max_bytes} B")
                return
            chunks.append(chunk)
            more = msg.get("more_body", False)
        body = b"".join(chunks)
        if body.strip():
            ctype = headers.get(b"content-type", b"").split(b";")[0].strip().lower()
            if ctype not in (b"application/json", b""):
                await _reply(send, 415, f"request body must be application/json, got {ctype.decode(errors='replace')}")
                return
            try:
                strict_json_loads(body)
            except (ValueError, UnicodeDecodeError) as exc:
                await _reply(send, 400, f"request body is not valid JSON: {exc}")
                return
        done = False

        async def replay() -> dict:
            nonlocal done
            if not done:
                done = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _reply(send: Any, status: int, detail: str) -> None:
    payload = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]})
    await send({"type": "http.response.body", "body": payload})


# --- secrets in logs ----------------------------------------------------------------------------

_SECRET_QUERY = re.compile(r"(?i)\b(token|api_key|key)=[^&\s\"']+")
_SECRET_JSON = re.compile(r"(?i)(\"(?:token|api_key)\"\s*:\s*\")[^\"]*")


class RedactSecrets(logging.Filter):
    """Replace secrets in log records with ``***``: ``token=…`` (and ``api_key=``/``key=``) query
    values — uvicorn logs every WebSocket path with its query string at info level and the
    console passes the operator token as ``/ws/operator?token=`` — and ``"token": "…"`` in JSON
    (at debug level the WebSocket protocol logs message text, e.g. the auth message)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            msg = record.getMessage()
        except Exception:
            return True
        if "token" in msg.lower() or "key" in msg.lower():
            red = _SECRET_JSON.sub(r"\1***", _SECRET_QUERY.sub(r"\1=***", msg))
            if red != msg:
                record.msg, record.args = red, None
        return True


def redact_secrets_in_logs() -> None:
    """Install :class:`RedactSecrets` on uvicorn's loggers and ours (idempotent)."""
    for name in ("uvicorn.error", "uvicorn.access", "uvicorn", "emns.server"):
        lg = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in lg.filters):
            lg.addFilter(RedactSecrets())
