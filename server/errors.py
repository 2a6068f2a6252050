"""Exception handlers (docs/architecture.md §7.3): every error answers ``{"detail": "<words>"}``.

``ClaimError`` (a refused claim, a missing or wrong token or API key) carries its own status
(401, 403 or 409) and is answered here, once, wherever it is raised (routes and dependencies);
request-validation errors answer 422 with the offending fields named.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from server.auth import ClaimError


def validation_message(errors: list[dict]) -> str:
    """``field.path: message; …`` of FastAPI's request-validation errors: as
    ``control.schema.format_validation_error``, but with FastAPI's ``body`` location left out (a
    client names its fields, not where FastAPI found them)."""
    parts = []
    for e in errors:
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
        parts.append(f"{loc or 'body'}: {e.get('msg')}")
    return "; ".join(parts)


async def claim_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ClaimError)
    return JSONResponse(status_code=exc.status, content={"detail": exc.message})


async def invalid_request(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errs = [{k: v for k, v in e.items() if k in ("loc", "msg", "type")} for e in exc.errors()]
    return JSONResponse(status_code=422, content={"detail": validation_message(errs), "errors": errs})


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(ClaimError, claim_error)
    app.add_exception_handler(RequestValidationError, invalid_request)
