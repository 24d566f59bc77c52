"""`pepper-grasp console`: the operator's pages on a host with no robot, for the robots a router joins.

It logs in to the router as `console` (a reader: it can watch and send commands, never publish), lists the
robots it sees at GET /api/robots, and serves the same pages as a robot's app; those show one robot at a
time, picked in the page, and command it through `/api/robots/{id}/...` with that robot's own login.
The console's own login (its control token, printed at start unless set) guards every read.

    app = create_console_app(settings, token="...")   # for tests: starts nothing until its lifespan runs
"""

# No `from __future__ import annotations` here: FastAPI reads these annotations at run time.

import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import Depends, FastAPI, Request

from backend.app.api import install_error_handlers
from backend.app.guard import RequestGuard
from backend.app.http_server import OTHER_OPEN_FILES, raise_open_files_limit, server_config
from backend.app.logins.control import SESSION_COOKIE, ControlDesk, Operator
from backend.app.logins.routes import bearer_token, build_login_router
from backend.app.pages import WebFiles
from backend.app.schemas import ControlStatus
from backend.app.server import WEB_DIR, resolve_token, trusted_hosts
from backend.config import Settings
from backend.fleet.remote_api import RemoteLogins, build_robots_router
from backend.fleet.router_link import RouterLink
from backend.transport.zenoh_setup import router_client_config

log = logging.getLogger(__name__)
CONSOLE_USER = "console"


def create_console_app(
    settings: Settings, token: str | None = None, on_ready: Callable[[FastAPI], None] | None = None
) -> FastAPI:
    token = token or resolve_token(settings)[0]

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.desk = ControlDesk.for_app(token, settings.app)
        app.state.console = RouterLink(settings, CONSOLE_USER)
        try:
            if on_ready is not None:
                on_ready(app)
            yield
        finally:
            app.state.console.close()

    app = FastAPI(
        title="pepper-grasp console", summary="Watch and operate the robots a router joins", lifespan=lifespan
    )
    install_error_handlers(app)
    app.add_middleware(
        RequestGuard, allowed_hosts=trusted_hosts(settings.app), max_body_bytes=settings.app.max_body_bytes
    )
    app.state.remote_logins = RemoteLogins()

    def desk_of(request: Request) -> ControlDesk:
        return request.app.state.desk

    app.include_router(
        build_login_router(
            desk_of, lambda request, operator: request.app.state.remote_logins.forget(operator.session_token)
        ),
        prefix="/api",
    )

    async def login(request: Request, token: Annotated[str | None, Depends(bearer_token)]) -> Operator:
        return desk_of(request).who(token or request.cookies.get(SESSION_COOKIE))

    @app.get("/api/health")
    def health(request: Request) -> dict:
        return {"ok": True, "console": True, "robots": len(request.app.state.console.directory.robots())}

    @app.get("/api/control")
    def control_status(you: Annotated[Operator, Depends(login)]) -> ControlStatus:
        """The console controls no robot itself: each robot's control is at /api/robots/{id}/control."""
        return ControlStatus(controller=None, you=you.name, you_control=False)

    app.include_router(
        build_robots_router(
            lambda request: request.app.state.console.directory,
            desk_of,
            lambda request: request.app.state.remote_logins,
            lambda request: None,
        )
    )
    if WEB_DIR.is_dir():
        app.mount("/", WebFiles(WEB_DIR), name="web")
    return app


def serve_console(settings: Settings, host: str, port: int) -> int:
    import uvicorn

    router_client_config(settings, CONSOLE_USER)  # bad settings end here, with their message, not in uvicorn
    token, generated = resolve_token(settings)
    settings = settings.model_copy(update={"app": settings.app.model_copy(update={"host": host})})

    def ready(app: FastAPI) -> None:
        joined = ", ".join(settings.app.bus_connect)
        print(f"pepper-grasp: console at http://{host}:{port}/ for the robots of {joined}", flush=True)
        if generated:
            print(f"pepper-grasp: control token for this run: {token}", flush=True)

    # The robot's app's connection discipline: header timeout, connection bound, no proxy headers.
    raise_open_files_limit(settings.app.max_connections + OTHER_OPEN_FILES)
    uvicorn.Server(server_config(create_console_app(settings, token, on_ready=ready), settings, host, port)).run()
    return 0
