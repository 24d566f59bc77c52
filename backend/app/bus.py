"""The state bus: the robot's state, camera frames and planner news on zenoh, and the operator's commands.

One zenoh session in peer mode per server process, configured from `[app]`: it listens on `bus_listen`
(loopback, a free port, unless told otherwise), joins the routers in `bus_connect`, and scouts by
multicast only when `bus_multicast` is set. Everything lives under `{bus_key_prefix}/{robot_id}/`:

    state                   RobotStateMessage (JSON), at `state_rate_hz`
    camera/{top|bottom}/jpeg  the frame's JPEG bytes (encoding image/jpeg), at `camera_rate_hz`
    camera/{top|bottom}/info  CameraFrameInfo (JSON): intrinsics, pose, the planner's boxes
    detections              the frame's detections (JSON list of DetectionInfo), when it has any
    depth                   DepthEstimateInfo (JSON): the target's position from each look that measured it
    plan                    PlanInfo (JSON), whenever the planner moves on
    phase / session         PhaseRecord / SessionRecord (JSON), as the session store writes them
    event                   SessionEvent (JSON)
    map                     MapSnapshot (JSON): the world map, after every phase
    fault                   {"fault": message or null}
    cmd/<name>              a queryable: the operator's commands (below)

A command is a zenoh query on `cmd/<name>` whose payload is JSON
`{"session_token": "...", "command": {...}}`: the session token from the HTTP API's login, and the body the
matching API route takes. It is validated with the API's models and the same control rule (commanding
needs control; the e-stop needs no login, see below). The reply is JSON `{"ok": true, "result": ...}` or
`{"ok": false, "status": 401|403|409|422|503, "detail": message}`, statuses as in the API. A rejected
command changes nothing. Publishing never blocks the runtime's feeds: samples are dropped under
congestion, and a failed put is logged, not raised.

Who may join: every peer that connects to the bus's listener must authenticate (zenoh's usrpwd) as
`bus_user` with `bus_password` ($PEPPER_GRASP_BUS_PASSWORD, or one generated per run); GET /api/bus hands
both to logged-in operators. That user is a watcher (zenoh's access control): it may subscribe and query,
but nothing it puts, deletes or answers goes any further than the app, and the app's admin space stays
closed to it, so it can neither forge state nor catch another operator's command (and its session token).
An endpoint off loopback must be `tls/`: the bus refuses to start otherwise.

Across hosts (`pepper-grasp router`): the routers of `bus_connect` see this app as `robot-{robot_id}`
(its password from $PEPPER_GRASP_ROUTER_PASSWORD or `[app] bus_router_password`), and let it publish
under its own prefix only. The bus declares its liveliness at `alive`, so consoles list it and see it go;
it also answers `login`, `logout`, `control`, `release_control` and `control_status` (the API's login and
control routes, for consoles that cannot reach the robot's HTTP), and takes `estop` from anyone on the
bus, login or not: every one of them authenticated to reach it, and a stop is always safe. Its link
watchdog stops the robot (latched, as the e-stop) when its last router link closes, after
`bus_link_lease_ms` of silence: no console could stop it any more.
"""

from __future__ import annotations

import base64
import ipaddress
import json
import logging
import os
import re
import secrets
import shutil
import tempfile
import threading
import time
import weakref
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from pydantic_core import to_jsonable_python

from backend.app.control import ControlDesk
from backend.app.runtime import AppRuntime, FramePacket
from backend.app.schemas import (
    ApproveCommand,
    ArmCommand,
    BaseJogCommand,
    BusAccess,
    ControlStatus,
    HandAction,
    HeadCommand,
    LoginReply,
    LoginRequest,
    PhaseRecord,
    PhaseRequest,
    PlanInfo,
    RobotStateMessage,
    SessionEvent,
    SessionRecord,
    SessionRequest,
    StopReply,
    TakeControl,
    TargetMappedCommand,
    TargetPixelCommand,
    TargetPointCommand,
)
from backend.app.statuses import status_of
from backend.config import Settings
from backend.errors import (
    BusCommandError,
    BusConfigError,
    PepperGraspError,
)
from backend.fleet.directory import RobotDirectory
from backend.fleet.router import robot_user

log = logging.getLogger(__name__)
CAMERAS = ("top", "bottom")
MAX_COMMAND_BYTES = 64 * 1024
BUS_PASSWORD_ENV = "PEPPER_GRASP_BUS_PASSWORD"
ROUTER_PASSWORD_ENV = "PEPPER_GRASP_ROUTER_PASSWORD"
LINK_POLL_S = 0.1  # how often the watchdog asks zenoh whether a router link is still open
LOOPBACK_NAMES = frozenset({"localhost", "localhost."})


class _Envelope(BaseModel):
    model_config = ConfigDict(extra="forbid")
    session_token: str | None = Field(None, max_length=256)
    command: dict[str, Any] = Field(default_factory=dict)


class _Empty(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _CameraChoice(BaseModel):
    model_config = ConfigDict(extra="forbid")
    camera: str


@dataclass(frozen=True)
class Command:
    model: type[BaseModel]
    run: Callable[[AppRuntime, Any], Any]
    needs_control: bool = True
    inline: bool = False  # answered on zenoh's own thread at once: never queued behind a slow command
    by_operator: bool = False  # `run` also takes the operator's name (for the record)
    needs_login: bool = True


def _select_camera(runtime: AppRuntime, body: _CameraChoice) -> dict:
    if body.camera not in CAMERAS:
        raise BusCommandError(422, "camera must be 'top' or 'bottom'")
    runtime.select_camera(body.camera)
    return {"camera": body.camera}


def _then_plan(action: Callable[[AppRuntime], Any]) -> Callable[[AppRuntime, Any], PlanInfo]:
    def run(runtime: AppRuntime, _body: Any) -> PlanInfo:
        action(runtime)
        return runtime.plan()

    return run


def _power(action: str) -> Callable[[AppRuntime, Any, str], Any]:
    def run(runtime: AppRuntime, _body: Any, operator: str) -> Any:
        runtime.wake_up(operator) if action == "wake" else runtime.rest(operator)
        return runtime.latest_state()

    return run


def _release(runtime: AppRuntime, _body: Any) -> dict:
    runtime.release_stop()
    return {"stopped": False}


# The API's commands, by the name after `cmd/`; each replies what its API route returns.
COMMANDS: dict[str, Command] = {
    "jog": Command(BaseJogCommand, lambda r, b: r.jog(b.vx_mps, b.vy_mps, b.wz_rad_s)),
    "head": Command(HeadCommand, lambda r, b: r.head(b.yaw_rad, b.pitch_rad, b.duration_s)),
    "arm": Command(ArmCommand, lambda r, b: r.arm(b.names, b.angles_rad, b.duration_s)),
    "hand": Command(HandAction, lambda r, b: r.hand(b.side, b.action)),
    "camera": Command(_CameraChoice, _select_camera),
    # Anyone on the bus may stop the robot: they all authenticated to reach it, and a stop is always safe.
    "estop": Command(_Empty, lambda r, b: StopReply(stopped=True, latency_s=r.estop()), False, True, needs_login=False),
    "release": Command(_Empty, _release),
    "wake": Command(_Empty, _power("wake"), by_operator=True),  # the robot stands up
    "rest": Command(_Empty, _power("rest"), by_operator=True),
    "session": Command(SessionRequest, lambda r, b: r.start_session(b.mode)),
    "phase": Command(PhaseRequest, lambda r, b: {"running": r.run_phase(b.phase).value}),
    "approve": Command(ApproveCommand, lambda r, b: (r.approve(b.approved), r.plan())[1]),
    "target_point": Command(TargetPointCommand, lambda r, b: {"point_base_m": r.set_target_point(b.point_base_m)}),
    "target_mapped": Command(TargetMappedCommand, lambda r, b: {"point_base_m": r.set_target_mapped(b.object_id)}),
    "target_pixel": Command(
        TargetPixelCommand, lambda r, b: {"point_base_m": r.set_target_pixel(b.camera, (b.u_px, b.v_px))}
    ),
    "pause": Command(_Empty, _then_plan(lambda r: r.pause())),
    "resume": Command(_Empty, _then_plan(lambda r: r.resume_session())),
    "take_over": Command(_Empty, _then_plan(lambda r: r.take_over())),
    "autonomous": Command(_Empty, _then_plan(lambda r: r.continue_autonomously())),
}


# The API's login and control routes, for a console on another host: they act on the control desk.
DESK_COMMANDS = ("login", "logout", "control", "release_control", "control_status")


def _validation_detail(error: ValidationError) -> str:
    # The message only, never the input: it may hold NaN, or a token.
    problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'command'}: {e['msg']}" for e in error.errors())
    return problems or "malformed command"


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def parse_envelope(payload: bytes) -> _Envelope:
    """The query's payload as an envelope; a BusCommandError(422) when it is not one."""
    if len(payload) > MAX_COMMAND_BYTES:
        raise BusCommandError(422, f"a command is at most {MAX_COMMAND_BYTES} bytes")
    try:
        data = json.loads(payload.decode("utf-8"), parse_constant=_refuse_constant) if payload else {}
    except (UnicodeDecodeError, ValueError) as error:
        raise BusCommandError(422, f"the payload is not JSON: {error}") from None
    if not isinstance(data, dict):
        raise BusCommandError(422, 'the payload must be a JSON object {"session_token": ..., "command": {...}}')
    try:
        return _Envelope.model_validate(data)
    except ValidationError as error:
        raise BusCommandError(422, _validation_detail(error)) from None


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
    """The watchers' zenoh user and password: the only credentials the bus's listener accepts."""

    user: str
    password: str = field(repr=False)
    generated: bool  # made for this run: no setting or environment variable gave one


def bus_credentials(settings: Settings) -> BusCredentials:
    """$PEPPER_GRASP_BUS_PASSWORD, else `[app] bus_password`, else a random one for this run."""
    app = settings.app
    given = os.environ.get(BUS_PASSWORD_ENV) or app.bus_password
    if not given:
        return BusCredentials(app.bus_user, secrets.token_urlsafe(24), True)
    if given != app.bus_password:  # from the environment: held to the settings file's rule
        try:
            type(app).model_validate({**app.model_dump(), "bus_password": given})
        except ValidationError:
            raise BusConfigError(f"${BUS_PASSWORD_ENV}: 16 to 128 printable ASCII characters without spaces") from None
    return BusCredentials(app.bus_user, given, False)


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


def zenoh_config(
    settings: Settings, dictionary_path: Path | str, router: RouterCredentials | None = None
) -> zenoh.Config:
    """The bus's zenoh configuration: a peer on `bus_listen` that authenticates every peer against the
    dictionary and holds its watchers to `access_control`, joining `bus_connect` (as `router`), multicast by
    choice."""
    app = settings.app
    tls: dict[str, str] = {}
    if app.bus_tls_certificate_path and app.bus_tls_private_key_path:
        tls.update(listen_certificate=app.bus_tls_certificate_path, listen_private_key=app.bus_tls_private_key_path)
    if app.bus_tls_root_ca_path:
        tls["root_ca_certificate"] = app.bus_tls_root_ca_path  # checks the routers of bus_connect
    config = zenoh.Config()
    for key, value in (
        ("mode", "peer"),
        ("listen/endpoints", list(app.bus_listen)),
        ("connect/endpoints", list(app.bus_connect)),
        ("scouting/multicast/enabled", bool(app.bus_multicast)),
        ("scouting/gossip/enabled", bool(app.bus_connect)),
        # Others may find the bus and connect to it (and authenticate); it never dials a peer it only heard of,
        # since a link it opens is not checked against the dictionary.
        ("scouting/multicast/autoconnect", []),
        ("scouting/gossip/autoconnect", []),
        ("transport/auth/usrpwd/dictionary_file", str(dictionary_path)),
        ("access_control", access_control(app.bus_user)),
        # Read-only, for the session's own listening locators (a free port is only known once bound).
        ("adminspace", {"enabled": True, "permissions": {"read": True, "write": False}}),
        ("transport/link/tx/lease", app.bus_link_lease_ms),
        ("transport/link/tx/keep_alive", 4),
    ):
        config.insert_json5(key, json.dumps(value))
    if router is not None and app.bus_connect:  # the links this session opens present it to the routers
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(router.user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(router.password))
    if tls:
        config.insert_json5("transport/link/tls", json.dumps(tls))
    return config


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


def _is_address(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


class StateBus:
    """The runtime's feeds published on zenoh, and a queryable for the operator's commands."""

    def __init__(self, runtime: AppRuntime, desk: ControlDesk, settings: Settings) -> None:
        self.runtime = runtime
        self.desk = desk
        self.settings = settings
        app = settings.app
        self.robot_id = app.robot_id.strip("/")
        self.prefix = f"{app.bus_key_prefix.strip('/')}/{self.robot_id}"
        zenoh.KeyExpr(self.prefix)  # a ZError now, not at the first put, when the prefix is no key
        check_endpoints(settings)
        self.credentials = bus_credentials(settings)
        self.router_credentials = router_credentials(settings)
        if app.bus_connect and self.router_credentials is None:
            log.warning(
                "state bus: no router password ($%s or [app] bus_router_password): a router that asks for a "
                "login (pepper-grasp router does) refuses this robot",
                ROUTER_PASSWORD_ENV,
            )
        self._root_ca_pem = Path(app.bus_tls_root_ca_path).read_bytes() if app.bus_tls_root_ca_path else None
        self._closed = False
        self._close_lock = threading.Lock()
        self._failing: set[str] = set()  # topics whose last put failed: logged once, not per sample
        self._unsubscribe: Callable[[], None] | None = None
        self.dictionary_path = write_dictionary(self.credentials)
        # Also at the interpreter's exit, should close never come.
        self._remove_dictionary = weakref.finalize(self, shutil.rmtree, self.dictionary_path.parent, True)
        self._executor = ThreadPoolExecutor(max_workers=2, thread_name_prefix="bus-command")
        try:
            self.session = zenoh.open(zenoh_config(settings, self.dictionary_path, self.router_credentials))
        except Exception:
            self._executor.shutdown(wait=False)
            self._remove_dictionary()
            raise
        try:
            self._publishers = self._declare_publishers()
            self._queryable = self.session.declare_queryable(f"{self.prefix}/cmd/*", self._on_query)
            self._alive = self.session.liveliness().declare_token(f"{self.prefix}/alive")
            self.locators = self._own_locators()
        except Exception:
            self.session.close()
            self._executor.shutdown(wait=False)
            self._remove_dictionary()
            raise
        # Through a router, the other robots it joins: what GET /api/robots lists besides this one.
        self.directory: RobotDirectory | None = None
        self._uplink: zenoh.Session | None = None
        if app.bus_connect:
            try:
                self._uplink = zenoh.open(router_client_config(settings))
            except Exception:
                self.session.close()
                self._executor.shutdown(wait=False)
                self._remove_dictionary()
                raise
            self.directory = RobotDirectory(
                self._uplink, app.bus_key_prefix, app.robot_unreachable_after_s, app.remote_command_timeout_s
            )
        self._unsubscribe = runtime.subscribe(self._on_runtime)
        self.router_links = 0  # router links open now, as the watchdog last saw them
        self.links_lost = 0  # how often the last router link closed (each time, the robot was stopped)
        self._watchdog: threading.Thread | None = None
        if app.bus_connect:
            self._watchdog = threading.Thread(target=self._watch_links, name="bus-link-watchdog", daemon=True)
            self._watchdog.start()
        log.info("state bus on %s under %s/", ", ".join(self.locators) or "no locator", self.prefix)

    # -- the link watchdog ------------------------------------------------------------------------

    def _watch_links(self) -> None:
        """Stop the robot when its last router link closes (zenoh closes a link after a lease of silence)."""
        had_router = False
        while not self._closed:
            try:
                links = len(list(self.session.info.routers_zid()))
            except Exception:  # closing
                if self._closed:
                    return
                links = 0
            self.router_links = links
            if links and not had_router:
                log.info("state bus: joined a router of %s", ", ".join(self.settings.app.bus_connect))
            elif had_router and not links:
                self.links_lost += 1
                message = "the link to the router dropped"
                try:
                    self.runtime.link_lost(message)
                except Exception:
                    log.exception("state bus: stopping the robot after the router link dropped failed")
            had_router = links > 0
            time.sleep(LINK_POLL_S)

    # -- publishing ------------------------------------------------------------------------------

    def _declare_publishers(self) -> dict[str, zenoh.Publisher]:
        json_, jpeg = zenoh.Encoding.APPLICATION_JSON, zenoh.Encoding.IMAGE_JPEG
        drop = zenoh.CongestionControl.DROP
        topics: dict[str, tuple[zenoh.Encoding, zenoh.Priority]] = {
            "state": (json_, zenoh.Priority.DATA),
            "detections": (json_, zenoh.Priority.DATA),
            "depth": (json_, zenoh.Priority.DATA),
            "plan": (json_, zenoh.Priority.DATA_HIGH),
            "phase": (json_, zenoh.Priority.DATA_HIGH),
            "session": (json_, zenoh.Priority.DATA_HIGH),
            "event": (json_, zenoh.Priority.DATA_HIGH),
            "map": (json_, zenoh.Priority.DATA),
            "fault": (json_, zenoh.Priority.INTERACTIVE_HIGH),
        }
        for camera in CAMERAS:
            topics[f"camera/{camera}/jpeg"] = (jpeg, zenoh.Priority.DATA_LOW)
            topics[f"camera/{camera}/info"] = (json_, zenoh.Priority.DATA_LOW)
        return {
            topic: self.session.declare_publisher(
                f"{self.prefix}/{topic}", encoding=encoding, congestion_control=drop, priority=priority
            )
            for topic, (encoding, priority) in topics.items()
        }

    def _on_runtime(self, topic: str, message: Any) -> None:
        if self._closed:
            return
        if topic == "state":
            fault = self.runtime.fault
            state: RobotStateMessage = message.model_copy(update={"fault": fault, "connected": fault is None})
            self._put("state", state.model_dump_json())
        elif topic == "frame":
            self._put_frame(message)
        elif topic in ("plan", "depth", "map"):
            self._put(topic, message.model_dump_json())
        elif topic == "record":
            if isinstance(message, SessionRecord):
                self._put("session", message.model_dump_json())
            elif isinstance(message, PhaseRecord):
                self._put("phase", message.model_dump_json())
        elif topic == "event" and isinstance(message, SessionEvent):
            self._put("event", message.model_dump_json())
        elif topic == "fault":
            self._put("fault", json.dumps({"fault": message}))

    def _put_frame(self, packet: FramePacket) -> None:
        camera = packet.info.camera
        if camera not in CAMERAS:
            return
        self._put(f"camera/{camera}/jpeg", packet.jpeg)
        self._put(f"camera/{camera}/info", packet.info.model_dump_json())
        if packet.info.detections:
            self._put("detections", json.dumps([d.model_dump(mode="json") for d in packet.info.detections]))

    def _put(self, topic: str, payload: str | bytes) -> None:
        try:
            self._publishers[topic].put(payload)
        except Exception:  # the feeds go on whatever the bus does
            if not self._closed and topic not in self._failing:
                self._failing.add(topic)
                log.exception("state bus: publishing %s failed (logged once until it works again)", topic)
            return
        self._failing.discard(topic)

    # -- commands ----------------------------------------------------------------------------------

    def _on_query(self, query: zenoh.Query) -> None:
        """zenoh's thread: the e-stop is answered here and now, the rest on the bus's own workers."""
        name = str(query.key_expr).rsplit("/", 1)[-1]
        command = COMMANDS.get(name)
        if command is not None and command.inline:
            self._answer(query, name)
            return
        try:
            self._executor.submit(self._answer, query, name)
        except RuntimeError:  # closing: no new work
            query.drop()

    def _answer(self, query: zenoh.Query, name: str) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            reply = self.handle(name, payload)
            body = json.dumps(reply, allow_nan=False)
            key = str(query.key_expr)
            if "*" in key or "$" in key:  # a wildcard query names no command: nothing to reply on
                query.reply_err(body, encoding=zenoh.Encoding.APPLICATION_JSON)
            else:
                query.reply(key, body, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:
            if not self._closed:
                log.exception("state bus: answering cmd/%s failed", name)
        finally:
            query.drop()

    def handle(self, name: str, payload: bytes) -> dict:
        """One command: its reply, `{"ok": true, "result": ...}` or `{"ok": false, "status": ..., "detail": ...}`."""
        try:
            command = COMMANDS.get(name)
            if command is None and name not in DESK_COMMANDS:
                known = ", ".join(sorted([*COMMANDS, *DESK_COMMANDS]))
                raise BusCommandError(422, f"unknown command {name!r}; known: {known}")
            envelope = parse_envelope(payload)
            if command is None:
                result = to_jsonable_python(self._desk_command(name, envelope))
                return {"ok": True, "result": result}
            if command.needs_control:
                operator = self.desk.require_control(envelope.session_token)
            elif command.needs_login:
                operator = self.desk.who(envelope.session_token)
            else:
                operator = self.desk.peek(envelope.session_token)
            try:
                body = command.model.model_validate(envelope.command)
            except ValidationError as error:
                raise BusCommandError(422, _validation_detail(error)) from None
            extra = (operator.name if operator else "someone on the bus",) if command.by_operator else ()
            result = to_jsonable_python(command.run(self.runtime, body, *extra))
            json.dumps(result, allow_nan=False)  # a result JSON cannot carry is a failure, not a reply
            return {"ok": True, "result": result}
        except BusCommandError as error:
            return {"ok": False, "status": error.status, "detail": str(error)}
        except PepperGraspError as error:
            return {"ok": False, "status": status_of(error), "detail": str(error)}
        except Exception as error:
            log.exception("state bus: cmd/%s failed", name)
            return {"ok": False, "status": 500, "detail": f"{type(error).__name__}: {error}"}

    def _desk_command(self, name: str, envelope: _Envelope) -> BaseModel | dict:
        """login, logout, control, release_control, control_status: the API's routes of the same job."""
        desk = self.desk
        try:
            if name == "login":
                body = LoginRequest.model_validate(envelope.command)
                operator = desk.login(body.token, body.name, replacing=envelope.session_token)
                return LoginReply(session_token=operator.session_token, name=operator.name)
            if name != "control":
                _Empty.model_validate(envelope.command)
            if name == "logout":
                return {"logged_out": desk.logout(envelope.session_token).name}
            if name == "control":
                body = TakeControl.model_validate(envelope.command)
                you = desk.take(envelope.session_token or "", takeover=body.takeover)
                return ControlStatus(controller=you.name, you=you.name, you_control=True)
            you = desk.who(envelope.session_token)
            if name == "release_control":
                desk.release(you.session_token)
            holder = desk.controller()
            return ControlStatus(
                controller=None if holder is None else holder.name,
                you=you.name,
                you_control=holder is not None and holder.session_token == you.session_token,
            )
        except ValidationError as error:
            raise BusCommandError(422, _validation_detail(error)) from None

    # -- lifecycle ---------------------------------------------------------------------------------

    def _own_locators(self) -> list[str]:
        """Where this session listens, ports resolved (from its own read-only admin space)."""
        zid = str(self.session.zid())
        for reply in self.session.get(f"@/{zid}/peer", timeout=2.0):
            if reply.ok is not None:
                try:
                    return [str(x) for x in json.loads(reply.ok.payload.to_bytes()).get("locators", [])]
                except (ValueError, AttributeError):
                    break
        return [e for e in self.settings.app.bus_listen if not e.endswith(":0")]

    def describe(self) -> dict:
        app = self.settings.app
        return {
            "key_prefix": self.prefix,
            "locators": list(self.locators),
            "connect": list(app.bus_connect),
            "multicast": app.bus_multicast,
            "zid": str(self.session.zid()) if not self._closed else None,
            "commands": sorted([*COMMANDS, *DESK_COMMANDS]),
            "router_user": self.router_credentials.user if self.router_credentials else None,
            "router_links": self.router_links,
            "links_lost": self.links_lost,
            "closed": self._closed,
        }

    def client_endpoints(self) -> list[str]:
        """Where a watcher connects: the listeners given by a host name first (a TLS certificate names the host
        more often than its address), then every locator the session listens on."""
        named = [
            e
            for e in self.settings.app.bus_listen
            if not e.endswith(":0") and (host := endpoint_host(e)) is not None and not _is_address(host)
        ]
        return list(dict.fromkeys([*named, *self.locators]))

    def access(self) -> BusAccess:
        """What GET /api/bus hands a logged-in operator: where the bus is, and the watchers' credentials."""
        endpoints = self.client_endpoints()
        return BusAccess(
            key_prefix=self.prefix,
            robot_id=self.robot_id,
            endpoints=endpoints,
            user=self.credentials.user,
            password=self.credentials.password,
            commands=sorted(COMMANDS),
            zenoh_config=client_config(endpoints, self.credentials, self._root_ca_pem),
        )

    def close(self) -> None:
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        if self._unsubscribe is not None:
            self._unsubscribe()
        if self._watchdog is not None:
            self._watchdog.join(timeout=2.0)
        if self.directory is not None:
            self.directory.close()
        if self._uplink is not None:
            self._uplink.close()
        try:
            self._alive.undeclare()
            self._queryable.undeclare()
        except Exception:
            log.debug("state bus: undeclaring the queryable failed", exc_info=True)
        self._executor.shutdown(wait=True, cancel_futures=True)
        for publisher in self._publishers.values():
            try:
                publisher.undeclare()
            except Exception:
                log.debug("state bus: undeclaring a publisher failed", exc_info=True)
        self.session.close()
        self._remove_dictionary()
        log.info("state bus closed")

    def __repr__(self) -> str:
        return f"StateBus({self.prefix!r}, locators={self.locators!r}, closed={self._closed})"


def start_bus(app: Any, runtime: AppRuntime, settings: Settings) -> StateBus | None:
    """The server's starter: a bus over the app's runtime and control desk, or None when it is off."""
    if not settings.app.bus_enabled:
        return None
    return StateBus(runtime, app.state.desk, settings)


__all__ = [
    "BUS_PASSWORD_ENV",
    "COMMANDS",
    "DESK_COMMANDS",
    "ROUTER_PASSWORD_ENV",
    "RouterCredentials",
    "BusConfigError",
    "BusCredentials",
    "StateBus",
    "access_control",
    "bus_credentials",
    "check_endpoints",
    "client_config",
    "on_loopback",
    "parse_envelope",
    "router_credentials",
    "start_bus",
    "zenoh_config",
]
