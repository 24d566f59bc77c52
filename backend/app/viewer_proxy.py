"""The 3D view through the app's own port: `/view/` forwards to the viewer's server on loopback, for
logged-in operators only.

The viewer's page takes its websocket address from the page's own address (`/view/` connects to
`ws://<app>/view`), so one prefix carries both: HTTP GETs go to the viewer with httpx, and a websocket
opened under the prefix is piped both ways to the viewer's websocket, its subprotocol (the client's
version) passed through. The routes are put ahead of the page's static files at "/", which would
otherwise answer every path.

Who gets through:

- a GET needs a live login (the `pepper_grasp_session` cookie or a bearer token); without one a page
  request is sent to the app's login page `/`, anything else gets 401;
- a websocket is upgraded only for a live login whose request comes from the app's own origin (the
  `Origin` header equals scheme://Host of the request). A missing `Origin` is accepted only with a bearer
  header: browsers always send one, scripts set the bearer token themselves. Anything else is closed
  before it is accepted (the client sees HTTP 403) and nothing is sent upstream;
- the upstream connection carries a one-time ticket (`X-Pepper-Grasp-Ticket`) naming the session it was
  opened for; the viewer's server closes every connection without a valid one, so its own loopback port
  is no way around this proxy, and each panel acts with the session of its own socket;
- the socket is closed (1008) within `SESSION_WATCH_S` once its login ends (logout or expiry), and a
  message from the browser over `max_message_bytes` closes it (1009) without being forwarded.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import threading
import time
from dataclasses import dataclass

import httpx
import websockets
from fastapi import FastAPI
from starlette.requests import HTTPConnection, Request
from starlette.responses import RedirectResponse, Response
from starlette.routing import BaseRoute, Mount, Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect
from websockets.asyncio.client import connect

from backend.app.logins.control import SESSION_COOKIE, ControlDesk, Operator
from backend.app.socket_race import CloseReason, first_to_end
from backend.errors import PepperGraspError

log = logging.getLogger(__name__)
# What an upstream reply keeps; the rest (hop-by-hop headers, the length) is the app server's to set.
KEPT_HEADERS = ("content-type", "content-encoding", "cache-control", "etag", "last-modified")
TICKET_HEADER = "X-Pepper-Grasp-Ticket"
TICKET_TTL_S = 10.0  # longer than the upstream connect's timeout; a ticket is redeemed within milliseconds
SESSION_WATCH_S = 0.5  # how often a proxied socket's login is checked: it closes within this of a logout
LOGIN_PAGE = "/"
# Close codes a server may send (RFC 6455 7.4): an upstream close is passed on only if it is one of them.
SENDABLE_CLOSE_CODES = frozenset({1000, 1001, 1002, 1003, 1007, 1008, 1009, 1010, 1011}) | frozenset(range(3000, 5000))


@dataclass(frozen=True)
class _Ticket:
    session_token: str
    expires_s: float  # time.monotonic()


class TicketBook:
    """One-time tickets: the proxy mints one for each browser socket it upgrades, naming that socket's
    session; the viewer's server redeems it once, within `ttl_s`, when the proxy's upstream connection
    arrives. Minted in the app's event loop, redeemed in the viewer's: hence the lock."""

    def __init__(self, ttl_s: float = TICKET_TTL_S) -> None:
        self.ttl_s = ttl_s
        self._tickets: dict[str, _Ticket] = {}
        self._lock = threading.Lock()

    def mint(self, session_token: str) -> str:
        ticket = secrets.token_urlsafe(32)
        now = time.monotonic()
        with self._lock:
            for key, old in list(self._tickets.items()):  # unredeemed ones: their upstream never arrived
                if old.expires_s <= now:
                    del self._tickets[key]
            self._tickets[ticket] = _Ticket(session_token, now + self.ttl_s)
        return ticket

    def redeem(self, ticket: str | None) -> str | None:
        """The session a ticket was minted for, once; None for a missing, unknown, used or stale one."""
        if not ticket:
            return None
        with self._lock:
            found = self._tickets.pop(ticket, None)
        if found is None or found.expires_s <= time.monotonic():
            return None
        return found.session_token


@dataclass(frozen=True)
class Credentials:
    session_token: str | None
    bearer: bool  # from an Authorization header (a script), not the browser's cookie


def credentials_of(connection: HTTPConnection) -> Credentials:
    """The session a request names: a bearer token first (as the API reads it), else the login cookie."""
    scheme, _, value = connection.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return Credentials(value.strip(), True)
    return Credentials(connection.cookies.get(SESSION_COOKIE), False)


def own_origin(connection: HTTPConnection) -> str | None:
    """scheme://Host of the request, as a browser on the app's own pages would send it as `Origin`."""
    host = connection.headers.get("host", "").strip()
    if not host:
        return None
    scheme = "https" if connection.url.scheme in ("https", "wss") else "http"
    return f"{scheme}://{host}".lower()


def origin_allowed(connection: HTTPConnection, credentials: Credentials) -> bool:
    origin = connection.headers.get("origin")
    if origin is None:
        return credentials.bearer  # browsers always send one; scripts name their login themselves
    own = own_origin(connection)
    return own is not None and origin.strip().lower() == own


def message_size(message: dict) -> int:
    if message.get("bytes") is not None:
        return len(message["bytes"])
    text = message.get("text") or ""
    return len(text.encode("utf-8"))


class ViewerProxy:
    def __init__(
        self,
        upstream_port: int,
        tickets: TicketBook,
        prefix: str = "/view",
        upstream_host: str = "127.0.0.1",
        max_message_bytes: int = 1024 * 1024,
    ) -> None:
        self.prefix = prefix.rstrip("/")
        self.tickets = tickets
        self.max_message_bytes = max_message_bytes
        self.http_base = f"http://{upstream_host}:{upstream_port}"
        self.ws_base = f"ws://{upstream_host}:{upstream_port}"
        self._routes: list[BaseRoute] = []

    # -- routes --------------------------------------------------------------------------

    def install(self, app: FastAPI) -> None:
        """Add the routes, ahead of any mount at the root (the web pages) so that they are matched first."""
        p = self.prefix
        self._routes = [
            Route(p, self._redirect, methods=["GET", "HEAD"], name="view-root"),
            Route(p + "/{path:path}", self._http, methods=["GET", "HEAD"], name="view-files"),
            WebSocketRoute(p, self._websocket, name="view-socket"),
            WebSocketRoute(p + "/{path:path}", self._websocket, name="view-socket-path"),
        ]
        routes = app.router.routes
        first_mount = next((i for i, r in enumerate(routes) if isinstance(r, Mount)), len(routes))
        routes[first_mount:first_mount] = self._routes

    def uninstall(self, app: FastAPI) -> None:
        app.router.routes[:] = [r for r in app.router.routes if all(r is not mine for mine in self._routes)]
        self._routes = []

    # -- who -----------------------------------------------------------------------------

    @staticmethod
    def _desk(connection: HTTPConnection) -> ControlDesk:
        return connection.app.state.desk

    def _operator(self, connection: HTTPConnection, credentials: Credentials) -> Operator | None:
        try:
            return self._desk(connection).who(credentials.session_token)
        except PepperGraspError:
            return None

    # -- HTTP ----------------------------------------------------------------------------

    async def _redirect(self, request: Request) -> Response:
        query = request.url.query
        return RedirectResponse(self.prefix + "/" + (f"?{query}" if query else ""), status_code=307)

    async def _http(self, request: Request) -> Response:
        if self._operator(request, credentials_of(request)) is None:
            if "text/html" in request.headers.get("accept", ""):
                return RedirectResponse(LOGIN_PAGE, status_code=303)
            return Response("log in first (the app's page, or POST /api/login)", status_code=401)
        path = request.path_params.get("path", "")
        url = f"{self.http_base}/{path}"
        headers = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
        try:
            async with httpx.AsyncClient(timeout=10.0) as client:
                upstream = await client.send(
                    # The viewer's server answers GET only: a HEAD is asked as a GET and its body dropped.
                    client.build_request("GET", url, params=request.query_params, headers=headers),
                    stream=True,
                )
                try:
                    body = b"".join([chunk async for chunk in upstream.aiter_raw()])  # as sent: maybe gzipped
                finally:
                    await upstream.aclose()
        except httpx.HTTPError as error:
            return Response(f"the 3D view is not answering: {error}", status_code=502, media_type="text/plain")
        kept = {k: v for k, v in upstream.headers.items() if k.lower() in KEPT_HEADERS}
        # For a HEAD the app server sends the headers only (the length is the GET's).
        return Response(body, status_code=upstream.status_code, headers=kept)

    # -- websocket -----------------------------------------------------------------------

    async def _websocket(self, socket: WebSocket) -> None:
        credentials = credentials_of(socket)
        if not origin_allowed(socket, credentials):
            log.warning("3D view websocket refused: from %s, not the app's own origin", socket.headers.get("origin"))
            await socket.close(code=1008)  # before accept: the client is answered 403
            return
        operator = self._operator(socket, credentials)
        if operator is None:  # a view left open after its logout retries here: not worth a warning each time
            log.info("3D view websocket refused: no live login")
            await socket.close(code=1008)
            return
        session_token = operator.session_token
        protocols = list(socket.scope.get("subprotocols") or [])
        try:
            upstream = await connect(
                self.ws_base + "/",
                subprotocols=protocols or None,  # type: ignore[arg-type]
                additional_headers={TICKET_HEADER: self.tickets.mint(session_token)},
                max_size=None,
                compression=None,
                open_timeout=5.0,
            )
        except (TimeoutError, OSError, websockets.exceptions.WebSocketException) as error:
            log.warning("3D view websocket: the viewer is not answering (%s)", error)
            await socket.close(code=1011)
            return
        await socket.accept(subprotocol=upstream.subprotocol)
        desk = self._desk(socket)

        async def downstream() -> tuple[int, str]:  # viewer -> browser
            with contextlib.suppress(websockets.exceptions.ConnectionClosed):
                async for message in upstream:
                    if isinstance(message, bytes):
                        await socket.send_bytes(message)
                    else:
                        await socket.send_text(message)
            code = upstream.close_code  # passed on: the viewer's refusal (1008) reads as one here too
            return (code if code in SENDABLE_CLOSE_CODES else 1000), ""

        async def upstream_pipe() -> tuple[int, str]:  # browser -> viewer
            while True:
                message = await socket.receive()
                if message["type"] == "websocket.disconnect":
                    return 1000, ""
                if message_size(message) > self.max_message_bytes:
                    log.warning("3D view websocket: a message over %d bytes closed it", self.max_message_bytes)
                    return 1009, "message too big"
                if message.get("bytes") is not None:
                    await upstream.send(message["bytes"])
                elif message.get("text") is not None:
                    await upstream.send(message["text"])

        async def login_watch() -> tuple[int, str]:  # a logout or an expired login ends the view too
            while True:
                await asyncio.sleep(SESSION_WATCH_S)
                if desk.peek(session_token) is None:
                    return 1008, "the login ended"

        close: CloseReason = (1000, "")
        try:
            quiet = (WebSocketDisconnect, websockets.exceptions.ConnectionClosed, RuntimeError)
            close = await first_to_end((downstream, upstream_pipe, login_watch), quiet, "3D view websocket")
        finally:
            with contextlib.suppress(Exception):
                await upstream.close()
            with contextlib.suppress(Exception):
                await socket.close(code=close[0], reason=close[1])
