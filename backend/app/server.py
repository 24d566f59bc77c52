"""`pepper-grasp serve`: one uvicorn process whose lifespan opens the robot, the planner's runtime, the
state bus and the 3D view, and closes them on SIGINT/SIGTERM.

    app = create_app(settings, robot="sim")   # for tests: starts nothing until its lifespan runs
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Request, Response
from fastapi.security import HTTPAuthorizationCredentials

from backend.app.api import SESSION_COOKIE, build_router, install_error_handlers
from backend.app.control import ControlDesk
from backend.app.guard import RequestGuard
from backend.app.http_server import OTHER_OPEN_FILES, raise_open_files_limit, server_config
from backend.app.live_stream import install_stream
from backend.app.login_routes import BEARER
from backend.app.pages import WebFiles
from backend.app.runtime import AppRuntime
from backend.app.schemas import BusAccess
from backend.app.token_strength import require_strong_token
from backend.config import AppSettings, Settings
from backend.errors import BusCommandError
from backend.fleet.remote_api import RemoteLogins, build_robots_router

log = logging.getLogger(__name__)
WEB_DIR = Path(__file__).resolve().parents[2] / "web"
TOKEN_ENV = "PEPPER_GRASP_TOKEN"
STARTUP_FAILURE = 3  # the exit status uvicorn gives a server that could not start


def resolve_token(settings: Settings) -> tuple[str, bool]:
    """The control token, and whether it was generated here (then it is printed at start). One set by hand
    that is too easy to guess is refused (WeakTokenError: `serve` says why and exits with status 2)."""
    if os.environ.get(TOKEN_ENV):
        require_strong_token(os.environ[TOKEN_ENV], f"${TOKEN_ENV}")
        return os.environ[TOKEN_ENV], False
    if settings.app.token:
        require_strong_token(settings.app.token, "[app] token")
        return settings.app.token, False
    return ControlDesk.generate_token(), True


def trusted_hosts(app_settings: AppSettings) -> tuple[str, ...]:
    """The Host names answered besides loopback: `[app] allowed_hosts`, and the address listened on
    when it is a particular one (not 0.0.0.0 or ::, which name no host)."""
    listened = app_settings.host.strip().strip("[]").lower()
    extra = () if listened in ("", "0.0.0.0", "::") else (listened,)
    return tuple(app_settings.allowed_hosts) + extra


def create_app(
    settings: Settings,
    robot: str = "sim",
    scenario: str | None = None,
    trial: int = 0,
    store: Any | None = None,
    password: str | None = None,
    token: str | None = None,
    on_ready: Callable[[FastAPI], None] | None = None,
) -> FastAPI:
    token = token or resolve_token(settings)[0]

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        runtime = AppRuntime(settings, robot, scenario, trial, store, password)
        app.state.runtime = runtime
        app.state.desk = ControlDesk.for_app(token, settings.app)
        app.state.extras = []
        runtime.open()
        try:
            for start in _extras(settings):
                extra = start(app, runtime, settings)
                if extra is not None:
                    app.state.extras.append(extra)
            if on_ready is not None:
                on_ready(app)
            yield
        finally:
            for extra in reversed(app.state.extras):
                try:
                    extra.close()
                except Exception:  # closing must go on
                    log.exception("closing %s failed", extra)
            runtime.close()

    app = FastAPI(
        title="pepper-grasp",
        summary="Operate a Pepper that finds, approaches and grasps objects",
        lifespan=lifespan,
    )
    install_error_handlers(app)
    app.add_middleware(
        RequestGuard, allowed_hosts=trusted_hosts(settings.app), max_body_bytes=settings.app.max_body_bytes
    )
    app.include_router(build_router(lambda request: request.app.state.runtime, lambda request: request.app.state.desk))
    install_stream(app)
    app.state.remote_logins = RemoteLogins()
    app.include_router(
        build_robots_router(
            lambda request: getattr(_bus_of(request.app), "directory", None),
            lambda request: request.app.state.desk,
            lambda request: request.app.state.remote_logins,
            lambda request: settings.app.robot_id,
        )
    )

    def require_login(request: Request, bearer: HTTPAuthorizationCredentials | None) -> None:
        """An AuthError (401) unless the bearer token or the session cookie is a live login."""
        request.app.state.desk.who(bearer.credentials if bearer else request.cookies.get(SESSION_COOKIE))

    @app.get("/api/extras", include_in_schema=False)
    def extras(request: Request, bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> dict:
        require_login(request, bearer)  # it names the bus's locators and the 3D view's port
        return {type(e).__name__: getattr(e, "describe", lambda: {})() for e in request.app.state.extras}

    @app.get("/api/bus")
    def bus_access(
        request: Request, response: Response, bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]
    ) -> BusAccess:
        """This login's own face of the state bus: where it listens, and a zenoh user and password of this login's
        own (with a client configuration) that reach this robot's keys only and stop working when it ends."""
        token = bearer.credentials if bearer else request.cookies.get(SESSION_COOKIE)
        request.app.state.desk.who(token)
        response.headers["Cache-Control"] = "no-store"  # a password: no copy in any cache
        bus = _bus_of(request.app)
        if bus is None:
            raise HTTPException(404, "the state bus is off ([app] bus_enabled = false)")
        try:
            return bus.access(token)
        except BusCommandError as error:
            raise HTTPException(error.status, str(error)) from None

    @app.post("/api/foxglove/ticket")
    def foxglove_ticket(
        request: Request, response: Response, bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]
    ) -> dict:
        """A URL for Foxglove's "open connection": the live streams, read-only, while this login lasts."""
        token = bearer.credentials if bearer else request.cookies.get(SESSION_COOKIE)
        request.app.state.desk.who(token)
        response.headers["Cache-Control"] = "no-store"
        server = next((e for e in request.app.state.extras if type(e).__name__ == "FoxgloveServer"), None)
        if server is None:
            raise HTTPException(404, "the Foxglove WebSocket is off (serve --foxglove, [app] foxglove_enabled)")
        return {"url": server.url(server.ticket(token)), "subprotocol": "foxglove.websocket.v1"}

    if WEB_DIR.is_dir():
        app.mount("/", WebFiles(WEB_DIR), name="web")  # after the API, so /api/... is never shadowed
    return app


def _bus_of(app: FastAPI) -> Any | None:
    return next((e for e in getattr(app.state, "extras", ()) if type(e).__name__ == "StateBus"), None)


def _extras(settings: Settings) -> list[Callable[[FastAPI, AppRuntime, Settings], Any]]:
    """The parts beside the API: the state bus and the 3D view, each optional by configuration."""
    starters: list[Callable[[FastAPI, AppRuntime, Settings], Any]] = []
    try:
        from backend.app.bus import start_bus

        starters.append(start_bus)
    except ImportError:
        pass
    if settings.app.foxglove_enabled:
        from backend.foxglove.live_server import start_foxglove

        starters.append(start_foxglove)
    if not settings.app.viewer_enabled:
        return starters
    try:
        from backend.app.viewer import start_viewer

        starters.append(start_viewer)
    except ImportError:
        pass
    return starters


def serve(
    settings: Settings,
    robot: str,
    host: str,
    port: int,
    scenario: str | None,
    trial: int,
    store: Any,
    password: str | None,
) -> int:
    import uvicorn

    token, generated = resolve_token(settings)
    settings = settings.model_copy(update={"app": settings.app.model_copy(update={"host": host})})

    def ready(app: FastAPI) -> None:
        print(f"pepper-grasp: serving the {robot} robot at http://{host}:{port}/ (3D view: /view/)", flush=True)
        if generated:
            print(f"pepper-grasp: control token for this run: {token}", flush=True)

    app = create_app(settings, robot, scenario, trial, store, password, token, on_ready=ready)
    raise_open_files_limit(settings.app.max_connections + OTHER_OPEN_FILES)
    server = uvicorn.Server(server_config(app, settings, host, port))
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    return 0 if server.started else STARTUP_FAILURE
