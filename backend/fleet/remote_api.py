"""`/api/robots`: the robots this app sees on the bus, and each one's state, camera, map and commands.

Reads come from the robot's own bus keys (the directory); commands go to its `cmd/` queryable. Every route
needs this app's login. Commanding a robot also needs that robot's login (`POST /api/robots/{id}/login`
with its control token), which the robot checks itself and which this app keeps for the login that made it;
control works as on the robot's own page, one operator at a time, and a console login controls one robot at
a time: taking control of one releases the others it held. The e-stop needs no robot login: any logged-in
console stops any robot.

Paths follow the robot's own API (`/api/robots/{id}/teleop/jog` is `/api/teleop/jog` on that robot), so a
page switches robot by changing its path prefix.
"""

# No `from __future__ import annotations` here: FastAPI reads these annotations at run time.

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, Depends, HTTPException, Request, Response
from pydantic import BaseModel

from backend.app.commands import BUS_COMMANDS
from backend.app.logins.control import SESSION_COOKIE, ControlDesk, Operator
from backend.app.logins.routes import bearer_token
from backend.app.schemas import CameraFrameInfo, ControlStatus, LoginRequest, RobotStateMessage, TakeControl
from backend.errors import BusCommandError
from backend.fleet.directory import RobotDirectory, RobotSummary

# The robot's commands by their API path (POST), from the command table; control and the e-stop have routes
# of their own below (one robot controlled at a time; the e-stop needs no robot login).
OWN_ROUTES = ("control", "estop")
POST_COMMANDS: dict[str, str] = {
    c.path: c.name for c in BUS_COMMANDS.values() if c.robot and c.method == "POST" and c.name not in OWN_ROUTES
}


@dataclass
class RobotLogin:
    session_token: str
    name: str


class RemoteLogins:
    """The robots' session tokens, per login of this app: never handed to the browser."""

    def __init__(self) -> None:
        self._logins: dict[tuple[str, str], RobotLogin] = {}
        self._lock = threading.Lock()

    def get(self, console_token: str, robot_id: str) -> RobotLogin | None:
        with self._lock:
            return self._logins.get((console_token, robot_id))

    def put(self, console_token: str, robot_id: str, login: RobotLogin) -> None:
        with self._lock:
            self._logins[(console_token, robot_id)] = login

    def drop(self, console_token: str, robot_id: str) -> None:
        with self._lock:
            self._logins.pop((console_token, robot_id), None)

    def of(self, console_token: str) -> dict[str, RobotLogin]:
        with self._lock:
            return {r: login for (c, r), login in self._logins.items() if c == console_token}

    def forget(self, console_token: str) -> None:
        with self._lock:
            for key in [k for k in self._logins if k[0] == console_token]:
                del self._logins[key]

    def prune(self, desk: ControlDesk) -> None:
        """Drop the robots' tokens of logins of this app that have ended."""
        with self._lock:
            for key in [k for k in self._logins if desk.peek(k[0]) is None]:
                del self._logins[key]


class RobotList(BaseModel):
    local: str | None  # this app's own robot, if it has one
    robots: list[RobotSummary]


def _http(error: BusCommandError, robot_id: str) -> HTTPException:
    # The robot's 401 is about its login, not this app's: a 403 that says which, so a page stays logged in.
    if error.status == 401:
        return HTTPException(403, f"log in to {robot_id} first (its control token): {error}")
    return HTTPException(error.status, str(error))


def build_robots_router(
    directory_of: Callable[[Request], RobotDirectory | None],
    desk_of: Callable[[Request], ControlDesk],
    logins_of: Callable[[Request], RemoteLogins],
    local_id_of: Callable[[Request], str | None],
) -> APIRouter:
    router = APIRouter(prefix="/api/robots")

    async def login(request: Request, token: Annotated[str | None, Depends(bearer_token)]) -> Operator:
        return desk_of(request).who(token or request.cookies.get(SESSION_COOKIE))

    You = Annotated[Operator, Depends(login)]

    def directory(request: Request) -> RobotDirectory:
        found = directory_of(request)
        if found is None:
            raise HTTPException(404, "this app joins no router ([app] bus_connect): it sees no other robot")
        return found

    def robot_token(request: Request, you: Operator, robot_id: str) -> str:
        robot_login = logins_of(request).get(you.session_token, robot_id)
        if robot_login is None:
            raise HTTPException(
                403, f"log in to {robot_id} first: POST /api/robots/{robot_id}/login (its control token)"
            )
        return robot_login.session_token

    def send(request: Request, robot_id: str, name: str, command: dict[str, Any], token: str | None) -> Any:
        robots = directory(request)
        try:
            if name != "estop" and not robots.reachable(robot_id):
                raise BusCommandError(503, f"{robot_id} is unreachable: its link to the router is down")
            return robots.command(robot_id, name, command, token)
        except BusCommandError as error:
            raise _http(error, robot_id) from None

    def read(request: Request, robot_id: str, what: Callable[[RobotDirectory], Any]) -> Any:
        try:
            return what(directory(request))
        except BusCommandError as error:
            raise _http(error, robot_id) from None

    @router.get("")
    def robots(request: Request, _: You) -> RobotList:
        logins_of(request).prune(desk_of(request))  # the robots' tokens of logins that ended here go too
        local = local_id_of(request)
        found = directory_of(request)
        listed = found.robots(local) if found is not None else []
        if local is not None and not any(r.robot_id == local for r in listed):
            listed.insert(0, RobotSummary(robot_id=local, local=True, reachable=True, state_age_s=None))
        return RobotList(local=local, robots=listed)

    @router.get("/{robot_id}")
    def one_robot(robot_id: str, request: Request, _: You) -> RobotSummary:
        for summary in robots(request, _).robots:
            if summary.robot_id == robot_id:
                return summary
        raise HTTPException(404, f"no robot {robot_id!r} here or on the router")

    @router.get("/{robot_id}/state")
    def state(robot_id: str, request: Request, _: You) -> RobotStateMessage:
        return read(request, robot_id, lambda d: d.state(robot_id))

    @router.get("/{robot_id}/camera")
    def camera(robot_id: str, request: Request, _: You, camera: str | None = None) -> CameraFrameInfo:
        return read(request, robot_id, lambda d: d.frame(robot_id, camera).info)

    @router.get("/{robot_id}/camera/latest.jpg", response_class=Response)
    def camera_jpeg(robot_id: str, request: Request, _: You, camera: str | None = None) -> Response:
        jpeg = read(request, robot_id, lambda d: d.frame(robot_id, camera).jpeg)
        return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    @router.get("/{robot_id}/map")
    def world_map(robot_id: str, request: Request, _: You) -> dict:
        return read(request, robot_id, lambda d: d.latest(robot_id, "map"))

    @router.get("/{robot_id}/plan")
    def plan(robot_id: str, request: Request, _: You) -> dict:
        return read(request, robot_id, lambda d: d.latest(robot_id, "plan"))

    @router.post("/{robot_id}/login")
    def robot_login(robot_id: str, body: LoginRequest, request: Request, you: You) -> ControlStatus:
        """Log in to the robot with its control token; the robot's session token stays in this app."""
        previous = logins_of(request).get(you.session_token, robot_id)
        reply = send(request, robot_id, "login", body.model_dump(), previous.session_token if previous else None)
        if not isinstance(reply, dict) or not isinstance(reply.get("session_token"), str):
            raise HTTPException(502, f"{robot_id} answered the login without a session token")
        logins_of(request).put(you.session_token, robot_id, RobotLogin(reply["session_token"], str(reply.get("name"))))
        return control_status(robot_id, request, you)

    @router.post("/{robot_id}/logout")
    def robot_logout(robot_id: str, request: Request, you: You) -> dict:
        token = robot_token(request, you, robot_id)
        logins_of(request).drop(you.session_token, robot_id)
        try:
            send(request, robot_id, "logout", {}, token)
        except HTTPException as error:
            if error.status_code not in (403, 503, 504):  # gone already, or unreachable: forgotten here anyway
                raise
        return {"logged_out": robot_id}

    @router.get("/{robot_id}/control")
    def control_status(robot_id: str, request: Request, you: You) -> ControlStatus:
        return ControlStatus(**send(request, robot_id, "control_status", {}, robot_token(request, you, robot_id)))

    @router.post("/{robot_id}/control")
    def take_control(robot_id: str, body: TakeControl, request: Request, you: You) -> ControlStatus:
        token = robot_token(request, you, robot_id)
        status = ControlStatus(**send(request, robot_id, "control", body.model_dump(), token))
        for other, held in logins_of(request).of(you.session_token).items():  # one robot at a time
            if other != robot_id:
                try:
                    send(request, other, "release_control", {}, held.session_token)
                except HTTPException:
                    pass  # unreachable or logged out: it holds no control of ours that we could release
        return status

    @router.delete("/{robot_id}/control")
    def release_control(robot_id: str, request: Request, you: You) -> ControlStatus:
        return ControlStatus(**send(request, robot_id, "release_control", {}, robot_token(request, you, robot_id)))

    @router.post("/{robot_id}/estop")
    def estop(robot_id: str, request: Request, you: You) -> dict:
        held = logins_of(request).get(you.session_token, robot_id)
        return send(request, robot_id, "estop", {}, held.session_token if held else None)

    @router.post("/{robot_id}/{path:path}")
    async def command(robot_id: str, path: str, request: Request, you: You) -> Any:
        name = POST_COMMANDS.get(path)
        if name is None:
            raise HTTPException(404, f"no command at /api/robots/{{id}}/{path}")
        raw = await request.body()
        try:
            body = BUS_COMMANDS[name].request.model_validate_json(raw or b"{}")
        except ValueError as error:  # pydantic's ValidationError: the message only, never the input
            detail = "; ".join(e["msg"] for e in getattr(error, "errors", lambda: [])()) or "malformed command"
            raise HTTPException(422, detail) from None
        token = robot_token(request, you, robot_id)
        return await anyio.to_thread.run_sync(
            lambda: send(request, robot_id, name, body.model_dump(mode="json"), token)
        )

    return router
