"""The 3D view's scene: the robot, its cameras, the target, the path, the depth cloud and the preview ghost,
kept in step with the runtime's feeds; one panel per browser (`panel.py`)."""

from __future__ import annotations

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
    CameraFrameInfo,
    PlanInfo,
    RobotStateMessage,
    TargetPixelCommand,
)
from backend.app.viewer.geometry import (
    base_pose_matrix,
    pixel_on_frustum,
    ray_meets_height,
    vertical_fov,
    wxyz_of,
)
from backend.app.viewer.layout import (
    CAMERAS,
    CLOUD_POINT_M,
    COM_BALANCED_RGB,
    COM_MARK_RADIUS_M,
    COM_UNBALANCED_RGB,
    DEFAULT_SUPPORT_HEIGHT_M,
    FRUSTUM_SCALE,
    GHOST_RGBA,
    MAP_OBJECT_RGB,
    MAP_OBSTACLE_HEIGHT_M,
    MAP_OBSTACLE_POINT_M,
    MAP_OBSTACLE_POST_POINTS,
    MAP_OBSTACLE_RGB,
    MAP_SURFACE_RGB,
    MAP_SURFACE_THICKNESS_M,
    MAP_TARGET_RGB,
    OBJECT_HEIGHT_M,
    OBJECT_RADIUS_M,
    PATH_HEIGHT_M,
    PATH_RGB,
    PATH_THICKNESS_M,
    PLAN_REFRESH_S,
    REMOTE_POLL_S,
    STILL_BASE_M,
    STILL_JOINT_RAD,
    SUPPORT_RGB,
    VIEW_PATH,
)
from backend.app.viewer.panel import _Panel
from backend.app.viewer.pictures import annotate, fmt_point, phase_markdown
from backend.app.viewer.viser_gate import install_ticket_gate, start_viser_server, stop_viser_server
from backend.app.viewer_proxy import TicketBook, ViewerProxy
from backend.config import Settings
from backend.errors import ViewerCommandError, ViewerGateError
from backend.geometry.transforms import apply, invert, planar_transform
from backend.kinematics.balance import shrunk_polygon
from backend.mapping.world_map import MapSnapshot
from backend.pepper import BASE_JOINTS, URDF_PATH
from backend.perception.depth_cloud import DepthCloud
from backend.planner.records import PhaseRecord, SessionRecord, SessionStatus

log = logging.getLogger(__name__)


class Viewer:
    def __init__(self, app: Any, runtime: AppRuntime, settings: Settings, directory: Any | None = None) -> None:
        from viser.extras import ViserUrdf

        from backend.kinematics.urdf_model import load_urdf

        self.app = app
        self.runtime = runtime
        self.settings = settings
        # The robots the router joins (backend/fleet/directory.py), when this app joins one: the scene can show
        # one of them instead of this app's own (`shown`), watch-only but for the e-stop.
        self.directory = directory
        self.shown: str | None = None
        self._remote_frames: dict[str, float] = {}  # capture time of the last frame drawn, per camera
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
            self._shown_T: np.ndarray | None = None  # the base pose drawn last
            self._model = load_urdf(URDF_PATH)  # the cameras' poses when they are not streaming
            self._ghost_base = scene.add_frame("/preview", show_axes=False, visible=False)
            self.ghost: Any = None  # the preview's Pepper, loaded by the worker
            self._ghost_offset = np.eye(4)  # the preview's base motion (a whole-body reach moves the base)
            self._support: Any = None  # the preview's margin triangle, drawn for the margin it was planned with
            self._com = scene.add_icosphere(
                "/preview/com", radius=COM_MARK_RADIUS_M, color=COM_BALANCED_RGB, visible=False
            )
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
            self._map_nodes: list[Any] = []  # the world map's drawing (top-level nodes), redrawn with each snapshot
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
            self._pending["map"] = runtime.world_map()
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
            if topic in ("state", "frame", "plan", "cloud", "map"):
                if self.shown is not None:
                    return  # another robot is on show: this app's feeds wait until it is picked again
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
                    self._cond.wait(timeout=PLAN_REFRESH_S if self.shown is None else REMOTE_POLL_S)
                if self._closed:
                    return
                pending, self._pending = self._pending, {}
                notes = list(self._notes)
                self._notes.clear()
            if self.shown is not None:
                self._guard(self._pull_remote, pending)
            if time.monotonic() > next_refresh:
                next_refresh = time.monotonic() + PLAN_REFRESH_S
                self._guard(self._refresh_robot_choices)
                if "plan" not in pending and self.runtime.machine is not None and self.shown is None:
                    pending["plan"] = self._guarded_plan()  # the machine does not publish every change
            for topic in ("state", "plan", "frame", "cloud", "map"):  # the plan's target needs the base pose
                if topic in pending:
                    self._guard(getattr(self, f"_show_{topic}"), pending[topic])
            for topic, message in notes:
                self._guard(self._notify_about, topic, message)

    # -- another robot, through the router -----------------------------------------------------

    @property
    def own_robot(self) -> str:
        return self.settings.app.robot_id

    def robot_choices(self) -> list[str]:
        """This app's robot first, then the others the router joins."""
        others = [r.robot_id for r in self.directory.robots()] if self.directory is not None else []
        return [self.own_robot, *(r for r in others if r != self.own_robot)]

    def show_robot(self, robot_id: str, by: str) -> None:
        """Draw `robot_id` (this app's own, or one the router joins) for every browser of the 3D view."""
        if robot_id not in self.robot_choices():
            raise ViewerCommandError(f"no robot {robot_id!r} here or on the router")
        with self._cond:
            self.shown = None if robot_id == self.own_robot else robot_id
            self._remote_frames.clear()
            self._pending.clear()
            if self.shown is None:
                self._pending["plan"] = self._guarded_plan()
                self._pending["map"] = self.runtime.world_map()
            self._cond.notify()
        for panel in self.panels():
            panel.show_robot(robot_id, by)

    def _pull_remote(self, pending: dict[str, Any]) -> None:
        """The shown robot's newest state, frame, plan and map, as its bus keys last carried them."""
        from backend.errors import BusCommandError

        robot, directory = self.shown, self.directory
        if robot is None or directory is None:
            return
        try:
            state = directory.state(robot)
        except BusCommandError:
            return
        pending["state"] = state
        try:
            frame = directory.frame(robot, state.camera)
            if self._remote_frames.get(frame.info.camera) != frame.info.capture_time_s:
                self._remote_frames[frame.info.camera] = frame.info.capture_time_s
                pending["frame"] = FramePacket(info=frame.info, jpeg=frame.jpeg)
        except BusCommandError:
            pass
        for topic, model in (("plan", PlanInfo), ("map", MapSnapshot)):
            try:
                pending[topic] = model.model_validate(directory.latest(robot, topic))
            except (BusCommandError, ValueError):
                pass

    def _refresh_robot_choices(self) -> None:
        choices = self.robot_choices()
        for panel in self.panels():
            panel.offer_robots(choices)

    def panels(self) -> list[_Panel]:
        with self._panels_lock:
            return [p for p in self._panels.values() if p.ready]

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
        if (
            self._shown_T is not None
            and np.abs(cfg - self._cfg).max(initial=0.0) < STILL_JOINT_RAD
            and np.abs(T - self._shown_T).max() < STILL_BASE_M
        ):
            return  # standing still: re-posing every link at each state is wasted work, 15 times a second
        self._shown_T = T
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

    def _show_map(self, snapshot: MapSnapshot) -> None:
        """The world map, in the odometry frame the scene is drawn in; a click on an object makes it the target."""
        for node in self._map_nodes:
            node.remove()
        scene = self.server.scene
        nodes: list[Any] = []
        for obj in snapshot.objects:
            x, y, z = obj.point_odom_m
            path = f"/map/objects/{obj.object_id}"
            colour = MAP_TARGET_RGB if obj.is_target else MAP_OBJECT_RGB
            marker = scene.add_cylinder(
                path, radius=OBJECT_RADIUS_M, height=OBJECT_HEIGHT_M, color=colour, position=(x, y, z)
            )
            marker.on_click(self._map_clicked(obj.object_id))
            nodes.append(marker)
            # Children of the marker: they go when it is removed.
            sigma_m = max(2.0 * obj.uncertainty_m, 0.01)
            scene.add_icosphere(f"{path}/sigma", radius=sigma_m, color=colour, opacity=0.2)
            scene.add_label(f"{path}/label", f"{obj.label} #{obj.object_id}", position=(0, 0, 0.14))
        surface = snapshot.surface
        if surface is not None and surface.seen_min_xy_m is not None and surface.seen_max_xy_m is not None:
            (x0, y0), (x1, y1) = surface.seen_min_xy_m, surface.seen_max_xy_m
            size = (max(x1 - x0, 0.05), max(y1 - y0, 0.05), MAP_SURFACE_THICKNESS_M)
            centre = ((x0 + x1) / 2, (y0 + y1) / 2, surface.height_m - MAP_SURFACE_THICKNESS_M / 2)
            nodes.append(
                scene.add_box("/map/surface", color=MAP_SURFACE_RGB, dimensions=size, position=centre, opacity=0.6)
            )
        if snapshot.obstacles:
            # One cloud for them all (the lasers map hundreds): a short post of points at each.
            floor = np.array([o.point_odom_m for o in snapshot.obstacles], dtype=float)
            heights = np.linspace(0.0, MAP_OBSTACLE_HEIGHT_M, MAP_OBSTACLE_POST_POINTS)
            posts = np.column_stack([np.repeat(floor, len(heights), axis=0), np.tile(heights, len(floor))])
            colours = np.tile(np.array(MAP_OBSTACLE_RGB, dtype=np.uint8), (len(posts), 1))
            nodes.append(
                scene.add_point_cloud(
                    "/map/obstacles", points=posts.astype(np.float32), colors=colours, point_size=MAP_OBSTACLE_POINT_M
                )
            )
        self._map_nodes = nodes

    def _map_clicked(self, object_id: int) -> Callable[[Any], None]:
        def clicked(event: Any) -> None:
            panel = self.panel(event.client_id)
            if panel is not None:
                panel.run("pick target", "control", lambda: self.pick_mapped(object_id))

        return clicked

    def pick_mapped(self, object_id: int) -> str:
        """Make a mapped object the target."""
        result = self.runtime.set_target_mapped(object_id)
        self._mark_pick(result)
        return f"mapped object #{object_id} → {fmt_point(result)} m (base frame)"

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
            self._show_balance(plan.preview)
            self._ghost_base.visible = True
        else:
            self._ghost_base.visible = False

    def _show_balance(self, preview) -> None:
        """The grasp posture's centre of mass on the floor, under the ghost, inside the triangle it must keep
        to (the wheels' support shrunk by the balance margin)."""
        com, required = preview.grasp.com_base_m, preview.com_margin_required_m
        if self._support is not None:
            self._support.remove()
            self._support = None
        if com is None:
            self._com.visible = False
            return
        balanced = required is None or (preview.grasp.com_margin_m or 0.0) >= required - 1e-3
        self._com.position = (com[0], com[1], PATH_HEIGHT_M)
        self._com.color = COM_BALANCED_RGB if balanced else COM_UNBALANCED_RGB
        self._com.visible = True
        corners = np.array([(x, y, PATH_HEIGHT_M) for x, y in shrunk_polygon(required or 0.0)])
        segments = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
        self._support = self.server.scene.add_line_segments(
            "/preview/support", points=segments, colors=SUPPORT_RGB, thickness=PATH_THICKNESS_M
        )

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
        return f"{label} → {fmt_point(result)} m (base frame)"

    def _mark_pick(self, point_base: list[float]) -> None:
        self._pick.position = apply(base_pose_matrix(self._state), np.asarray(point_base, dtype=float))
        self._pick.visible = True
        self._listen("plan", self.runtime.plan())


def start_viewer(app: Any, runtime: AppRuntime, settings: Settings) -> Viewer | None:
    """The 3D view, or None (logged as an error) when viser's server cannot be gated: an ungated viewer
    would show the robot to, and take commands from, anything on this machine."""
    try:
        extras = getattr(getattr(app, "state", None), "extras", ())
        bus = next((e for e in extras if type(e).__name__ == "StateBus"), None)
        return Viewer(app, runtime, settings, getattr(bus, "directory", None))
    except ViewerGateError as error:
        log.error("the 3D view is not served: %s", error)
        return None
