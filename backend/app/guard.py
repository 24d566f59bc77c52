"""The app's front door, ahead of every route (API, pages, the 3D view's proxy and its websocket):

- Host: only the loopback names, the address the app listens on, and `[app] allowed_hosts` are answered;
  any other Host header gets 421, a missing one 400. A page on a rebound DNS name cannot talk to the app.
- Origin: a request from another origin changes nothing. Every state-changing request (POST, PUT, PATCH,
  DELETE), every `/api/` read and every websocket is refused with 403 when the browser says it comes from
  elsewhere: an `Origin` other than the app's own, or `Sec-Fetch-Site` other than `same-origin`/`none`.
  `SameSite=Strict` cookies do not separate ports (127.0.0.1:9999 is the same site as :8000), so this is
  what stops a page served elsewhere on the machine from submitting a form to the API. Scripts that send
  neither header (curl, Python) are not browsers acting for someone else: they still need a login.
- Size: a request body over `[app] max_body_bytes` is refused with 413, by its Content-Length before any
  of it is read, or as soon as a chunked body passes the limit.
- Replies carry headers that keep them from being framed by, or sniffed as something else on, other pages.

A pure ASGI middleware: it never buffers a body, and a refused websocket is closed before it is accepted
(clients see HTTP 403).
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Awaitable, Callable, Iterable
from typing import Any

Scope = dict[str, Any]
Message = dict[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

LOOPBACK_NAMES = frozenset({"localhost", "localhost.", "::1"})
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
TRUSTED_FETCH_SITES = frozenset({"same-origin", "none"})  # "none": typed in the address bar, a bookmark
SECURITY_HEADERS = (
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"SAMEORIGIN"),
    (b"content-security-policy", b"frame-ancestors 'self'"),
    (b"referrer-policy", b"same-origin"),
)


class _BodyTooLarge(Exception):
    """Raised into the app when a streamed body passes the limit; the guard answers 413."""


def host_name(host_header: str) -> str | None:
    """The name part of a Host header ("127.0.0.1:8000" -> "127.0.0.1", "[::1]:80" -> "::1"), lower case;
    None when it is not a host."""
    host = host_header.strip().lower()
    if not host or any(c in host for c in "/@?#\\ "):
        return None
    if host.startswith("["):
        end = host.find("]")
        if end < 0 or (len(host) > end + 1 and not host[end + 1 :].startswith(":")):
            return None
        return host[1:end]
    name, _, port = host.rpartition(":") if host.count(":") == 1 else (host, "", "")
    if port and not port.isdigit():
        return None
    return name or None


def is_loopback(name: str) -> bool:
    if name in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


class RequestGuard:
    def __init__(self, app: ASGIApp, allowed_hosts: Iterable[str] = (), max_body_bytes: int = 1024 * 1024) -> None:
        self.app = app
        self.allowed_hosts = frozenset(h.strip().lower().strip("[]") for h in allowed_hosts if h.strip())
        self.max_body_bytes = int(max_body_bytes)

    def host_allowed(self, name: str) -> bool:
        return is_loopback(name) or name in self.allowed_hosts

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        refusal = self._refusal(scope, headers)
        if refusal is not None:
            status, detail = refusal
            if kind == "websocket":
                await _refuse_websocket(receive, send, detail)
            else:
                await _reply(send, status, detail)
            return
        if kind == "websocket":
            await self.app(scope, receive, send)
            return
        await self._http(scope, receive, send, headers)

    def _refusal(self, scope: Scope, headers: dict[str, str]) -> tuple[int, str] | None:
        host = headers.get("host")
        if host is None:
            return 400, "a Host header is needed"
        name = host_name(host)
        if name is None:
            return 400, "the Host header is malformed"
        if not self.host_allowed(name):
            return 421, f"this app does not answer to the host {name!r} (add it to [app] allowed_hosts)"
        path = scope.get("path", "")
        checked = scope["type"] == "websocket" or scope.get("method") in UNSAFE_METHODS or path.startswith("/api/")
        if checked and not self._same_origin(scope, headers, host):
            return 403, "refused: this request comes from another site's page"
        return None

    @staticmethod
    def _same_origin(scope: Scope, headers: dict[str, str], host: str) -> bool:
        site = headers.get("sec-fetch-site")
        if site is not None and site.lower() not in TRUSTED_FETCH_SITES:
            return False
        origin = headers.get("origin")
        if origin is None:
            return True
        scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme", "http"), scope.get("scheme", "http"))
        return origin.strip().lower() == f"{scheme}://{host.strip().lower()}"

    async def _http(self, scope: Scope, receive: Receive, send: Send, headers: dict[str, str]) -> None:
        length = headers.get("content-length")
        if length is not None:
            if not length.strip().isdigit():
                await _reply(send, 400, "the Content-Length header is malformed")
                return
            if int(length) > self.max_body_bytes:
                await _reply(send, 413, f"a request body is at most {self.max_body_bytes} bytes")
                return
        received = 0
        too_large = False
        started = False

        async def counted_receive() -> Message:
            nonlocal received, too_large
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    too_large = True
                    raise _BodyTooLarge()
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if too_large:  # whatever the app makes of a body it could not finish reading, the reply is 413
                return
            if message["type"] == "http.response.start":
                started = True
                message = {**message, "headers": _with_security_headers(message.get("headers", []))}
            await send(message)

        try:
            await self.app(scope, counted_receive, guarded_send)
        except _BodyTooLarge:
            pass
        except Exception:
            if not too_large:
                raise
        if too_large and not started:
            await _reply(send, 413, f"a request body is at most {self.max_body_bytes} bytes")


def _headers(scope: Scope) -> dict[str, str]:
    """Request headers by lower-case name; a repeated Host or Origin is refused by keeping the last one
    only if all agree (else it is made unreadable, which fails the checks)."""
    out: dict[str, str] = {}
    for raw_name, raw_value in scope.get("headers", []):
        name = raw_name.decode("latin-1").lower()
        value = raw_value.decode("latin-1")
        if name in out and name in ("host", "origin", "sec-fetch-site") and out[name] != value:
            value = "\x00"  # two different values: neither is trusted
        out[name] = value
    return out


def _with_security_headers(headers: Iterable[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    kept = list(headers)
    present = {name.lower() for name, _ in kept}
    kept.extend((name, value) for name, value in SECURITY_HEADERS if name not in present)
    return kept


async def _reply(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": status, "headers": _with_security_headers(headers)})
    await send({"type": "http.response.body", "body": body})


async def _refuse_websocket(receive: Receive, send: Send, detail: str) -> None:
    message = await receive()
    if message["type"] == "websocket.connect":
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
