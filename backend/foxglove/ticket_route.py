"""POST /api/foxglove/ticket: a URL for Foxglove's "open connection", good while the login that asked lasts."""

# No `from __future__ import annotations` here: FastAPI reads these annotations at run time.
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, Response

from backend.app.logins.control import SESSION_COOKIE
from backend.app.logins.routes import bearer_token
from backend.app.server import part_of
from backend.foxglove.live_server import FoxgloveServer


def build_ticket_router() -> APIRouter:
    router = APIRouter(prefix="/api/foxglove")

    @router.post("/ticket")
    def foxglove_ticket(
        request: Request, response: Response, bearer: Annotated[str | None, Depends(bearer_token)]
    ) -> dict:
        """A URL for Foxglove's "open connection": the live streams, read-only, while this login lasts."""
        token = bearer or request.cookies.get(SESSION_COOKIE)
        request.app.state.desk.who(token)
        response.headers["Cache-Control"] = "no-store"
        server = part_of(request.app, FoxgloveServer)
        if server is None:
            raise HTTPException(404, "the Foxglove WebSocket is off (serve --foxglove, [app] foxglove_enabled)")
        return {"url": server.url(server.ticket(token)), "subprotocol": "foxglove.websocket.v1"}

    return router
