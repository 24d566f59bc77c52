"""The robot's app as `pepper-grasp serve` runs it: the app (its API, live stream and pages) with every part
beside it — the state bus, the link to the other robots of the routers, the Foxglove WebSocket, the 3D view —
and the routes to the other robots (/api/robots) and to Foxglove. One uvicorn process; its lifespan opens the
robot and the parts, and closes them on SIGINT/SIGTERM.

    app = create_app(settings, robot="sim")   # for tests: starts nothing until its lifespan runs
"""

from __future__ import annotations

import contextlib
from typing import Any

from fastapi import FastAPI

from backend.app.http_server import OTHER_OPEN_FILES, raise_open_files_limit, server_config
from backend.app.live.runtime import AppRuntime
from backend.app.server import STARTUP_FAILURE, PartStarter, build_app, part_of, resolve_token
from backend.config import Settings
from backend.fleet.remote_api import RemoteLogins, build_robots_router
from backend.fleet.router_link import RouterLink, start_router_link
from backend.foxglove.ticket_route import build_ticket_router


def create_app(settings: Settings, robot: str = "sim", **options: Any) -> FastAPI:
    """The whole product over `robot`; `options` are `build_app`'s (scenario, trial, store, password, token,
    on_ready)."""

    def directory_of(request: Any) -> Any | None:
        link = part_of(request.app, RouterLink)
        return link.directory if link is not None else None

    robots = build_robots_router(
        directory_of,
        lambda request: request.app.state.desk,
        lambda request: request.app.state.remote_logins,
        lambda request: settings.app.robot_id,
    )
    app = build_app(settings, robot, parts=_parts(settings), routers=[robots, build_ticket_router()], **options)
    app.state.remote_logins = RemoteLogins()
    return app


def _parts(settings: Settings) -> list[PartStarter]:
    """The parts beside the API, in the order they start: the bus, the other robots, Foxglove, the 3D view."""
    from backend.app.bus.state_bus import start_bus

    parts: list[PartStarter] = [start_bus, start_router_link]
    if settings.app.foxglove_enabled:
        from backend.foxglove.live_server import start_foxglove

        parts.append(start_foxglove)
    if settings.app.viewer_enabled:
        parts.append(_start_viewer)
    return parts


def _start_viewer(app: FastAPI, runtime: AppRuntime, settings: Settings) -> Any:
    from backend.app.viewer import start_viewer

    link = part_of(app, RouterLink)
    return start_viewer(app, runtime, settings, link.directory if link is not None else None)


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

    app = create_app(
        settings, robot, scenario=scenario, trial=trial, store=store, password=password, token=token, on_ready=ready
    )
    raise_open_files_limit(settings.app.max_connections + OTHER_OPEN_FILES)
    server = uvicorn.Server(server_config(app, settings, host, port))
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    return 0 if server.started else STARTUP_FAILURE
