"""`pepper-grasp router`: zenoh's own router (no relay of ours) that robots and consoles on other hosts join.

Everyone who connects authenticates (zenoh's usrpwd) against the users file, and the router's access
control gives each a role by its name:

- `robot-<id>`: publishes, answers commands and declares its liveliness under `{bus_key_prefix}/<id>/` only,
  so one robot can neither forge another's state nor catch the commands (and session tokens) meant for it;
- anyone else (a console): subscribes and queries under `{bus_key_prefix}/`, and sends nothing else.

Everything not allowed is denied, the admin space included. A listener off loopback must be `tls/`.
"""

from __future__ import annotations

import json
import logging
import os
import re
import stat
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from backend.config import Settings
from backend.errors import BusConfigError
from backend.transport.zenoh_setup import ROBOT_USER_PREFIX, robot_user

log = logging.getLogger(__name__)
_USER = re.compile(r"[A-Za-z0-9_.\-]{1,64}")
# What every authenticated face may send the router (reads), and what the router may hand it (everything
# a read brings back, and the declarations that let its queries find their queryables).
_READS = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_WRITES = ["put", "delete", "reply", "declare_queryable", "liveliness_token"]


@dataclass(frozen=True)
class RouterUsers:
    path: Path
    names: tuple[str, ...]

    @property
    def robots(self) -> tuple[str, ...]:
        """The robot ids the users file admits, from its `robot-<id>` users."""
        return tuple(n[len(ROBOT_USER_PREFIX) :] for n in self.names if n.startswith(ROBOT_USER_PREFIX))


def read_users(path: str | Path) -> RouterUsers:
    """The users file's names; a BusConfigError for a missing, group/world-readable or malformed file."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise BusConfigError(f"[router] users_path {str(path)!r}: {error.strerror or error}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise BusConfigError(f"[router] users_path {str(path)!r} holds passwords: make it mode 600 (chmod 600)")
    names = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        user, colon, password = line.partition(":")
        if not colon or not _USER.fullmatch(user) or not re.fullmatch(r"[!-~]{16,128}", password):
            raise BusConfigError(
                f"[router] users_path line {number}: expected user:password (user: letters, digits, _ . -; "
                "password: 16 to 128 printable ASCII characters without spaces)"
            )
        if user in names:
            raise BusConfigError(f"[router] users_path line {number}: {user!r} is listed twice")
        names.append(user)
    if not names:
        raise BusConfigError(f"[router] users_path {str(path)!r} lists no user")
    return RouterUsers(path, tuple(names))


def router_access_control(key_prefix: str, users: RouterUsers) -> dict[str, Any]:
    """Deny by default; everyone reads under the prefix; each robot user writes under its own id."""
    prefix = key_prefix.strip("/")
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress"], "messages": _READS, "key_exprs": [f"{prefix}/**"]},
        {
            "id": "deliver",
            "permission": "allow",
            "flows": ["egress"],
            "messages": _READS + _WRITES,
            "key_exprs": [f"{prefix}/**"],
        },
    ]
    subjects: list[dict[str, Any]] = [{"id": "everyone"}]  # no field: every face
    policies: list[dict[str, Any]] = [{"id": "everyone", "rules": ["read", "deliver"], "subjects": ["everyone"]}]
    for robot_id in users.robots:
        rules.append(
            {
                "id": f"own-{robot_id}",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": _WRITES,
                "key_exprs": [f"{prefix}/{robot_id}/**"],
            }
        )
        subjects.append({"id": f"robot-{robot_id}", "usernames": [robot_user(robot_id)]})
        policies.append({"id": f"robot-{robot_id}", "rules": [f"own-{robot_id}"], "subjects": [f"robot-{robot_id}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def check_router_settings(settings: Settings) -> RouterUsers:
    """The users, once the settings hold together: a users file, and TLS for every listener off loopback."""
    from backend.transport.zenoh_setup import check_listeners

    router = settings.router
    if not router.users_path:
        raise BusConfigError("[router] users_path: the router needs a users file (user:password lines, mode 600)")
    users = read_users(router.users_path)
    check_listeners(router, "listen", "tls_certificate_path", "tls_private_key_path")
    return users


def router_config(settings: Settings, users: RouterUsers) -> zenoh.Config:
    router = settings.router
    config = zenoh.Config()
    values: list[tuple[str, Any]] = [
        ("mode", "router"),
        ("listen/endpoints", list(router.listen)),
        ("connect/endpoints", []),
        ("scouting/multicast/enabled", False),
        ("transport/auth/usrpwd/dictionary_file", str(users.path)),
        ("transport/link/tx/lease", router.link_lease_ms),
        ("transport/link/tx/keep_alive", 4),
        ("access_control", router_access_control(settings.app.bus_key_prefix, users)),
        ("adminspace/enabled", False),
    ]
    if router.tls_certificate_path and router.tls_private_key_path:
        values.append(
            (
                "transport/link/tls",
                {"listen_certificate": router.tls_certificate_path, "listen_private_key": router.tls_private_key_path},
            )
        )
    for key, value in values:
        config.insert_json5(key, json.dumps(value))
    return config


class Router:
    """A running router: `locators` are where it listens (ports resolved)."""

    def __init__(self, settings: Settings) -> None:
        self.users = check_router_settings(settings)
        self.settings = settings
        self.session = zenoh.open(router_config(settings, self.users))
        self.locators = [e for e in settings.router.listen]
        log.info("router on %s; robots admitted: %s", ", ".join(self.locators), ", ".join(self.users.robots) or "none")

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def run_router(settings: Settings, stop: threading.Event | None = None) -> int:
    """Serve until SIGINT/SIGTERM (or `stop`)."""
    import signal

    stop = stop or threading.Event()
    with Router(settings) as router:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: stop.set())
        robots = ", ".join(router.users.robots) or "none"
        print(f"pepper-grasp: router on {', '.join(router.locators)} (pid {os.getpid()}); robots: {robots}", flush=True)
        stop.wait()
    return 0
