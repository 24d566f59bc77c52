"""POST /api/login and /api/logout: a named operator's session, as a bearer token and an httpOnly cookie.
Shared by the robot's app and the console (backend/fleet/console_app.py)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from backend.app.logins.control import SESSION_COOKIE, ControlDesk, Operator
from backend.app.schemas import LoginReply, LoginRequest

UNKNOWN_CLIENT = "unknown"  # an ASGI server that does not say who is connected: all such share one throttle
BEARER = HTTPBearer(auto_error=False, description="the session token from POST /api/login")


async def bearer_token(credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> str | None:
    return credentials.credentials if credentials is not None else None


def build_login_router(
    desk_of: Callable[[Request], ControlDesk], on_logout: Callable[[Request, Operator], None] | None = None
) -> APIRouter:
    router = APIRouter()

    @router.post("/login")
    def login(
        body: LoginRequest, request: Request, response: Response, token: Annotated[str | None, Depends(bearer_token)]
    ) -> LoginReply:
        """A session for a named operator; 409 while another live login has the name or one like it, 422 for a
        name that mixes scripts, 429 (with Retry-After) after too many wrong tokens from this address. A browser
        that logs in again under its own name (its cookie or bearer token) replaces its old login."""
        operator = desk_of(request).login(
            body.token,
            body.name,
            replacing=token or request.cookies.get(SESSION_COOKIE),
            client=request.client.host if request.client else UNKNOWN_CLIENT,  # the peer: proxy headers are not read
        )
        response.set_cookie(
            SESSION_COOKIE,
            operator.session_token,
            httponly=True,
            samesite="strict",
            secure=request.url.scheme == "https",
        )
        return LoginReply(session_token=operator.session_token, name=operator.name)

    @router.post("/logout")
    def logout(request: Request, response: Response, token: Annotated[str | None, Depends(bearer_token)]) -> dict:
        """End this login now (its control too); the session token stops working at once."""
        operator = desk_of(request).logout(token or request.cookies.get(SESSION_COOKIE))
        if on_logout is not None:
            on_logout(request, operator)
        response.delete_cookie(SESSION_COOKIE, httponly=True, samesite="strict")
        return {"logged_out": operator.name}

    return router
