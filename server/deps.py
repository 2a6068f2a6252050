"""FastAPI dependencies (``Annotated[..., Depends(...)]``): the server state, the operator claim,
the API key.  A refused claim or key raises ``ClaimError``, answered by ``server.errors``.
``async`` although they never await: FastAPI runs a plain ``def`` dependency in its thread pool,
a hop per request that a loaded machine makes slow."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header
from starlette.requests import HTTPConnection

from server.auth import Claim, bearer_token
from server.state import ServerState


async def get_state(conn: HTTPConnection) -> ServerState:
    """The app's :class:`ServerState` (requests and WebSockets alike)."""
    return conn.app.state.st


State = Annotated[ServerState, Depends(get_state)]


async def require_operator(st: State, authorization: Annotated[str | None, Header()] = None) -> Claim:
    """The operator claim whose token the request carries (401 missing, 403 wrong)."""
    return st.claims.verify(bearer_token(authorization))


async def require_api_key(st: State, x_api_key: Annotated[str | None, Header()] = None) -> None:
    """The configured API key, when there is one (401 missing, 403 wrong)."""
    st.claims.check_api_key(x_api_key)


OperatorClaim = Annotated[Claim, Depends(require_operator)]
ApiKey = Annotated[None, Depends(require_api_key)]
