"""The 3D view: a viser scene of the robot, its cameras, the target and the reach preview, with the
operator's controls beside it, served through the app's own port at /view/.

    viewer = start_viewer(app, runtime, settings)   # called by the server's lifespan
    viewer.describe()                                # {"viewer_port": ..., "path": "/view/"}
    viewer.close()                                   # stops the viewer's server; idempotent

What it shows, in the odometry frame (z up): Pepper's model posed from the state feed (joints and base
pose), both camera frustums placed by the camera's pose in the base frame with the latest image (the
planner's detection boxes and scores drawn on it, the target's box highlighted), the target and the
estimated object, the planned base path on the floor, the dense depth as a point cloud when the
camera's depth estimator makes one, and, while a reach preview waits for approval, a translucent second
Pepper in the preview's grasp posture. The panel lists the session's phases and their outcomes;
notifications tell of phase outcomes and robot faults.

Who may see and command it: the 3D view shows the robot's cameras and drives the robot, so both need
the app's login. Browsers reach it only through the app's proxy (backend.app.viewer_proxy), which serves
its page to a live login only and upgrades its websocket only for a live login from the app's own origin.
viser's own server listens on loopback, where any local process could reach it; a gate on it closes
every websocket that does not carry a one-time ticket minted by the proxy for that upgrade, before viser
sends it anything (no scene, no camera image, no panel). The ticket names the session the browser's socket
was authenticated with, and that session is the panel's only authority: nothing hands an operator's login
to another socket. Every command from a panel is checked with the control desk (the e-stop, as in the API,
needs a login only; everything else needs control), so a logout or an expired login stops them at once,
and the proxy closes the socket within a second of it.

The gate uses viser's websocket server's internals (its connect callbacks, which run before any message
is sent, and its live connections): `install_ticket_gate` checks they are there and fails closed with
ViewerGateError otherwise, and then the 3D view does not start (the app serves without it). The viser
versions it was tested with are bounded in pyproject.toml and checked at start (`TESTED_VISER`).

Picking a target: with "pick by clicking the 3D view" ticked, a click on a camera frustum's image
picks that pixel of that camera; a click elsewhere picks the point where the click's ray meets the
support plane (the current target's height, else 0.75 m). viser does not report where an image in
the GUI panel was clicked, so the panel's camera image has a u/v form beside it instead.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from backend.app.control import ControlDesk
from backend.app.runtime import AppRuntime, FramePacket
from backend.app.schemas import (
    BaseJogCommand,
    CameraFrameInfo,
    HandAction,
    HeadCommand,
    PlanInfo,
    RobotStateMessage,
    TargetPixelCommand,
)
from backend.app.viewer_proxy import TICKET_HEADER, TicketBook, ViewerProxy
from backend.config import Settings
from backend.errors import PepperGraspError
from backend.geometry.transforms import apply, invert, planar_transform
from backend.pepper import BASE_JOINTS, URDF_PATH
from backend.perception.depth_cloud import DepthCloud
from backend.planner.records import PHASE_ORDER, PhaseOutcome, PhaseRecord, RunMode, SessionRecord, SessionStatus

log = logging.getLogger(__name__)

VIEW_PATH = "/view/"
CAMERAS = ("top", "bottom")
FRUSTUM_SCALE = 0.08
DEFAULT_SUPPORT_HEIGHT_M = 0.75
OBJECT_RADIUS_M = 0.035  # the estimated object: a bottle-sized cylinder about the target
OBJECT_HEIGHT_M = 0.20
GHOST_RGBA = (0.35, 0.65, 1.0, 0.35)
PATH_RGB = (40, 200, 120)
PATH_HEIGHT_M = 0.01  # just above the floor grid
PATH_THICKNESS_M = 0.02
CLOUD_POINT_M = 0.012
JOG_HOLD_HZ = 5.0  # a held jog button renews the jog this often; the runtime's deadman ends it after release
HEAD_MOVE_S = 0.4
PLAN_REFRESH_S = 1.0  # while a session exists, the plan is re-read this often
ERROR_REPEAT_S = 2.0  # the same error is not notified again this soon (held buttons repeat)
LOGIN_ENDED = "_This view's login has ended: log in again on the app page, then reload this view._"
TESTED_VISER = "1.1."  # the versions whose websocket internals the ticket gate was tested against
GATE_REFUSAL = "a ticket from the app's proxy is needed"


# -- geometry ----------------------------------------------------------------------------------


def base_pose_matrix(state: RobotStateMessage | None) -> np.ndarray:
    """T_odom_base from a state message's base odometry (identity before the first state)."""
    if state is None:
        return np.eye(4)
    o = state.base_odometry
    return planar_transform(o.get("x_m", 0.0), o.get("y_m", 0.0), o.get("theta_rad", 0.0))


def wxyz_of(rotation: np.ndarray) -> np.ndarray:
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(rotation, dtype=float)[:3, :3]).wxyz


def ray_meets_height(origin: np.ndarray, direction: np.ndarray, z_m: float) -> tuple[float, np.ndarray] | None:
    """Where a ray meets the horizontal plane z = z_m, ahead of its origin: (distance along it, point)."""
    if abs(direction[2]) < 1e-9:
        return None
    t = (z_m - origin[2]) / direction[2]
    if t <= 0:
        return None
    return float(t), origin + t * direction


def frustum_extent(fov_rad: float, aspect: float, scale: float) -> tuple[float, float, float]:
    """Half-width, half-height and depth of the image plane viser draws in a frustum (camera frame).

    viser normalizes the frustum to a fixed volume before scaling it, and draws the image across the
    whole far rectangle (OpenCV axes: x right, y down, z forward).
    """
    y = math.tan(fov_rad / 2.0)
    x = y * aspect
    volume = (x * y * 1.0 / 3.0) ** (1.0 / 3.0)
    return x / volume * scale, y / volume * scale, 1.0 / volume * scale


def pixel_on_frustum(
    T_world_camera: np.ndarray,
    info: CameraFrameInfo,
    fov_rad: float,
    origin: np.ndarray,
    direction: np.ndarray,
    scale: float = FRUSTUM_SCALE,
) -> tuple[float, tuple[float, float]] | None:
    """The pixel of the frustum's image that a world ray hits: (distance along the ray, (u, v)), or None."""
    aspect = info.width_px / info.height_px
    half_w, half_h, depth = frustum_extent(fov_rad, aspect, scale)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    o, d = R.T @ (origin - t), R.T @ direction
    if abs(d[2]) < 1e-9:
        return None
    s = (depth - o[2]) / d[2]
    if s <= 0:
        return None
    p = o + s * d
    if abs(p[0]) > half_w or abs(p[1]) > half_h:
        return None
    u = (p[0] + half_w) / (2 * half_w) * info.width_px
    v = (p[1] + half_h) / (2 * half_h) * info.height_px
    return float(s), (min(float(u), info.width_px - 0.5), min(float(v), info.height_px - 0.5))


def vertical_fov(info: CameraFrameInfo) -> float:
    return 2.0 * math.atan(info.height_px / (2.0 * info.fy_px))


# -- pictures and text -----------------------------------------------------------------------------


def annotate(packet: FramePacket) -> np.ndarray:
    """The frame as RGB, with the planner's detections boxed and scored and the target's box highlighted."""
    from PIL import Image, ImageDraw

    image = Image.open(io.BytesIO(packet.jpeg)).convert("RGB")
    info = packet.info
    if info.detections or info.target is not None:
        draw = ImageDraw.Draw(image)
        for d in info.detections:
            box = [float(v) for v in d.box_xyxy_px]
            draw.rectangle(box, outline=(255, 210, 0), width=1)
            draw.text((box[0] + 2, max(0.0, box[1] - 11)), f"{d.label} {d.score:.2f}", fill=(255, 210, 0))
        if info.target is not None:
            box = [float(v) for v in info.target.box_xyxy_px]
            draw.rectangle(box, outline=(255, 40, 40), width=3)
            draw.text((box[0] + 2, box[3] + 2), f"target {info.target.score:.2f}", fill=(255, 40, 40))
    return np.asarray(image)


# Geometric-shape marks: they render with the fonts every browser has (emoji may not).
OUTCOME_MARK = {PhaseOutcome.SUCCEEDED: "●", PhaseOutcome.FAILED: "■", PhaseOutcome.SKIPPED: "□"}


def phase_markdown(plan: PlanInfo | None) -> str:
    """The session's phases, in order: outcome (and cause) of each done, the running one and the next marked."""
    if plan is None or plan.session_id is None:
        return "**No session.** Start one below."
    mode = plan.mode.value if plan.mode is not None else "?"
    lines = [f"**Session** `{plan.session_id}`: {plan.status} ({mode})", ""]
    latest: dict[str, PhaseRecord] = {}
    for record in plan.phases:
        latest[record.phase.value] = record
    for phase in PHASE_ORDER:
        record = latest.get(phase.value)
        if phase == plan.running_phase and (record is None or record.outcome is None):
            mark, text = "▶", "**running**"
        elif record is not None and record.outcome is not None:
            mark = OUTCOME_MARK.get(record.outcome, "•")
            text = record.outcome.value if record.outcome == PhaseOutcome.SUCCEEDED else f"**{record.outcome.value}**"
            if record.cause is not None:
                text += f": {record.cause.value}"
            if record.attempt > 1:
                text += f" (attempt {record.attempt})"
            if record.message and record.outcome != PhaseOutcome.SUCCEEDED:
                text += f" · {record.message[:80]}"
        else:
            mark, text = "○", ""
        if phase == plan.next_phase and mark != "▶":
            text = ("**next**" + (f" · {text}" if text else "")).strip()
        lines.append(f"- {mark} {phase.value} {text}".rstrip())
    if plan.preview_pending:
        lines += ["", "**Reach preview waiting**: approve or reject it."]
    return "\n".join(lines)


# -- the viewer -----------------------------------------------------------------------------------


def start_viser_server(port: int) -> Any:
    """viser's server on loopback, its start-up banner sent to the log: it names viser's own port, which
    browsers reach through the app's /view/ instead, and stdout may carry a command's JSON."""
    import viser

    banner = io.StringIO()
    with contextlib.redirect_stdout(banner):
        server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    log.debug("viser: %s", banner.getvalue().strip())
    return server


def stop_viser_server(server: Any) -> None:
    """Stop it, its "Server stopped" line sent to the log too."""
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        server.stop()
    log.debug("viser: %s", said.getvalue().strip())


class ViewerGateError(PepperGraspError):
    """viser's websocket server cannot be gated (another viser version): the 3D view does not start."""


Admit = Callable[[int, str | None], bool]  # (viser's client id, the ticket header) -> let it in
Forget = Callable[[int], None]  # viser's client id, when its connection has ended


def install_ticket_gate(server: Any, admit: Admit, forget: Forget, timeout_s: float = 5.0) -> None:
    """Make viser's websocket server close every connection that `admit` refuses, before it sends it
    anything, and close those that connected before the gate was there.

    viser offers no hook for this. Its infra-level connect callbacks run in the connection's handler after
    the handshake and before the handler starts the tasks that send the scene and the panel, and
    `_live_connections[client_id]` is the websockets connection with the request's headers: a callback
    that closes the connection there leaves the senders nothing to send to. These are internals, so
    anything unexpected raises ViewerGateError (the caller must not serve the view then).
    """
    import viser

    version = getattr(viser, "__version__", "?")
    if not version.startswith(TESTED_VISER):
        raise ViewerGateError(f"viser {version} is not a version the 3D view's gate was tested with ({TESTED_VISER}x)")
    infra = getattr(server, "_websock_server", None)
    loop = getattr(infra, "_background_event_loop", None)
    live = getattr(infra, "_live_connections", None)
    callbacks = getattr(infra, "_client_connect_cb", None)
    if not (
        isinstance(loop, asyncio.AbstractEventLoop)
        and isinstance(live, dict)
        and isinstance(callbacks, list)
        and callable(getattr(infra, "on_client_connect", None))
        and callable(getattr(infra, "on_client_disconnect", None))
    ):
        raise ViewerGateError(f"viser {version}'s websocket server has changed: the 3D view cannot be gated")

    async def gate(connection: Any) -> None:
        raw = live.get(connection.client_id)
        if raw is None:  # not where viser 1.1 keeps it: fail closed (the handler ends before sending)
            raise ViewerGateError("viser's connection is not in its live connections")
        ticket = raw.request.headers.get(TICKET_HEADER) if raw.request is not None else None
        if not admit(connection.client_id, ticket):
            log.warning("3D view: refused a connection to viser's port without a valid ticket")
            await raw.close(1008, GATE_REFUSAL)

    async def forgetting(connection: Any) -> None:
        forget(connection.client_id)

    async def install() -> None:  # in viser's loop: no connection's handler runs in between
        infra.on_client_connect(gate)
        infra.on_client_disconnect(forgetting)
        for raw in list(live.values()):  # connected before the gate existed: none can hold a ticket
            loop.create_task(raw.close(1008, GATE_REFUSAL))

    try:
        asyncio.run_coroutine_threadsafe(install(), loop).result(timeout=timeout_s)
    except Exception as error:
        raise ViewerGateError(f"the 3D view's gate could not be installed: {error!r}") from error
    if gate not in callbacks:
        raise ViewerGateError("the 3D view's gate did not register with viser")


class Viewer:
    def __init__(self, app: Any, runtime: AppRuntime, settings: Settings) -> None:
        from viser.extras import ViserUrdf

        from backend.kinematics.urdf_model import load_urdf

        self.app = app
        self.runtime = runtime
        self.settings = settings
        self._closed = False
        self._close_lock = threading.Lock()
        self.tickets = TicketBook()
        self._sessions: dict[int, str] = {}  # viser's client id -> the session its socket was let in with
        self._panels: dict[int, _Panel] = {}
        self._panels_lock = threading.Lock()  # also guards _sessions, which the gate fills from viser's loop
        self.server = start_viser_server(settings.app.viewer_port)
        try:
            install_ticket_gate(self.server, self._admit, self._forget)
            self.server.gui.set_panel_label("pepper-grasp")
            scene = self.server.scene
            scene.set_up_direction("+z")
            self.server.initial_camera.position = (-1.6, -1.8, 1.9)
            self.server.initial_camera.look_at = (0.6, 0.0, 0.6)
            scene.add_grid("/floor", width=8.0, height=8.0, plane="xy", cell_size=0.25, section_size=1.0)
            self._base = scene.add_frame("/robot", show_axes=False)
            self.robot = ViserUrdf(self.server, URDF_PATH, root_node_name="/robot")
            self._names = tuple(self.robot.get_actuated_joint_names())
            self._cfg = np.zeros(len(self._names))
            self._model = load_urdf(URDF_PATH)  # the cameras' poses when they are not streaming
            self._ghost_base = scene.add_frame("/preview", show_axes=False, visible=False)
            self.ghost: Any = None  # the preview's Pepper, loaded by the worker
            self._ghost_offset = np.eye(4)  # the preview's base motion (a whole-body reach moves the base)
            self._frustums: dict[str, Any] = {}
            self._frustum_T: dict[str, np.ndarray] = {}  # base frame
            self._frustum_info: dict[str, CameraFrameInfo] = {}
            self._target = scene.add_icosphere("/target", radius=0.02, color=(230, 30, 30), visible=False)
            self._object = scene.add_cylinder(
                "/target/object",
                radius=OBJECT_RADIUS_M,
                height=OBJECT_HEIGHT_M,
                color=(255, 140, 40),
                opacity=0.45,
                visible=False,
            )
            self._pick = scene.add_icosphere("/pick", radius=0.015, color=(255, 220, 0), visible=False)
            self._path: Any = None  # the planned base path, redrawn as the plan changes
            self._cloud: Any = None  # the dense depth's point cloud, when the depth estimator makes one
            self._state: RobotStateMessage | None = None
            self._plan: PlanInfo | None = None
            self._frame: FramePacket | None = None
            self._frame_seen: dict[str, float] = {}  # monotonic time each camera's image was last drawn
            self._notified: set[tuple] = set()
            self._cond = threading.Condition()
            self._pending: dict[str, Any] = {}
            self._notes: deque[tuple[str, Any]] = deque(maxlen=100)
            self._add_frustums()
            self.server.on_client_connect(self._on_connect)
            self.server.on_client_disconnect(self._on_disconnect)
            scene.on_click()(self._on_scene_click)
            self._unsubscribe = runtime.subscribe(self._listen)
            self._pending["plan"] = runtime.plan()
            self._worker = threading.Thread(target=self._work, name="viewer", daemon=True)
            self._worker.start()
            self.proxy = ViewerProxy(
                self.server.get_port(),
                self.tickets,
                VIEW_PATH,
                max_message_bytes=settings.app.max_websocket_message_bytes,
            )
            self.proxy.install(app)
        except BaseException:
            stop_viser_server(self.server)
            raise

    # -- the extra's interface ---------------------------------------------------------------

    @property
    def port(self) -> int:
        return self.server.get_port()

    def describe(self) -> dict:
        return {"viewer_port": self.port, "path": VIEW_PATH}

    def close(self) -> None:
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._unsubscribe()
        with self._cond:
            self._cond.notify_all()
        self._worker.join(timeout=3.0)
        try:
            self.proxy.uninstall(self.app)
        finally:
            stop_viser_server(self.server)

    def joint_configuration(self) -> dict[str, float]:
        """The joint angles the robot model is drawn with now."""
        return dict(zip(self._names, (float(v) for v in self._cfg), strict=True))

    def base_pose(self) -> tuple[float, float, float]:
        """The model's base pose in the odometry frame: x, y, yaw."""
        x, y = (float(v) for v in self._base.position[:2])
        w, _, _, z = (float(v) for v in self._base.wxyz)
        return x, y, 2.0 * math.atan2(z, w)

    # -- feeds: the runtime's listeners hand over, the worker draws ---------------------------

    def _listen(self, topic: str, message: Any) -> None:
        with self._cond:
            if topic in ("state", "frame", "plan", "cloud"):
                self._pending[topic] = message  # only the newest counts
            elif topic in ("record", "fault"):
                self._notes.append((topic, message))
            else:
                return
            self._cond.notify()

    def _work(self) -> None:
        try:
            self._load_ghost()
        except Exception:
            log.exception("the reach preview's model could not be loaded")
        next_refresh = 0.0
        while True:
            with self._cond:
                if not (self._closed or self._pending or self._notes):
                    self._cond.wait(timeout=PLAN_REFRESH_S)
                if self._closed:
                    return
                pending, self._pending = self._pending, {}
                notes = list(self._notes)
                self._notes.clear()
            if time.monotonic() > next_refresh:
                next_refresh = time.monotonic() + PLAN_REFRESH_S
                if "plan" not in pending and self.runtime.machine is not None:
                    pending["plan"] = self._guarded_plan()  # the machine does not publish every change
            for topic in ("state", "plan", "frame", "cloud"):  # the plan's target needs the base pose
                if topic in pending:
                    self._guard(getattr(self, f"_show_{topic}"), pending[topic])
            for topic, message in notes:
                self._guard(self._notify_about, topic, message)

    def _guarded_plan(self) -> PlanInfo | None:
        try:
            return self.runtime.plan()
        except Exception:  # the robot is not answering: the fault says so
            return None

    def _guard(self, call: Callable[..., None], *args: Any) -> None:
        try:
            call(*args)
        except Exception:  # drawing must not stop the view
            log.exception("viewer: %s failed", getattr(call, "__name__", call))

    def _load_ghost(self) -> None:
        from viser.extras import ViserUrdf

        ghost = ViserUrdf(self.server, URDF_PATH, root_node_name="/preview", mesh_color_override=GHOST_RGBA)
        self.ghost = ghost
        if self._plan is not None:
            self._show_preview(self._plan)

    def _show_state(self, state: RobotStateMessage) -> None:
        self._state = state
        joints = state.joints_rad
        cfg = np.array([joints.get(name, self._cfg[i]) for i, name in enumerate(self._names)], dtype=float)
        T = base_pose_matrix(state)
        with self.server.atomic():
            self.robot.update_cfg(cfg)
            self._cfg = cfg
            self._base.position = T[:3, 3]
            self._base.wxyz = wxyz_of(T)
            self._place_ghost(T)
            now = time.monotonic()
            for camera in CAMERAS:
                streaming = camera == state.camera and now - self._frame_seen.get(camera, -1e9) < 1.0
                if not streaming:
                    self._place_frustum(camera, self._camera_fk(camera, joints))

    def _place_ghost(self, T_odom_base: np.ndarray) -> None:
        T = T_odom_base @ self._ghost_offset
        self._ghost_base.position = T[:3, 3]
        self._ghost_base.wxyz = wxyz_of(T)

    def _camera_fk(self, camera: str, joints: dict[str, float]) -> np.ndarray:
        from backend.kinematics.cameras import T_base_camera

        return np.asarray(T_base_camera(self._model, camera, joints), dtype=float)

    def _add_frustums(self) -> None:
        cam = self.settings.camera
        fov = math.radians(cam.vfov_deg)
        for i, camera in enumerate(CAMERAS):
            self._frustums[camera] = self.server.scene.add_camera_frustum(
                f"/robot/camera_{camera}",
                fov=fov,
                aspect=cam.width_px / cam.height_px,
                scale=FRUSTUM_SCALE,
                color=(40, 120, 220) if i == 0 else (40, 170, 90),
                thickness=0.004,
            )
            self._place_frustum(camera, self._camera_fk(camera, {}))

    def _place_frustum(self, camera: str, T_base_camera: np.ndarray) -> None:
        frustum = self._frustums[camera]
        frustum.position = T_base_camera[:3, 3]
        frustum.wxyz = wxyz_of(T_base_camera)
        self._frustum_T[camera] = T_base_camera

    def _show_frame(self, packet: FramePacket) -> None:
        self._frame = packet
        if not self.server.get_clients():  # nobody is looking: it is drawn when someone connects
            return
        info = packet.info
        camera = info.camera
        if camera not in self._frustums:
            return
        picture = annotate(packet)
        frustum = self._frustums[camera]
        with self.server.atomic():
            frustum.fov = vertical_fov(info)
            frustum.aspect = info.width_px / info.height_px
            frustum.image = picture
            self._place_frustum(camera, np.asarray(info.T_base_camera, dtype=float))
        self._frustum_info[camera] = info
        self._frame_seen[camera] = time.monotonic()
        for panel in self._panel_list():
            panel.show_image(camera, picture, info)

    def _show_plan(self, plan: PlanInfo | None) -> None:
        if plan is None:
            return
        was_pending = self._plan is not None and self._plan.preview_pending
        self._plan = plan
        if plan.target_base_m is not None:
            point = apply(base_pose_matrix(self._state), np.asarray(plan.target_base_m, dtype=float))
            self._target.position = point
            self._target.visible = True
            self._object.visible = True
        else:
            self._target.visible = False
            self._object.visible = False
        self._show_preview(plan)
        self._show_path(plan)
        text = phase_markdown(plan)
        for panel in self._panel_list():
            panel.show_plan(text)
        if plan.preview_pending and not was_pending:
            self._broadcast(
                "Reach preview", "The translucent arm shows the grasp posture: approve or reject.", "yellow"
            )

    def _show_path(self, plan: PlanInfo) -> None:
        """The base's planned path (base frame at the plan's time) as a line on the floor, in odometry."""
        if self._path is not None:
            self._path.remove()
            self._path = None
        if len(plan.base_path_base_m) < 2:
            return
        T = base_pose_matrix(self._state)
        points = np.array([apply(T, np.array([x, y, PATH_HEIGHT_M])) for x, y in plan.base_path_base_m])
        segments = np.stack([points[:-1], points[1:]], axis=1)
        self._path = self.server.scene.add_line_segments(
            "/plan/base_path", points=segments, colors=PATH_RGB, thickness=PATH_THICKNESS_M
        )

    def _show_cloud(self, cloud: DepthCloud) -> None:
        if self._cloud is not None:
            self._cloud.remove()
        self._cloud = self.server.scene.add_point_cloud(
            f"/depth/{cloud.camera}", points=cloud.points_odom_m, colors=cloud.colors_rgb, point_size=CLOUD_POINT_M
        )

    def _show_preview(self, plan: PlanInfo) -> None:
        ghost = self.ghost
        if ghost is None:
            return
        joints = plan.preview.grasp.joints_rad if plan.preview is not None else {}
        if plan.preview_pending and joints:
            current = self.joint_configuration()
            ghost.update_cfg(np.array([joints.get(n, current[n]) for n in self._names], dtype=float))
            self._ghost_offset = planar_transform(*(float(joints.get(n, 0.0)) for n in BASE_JOINTS))
            self._place_ghost(base_pose_matrix(self._state))
            self._ghost_base.visible = True
        else:
            self._ghost_base.visible = False

    def _notify_about(self, topic: str, message: Any) -> None:
        if topic == "fault":
            if message is None:
                self._broadcast("Robot answering again", "The state feed is back.", "green")
            else:
                self._broadcast("Robot fault", str(message), "red")
            return
        if isinstance(message, PhaseRecord) and message.outcome is not None:
            key = ("phase", message.session_id, message.seq)
            if key in self._notified:
                return
            self._notified.add(key)
            body = message.outcome.value
            if message.cause is not None:
                body += f" ({message.cause.value})"
            if message.message:
                body += f": {message.message}"
            color = {"succeeded": "green", "failed": "red"}.get(message.outcome.value, "gray")
            self._broadcast(f"{message.phase.value} {message.outcome.value}", body, color)
        elif isinstance(message, SessionRecord) and message.status != SessionStatus.RUNNING:
            key = ("session", message.id, message.status.value)
            if key in self._notified:
                return
            self._notified.add(key)
            body = message.message or message.status.value
            if message.cause is not None:
                body = f"{message.cause.value}: {body}"
            color = "green" if message.status == SessionStatus.SUCCEEDED else "red"
            self._broadcast(f"Session {message.status.value}", body, color)

    def _broadcast(self, title: str, body: str, color: str) -> None:
        for panel in self._panel_list():
            panel.notify(title, body, color)

    # -- clients ---------------------------------------------------------------------------------

    def _panel_list(self) -> list[_Panel]:
        connected = self.server.get_clients()  # a browser that has just gone may still have its panel
        with self._panels_lock:
            return [p for client_id, p in self._panels.items() if client_id in connected and p.ready]

    def panel(self, client_id: int) -> _Panel | None:
        with self._panels_lock:
            panel = self._panels.get(client_id)
        return panel if panel is not None and panel.ready else None

    def _admit(self, client_id: int, ticket: str | None) -> bool:
        """The gate's question, in viser's loop: a ticket minted by the proxy, unused, for a live login."""
        session_token = self.tickets.redeem(ticket)
        if session_token is None or self.desk.peek(session_token) is None:
            return False
        with self._panels_lock:
            self._sessions[client_id] = session_token
        return True

    def _forget(self, client_id: int) -> None:
        with self._panels_lock:
            self._sessions.pop(client_id, None)

    def session_of(self, client_id: int) -> str | None:
        """The session a connected browser's socket was let in with (its panel's authority)."""
        with self._panels_lock:
            return self._sessions.get(client_id)

    def _on_connect(self, client: Any) -> None:
        session_token = self.session_of(client.client_id)
        if session_token is None:  # closed at the gate: a message it sent first must not build a panel
            return
        panel = _Panel(self, client, session_token)
        panel.show_plan(phase_markdown(self._plan))
        if self._frame is not None and "frame" not in self._pending:
            self._listen("frame", self._frame)  # the latest picture, even if nobody was watching when it came

    async def _on_disconnect(self, client: Any) -> None:  # in viser's loop: it runs even while viser stops
        with self._panels_lock:
            self._panels.pop(client.client_id, None)

    @property
    def desk(self) -> ControlDesk:
        return self.app.state.desk

    # -- picking -----------------------------------------------------------------------------------

    def _on_scene_click(self, event: Any) -> None:
        panel = self.panel(event.client_id)
        if panel is None or not panel.pick_by_click.value:
            return
        origin = np.asarray(event.ray_origin, dtype=float)
        direction = np.asarray(event.ray_direction, dtype=float)
        panel.run("pick target", "control", lambda: self.pick_from_ray(origin, direction))

    def pick_from_ray(self, origin: np.ndarray, direction: np.ndarray) -> str:
        """Pick the target under a click: a camera image's pixel, else the support plane's point."""
        T_odom_base = base_pose_matrix(self._state)
        hits: list[tuple[float, str, Any]] = []
        for camera, info in list(self._frustum_info.items()):
            T_world_camera = T_odom_base @ self._frustum_T[camera]
            hit = pixel_on_frustum(T_world_camera, info, vertical_fov(info), origin, direction)
            if hit is not None:
                hits.append((hit[0], camera, hit[1]))
        plan = self._plan
        height = plan.target_base_m[2] if plan is not None and plan.target_base_m else DEFAULT_SUPPORT_HEIGHT_M
        on_plane = ray_meets_height(origin, direction, height)
        if on_plane is not None:
            hits.append((on_plane[0], "plane", on_plane[1]))
        if not hits:
            raise ViewerCommandError("the click's ray meets neither a camera image nor the support plane")
        _, what, where = min(hits, key=lambda h: h[0])
        if what == "plane":
            point_base = apply(invert(T_odom_base), where)
            result = self.runtime.set_target_point(tuple(float(v) for v in point_base))
            label = f"point on the {height:.2f} m plane"
        else:
            command = TargetPixelCommand(camera=what, u_px=where[0], v_px=where[1])
            result = self.runtime.set_target_pixel(command.camera, (command.u_px, command.v_px))
            label = f"{what} camera pixel ({where[0]:.0f}, {where[1]:.0f})"
        self._mark_pick(result)
        return f"{label} → {_fmt(result)} m (base frame)"

    def _mark_pick(self, point_base: list[float]) -> None:
        self._pick.position = apply(base_pose_matrix(self._state), np.asarray(point_base, dtype=float))
        self._pick.visible = True
        self._listen("plan", self.runtime.plan())


class ViewerCommandError(PepperGraspError):
    """A command from the 3D view that cannot be carried out now (the message says why)."""


def _said(action: Callable[[], Any], message: str) -> Callable[[], str]:
    """The action, then a line for the operator's notification."""

    def run() -> str:
        action()
        return message

    return run


def _fmt(values: Any) -> str:
    return "(" + ", ".join(f"{float(v):.2f}" for v in values) + ")"


class _Panel:
    """One browser's controls, acting with the session its socket was let in with, and its notifications."""

    def __init__(self, viewer: Viewer, client: Any, session_token: str) -> None:
        import viser

        self.viewer = viewer
        self.client = client
        self.runtime = viewer.runtime
        self._last_error: tuple[str, float] = ("", 0.0)
        self._controls: list[Any] = []
        self._session = session_token  # fixed for the socket's life: nothing can change whose panel this is
        self.ready = False  # the worker draws on it once it is built
        with viewer._panels_lock:
            viewer._panels[client.client_id] = self
        Icon = viser.Icon
        gui = client.gui
        self.who = gui.add_markdown("")

        def button(label: str, need: str, action: Callable[[], Any], **kwargs: Any) -> Any:
            handle = gui.add_button(label, disabled=True, **kwargs)
            handle.on_click(lambda _event: self.run(label, need, action))
            self._controls.append(handle)
            return handle

        self.estop = button("E-STOP", "login", self._estop, color="red", icon=Icon.HAND_STOP)
        release = _said(self.runtime.release_stop, "the robot may move again")
        button("release stop", "control", release, icon=Icon.LOCK_OPEN)
        button("take control", "login", self._take_control, icon=Icon.KEY)

        with gui.add_folder("Session"):
            self.phases = gui.add_markdown(phase_markdown(None))
            button("start step-through session", "control", self._start_step, icon=Icon.PLAYER_PLAY)
            button("run next phase", "control", lambda: self._ran(self.runtime.run_phase(None)))
            button("retry last phase", "control", self._retry, icon=Icon.REFRESH)
            approve = _said(lambda: self.runtime.approve(True), "the reach goes ahead")
            button("approve preview", "control", approve, color="green", icon=Icon.CHECK)
            button("reject preview", "control", _said(lambda: self.runtime.approve(False), "rejected"), icon=Icon.X)
            button("run autonomously", "control", self._autonomous, icon=Icon.PLAYER_TRACK_NEXT)
            button("pause", "control", _said(self.runtime.pause, "paused"), icon=Icon.PLAYER_PAUSE)
            button("resume", "control", _said(self.runtime.resume_session, "resumed"), icon=Icon.PLAYER_PLAY)

        with gui.add_folder("Target"):
            self.image = gui.add_image(np.zeros((24, 32, 3), dtype=np.uint8), label="camera (no frame yet)")
            self.pick_by_click = gui.add_checkbox(
                "pick by clicking the 3D view",
                False,
                disabled=True,
                hint="A click on a camera image or the table picks the target",
            )
            self._controls.append(self.pick_by_click)
            self.pick_camera = gui.add_dropdown("camera", CAMERAS, initial_value=self.runtime.camera or "top")
            self.pick_u = gui.add_number("u (px)", 160.0, min=0.0, max=4096.0, step=1.0)
            self.pick_v = gui.add_number("v (px)", 120.0, min=0.0, max=4096.0, step=1.0)
            button("pick pixel", "control", self._pick_pixel, icon=Icon.TARGET)

        with gui.add_folder("Teleop"):
            self.jog_speed = gui.add_slider("jog speed (m/s)", 0.05, 0.3, 0.01, 0.15)
            for label, (vx, vy, wz), icon in (
                ("forward", (1, 0, 0), Icon.ARROW_UP),
                ("back", (-1, 0, 0), Icon.ARROW_DOWN),
                ("left", (0, 1, 0), Icon.ARROW_LEFT),
                ("right", (0, -1, 0), Icon.ARROW_RIGHT),
                ("turn left", (0, 0, 1), Icon.ROTATE_2),
                ("turn right", (0, 0, -1), Icon.ROTATE_CLOCKWISE),
            ):
                handle = gui.add_button(label, disabled=True, icon=icon, hint="Hold to keep moving")
                handle.on_hold(self._jogger(label, vx, vy, wz), callback_hz=JOG_HOLD_HZ)
                self._controls.append(handle)
            state = viewer._state
            joints = state.joints_rad if state is not None else {}
            self.head_yaw = gui.add_slider("head yaw (rad)", -2.08, 2.08, 0.01, round(joints.get("HeadYaw", 0.0), 2))
            self.head_pitch = gui.add_slider(
                "head pitch (rad)", -0.70, 0.63, 0.01, round(joints.get("HeadPitch", 0.0), 2)
            )
            for slider in (self.head_yaw, self.head_pitch):
                slider.disabled = True
                slider.on_update(lambda event: self._head(event))
                self._controls.append(slider)
            for side in ("right", "left"):
                for action in ("open", "close"):
                    button(f"{side} hand {action}", "control", self._hand(side, action), icon=Icon.HAND_GRAB)

        self._show_login()
        self.ready = True

    # -- authority -----------------------------------------------------------------------------

    def session_token(self) -> str:
        """The session this browser's socket was authenticated with at its upgrade."""
        return self._session

    def authorize(self, need: str) -> Any:
        """Asked again for every command: a logout or an expired login refuses it."""
        desk = self.viewer.desk
        return desk.who(self._session) if need == "login" else desk.require_control(self._session)

    def run(self, label: str, need: str, action: Callable[[], Any]) -> Any:
        """One command from this browser: checked with the control desk, then carried out; failures notified."""
        try:
            self.authorize(need)
            result = action()
        except (PepperGraspError, ValueError) as error:
            self.error(label, error)
            return None
        except Exception as error:  # a command's bug must reach the operator, not vanish in viser's pool
            log.exception("viewer command %s failed", label)
            self.error(label, error)
            return None
        if isinstance(result, str):
            self.notify(label, result, "blue", auto_close_s=4.0)
        return result

    def _show_login(self) -> None:
        operator = self.viewer.desk.peek(self._session)
        if operator is None:  # ended in the instant since the upgrade: the proxy closes this socket
            self._enable(False)
            self.who.content = LOGIN_ENDED
            return
        self._show_who(operator)
        self._enable(True)

    def _show_who(self, operator: Any) -> None:
        holder = self.viewer.desk.controller()
        if holder is not None and holder.session_token == operator.session_token:
            self.who.content = f"Logged in as **{operator.name}**; you control the robot."
        elif holder is None:
            self.who.content = f"Logged in as **{operator.name}**; nobody controls the robot: take control."
        else:
            self.who.content = f"Logged in as **{operator.name}**; **{holder.name}** controls the robot."

    def _enable(self, enabled: bool) -> None:
        for handle in self._controls:
            handle.disabled = not enabled

    def notify(self, title: str, body: str, color: str, auto_close_s: float | None = 6.0) -> None:
        try:
            self.client.add_notification(title, body, color=color, auto_close_seconds=auto_close_s)
        except Exception:  # the browser went away
            pass

    def error(self, label: str, error: Exception) -> None:
        text = f"{error}" or type(error).__name__
        now = time.monotonic()
        if self._last_error[0] == text and now - self._last_error[1] < ERROR_REPEAT_S:
            return
        self._last_error = (text, now)
        self.notify(f"{label}: refused", text, "red", auto_close_s=8.0)

    # -- what the panel shows -------------------------------------------------------------------

    def show_plan(self, text: str) -> None:
        self.phases.content = text

    def show_image(self, camera: str, picture: np.ndarray, info: CameraFrameInfo) -> None:
        self.image.image = picture
        self.image.label = f"{camera} camera, {info.width_px}x{info.height_px} (u right, v down)"

    # -- commands --------------------------------------------------------------------------------

    def _estop(self) -> str:
        latency = self.runtime.estop()
        return f"stopped in {latency * 1000:.0f} ms"

    def _take_control(self) -> str:
        operator = self.viewer.desk.take(self._session)
        self._show_who(operator)
        return f"{operator.name} controls the robot"

    def _start_step(self) -> str:
        session = self.runtime.start_session(RunMode.STEP)
        return f"session {session.id} started: run its phases one by one"

    def _ran(self, phase: Any) -> str:
        return f"running {phase.value}"

    def _retry(self) -> str:
        plan = self.runtime.plan()
        if not plan.phases:
            raise ViewerCommandError("no phase has run yet in this session")
        return self._ran(self.runtime.run_phase(plan.phases[-1].phase))

    def _autonomous(self) -> str:
        machine = self.runtime.machine
        if machine is None or machine.finished:
            session = self.runtime.start_session(RunMode.AUTONOMOUS)
            return f"session {session.id} runs by itself"
        self.runtime.continue_autonomously()
        return "the session goes on by itself"

    def _pick_pixel(self) -> str:
        command = TargetPixelCommand(camera=self.pick_camera.value, u_px=self.pick_u.value, v_px=self.pick_v.value)
        point = self.runtime.set_target_pixel(command.camera, (command.u_px, command.v_px))
        self.viewer._mark_pick(point)
        return f"{command.camera} pixel ({command.u_px:.0f}, {command.v_px:.0f}) → {_fmt(point)} m (base frame)"

    def _jogger(self, label: str, vx: float, vy: float, wz: float) -> Callable[[Any], None]:
        def jog(_event: Any) -> None:
            speed = float(self.jog_speed.value)
            yaw_rate = speed / 0.3 * self.viewer.settings.app.max_jog_yaw_rate_rad_s

            def send() -> dict:
                command = BaseJogCommand(vx_mps=vx * speed, vy_mps=vy * speed, wz_rad_s=wz * yaw_rate)
                return self.runtime.jog(command.vx_mps, command.vy_mps, command.wz_rad_s)

            self.run(label, "control", send)

        return jog

    def _head(self, event: Any) -> None:
        if event.client is None:  # set from here, not by the operator
            return

        def send() -> dict:
            command = HeadCommand(yaw_rad=self.head_yaw.value, pitch_rad=self.head_pitch.value, duration_s=HEAD_MOVE_S)
            return self.runtime.head(command.yaw_rad, command.pitch_rad, command.duration_s)

        self.run("head", "control", send)

    def _hand(self, side: str, action: str) -> Callable[[], str]:
        def move() -> str:
            command = HandAction(side=side, action=action)  # type: ignore[arg-type]
            sent = self.runtime.hand(command.side, command.action)
            return f"{side} hand {action}: opening {sent['opening']:.2f}"

        return move


def start_viewer(app: Any, runtime: AppRuntime, settings: Settings) -> Viewer | None:
    """The 3D view, or None (logged as an error) when viser's server cannot be gated: an ungated viewer
    would show the robot to, and take commands from, anything on this machine."""
    try:
        return Viewer(app, runtime, settings)
    except ViewerGateError as error:
        log.error("the 3D view is not served: %s", error)
        return None
