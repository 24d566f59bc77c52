"""One browser's 3D scene: the robot that browser shows, drawn into its own `client.scene` from that robot's
feed (feeds.py). Nothing here is shared with another browser: what one shows, and where it picked, is its own.

Only the 3D view's worker thread draws here (scene.py), so no drawing races another."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.app.live.feed import Topic
from backend.app.schemas import CameraFrameInfo, PlanInfo, RobotStateMessage
from backend.app.viewer.feeds import Picture, RobotFeed
from backend.app.viewer.geometry import base_pose_matrix, pixel_on_frustum, ray_meets_height, vertical_fov, wxyz_of
from backend.app.viewer.layout import (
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
    STILL_BASE_M,
    STILL_JOINT_RAD,
    SUPPORT_RGB,
)
from backend.config import CameraSettings
from backend.geometry.transforms import apply, planar_transform
from backend.kinematics.balance import shrunk_polygon
from backend.mapping.world_map import MapSnapshot
from backend.pepper import BASE_JOINTS, CAMERAS, URDF_PATH
from backend.perception.depth_cloud import DepthCloud
from backend.util.markup import add_label

MapClick = Callable[[int, int], None]  # (viser's client id, the mapped object's id)


@dataclass(frozen=True)
class SceneAssets:
    """Loaded once for every browser's scene: Pepper's meshes, its kinematics (the cameras' poses when they
    are not streaming), the cameras' default shape."""

    urdf: Any  # yourdfpy.URDF with its visual meshes
    model: Any  # backend.kinematics RobotModel
    camera: CameraSettings

    @classmethod
    def load(cls, camera: CameraSettings) -> SceneAssets:
        from functools import partial

        import yourdfpy

        from backend.kinematics.urdf_model import load_urdf

        urdf = yourdfpy.URDF.load(
            URDF_PATH,
            build_scene_graph=True,
            load_meshes=True,
            filename_handler=partial(yourdfpy.filename_handler_magic, dir=URDF_PATH.parent),
        )
        return cls(urdf, load_urdf(URDF_PATH), camera)

    def camera_fk(self, camera: str, joints: dict[str, float]) -> np.ndarray:
        from backend.kinematics.cameras import T_base_camera

        return np.asarray(T_base_camera(self.model, camera, joints), dtype=float)


class ClientScene:
    def __init__(self, client: Any, assets: SceneAssets, on_map_click: MapClick) -> None:
        from viser.extras import ViserUrdf

        self.client = client
        self.assets = assets
        self._on_map_click = on_map_click
        self.robot_id: str | None = None  # whose feed it shows
        scene = client.scene
        self._base = scene.add_frame("/robot", show_axes=False)
        self.robot = ViserUrdf(client, assets.urdf, root_node_name="/robot")
        self._names = tuple(self.robot.get_actuated_joint_names())
        self._cfg = np.zeros(len(self._names))
        self._shown_T: np.ndarray | None = None  # the base pose drawn last
        self.ghost_base = scene.add_frame("/preview", show_axes=False, visible=False)
        self.ghost = ViserUrdf(client, assets.urdf, root_node_name="/preview", mesh_color_override=GHOST_RGBA)
        self._ghost_offset = np.eye(4)  # the preview's base motion (a whole-body reach moves the base)
        self.support: Any = None  # the preview's margin triangle, drawn for the margin it was planned with
        self.com = scene.add_icosphere("/preview/com", radius=COM_MARK_RADIUS_M, color=COM_BALANCED_RGB, visible=False)
        self.target = scene.add_icosphere("/target", radius=0.02, color=(230, 30, 30), visible=False)
        self.object = scene.add_cylinder(
            "/target/object",
            radius=OBJECT_RADIUS_M,
            height=OBJECT_HEIGHT_M,
            color=(255, 140, 40),
            opacity=0.45,
            visible=False,
        )
        self.pick = scene.add_icosphere("/pick", radius=0.015, color=(255, 220, 0), visible=False)
        self.path: Any = None  # the planned base path, redrawn as the plan changes
        self.cloud: Any = None  # the dense depth's point cloud, when the depth estimator makes one
        self.map_nodes: list[Any] = []  # the world map's drawing (top-level nodes), redrawn with each snapshot
        self.state: RobotStateMessage | None = None
        self.plan: PlanInfo | None = None
        self._frustums: dict[str, Any] = {}
        self.frustum_T: dict[str, np.ndarray] = {}  # base frame
        self.frustum_info: dict[str, CameraFrameInfo] = {}  # the frame each frustum's image is
        self._frame_seen: dict[str, float] = {}  # monotonic time each camera's image was last drawn
        self._add_frustums()

    # -- what it shows ---------------------------------------------------------------------------------

    def joint_configuration(self) -> dict[str, float]:
        """The joint angles the robot model is drawn with now."""
        return dict(zip(self._names, (float(v) for v in self._cfg), strict=True))

    def base_pose(self) -> tuple[float, float, float]:
        """The model's base pose in the odometry frame: x, y, yaw."""
        x, y = (float(v) for v in self._base.position[:2])
        w, _, _, z = (float(v) for v in self._base.wxyz)
        return x, y, 2.0 * math.atan2(z, w)

    def show_feed(self, feed: RobotFeed) -> None:
        """Everything `feed` has, from scratch: on connecting, and when the browser picks another robot."""
        if feed.robot_id != self.robot_id:
            self._forget_robot()
            self.robot_id = feed.robot_id
        if feed.state is not None:
            self.show_state(feed.state)
        self.show_plan(feed.plan)
        for picture in feed.pictures():
            self.show_frame(picture)
        self.show_cloud(feed.cloud)
        self.show_map(feed.map)

    def show(self, topic: Topic, feed: RobotFeed) -> None:
        """One topic of the feed this scene shows, just changed."""
        match topic:
            case Topic.FRAME:
                for picture in feed.pictures():
                    if self.frustum_info.get(picture.info.camera) is not picture.info:
                        self.show_frame(picture)
            case Topic.STATE:
                if feed.state is not None:
                    self.show_state(feed.state)
            case Topic.PLAN:
                self.show_plan(feed.plan)
            case Topic.CLOUD:
                self.show_cloud(feed.cloud)
            case Topic.MAP:
                self.show_map(feed.map)

    def _forget_robot(self) -> None:
        """What the robot shown before left: its images, paths, map, cloud, the pick."""
        self._shown_T = None
        self.state = self.plan = None
        self.frustum_info.clear()
        self._frame_seen.clear()
        for frustum in self._frustums.values():
            frustum.image = None
        self.pick.visible = False
        self.show_plan(PlanInfo())
        self.show_cloud(None)
        self.show_map(None)

    def show_state(self, state: RobotStateMessage) -> None:
        self.state = state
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
        with self.client.atomic():
            self.robot.update_cfg(cfg)
            self._cfg = cfg
            self._base.position = T[:3, 3]
            self._base.wxyz = wxyz_of(T)
            self._place_ghost(T)
            now = time.monotonic()
            for camera in CAMERAS:
                streaming = camera == state.camera and now - self._frame_seen.get(camera, -1e9) < 1.0
                if not streaming:
                    self._place_frustum(camera, self.assets.camera_fk(camera, joints))

    def show_frame(self, picture: Picture) -> None:
        info = picture.info
        frustum = self._frustums.get(info.camera)
        if frustum is None:
            return
        with self.client.atomic():
            frustum.fov = vertical_fov(info)
            frustum.aspect = info.width_px / info.height_px
            frustum.image = picture.image
            self._place_frustum(info.camera, np.asarray(info.T_base_camera, dtype=float))
        self.frustum_info[info.camera] = info
        self._frame_seen[info.camera] = time.monotonic()

    def show_plan(self, plan: PlanInfo | None) -> None:
        if plan is None:
            return
        self.plan = plan
        if plan.target_base_m is not None:
            self.target.position = apply(base_pose_matrix(self.state), np.asarray(plan.target_base_m, dtype=float))
            self.target.visible = True
            self.object.visible = True
        else:
            self.target.visible = False
            self.object.visible = False
        self._show_preview(plan)
        self._show_path(plan)

    def show_cloud(self, cloud: DepthCloud | None) -> None:
        if self.cloud is not None:
            self.cloud.remove()
            self.cloud = None
        if cloud is not None:
            self.cloud = self.client.scene.add_point_cloud(
                f"/depth/{cloud.camera}",
                points=cloud.points_odom_m,
                colors=cloud.colors_rgb,
                point_size=CLOUD_POINT_M,
            )

    def show_map(self, snapshot: MapSnapshot | None) -> None:
        """The world map, in the odometry frame the scene is drawn in; a click on an object makes it the target."""
        for node in self.map_nodes:
            node.remove()
        self.map_nodes = []
        if snapshot is None:
            return
        scene = self.client.scene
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
            add_label(scene, f"{path}/label", f"{obj.label} #{obj.object_id}", position=(0, 0, 0.14))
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
        self.map_nodes = nodes

    def mark_pick(self, point_base: list[float]) -> None:
        """Where this browser picked the target (base frame at the pick), until it picks again."""
        self.pick.position = apply(base_pose_matrix(self.state), np.asarray(point_base, dtype=float))
        self.pick.visible = True

    # -- picking ---------------------------------------------------------------------------------------

    def hit(self, origin: np.ndarray, direction: np.ndarray) -> tuple[str, Any, float] | None:
        """What a click's ray meets first in this scene: ("plane", the odometry point, its height) or
        (camera, (u, v), 0); None when it meets neither a camera image nor the support plane."""
        T_odom_base = base_pose_matrix(self.state)
        hits: list[tuple[float, str, Any]] = []
        for camera, info in list(self.frustum_info.items()):
            T_world_camera = T_odom_base @ self.frustum_T[camera]
            hit = pixel_on_frustum(T_world_camera, info, vertical_fov(info), origin, direction)
            if hit is not None:
                hits.append((hit[0], camera, hit[1]))
        plan = self.plan
        height = plan.target_base_m[2] if plan is not None and plan.target_base_m else DEFAULT_SUPPORT_HEIGHT_M
        on_plane = ray_meets_height(origin, direction, height)
        if on_plane is not None:
            hits.append((on_plane[0], "plane", on_plane[1]))
        if not hits:
            return None
        _, what, where = min(hits, key=lambda h: h[0])
        return what, where, height

    # -- parts ---------------------------------------------------------------------------------------------

    def _add_frustums(self) -> None:
        cam = self.assets.camera
        fov = math.radians(cam.vfov_deg)
        for i, camera in enumerate(CAMERAS):
            self._frustums[camera] = self.client.scene.add_camera_frustum(
                f"/robot/camera_{camera}",
                fov=fov,
                aspect=cam.width_px / cam.height_px,
                scale=FRUSTUM_SCALE,
                color=(40, 120, 220) if i == 0 else (40, 170, 90),
                thickness=0.004,
            )
            self._place_frustum(camera, self.assets.camera_fk(camera, {}))

    def _place_frustum(self, camera: str, T_base_camera: np.ndarray) -> None:
        frustum = self._frustums[camera]
        frustum.position = T_base_camera[:3, 3]
        frustum.wxyz = wxyz_of(T_base_camera)
        self.frustum_T[camera] = T_base_camera

    def _place_ghost(self, T_odom_base: np.ndarray) -> None:
        T = T_odom_base @ self._ghost_offset
        self.ghost_base.position = T[:3, 3]
        self.ghost_base.wxyz = wxyz_of(T)

    def _map_clicked(self, object_id: int) -> Callable[[Any], None]:
        def clicked(event: Any) -> None:
            self._on_map_click(event.client_id, object_id)

        return clicked

    def _show_path(self, plan: PlanInfo) -> None:
        """The base's planned path (base frame at the plan's time) as a line on the floor, in odometry."""
        if self.path is not None:
            self.path.remove()
            self.path = None
        if len(plan.base_path_base_m) < 2:
            return
        T = base_pose_matrix(self.state)
        points = np.array([apply(T, np.array([x, y, PATH_HEIGHT_M])) for x, y in plan.base_path_base_m])
        segments = np.stack([points[:-1], points[1:]], axis=1)
        self.path = self.client.scene.add_line_segments(
            "/plan/base_path", points=segments, colors=PATH_RGB, thickness=PATH_THICKNESS_M
        )

    def _show_preview(self, plan: PlanInfo) -> None:
        joints = plan.preview.grasp.joints_rad if plan.preview is not None else {}
        if plan.preview_pending and joints:
            current = self.joint_configuration()
            self.ghost.update_cfg(np.array([joints.get(n, current[n]) for n in self._names], dtype=float))
            self._ghost_offset = planar_transform(*(float(joints.get(n, 0.0)) for n in BASE_JOINTS))
            self._place_ghost(base_pose_matrix(self.state))
            self._show_balance(plan.preview)
            self.ghost_base.visible = True
        else:
            self.ghost_base.visible = False

    def _show_balance(self, preview: Any) -> None:
        """The grasp posture's centre of mass on the floor, under the ghost, inside the triangle it must keep
        to (the wheels' support shrunk by the balance margin)."""
        com, required = preview.grasp.com_base_m, preview.com_margin_required_m
        if self.support is not None:
            self.support.remove()
            self.support = None
        if com is None:
            self.com.visible = False
            return
        balanced = required is None or (preview.grasp.com_margin_m or 0.0) >= required - 1e-3
        self.com.position = (com[0], com[1], PATH_HEIGHT_M)
        self.com.color = COM_BALANCED_RGB if balanced else COM_UNBALANCED_RGB
        self.com.visible = True
        corners = np.array([(x, y, PATH_HEIGHT_M) for x, y in shrunk_polygon(required or 0.0)])
        segments = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
        self.support = self.client.scene.add_line_segments(
            "/preview/support", points=segments, colors=SUPPORT_RGB, thickness=PATH_THICKNESS_M
        )
