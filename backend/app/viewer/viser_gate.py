"""viser's server on loopback, and the gate that lets only the app's proxy in (one-time tickets)."""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
from collections.abc import Callable
from typing import Any

from backend.app.viewer.layout import GATE_REFUSAL, TESTED_VISER
from backend.app.viewer_proxy import TICKET_HEADER
from backend.errors import ViewerGateError

log = logging.getLogger(__name__)


def start_viser_server(port: int) -> Any:
    """viser's server on loopback, its start-up banner sent to the log: it names viser's own port, which
    browsers reach through the app's /view/ instead, and stdout may carry a command's JSON."""
    import viser

    banner = io.StringIO()
    with contextlib.redirect_stdout(banner):
        server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    log.debug("viser: %s", banner.getvalue().strip())
    return server


def stop_viser_server(server: Any) -> None:
    """Stop it, its "Server stopped" line sent to the log too."""
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        server.stop()
    log.debug("viser: %s", said.getvalue().strip())


Admit = Callable[[int, str | None], bool]  # (viser's client id, the ticket header) -> let it in
Forget = Callable[[int], None]  # viser's client id, when its connection has ended


def install_ticket_gate(server: Any, admit: Admit, forget: Forget, timeout_s: float = 5.0) -> None:
    """Make viser's websocket server close every connection that `admit` refuses, before it sends it
    anything, and close those that connected before the gate was there.

    viser offers no hook for this. Its infra-level connect callbacks run in the connection's handler after
    the handshake and before the handler starts the tasks that send the scene and the panel, and
    `_live_connections[client_id]` is the websockets connection with the request's headers: a callback
    that closes the connection there leaves the senders nothing to send to. These are internals, so
    anything unexpected raises ViewerGateError (the caller must not serve the view then).
    """
    import viser

    version = getattr(viser, "__version__", "?")
    if not version.startswith(TESTED_VISER):
        raise ViewerGateError(f"viser {version} is not a version the 3D view's gate was tested with ({TESTED_VISER}x)")
    infra = getattr(server, "_websock_server", None)
    loop = getattr(infra, "_background_event_loop", None)
    live = getattr(infra, "_live_connections", None)
    callbacks = getattr(infra, "_client_connect_cb", None)
    if not (
        isinstance(loop, asyncio.AbstractEventLoop)
        and isinstance(live, dict)
        and isinstance(callbacks, list)
        and callable(getattr(infra, "on_client_connect", None))
        and callable(getattr(infra, "on_client_disconnect", None))
    ):
        raise ViewerGateError(f"viser {version}'s websocket server has changed: the 3D view cannot be gated")

    async def gate(connection: Any) -> None:
        raw = live.get(connection.client_id)
        if raw is None:  # not where viser 1.1 keeps it: fail closed (the handler ends before sending)
            raise ViewerGateError("viser's connection is not in its live connections")
        ticket = raw.request.headers.get(TICKET_HEADER) if raw.request is not None else None
        if not admit(connection.client_id, ticket):
            log.warning("3D view: refused a connection to viser's port without a valid ticket")
            await raw.close(1008, GATE_REFUSAL)

    async def forgetting(connection: Any) -> None:
        forget(connection.client_id)

    async def install() -> None:  # in viser's loop: no connection's handler runs in between
        infra.on_client_connect(gate)
        infra.on_client_disconnect(forgetting)
        for raw in list(live.values()):  # connected before the gate existed: none can hold a ticket
            loop.create_task(raw.close(1008, GATE_REFUSAL))

    try:
        asyncio.run_coroutine_threadsafe(install(), loop).result(timeout=timeout_s)
    except Exception as error:
        raise ViewerGateError(f"the 3D view's gate could not be installed: {error!r}") from error
    if gate not in callbacks:
        raise ViewerGateError("the 3D view's gate did not register with viser")
