"""A client session to the routers of `bus_connect`, and the directory of the robots it sees: the console's
whole view of the fleet, and a robot app's view of the other robots (GET /api/robots, the 3D view's picker)."""

from __future__ import annotations

import zenoh

from backend.config import Settings
from backend.fleet.directory import RobotDirectory
from backend.transport.zenoh_setup import router_client_config


class RouterLink:
    def __init__(self, settings: Settings, user: str | None = None) -> None:
        """`user`: the router login when none is configured (a robot app's is `robot-{robot_id}`)."""
        self.session = zenoh.open(router_client_config(settings, user))
        app = settings.app
        self.directory = RobotDirectory(
            self.session, app.bus_key_prefix, app.robot_unreachable_after_s, app.remote_command_timeout_s
        )

    def describe(self) -> dict:
        return {"robots": len(self.directory.robots())}

    def close(self) -> None:
        self.directory.close()
        self.session.close()


def start_router_link(_app: object, _runtime: object, settings: Settings) -> RouterLink | None:
    """A robot app's link to the other robots, when its bus joins routers."""
    if not (settings.app.bus_enabled and settings.app.bus_connect):
        return None
    return RouterLink(settings)
