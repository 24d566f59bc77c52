"""A site on loopback for the fleet tests: a router's users file and settings, the settings of an app that
joins it, and a bare zenoh session logged in to it as one of its users (a robot of the test's own making,
or a console)."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from backend.config import Settings


def write_users(folder: Path, passwords: dict[str, str]) -> str:
    path = folder / "users"
    path.write_text("".join(f"{user}:{password}\n" for user, password in passwords.items()))
    path.chmod(0o600)
    return str(path)


def router_settings(users: str, port: int) -> Settings:
    settings = Settings()
    router = settings.router.model_copy(update={"listen": (f"tcp/127.0.0.1:{port}",), "users_path": users})
    return settings.model_copy(update={"router": router})


def member_settings(
    port: int, robot_id: str | None, password: str, viewer: bool = False, base: Settings | None = None
) -> Settings:
    """`base` (the defaults unless given) joining the router on `port` as robot `robot_id` (None: a console)."""
    settings = base or Settings()
    values = {
        "bus_enabled": True,
        "bus_connect": (f"tcp/127.0.0.1:{port}",),
        "bus_router_password": password,
        "viewer_enabled": viewer,
    }
    if robot_id:
        values["robot_id"] = robot_id
    return settings.model_copy(update={"app": settings.app.model_copy(update=values)})


def router_member(port: int, user: str, password: str) -> zenoh.Session:
    """A zenoh client session logged in to the router as `user`."""
    config = zenoh.Config()
    for key, value in (
        ("mode", "client"),
        ("connect/endpoints", [f"tcp/127.0.0.1:{port}"]),
        ("scouting/multicast/enabled", False),
        ("transport/auth/usrpwd/user", user),
        ("transport/auth/usrpwd/password", password),
    ):
        config.insert_json5(key, json.dumps(value))
    return zenoh.open(config)
