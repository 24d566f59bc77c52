"""zenoh set up the project's way, for the app's bus, the router and the console: who logs in with what
(credentials, the usrpwd dictionary), what each user may do (access rules), which endpoints are allowed
(TLS off loopback), and the session configurations built from `[app]` and `[router]`.

Nothing here opens a session: callers pass the configurations to `zenoh.open`.
"""

from __future__ import annotations

import base64
import ipaddress
import json
import os
import re
import secrets
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from pydantic import ValidationError

from backend.config import Settings
from backend.errors import BusConfigError

ROUTER_PASSWORD_ENV = "PEPPER_GRASP_ROUTER_PASSWORD"
ROBOT_USER_PREFIX = "robot-"  # a router user named so is a robot: it may publish under its own id only
LOOPBACK_NAMES = frozenset({"localhost", "localhost."})


def robot_user(robot_id: str) -> str:
    """The router user a robot presents: it may publish under its own id only."""
    return f"{ROBOT_USER_PREFIX}{robot_id}"


@dataclass(frozen=True)
class RouterCredentials:
    """What this app presents to the routers of bus_connect."""

    user: str
    password: str = field(repr=False)


def router_credentials(settings: Settings, default_user: str | None = None) -> RouterCredentials | None:
    """$PEPPER_GRASP_ROUTER_PASSWORD, else `[app] bus_router_password`; None when neither gives one (a router
    that asks for a login then refuses the link). The user: `[app] bus_router_user`, else `default_user`,
    else the robot's `robot-{robot_id}`."""
    app = settings.app
    password = os.environ.get(ROUTER_PASSWORD_ENV) or app.bus_router_password
    if not password:
        return None
    if password != app.bus_router_password:
        try:
            type(app).model_validate({**app.model_dump(), "bus_router_password": password})
        except ValidationError:
            raise BusConfigError(
                f"${ROUTER_PASSWORD_ENV}: 16 to 128 printable ASCII characters without spaces"
            ) from None
    return RouterCredentials(app.bus_router_user or default_user or robot_user(app.robot_id), password)


@dataclass(frozen=True)
class BusCredentials:
    """One login's zenoh user and password: the only credentials its face's listener accepts."""

    user: str
    password: str = field(repr=False)


def new_watcher_credentials() -> BusCredentials:
    """A user and password of their own for one login's face, made when it asks for bus access."""
    return BusCredentials(f"watcher-{secrets.token_hex(6)}", secrets.token_urlsafe(24))


def with_port(endpoint: str, port: int) -> str:
    """The endpoint `proto/host:port[?metadata][#config]` on another port."""
    cut = min([i for i in (endpoint.find("?"), endpoint.find("#")) if i >= 0] or [len(endpoint)])
    address, rest = endpoint[:cut], endpoint[cut:]
    host, colon, _old = address.rpartition(":")
    return f"{host}:{port}{rest}" if colon else endpoint


def endpoint_host(endpoint: str) -> str | None:
    """The host of a zenoh endpoint `proto/host:port[?metadata][#config]`; None when it names no host
    (a unix socket, a serial line)."""
    address = re.split(r"[?#]", endpoint.partition("/")[2], maxsplit=1)[0]
    if address.startswith("["):
        end = address.find("]")
        return address[1:end] if end > 1 else None
    host, colon, _port = address.rpartition(":")
    return host if colon and host else None


def on_loopback(endpoint: str) -> bool:
    """Whether the endpoint's host is 127.0.0.0/8, ::1 or localhost (a name that resolves there is not enough:
    DNS can say otherwise tomorrow)."""
    host = endpoint_host(endpoint)
    if host is None:
        return False
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_listeners(section: Any, listen: str, certificate: str, key: str, files: Iterable[str] = ()) -> None:
    """Refuse (BusConfigError) a listener of `section` (the settings named `listen`) off loopback that is not
    TLS, a TLS one without the `certificate` and `key` files, and any of those or `files` that is missing."""
    where = f"[{type(section).__name__.removesuffix('Settings').lower()}]"
    for name in (certificate, key, *files):
        path = getattr(section, name)
        if path and not Path(path).is_file():
            raise BusConfigError(f"{where} {name} = {path!r}: no such file")
    has_identity = bool(getattr(section, certificate) and getattr(section, key))
    for endpoint in getattr(section, listen):
        if endpoint.startswith("tls/"):
            if not has_identity:
                raise BusConfigError(
                    f"{where} {listen} {endpoint!r}: a tls/ listener needs {where} {certificate} and {key} (PEM files)"
                )
        elif not on_loopback(endpoint):
            raise BusConfigError(
                f"{where} {listen} {endpoint!r} is not on loopback, where only tls/ is allowed: listen on "
                f"tls/HOST:PORT with {where} {certificate} and {key}, or on tcp/127.0.0.1"
            )


def check_endpoints(settings: Settings) -> None:
    """Refuse (BusConfigError) an endpoint off loopback that is not TLS, and TLS without its files."""
    app = settings.app
    check_listeners(
        app, "bus_listen", "bus_tls_certificate_path", "bus_tls_private_key_path", files=("bus_tls_root_ca_path",)
    )
    for endpoint in app.bus_connect:
        if not endpoint.startswith("tls/") and not on_loopback(endpoint):
            raise BusConfigError(
                f"[app] bus_connect {endpoint!r} is not on loopback, where only tls/ is allowed: connect to "
                "tls/HOST:PORT ([app] bus_tls_root_ca_path: the CA that signed the router's certificate)"
            )


def write_dictionary(credentials: BusCredentials) -> Path:
    """zenoh's usrpwd dictionary (`user:password` lines), alone in a new folder only this user can enter."""
    folder = Path(tempfile.mkdtemp(prefix="pepper-grasp-bus-"))  # mode 0700
    path = folder / "users"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(f"{credentials.user}:{credentials.password}\n")
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return path


def access_control(user: str) -> dict[str, Any]:
    """zenoh's ACL: the watchers' user publishes, deletes, answers and declares nothing that leaves the app
    (no forged state; no queryable that would catch another operator's command and its session token), and
    stays out of the admin space (who is connected, from where). Everything else is allowed: the only other
    faces are the routers of `bus_connect`, which present no user name here (a deny default would cut them
    off), and nobody else gets past the listener's usrpwd."""
    anywhere = ["**", "@/**"]  # `**` does not reach `@` chunks: the admin space is named on its own
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {
                "id": "watchers-send-nothing-on",
                "messages": ["put", "delete", "reply", "declare_queryable", "liveliness_token"],
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": anywhere,
            },
            {
                "id": "watchers-stay-out-of-the-admin-space",
                "messages": ["query", "declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"],
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": ["@/**"],
            },
        ],
        "subjects": [{"id": "watchers", "usernames": [user]}],
        "policies": [
            {
                "id": "watchers",
                "rules": ["watchers-send-nothing-on", "watchers-stay-out-of-the-admin-space"],
                "subjects": ["watchers"],
            }
        ],
    }


def _insert(config: zenoh.Config, values: Iterable[tuple[str, Any]]) -> zenoh.Config:
    for key, value in values:
        config.insert_json5(key, json.dumps(value))
    return config


def watcher_config(settings: Settings, dictionary_path: Path | str, user: str) -> zenoh.Config:
    """One login's face: a peer listening on the hosts of `bus_listen` (each on a free port of its own) that
    authenticates every peer against the login's dictionary and holds it to `access_control`; it joins nothing
    (no router, no other face), so nothing said on it goes further than the app."""
    app = settings.app
    values: list[tuple[str, Any]] = [
        ("mode", "peer"),
        ("listen/endpoints", [with_port(e, 0) for e in app.bus_listen]),
        ("connect/endpoints", []),
        ("scouting/multicast/enabled", bool(app.bus_multicast)),
        ("scouting/gossip/enabled", False),
        # Others may find the face and connect to it (and authenticate); it never dials a peer it only heard
        # of, since a link it opens is not checked against the dictionary.
        ("scouting/multicast/autoconnect", []),
        ("scouting/gossip/autoconnect", []),
        ("transport/auth/usrpwd/dictionary_file", str(dictionary_path)),
        ("access_control", access_control(user)),
        # Read-only, for the session's own listening locators (a free port is only known once bound).
        ("adminspace", {"enabled": True, "permissions": {"read": True, "write": False}}),
        ("transport/link/tx/lease", app.bus_link_lease_ms),
        ("transport/link/tx/keep_alive", 4),
    ]
    if app.bus_tls_certificate_path and app.bus_tls_private_key_path:
        values.append(
            (
                "transport/link/tls",
                {
                    "listen_certificate": app.bus_tls_certificate_path,
                    "listen_private_key": app.bus_tls_private_key_path,
                },
            )
        )
    return _insert(zenoh.Config(), values)


def router_face_config(settings: Settings, router: RouterCredentials | None) -> zenoh.Config:
    """The robot's face towards the routers of `bus_connect`: a peer that listens nowhere (watchers have faces
    of their own), presenting the robot's router login, checking the routers' certificates."""
    app = settings.app
    values: list[tuple[str, Any]] = [
        ("mode", "peer"),
        ("listen/endpoints", []),
        ("connect/endpoints", list(app.bus_connect)),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", True),
        ("scouting/gossip/autoconnect", []),
        ("transport/link/tx/lease", app.bus_link_lease_ms),
        ("transport/link/tx/keep_alive", 4),
    ]
    if router is not None:
        values += [("transport/auth/usrpwd/user", router.user), ("transport/auth/usrpwd/password", router.password)]
    if app.bus_tls_root_ca_path:
        values.append(("transport/link/tls/root_ca_certificate", app.bus_tls_root_ca_path))
    return _insert(zenoh.Config(), values)


def client_config(endpoints: Iterable[str], credentials: BusCredentials, root_ca_pem: bytes | None) -> dict:
    """A watcher's zenoh configuration (JSON, for zenoh.Config.from_json5): a client of the app's listeners
    only. A client neither listens nor gossips, so its samples all pass the app and its access control."""
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": list(endpoints)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": credentials.user, "password": credentials.password}}},
    }
    if root_ca_pem:
        config["transport"]["link"] = {"tls": {"root_ca_certificate_base64": base64.b64encode(root_ca_pem).decode()}}
    return config


def router_client_config(settings: Settings, default_user: str | None = None) -> zenoh.Config:
    """A client of the routers of `bus_connect` only, presenting this app's router login: the console's
    session, and a robot's view of the others (a router passes nothing between two peers it joins)."""
    app = settings.app
    if not app.bus_connect:
        raise BusConfigError(
            "joining robots on other hosts needs a router to join: --bus-connect tls/HOST:7447 ([app] bus_connect)"
        )
    check_endpoints(settings.model_copy(update={"app": app.model_copy(update={"bus_listen": ()})}))
    credentials = router_credentials(settings, default_user)
    values: list[tuple[str, Any]] = [
        ("mode", "client"),
        ("connect/endpoints", list(app.bus_connect)),
        ("listen/endpoints", []),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
        ("transport/link/tx/lease", app.bus_link_lease_ms),
        ("transport/link/tx/keep_alive", 4),
        # A console starts before the router does, or outlives a restart of it: keep trying to connect.
        ("connect/exit_on_failure", False),
        ("connect/timeout_ms", -1),
    ]
    if credentials is not None:
        values += [
            ("transport/auth/usrpwd/user", credentials.user),
            ("transport/auth/usrpwd/password", credentials.password),
        ]
    if app.bus_tls_root_ca_path:
        values.append(("transport/link/tls/root_ca_certificate", app.bus_tls_root_ca_path))
    config = zenoh.Config()
    for key, value in values:
        config.insert_json5(key, json.dumps(value))
    return config


def is_address(host: str) -> bool:
    """Whether `host` is an IP address (not a name)."""
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True
