"""The HTTP server's connection discipline: what uvicorn does not bound by itself.

- Header timeout: a connection whose request headers are not complete `[app] header_timeout_s` after it
  opens, or after the first bytes of its next request on a kept-alive connection, is closed. A client that
  sends half a request and goes quiet holds its socket that long, not until it leaves.
- Body timeout: a request whose announced body has not all arrived `[app] request_body_timeout_s` after
  its headers ended (a pipelined one: after it started) is closed; the app sees a disconnect.
- Connection bound: at most `[app] max_connections` are open. A connection that would pass the bound
  closes the oldest one still waiting, for its headers, for the rest of its body, or idle between
  requests, first; only when every open connection has a whole request the app is working on (or a
  response it is streaming) is the new one refused. A flood of slow sockets, sending headers or bodies,
  therefore costs the operator nothing but the sockets the flood itself loses.
- Open-file limit: the process's soft RLIMIT_NOFILE is raised to its hard limit at start, so the bound,
  not the kernel's descriptor limit, decides which connections go.

    config = server_config(app, settings, "127.0.0.1", 8000)   # a uvicorn.Config with the discipline
    uvicorn.Server(config).run()

Connections upgraded to a websocket leave the count: uvicorn hands them to its websocket protocol, and
the app closes any without a live login.
"""

from __future__ import annotations

import asyncio
import logging
import resource
import time
from collections import OrderedDict
from collections.abc import Hashable
from typing import Any, Generic, TypeVar

import uvicorn

from backend.config import Settings

try:
    import httptools  # noqa: F401  (uvicorn's faster parser; h11 when it is absent)
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as _UvicornHttpProtocol
except ImportError:  # pragma: no cover
    from uvicorn.protocols.http.h11_impl import H11Protocol as _UvicornHttpProtocol  # type: ignore[assignment]

log = logging.getLogger(__name__)
LOG_PERIOD_S = 10.0  # a flood logs one line per period, not one per socket
# An unlimited hard limit is capped here: Linux refuses a soft limit above fs.nr_open (1048576 by default).
UNLIMITED_OPEN_FILES_CAP = 1 << 20
# Descriptors the app holds besides its HTTP connections: the robot, the bus, the 3D view, the store, logs.
OTHER_OPEN_FILES = 512

C = TypeVar("C", bound=Hashable)


class ConnectionBound(Generic[C]):
    """The open connections, and among them those waiting (for their headers or a body), oldest first.
    O(1) each."""

    def __init__(self, max_connections: int) -> None:
        self.max_connections = int(max_connections)
        self._open: set[C] = set()
        self._waiting: OrderedDict[C, None] = OrderedDict()
        self.peak = 0  # the most ever open at once
        self.evicted = 0
        self.refused = 0

    def __len__(self) -> int:
        return len(self._open)

    @property
    def waiting(self) -> int:
        return len(self._waiting)

    def admit(self, connection: C) -> tuple[bool, C | None]:
        """(admitted, the connection to close to make room for it). Refused only when the bound is reached
        and none is waiting."""
        evicted = None
        if len(self._open) >= self.max_connections:
            if not self._waiting:
                self.refused += 1
                return False, None
            evicted, _ = self._waiting.popitem(last=False)
            self._open.discard(evicted)
            self.evicted += 1
        self._open.add(connection)
        self._waiting[connection] = None
        self.peak = max(self.peak, len(self._open))
        return True, evicted

    def serving(self, connection: C) -> None:
        """Its request is whole (headers and body): it is no longer one a newcomer may push out."""
        self._waiting.pop(connection, None)

    def awaiting_body(self, connection: C) -> None:
        """Its request's headers are complete, its body is not: still one a newcomer may push out, in the
        place it had while waiting for the headers (the newest, if it had none)."""
        if connection in self._open and connection not in self._waiting:
            self._waiting[connection] = None

    def idle(self, connection: C) -> None:
        """Its response is done and no next request is under way: the newest of those waiting."""
        if connection in self._open:
            self._waiting[connection] = None
            self._waiting.move_to_end(connection)

    def forget(self, connection: C) -> None:
        self._open.discard(connection)
        self._waiting.pop(connection, None)


class DisciplinedHttpProtocol(_UvicornHttpProtocol):
    """uvicorn's HTTP protocol under a header timeout, a body timeout and a connection bound (set by
    `protocol_class`)."""

    bound: ConnectionBound[DisciplinedHttpProtocol]
    header_timeout_s: float
    request_body_timeout_s: float
    _last_log: list[float]  # per server: when the bound last logged

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: asyncio.TimerHandle | None = None
        self._body_timer: asyncio.TimerHandle | None = None
        self._body_cycle: Any = None  # the request whose body the body timer waits for

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        admitted, evicted = self.bound.admit(self)
        if evicted is not None:
            evicted._close()
        if evicted is not None or not admitted:
            self._log_bound()
        if not admitted:
            transport.close()
            return
        self._arm_header_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_timers()
        self.bound.forget(self)
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._header_timer is None and not self._busy():
            self._arm_header_timer()  # the next request on a kept-alive connection has begun
        super().data_received(data)
        if self._busy():
            self._cancel_header_timer()
            self._settle_request()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if self._busy():  # a pipelined request has started
            self._settle_request()
        else:
            self._cancel_body_timer()  # answered before its body came: what is left of it is read as before
            if not self.transport.is_closing():
                self.bound.idle(self)

    def handle_websocket_upgrade(self, *args: Any) -> None:
        self._cancel_timers()
        self.bound.forget(self)  # this protocol hears nothing of the socket from here on
        super().handle_websocket_upgrade(*args)

    def _busy(self) -> bool:
        """A request's headers are complete and its response is not yet."""
        return self.cycle is not None and not self.cycle.response_complete

    def _awaiting_body(self) -> bool:
        """The running request's body has not all arrived (a pipelined request, queued behind the one
        running, is not read until it starts)."""
        return self._busy() and self.cycle.more_body and not getattr(self, "pipeline", None)

    def _settle_request(self) -> None:
        """Busy: a request whose body is still coming waits (evictable, under the body timer); a whole
        one is served."""
        if self._awaiting_body():
            if self._body_cycle is not self.cycle:
                self._cancel_body_timer()
                self._body_cycle = self.cycle
                self._body_timer = self.loop.call_later(self.request_body_timeout_s, self._body_too_slow)
            self.bound.awaiting_body(self)
        else:
            self._cancel_body_timer()
            self.bound.serving(self)

    def _arm_header_timer(self) -> None:
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._headers_too_slow)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _headers_too_slow(self) -> None:
        self._header_timer = None
        if not self._busy():
            self._close()

    def _cancel_body_timer(self) -> None:
        self._body_cycle = None
        if self._body_timer is not None:
            self._body_timer.cancel()
            self._body_timer = None

    def _cancel_timers(self) -> None:
        self._cancel_header_timer()
        self._cancel_body_timer()

    def _body_too_slow(self) -> None:
        self._body_timer = None
        if self._awaiting_body() and self._body_cycle is self.cycle:
            self._close()

    def _close(self) -> None:
        self._cancel_timers()
        self.bound.forget(self)
        if not self.transport.is_closing():
            self.transport.close()

    def _log_bound(self) -> None:
        now = time.monotonic()
        if now - self._last_log[0] >= LOG_PERIOD_S:
            self._last_log[0] = now
            log.warning(
                "%d connections open ([app] max_connections): %d waiting (headers, body) closed, %d refused so far",
                len(self.bound),
                self.bound.evicted,
                self.bound.refused,
            )


def protocol_class(
    max_connections: int, header_timeout_s: float, request_body_timeout_s: float
) -> type[DisciplinedHttpProtocol]:
    """A protocol class with a bound of its own: each server counts only its connections."""
    namespace = {
        "bound": ConnectionBound(max_connections),
        "header_timeout_s": float(header_timeout_s),
        "request_body_timeout_s": float(request_body_timeout_s),
        "_last_log": [-LOG_PERIOD_S],
    }
    return type("HttpProtocol", (DisciplinedHttpProtocol,), namespace)


def server_config(app: Any, settings: Settings, host: str, port: int, **extra: Any) -> uvicorn.Config:
    """The uvicorn configuration the app is served with; `extra`: more uvicorn settings, over these.
    The connection bound is kept as `app.state.http_connections` where the app has a state (FastAPI's)."""
    http = protocol_class(
        settings.app.max_connections, settings.app.header_timeout_s, settings.app.request_body_timeout_s
    )
    state = getattr(app, "state", None)
    if state is not None:
        state.http_connections = http.bound
    options: dict[str, Any] = {
        "http": http,
        "workers": 1,  # the robot and its session live in this process
        "log_level": "warning",
        "ws_max_size": settings.app.max_websocket_message_bytes,  # a bigger message from a browser ends its socket
        # The Host check is the app's own (RequestGuard); proxy headers are not trusted for client addresses.
        "proxy_headers": False,
    }
    return uvicorn.Config(app, host=host, port=port, **{**options, **extra})


def raise_open_files_limit(needed: int = 0) -> int:
    """Raise the soft RLIMIT_NOFILE to the hard limit; returns the soft limit now in force, and warns when it
    is under `needed` (then the kernel, not the connection bound, refuses connections first)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = UNLIMITED_OPEN_FILES_CAP if hard == resource.RLIM_INFINITY else hard
    if soft != resource.RLIM_INFINITY and soft < target:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError) as error:  # a container may forbid it: the lower limit stays
            log.warning("could not raise the open-files limit from %d to %d: %s", soft, target, error)
    if soft != resource.RLIM_INFINITY and soft < needed:
        log.warning("the open-files limit (%d) is under the %d the connection bound needs", soft, needed)
    return soft
