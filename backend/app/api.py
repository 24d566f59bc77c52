"""The operator's HTTP API (FastAPI; the OpenAPI schema at /openapi.json, docs at /docs).

Reading (state, camera, plan, sessions, config) needs a login; commanding needs control (one operator
at a time, `backend.app.control`). The e-stop needs only a login: anyone watching may stop the robot.
Waking the robot (it stands up) and putting it to rest are commands too: nothing wakes it unasked.
Errors are JSON `{"detail": message}`: 401 not logged in, 403 someone else controls, 409 not now
(a phase is running, no session...), 422 a malformed or out-of-range request, 429 too many wrong tokens
from this address (with Retry-After), 503 the robot is not answering. A rejected command changes nothing.
"""

# No `from __future__ import annotations` here: FastAPI reads these annotations at run time.
import asyncio
import math
import re
import time
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from backend.app.control import SESSION_COOKIE, ControlDesk, Operator
from backend.app.login_routes import bearer_token, build_login_router
from backend.app.runtime import AppRuntime
from backend.app.schemas import (
    ApproveCommand,
    ArmCommand,
    BaseJogCommand,
    CameraFrameInfo,
    ConfigUpdate,
    ControlStatus,
    HandAction,
    HeadCommand,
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
from backend.app.statuses import ERROR_STATUS
from backend.config import marked_fields, shown_settings
from backend.errors import CalibrationError
from backend.geometry.camera_file import load_camera_file
from backend.mapping.world_map import MapSnapshot
from backend.paths import cache_dir, file_inside
from backend.pepper import CAMERAS

# Names a URL may give for a stored file: no separators, no leading dot, at most one dot (the suffix).
SESSION_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,99}")
FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,150}\.[a-z0-9]{1,8}")
REPORT_TYPES = {".html": "text/html", ".png": "image/png", ".json": "application/json"}
# An error reply's detail is at most this long: a body of a thousand bad keys gets a short answer, not an echo.
MAX_ERROR_DETAIL_CHARS = 4_000
MAX_ERROR_ITEMS = 20


def reports_dir() -> Path:
    """Where `bench ... --report` pages are looked for: $PEPPER_GRASP_CACHE/reports."""
    return cache_dir("reports")


class CameraChoice(BaseModel):
    camera: str


class SessionDetail(BaseModel):
    session: SessionRecord
    phases: list[PhaseRecord]


# The login checks are async: they only look up memory, and a sync dependency costs every request a hop
# to the thread pool and back, which on a busy 2-core host is most of a cheap request's latency.
_bearer = bearer_token


def build_router(runtime_of, desk_of) -> APIRouter:
    """Routes over the app's runtime and control desk (looked up per request: they live in app.state)."""
    router = APIRouter(prefix="/api")

    async def watcher(request: Request, token: Annotated[str | None, Depends(_bearer)]) -> Operator:
        return desk_of(request).who(token or request.cookies.get(SESSION_COOKIE))

    async def controller(request: Request, token: Annotated[str | None, Depends(_bearer)]) -> Operator:
        return desk_of(request).require_control(token or request.cookies.get(SESSION_COOKIE))

    Watcher = Annotated[Operator, Depends(watcher)]
    Controller = Annotated[Operator, Depends(controller)]

    @router.get("/health")
    def health(request: Request) -> dict:
        runtime: AppRuntime = runtime_of(request)
        return {"ok": True, "robot": runtime.robot if "://" not in runtime.robot else "naoqi", "fault": runtime.fault}

    router.include_router(build_login_router(desk_of))

    @router.get("/control")
    def control_status(request: Request, you: Watcher) -> ControlStatus:
        holder = desk_of(request).controller()
        return ControlStatus(
            controller=None if holder is None else holder.name,
            you=you.name,
            you_control=holder is not None and holder.session_token == you.session_token,
        )

    @router.post("/control")
    def take_control(body: TakeControl, request: Request, you: Watcher) -> ControlStatus:
        desk_of(request).take(you.session_token, takeover=body.takeover)
        return ControlStatus(controller=you.name, you=you.name, you_control=True)

    @router.delete("/control")
    def release_control(request: Request, you: Watcher) -> ControlStatus:
        desk_of(request).release(you.session_token)
        holder = desk_of(request).controller()
        return ControlStatus(controller=None if holder is None else holder.name, you=you.name, you_control=False)

    def current_state(request: Request) -> RobotStateMessage:
        runtime: AppRuntime = runtime_of(request)
        return runtime.latest_state().model_copy(update={"fault": runtime.fault, "connected": runtime.fault is None})

    @router.get("/state")
    async def state(request: Request, _: Watcher) -> RobotStateMessage:
        """The robot's state: the state feed's last (at most two feed periods old, and taken after the last
        command ended), else asked of the robot now."""
        runtime: AppRuntime = runtime_of(request)
        fed = runtime.fed_state()  # the state feed's last, when it is fresh: no call to the robot at all
        if fed is not None:
            return fed.model_copy(update={"fault": runtime.fault, "connected": runtime.fault is None})
        return await asyncio.to_thread(current_state, request)

    @router.get("/camera")
    def camera_info(request: Request, _: Watcher) -> CameraFrameInfo:
        packet = runtime_of(request).latest_frame()
        if packet is None:
            raise HTTPException(503, "no camera frame yet")
        return packet.info

    @router.get("/camera/latest.jpg", response_class=Response, responses={200: {"content": {"image/jpeg": {}}}})
    def camera_jpeg(request: Request, _: Watcher) -> Response:
        packet = runtime_of(request).latest_frame()
        if packet is None:
            raise HTTPException(503, "no camera frame yet")
        return Response(packet.jpeg, media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    @router.post("/camera")
    def choose_camera(body: CameraChoice, request: Request, _: Controller) -> dict:
        if body.camera not in CAMERAS:
            raise HTTPException(422, "camera must be 'top' or 'bottom'")
        runtime_of(request).select_camera(body.camera)
        return {"camera": body.camera}

    @router.get("/plan")
    def plan(request: Request, _: Watcher) -> PlanInfo:
        return runtime_of(request).plan()

    @router.post("/sessions")
    def start_session(body: SessionRequest, request: Request, _: Controller) -> SessionRecord:
        return runtime_of(request).start_session(body.mode)

    @router.get("/sessions")
    def list_sessions(request: Request, _: Watcher, limit: int = 50) -> list[SessionRecord]:
        store = runtime_of(request).store
        if limit < 1 or limit > 1000:
            raise HTTPException(422, "limit must be within 1..1000")
        return [] if store is None else store.list_sessions(limit=limit)

    @router.get("/sessions/{session_id}")
    def get_session(session_id: str, request: Request, _: Watcher) -> SessionDetail:
        store = runtime_of(request).store
        if store is None:
            raise HTTPException(404, "this app keeps no session store")
        try:
            return SessionDetail(session=store.get_session(session_id), phases=store.phases(session_id))
        except KeyError as error:
            raise HTTPException(404, str(error.args[0] if error.args else error)) from None

    @router.get("/sessions/{session_id}/events")
    def session_events(session_id: str, request: Request, _: Watcher, kind: str | None = None) -> list[SessionEvent]:
        store = runtime_of(request).store
        if store is None:
            raise HTTPException(404, "this app keeps no session store")
        try:
            store.get_session(session_id)
            return store.events(session_id, [kind] if kind else None)
        except KeyError as error:
            raise HTTPException(404, str(error.args[0] if error.args else error)) from None

    @router.get(
        "/sessions/{session_id}/frames/{name}",
        response_class=Response,
        responses={200: {"content": {"image/jpeg": {}}}},
    )
    def session_frame(session_id: str, name: str, request: Request, _: Watcher) -> Response:
        store = runtime_of(request).store
        if store is None or not SESSION_ID.fullmatch(session_id) or not FILE_NAME.fullmatch(name):
            raise HTTPException(404, "no such frame")
        path = file_inside(store.folder / "frames", session_id, name)
        if path is None or path.suffix != ".jpg":
            raise HTTPException(404, "no such frame")
        return Response(path.read_bytes(), media_type="image/jpeg")

    @router.get("/reports")
    def reports(request: Request, _: Watcher) -> list[dict]:
        """Benchmark and perception reports (HTML and PNG) kept in the reports folder."""
        folder = reports_dir()
        found = (file_inside(folder, p.name) for p in sorted(folder.glob("*")) if FILE_NAME.fullmatch(p.name))
        return [
            {"name": p.name, "size_bytes": p.stat().st_size, "modified_s": p.stat().st_mtime}
            for p in found
            if p is not None and p.suffix in REPORT_TYPES
        ]

    @router.get("/reports/{name}", response_class=Response)
    def report(name: str, request: Request, _: Watcher) -> Response:
        path = file_inside(reports_dir(), name) if FILE_NAME.fullmatch(name) else None
        if path is None or path.suffix not in REPORT_TYPES:
            raise HTTPException(404, "no such report")
        return Response(path.read_bytes(), media_type=REPORT_TYPES[path.suffix])

    @router.post("/session/pause")
    def pause(request: Request, _: Controller) -> PlanInfo:
        runtime_of(request).pause()
        return runtime_of(request).plan()

    @router.post("/session/resume")
    def resume(request: Request, _: Controller) -> PlanInfo:
        runtime_of(request).resume_session()
        return runtime_of(request).plan()

    @router.post("/session/take-over")
    def take_over(request: Request, _: Controller) -> PlanInfo:
        runtime_of(request).take_over()
        return runtime_of(request).plan()

    @router.post("/session/autonomous")
    def autonomous(request: Request, _: Controller) -> PlanInfo:
        runtime_of(request).continue_autonomously()
        return runtime_of(request).plan()

    @router.post("/session/stop")
    def stop_session(request: Request, _: Controller) -> StopReply:
        return StopReply(stopped=True, latency_s=runtime_of(request).estop())

    @router.post("/phases/run")
    def run_phase(body: PhaseRequest, request: Request, _: Controller) -> dict:
        phase = runtime_of(request).run_phase(body.phase)
        return {"running": phase.value}

    @router.post("/preview")
    def approve(body: ApproveCommand, request: Request, _: Controller) -> PlanInfo:
        runtime_of(request).approve(body.approved)
        return runtime_of(request).plan()

    @router.post("/target/pixel")
    def target_pixel(body: TargetPixelCommand, request: Request, _: Controller) -> dict:
        point = runtime_of(request).set_target_pixel(body.camera, (body.u_px, body.v_px))
        return {"point_base_m": point}

    @router.get("/map")
    def world_map(request: Request, _: Watcher) -> MapSnapshot:
        """What the session's looks have perceived, in the odometry frame."""
        return runtime_of(request).world_map()

    @router.post("/target/mapped")
    def target_mapped(body: TargetMappedCommand, request: Request, _: Controller) -> dict:
        """Make a mapped object the target (its id from `/api/map`)."""
        return {"point_base_m": runtime_of(request).set_target_mapped(body.object_id)}

    @router.post("/target/point")
    def target_point(body: TargetPointCommand, request: Request, _: Controller) -> dict:
        return {"point_base_m": runtime_of(request).set_target_point(body.point_base_m)}

    @router.post("/teleop/jog")
    def jog(body: BaseJogCommand, request: Request, _: Controller) -> dict:
        return runtime_of(request).jog(body.vx_mps, body.vy_mps, body.wz_rad_s)

    @router.post("/teleop/head")
    def head(body: HeadCommand, request: Request, _: Controller) -> dict:
        return runtime_of(request).head(body.yaw_rad, body.pitch_rad, body.duration_s)

    @router.post("/teleop/arm")
    def arm(body: ArmCommand, request: Request, _: Controller) -> dict:
        return runtime_of(request).arm(body.names, body.angles_rad, body.duration_s)

    @router.post("/teleop/hand")
    def hand(body: HandAction, request: Request, _: Controller) -> dict:
        return runtime_of(request).hand(body.side, body.action)

    @router.post("/estop")
    def estop(request: Request, _: Watcher) -> StopReply:
        return StopReply(stopped=True, latency_s=runtime_of(request).estop())

    @router.post("/estop/release")
    def release(request: Request, _: Controller) -> dict:
        runtime_of(request).release_stop()
        return {"stopped": False}

    @router.post("/robot/wake")
    def wake(request: Request, you: Controller) -> RobotStateMessage:
        """Motors on, and a resting robot stands up. 409 while the e-stop is pressed or a phase runs."""
        runtime_of(request).wake_up(you.name)
        return current_state(request)

    @router.post("/robot/rest")
    def rest(request: Request, you: Controller) -> RobotStateMessage:
        """Rest posture, motors off: sessions, phases and teleop are refused (409) until a wake-up."""
        runtime_of(request).rest(you.name)
        return current_state(request)

    @router.get("/cameras")
    def cameras(request: Request, _: Watcher) -> dict[str, Any]:
        """Each camera's calibration as the robot's camera file holds it (and how old it is), or the datasheet's."""
        return camera_calibration_status(runtime_of(request).settings.robot.camera_file)

    @router.get("/config")
    def read_config(request: Request, _: Watcher) -> dict[str, Any]:
        """The settings in force, secrets masked (the settings model marks them)."""
        return shown_settings(runtime_of(request).settings)

    @router.patch("/config")
    def update_config(body: ConfigUpdate, request: Request, _: Controller) -> dict[str, Any]:
        """Change tunables of a section at run time. Fields that reach files, disks, sockets or what was opened
        at start (paths, budgets, hosts, ports, the bus, logins: the model marks them start-only) give 422."""
        runtime: AppRuntime = runtime_of(request)
        current = getattr(runtime.settings, body.section)
        fixed = sorted(marked_fields(type(current), "start_only") & set(body.values))
        if fixed:
            raise HTTPException(422, f"{', '.join(fixed)}: set at start (the settings file), not through the API")
        try:
            updated = type(current).model_validate({**current.model_dump(), **body.values})
        except ValidationError as error:
            raise HTTPException(422, _validation_message(error)) from None
        runtime.settings = runtime.settings.model_copy(update={body.section: updated})
        return {body.section: shown_settings(updated)}

    return router


def camera_calibration_status(camera_file: str | None) -> dict[str, Any]:
    """For the page: per camera, calibrated (fx, fy, cx, cy, RMS, views, age) or on the datasheet's figures."""
    status: dict[str, Any] = {"camera_file": camera_file, "error": None, "cameras": {}}
    try:
        calibrations = load_camera_file(camera_file) if camera_file else {}
    except CalibrationError as error:
        status["error"] = str(error)
        calibrations = {}
    now = time.time()
    for name in CAMERAS:
        c = calibrations.get(name)
        if c is None:
            status["cameras"][name] = {"calibrated": False}
            continue
        k = c.camera
        status["cameras"][name] = {
            "calibrated": True,
            "size_px": [k.width_px, k.height_px],
            "fx_px": round(k.fx_px, 2),
            "fy_px": round(k.fy_px, 2),
            "cx_px": round(k.cx_px, 2),
            "cy_px": round(k.cy_px, 2),
            "rms_px": round(c.rms_px, 3),
            "views": c.views,
            "age_s": round(max(0.0, now - c.calibrated_wall_s), 1),
        }
    return status


def _validation_message(error: ValidationError) -> str:
    return bounded_detail([f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors()])


def bounded_detail(problems: list[str]) -> str:
    """Problems joined for an error reply, the first MAX_ERROR_ITEMS only, each and all cut short: the reply to
    a huge malformed body stays small."""
    shown = [p[:200] for p in problems[:MAX_ERROR_ITEMS]]
    if len(problems) > MAX_ERROR_ITEMS:
        shown.append(f"and {len(problems) - MAX_ERROR_ITEMS} more")
    return "; ".join(shown)[:MAX_ERROR_DETAIL_CHARS]


def install_error_handlers(app: FastAPI) -> None:
    """Typed errors to status codes, with the message as the detail."""

    def reply(status: int):
        async def handler(_request: Request, error: Exception) -> JSONResponse:
            retry_after_s = getattr(error, "retry_after_s", None)  # a throttled login: when to try again
            headers = None if retry_after_s is None else {"Retry-After": str(math.ceil(retry_after_s))}
            return JSONResponse({"detail": str(error)[:MAX_ERROR_DETAIL_CHARS]}, status_code=status, headers=headers)

        return handler

    async def invalid_request(_request: Request, error: RequestValidationError) -> JSONResponse:
        # Not the default handler: it echoes the input, which may hold NaN (and fails to encode), a secret, or
        # megabytes of bad keys. The first few problems, each cut short, are enough to mend a request.
        errors = error.errors()
        problems = [
            {
                "loc": [str(p)[:100] for p in e.get("loc", ())][:8],
                "msg": str(e.get("msg", ""))[:200],
                "type": str(e.get("type", ""))[:60],
            }
            for e in errors[:MAX_ERROR_ITEMS]
        ]
        message = bounded_detail([f"{'.'.join(p['loc'])}: {p['msg']}" for p in problems])
        if len(errors) > MAX_ERROR_ITEMS:
            message = f"{message}; and {len(errors) - MAX_ERROR_ITEMS} more"[:MAX_ERROR_DETAIL_CHARS]
        return JSONResponse({"detail": message or "malformed request", "errors": problems}, status_code=422)

    async def http_error(_request: Request, error: StarletteHTTPException) -> JSONResponse:
        detail = error.detail if not isinstance(error.detail, str) else error.detail[:MAX_ERROR_DETAIL_CHARS]
        return JSONResponse({"detail": detail}, status_code=error.status_code, headers=error.headers)

    app.add_exception_handler(RequestValidationError, invalid_request)
    app.add_exception_handler(StarletteHTTPException, http_error)
    for error_class, status in ERROR_STATUS.items():
        app.add_exception_handler(error_class, reply(status))


__all__ = ["ControlDesk", "build_router", "install_error_handlers"]
