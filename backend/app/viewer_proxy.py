"""The 3D view through the app's own port: `/view/` forwards to the viewer's server on loopback.

The viewer's page takes its websocket address from the page's own address (`/view/` connects to
`ws://<app>/view`), so one prefix carries both: HTTP GETs go to the viewer with httpx, and a websocket
opened under the prefix is piped both ways to the viewer's websocket, its subprotocol (the client's
version) passed through. The routes are put ahead of the page's static files at "/", which would
otherwise answer every path.

One more route, `/view/_link/<nonce>`, tells the viewer who a browser is: the viewer's panel for each
browser carries an invisible image at that address with a nonce of its own, and the browser fetches it
with the app's login cookie (same origin), so the panel learns its operator's session without the
session token ever reaching the page.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
from collections.abc import Callable

import httpx
import websockets
from fastapi import FastAPI
from starlette.requests import Request
from starlette.responses import RedirectResponse, Response
from starlette.routing import BaseRoute, Mount, Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect
from websockets.asyncio.client import connect

log = logging.getLogger(__name__)
# What an upstream reply keeps; the rest (hop-by-hop headers, the length) is the app server's to set.
KEPT_HEADERS = ("content-type", "content-encoding", "cache-control", "etag", "last-modified")
SESSION_COOKIE = "pepper_grasp_session"  # set by POST /api/login (backend.app.api)
Linker = Callable[[str, str | None], bool]  # (a panel's nonce, the browser's session token) -> linked


def _blank_png() -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.new("RGBA", (1, 1), (0, 0, 0, 0)).save(out, format="PNG")
    return out.getvalue()


class ViewerProxy:
    def __init__(
        self,
        upstream_port: int,
        prefix: str = "/view",
        upstream_host: str = "127.0.0.1",
        link: Linker | None = None,
    ) -> None:
        self.prefix = prefix.rstrip("/")
        self.link = link
        self._blank = _blank_png()
        self.http_base = f"http://{upstream_host}:{upstream_port}"
        self.ws_base = f"ws://{upstream_host}:{upstream_port}"
        self._routes: list[BaseRoute] = []

    # -- routes --------------------------------------------------------------------------

    def install(self, app: FastAPI) -> None:
        """Add the routes, ahead of any mount at the root (the web pages) so that they are matched first."""
        p = self.prefix
        self._routes = [
            Route(p, self._redirect, methods=["GET", "HEAD"], name="view-root"),
            Route(p + "/_link/{nonce}", self._link, methods=["GET"], name="view-link"),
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

    # -- HTTP ----------------------------------------------------------------------------

    async def _redirect(self, request: Request) -> Response:
        query = request.url.query
        return RedirectResponse(self.prefix + "/" + (f"?{query}" if query else ""), status_code=307)

    async def _link(self, request: Request) -> Response:
        if self.link is not None:
            self.link(request.path_params["nonce"], request.cookies.get(SESSION_COOKIE))
        return Response(self._blank, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def _http(self, request: Request) -> Response:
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
        protocols = list(socket.scope.get("subprotocols") or [])
        try:
            upstream = await connect(
                self.ws_base + "/",
                subprotocols=protocols or None,  # type: ignore[arg-type]
                max_size=None,
                compression=None,
                open_timeout=5.0,
            )
        except (TimeoutError, OSError, websockets.exceptions.WebSocketException) as error:
            log.warning("3D view websocket: the viewer is not answering (%s)", error)
            await socket.close(code=1011)
            return
        await socket.accept(subprotocol=upstream.subprotocol)

        async def downstream() -> None:  # viewer -> browser
            async for message in upstream:
                if isinstance(message, bytes):
                    await socket.send_bytes(message)
                else:
                    await socket.send_text(message)

        async def upstream_pipe() -> None:  # browser -> viewer
            while True:
                message = await socket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                if message.get("bytes") is not None:
                    await upstream.send(message["bytes"])
                elif message.get("text") is not None:
                    await upstream.send(message["text"])

        pipes = [asyncio.ensure_future(downstream()), asyncio.ensure_future(upstream_pipe())]
        try:
            done, pending = await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
            for pipe in pending:
                pipe.cancel()
            for pipe in pending:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await pipe
            for pipe in done:
                error = pipe.exception()
                if error is not None and not isinstance(
                    error, WebSocketDisconnect | websockets.exceptions.ConnectionClosed | RuntimeError
                ):
                    log.warning("3D view websocket ended: %r", error)
        finally:
            with contextlib.suppress(Exception):
                await upstream.close()
            with contextlib.suppress(Exception):
                await socket.close()
