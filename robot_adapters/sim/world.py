"""The pybullet world of one scenario trial: room, table, objects and the robot.

Only the simulated adapter and the ground-truth handle touch this class; it is
not thread-safe by itself (the adapter serialises access). The robot is a
fixed-base multibody whose base is placed kinematically each control step,
which is how a holonomic base that does not tip behaves; its joints are
position-controlled motors with Pepper's speed caps applied upstream.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from backend.config import SimSettings
from backend.geometry.camera import PinholeCamera
from backend.geometry.transforms import Matrix, make_transform, quaternion_xyzw_to_matrix, rot_z
from backend.pepper import LEG_JOINTS, URDF_PATH
from backend.util.quiet_import import import_quietly, silenced_stdio
from robot_adapters.sim import props, reflexes
from robot_adapters.sim.render_twin import TWIN_START_TIMEOUT_S, RenderTwin, ScenePoses, body_ids, scene_poses
from robot_adapters.sim.rendering import Lights, load_egl, render, warm_up
from robot_adapters.sim.scenario import WorldSpec

pybullet = import_quietly("pybullet")
log = logging.getLogger(__name__)
T = TypeVar("T")

# Collision protection watches these: the skirt and wheels, and the body above them, which a table top
# overhanging the skirt would hit (Pepper's base can roll under a table top, its chest cannot).
BASE_LINKS = ("Tibia", "WheelFL_link", "WheelFR_link", "WheelB_link", "Pelvis", "Hip", "torso")
# The base's security distance is kept by these: the skirt and wheels, where Pepper's lasers and sonars are.
SKIRT_LINKS = ("Tibia", "WheelFL_link", "WheelFR_link", "WheelB_link")
# Arm speed clipping watches these links of each arm.
ARM_LINKS = {"right": ("RForeArm", "r_wrist", "r_hand"), "left": ("LForeArm", "l_wrist", "l_hand")}
FLOOR_OBSTACLE_MAX_BOTTOM_M = 0.05  # a body whose bottom is this low stands on the floor: the lasers see it
FINGER_LINKS = {"right": ("r_finger", "r_thumb"), "left": ("l_finger", "l_thumb")}
HAND_LINKS = {"right": "r_hand", "left": "l_hand"}
GRIP_LEVER_M = 0.04  # from the paddle hinge to where it touches a bottle
CONSTRAINT_MAX_FORCE_N = 60.0


@dataclass
class Attachment:
    body: int
    constraint: int


@dataclass(frozen=True)
class SceneBodies:
    floor: int
    walls: list[int]
    table_bodies: list[int]
    target: props.Prop
    distractors: list[props.Prop]
    robot: int


def spawn_scene(client: int, spec: WorldSpec, asset_dir: Path) -> SceneBodies:
    """Every body of a trial's world, always in the same order: pybullet numbers bodies as they are made, so
    two clients built from one spec give each body the same id (a render twin's segmentation relies on it)."""
    floor, walls = props.spawn_room(client, spec.room_size_m, spec.furniture, asset_dir, spec.seed)
    table_bodies = props.spawn_table(client, spec.table, asset_dir)
    target = props.spawn_target(client, spec.target, asset_dir)
    distractors = [props.spawn_distractor(client, d, asset_dir) for d in spec.distractors]
    x, y, yaw = spec.robot_start
    robot = pybullet.loadURDF(
        str(URDF_PATH),
        [x, y, 0.0],
        pybullet.getQuaternionFromEuler([0, 0, yaw]),
        useFixedBase=True,
        flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        physicsClientId=client,
    )
    return SceneBodies(floor, walls, table_bodies, target, distractors, robot)


def lights_of(spec: WorldSpec) -> Lights:
    return Lights(spec.lighting.direction, spec.lighting.ambient, spec.lighting.diffuse, spec.lighting.specular)


def in_world_thread(method: Callable[..., T]) -> Callable[..., T]:
    """Run a SimWorld method on the world's own thread (directly when already there)."""

    @functools.wraps(method)
    def wrapper(self: SimWorld, *args, **kwargs):
        return self.run(method, self, *args, **kwargs)

    return wrapper


class SimWorld:
    """All pybullet work of one world happens on one thread of its own.

    pybullet's EGL renderer only draws from the thread that loaded it, and only shows bodies
    created from that thread (from any other it draws nothing, or kills the process), so the
    world is an actor: its methods run there, whoever calls them. Batch work with `run()`.
    """

    def __init__(self, spec: WorldSpec, settings: SimSettings, asset_dir: Path) -> None:
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-world")
        self._thread = self._executor.submit(threading.current_thread).result()
        self._asset_dir = asset_dir
        self._twin: RenderTwin | None = None
        self._twin_starting: threading.Thread | None = None
        self._closed = False
        self.run(self._build, spec, settings, asset_dir)

    def run(self, function: Callable[..., T], *args, **kwargs) -> T:
        if threading.current_thread() is self._thread:
            return function(*args, **kwargs)
        return self._executor.submit(function, *args, **kwargs).result()

    def _build(self, spec: WorldSpec, settings: SimSettings, asset_dir: Path) -> None:
        self.spec = spec
        self.settings = settings
        self.client = pybullet.connect(pybullet.DIRECT)
        c = self.client
        self.use_egl = False
        if settings.renderer in ("auto", "egl"):  # must come before any body is created
            self.use_egl = load_egl(c) is not None
        pybullet.setGravity(0, 0, -9.81, physicsClientId=c)
        pybullet.setTimeStep(settings.physics_dt_s, physicsClientId=c)
        self.lights = lights_of(spec)

        scene = spawn_scene(c, spec, asset_dir)
        warm_up(c, self.lights, self.use_egl)
        self.floor, self.walls, self.table_bodies = scene.floor, scene.walls, scene.table_bodies
        self.target, self.distractors, self.robot = scene.target, scene.distractors, scene.robot
        self.objects = [self.target.body, *(d.body for d in self.distractors)]  # what a hand can pick up
        x, y, yaw = spec.robot_start
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        self.limits: dict[str, tuple[float, float]] = {}
        self.max_speed: dict[str, float] = {}
        self.effort: dict[str, float] = {}
        for i in range(pybullet.getNumJoints(self.robot, physicsClientId=c)):
            info = pybullet.getJointInfo(self.robot, i, physicsClientId=c)
            self.link_index[info[12].decode()] = i
            if info[2] == pybullet.JOINT_REVOLUTE:
                name = info[1].decode()
                self.joint_index[name] = i
                self.limits[name] = (info[8], info[9])
                self.max_speed[name] = info[11]
                self.effort[name] = info[10]
        self._base_links = [self.link_index[n] for n in BASE_LINKS]
        self._skirt_links = [self.link_index[n] for n in SKIRT_LINKS]
        self._arm_links = {side: [self.link_index[n] for n in links] for side, links in ARM_LINKS.items()}
        for links in FINGER_LINKS.values():
            for link in links:
                pybullet.changeDynamics(
                    self.robot, self.link_index[link], lateralFriction=settings.finger_friction, physicsClientId=c
                )
        for link in self._base_links:  # the base is placed kinematically; floor contact would only jitter
            pybullet.setCollisionFilterPair(self.robot, self.floor, link, -1, 0, physicsClientId=c)
        self.attachments: dict[str, Attachment] = {}
        self._link_masses: np.ndarray | None = None
        self.last_segmentation: tuple[float, str, np.ndarray] | None = None  # for the ground-truth handle
        self.true_pose = (x, y, yaw)
        self._moving_joints = tuple(self.joint_index.values())

    # ------------------------------------------------------------ robot --

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.joint_index)

    @in_world_thread
    def reset_joints(self, q: dict[str, float]) -> None:
        for name, value in q.items():
            pybullet.resetJointState(self.robot, self.joint_index[name], value, physicsClientId=self.client)

    @in_world_thread
    def joint_positions(self) -> dict[str, float]:
        names = self.joint_names
        states = pybullet.getJointStates(self.robot, [self.joint_index[n] for n in names], physicsClientId=self.client)
        return {n: s[0] for n, s in zip(names, states, strict=True)}

    @in_world_thread
    def joint_velocities(self) -> dict[str, float]:
        names = self.joint_names
        states = pybullet.getJointStates(self.robot, [self.joint_index[n] for n in names], physicsClientId=self.client)
        return {n: s[1] for n, s in zip(names, states, strict=True)}

    @in_world_thread
    def apply_setpoints(
        self, setpoints: dict[str, float], motors_on: bool, hand_stiffness: Mapping[str, float] | None = None
    ) -> None:
        """`hand_stiffness`: per hand joint (RHand, LHand; the thumb follows), the share of the grip force its
        motor has (NAOqi's stiffness; 1 when not given)."""
        names = list(setpoints)
        forces = []
        stiffness = hand_stiffness or {}
        for name in names:
            if name.endswith("Hand") or name.endswith("HandThumb"):
                share = stiffness.get(name.removesuffix("Thumb"), 1.0)
                forces.append(self.settings.hand_grip_force_n * GRIP_LEVER_M * share)
            else:
                forces.append(self.effort[name] * self.settings.joint_torque_scale)
        if not motors_on:  # resting: arms, head and hands go limp; the legs' brakes hold
            forces = [f if n in LEG_JOINTS else 0.0 for n, f in zip(names, forces, strict=True)]
        pybullet.setJointMotorControlArray(
            self.robot,
            [self.joint_index[n] for n in names],
            pybullet.POSITION_CONTROL,
            targetPositions=[setpoints[n] for n in names],
            forces=forces,
            physicsClientId=self.client,
        )

    @in_world_thread
    def step_physics(self, steps: int) -> None:
        for _ in range(steps):
            pybullet.stepSimulation(physicsClientId=self.client)

    @in_world_thread
    def place_base(self, pose: tuple[float, float, float]) -> None:
        x, y, yaw = pose
        pybullet.resetBasePositionAndOrientation(
            self.robot, [x, y, 0.0], pybullet.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=self.client
        )
        self.true_pose = pose

    def _base_clearance(self) -> tuple[float, tuple[float, float, float] | None]:
        """Distance from the body to the nearest obstacle, and its point, when within the stop distance."""
        attached = {a.body for a in self.attachments.values()}
        margin = self.settings.obstacle_stop_distance_m
        nearest, where = math.inf, None
        for body in (*self.walls, *self.table_bodies, *self.objects):
            if body in attached:
                continue
            for link in self._base_links:
                for point in pybullet.getClosestPoints(
                    self.robot, body, margin, linkIndexA=link, physicsClientId=self.client
                ):
                    if point[8] < nearest:
                        nearest, where = point[8], tuple(float(v) for v in point[6])
        return nearest, where

    @in_world_thread
    def base_blocked_at(self, pose: tuple[float, float, float]) -> tuple[float, float, float] | None:
        """Where the body would come closer than the stop distance to an obstacle at `pose` (None: free).

        Moving away from an obstacle that is already too close stays allowed, as on Pepper.
        """
        previous = self.true_pose
        now, _ = self._base_clearance()
        self.place_base(pose)
        try:
            then, where = self._base_clearance()
        finally:
            self.place_base(previous)
        return where if then < self.settings.obstacle_stop_distance_m and then < now - 1e-6 else None

    def _floor_obstacles(self) -> list[int]:
        """What Pepper's floor-level sensors (lasers, sonars) see: walls, furniture, table legs, anything
        standing on the floor; not a table top, which overhangs at table height."""
        attached = {a.body for a in self.attachments.values()}
        return [
            body
            for body in (*self.walls, *self.table_bodies, *self.objects)
            if body not in attached
            and pybullet.getAABB(body, physicsClientId=self.client)[0][2] <= FLOOR_OBSTACLE_MAX_BOTTOM_M
        ]

    @in_world_thread
    def security_points(self, pose: tuple[float, float, float], reach_m: float) -> list[reflexes.ObstaclePoint]:
        """The nearest point of each floor obstacle within `reach_m` of the skirt, were the base at `pose`."""
        previous = self.true_pose
        self.place_base(pose)
        found: list[reflexes.ObstaclePoint] = []
        try:
            for body in self._floor_obstacles():
                nearest = None
                for link in self._skirt_links:
                    for point in pybullet.getClosestPoints(
                        self.robot, body, reach_m, linkIndexA=link, physicsClientId=self.client
                    ):
                        if nearest is None or point[8] < nearest[8]:
                            nearest = point
                if nearest is None:
                    continue
                on_robot, on_obstacle = np.array(nearest[5]), np.array(nearest[6])
                direction = on_obstacle[:2] - on_robot[:2]
                norm = float(np.linalg.norm(direction))
                if norm < 1e-9:  # touching: towards the obstacle from the base's centre
                    direction = on_obstacle[:2] - np.array(pose[:2])
                    norm = max(float(np.linalg.norm(direction)), 1e-9)
                found.append(
                    reflexes.ObstaclePoint(
                        distance_m=max(float(nearest[8]), 0.0),
                        direction_xy=(float(direction[0] / norm), float(direction[1] / norm)),
                        point_xyz=tuple(float(v) for v in on_obstacle),
                    )
                )
        finally:
            self.place_base(previous)
        return found

    @in_world_thread
    def arm_obstacle(self, side: str, reach_m: float) -> tuple[float, tuple[float, float, float]] | None:
        """(distance, world point) of the furniture nearest to this arm within `reach_m`: walls, furniture and
        the table, top included (Pepper's arm protection sees a desk under the hand); not the objects."""
        nearest = None
        for body in (*self.walls, *self.table_bodies):
            for link in self._arm_links[side]:
                for point in pybullet.getClosestPoints(
                    self.robot, body, reach_m, linkIndexA=link, physicsClientId=self.client
                ):
                    if nearest is None or point[8] < nearest[8]:
                        nearest = point
        if nearest is None:
            return None
        return max(float(nearest[8]), 0.0), tuple(float(v) for v in nearest[6])

    def T_world_base(self) -> Matrix:
        x, y, yaw = self.true_pose
        return make_transform(rot_z(yaw), (x, y, 0.0))

    # ---------------------------------------------------------- grasping --

    def _touching(self, link: str) -> set[int]:
        contacts = pybullet.getContactPoints(
            bodyA=self.robot, linkIndexA=self.link_index[link], physicsClientId=self.client
        )
        return {contact[2] for contact in contacts if contact[2] in self.objects}

    @in_world_thread
    def held_by_both_paddles(self, side: str) -> set[int]:
        finger, thumb = FINGER_LINKS[side]
        return self._touching(finger) & self._touching(thumb)

    @in_world_thread
    def attach(self, side: str, body: int) -> None:
        """Fix `body` to the hand where it is now (the deterministic grasp)."""
        c = self.client
        hand = self.link_index[HAND_LINKS[side]]
        link_state = pybullet.getLinkState(self.robot, hand, computeForwardKinematics=True, physicsClientId=c)
        hand_com_pos, hand_com_orn = link_state[0], link_state[1]
        body_pos, body_orn = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)
        inv_pos, inv_orn = pybullet.invertTransform(hand_com_pos, hand_com_orn)
        rel_pos, rel_orn = pybullet.multiplyTransforms(inv_pos, inv_orn, body_pos, body_orn)
        # Constraint frames are relative to each link's centre of mass.
        constraint = pybullet.createConstraint(
            self.robot,
            hand,
            body,
            -1,
            pybullet.JOINT_FIXED,
            [0, 0, 0],
            rel_pos,
            [0, 0, 0],
            rel_orn,
            [0, 0, 0, 1],
            physicsClientId=c,
        )
        pybullet.changeConstraint(constraint, maxForce=CONSTRAINT_MAX_FORCE_N, physicsClientId=c)
        self.attachments[side] = Attachment(body, constraint)

    @in_world_thread
    def detach(self, side: str) -> None:
        attachment = self.attachments.pop(side, None)
        if attachment is not None:
            pybullet.removeConstraint(attachment.constraint, physicsClientId=self.client)

    @in_world_thread
    def centre_of_mass_base(self) -> np.ndarray:
        """The robot's centre of mass with whatever its hands hold (attached, or gripped between both
        paddles), in the base frame."""
        c = self.client
        if self._link_masses is None:
            count = pybullet.getNumJoints(self.robot, physicsClientId=c)
            self._link_masses = np.array(
                [pybullet.getDynamicsInfo(self.robot, i, physicsClientId=c)[0] for i in range(count)]
            )
        states = pybullet.getLinkStates(
            self.robot, list(range(len(self._link_masses))), computeForwardKinematics=True, physicsClientId=c
        )
        points = [np.array(state[0]) for state in states]  # each link's centre of mass, in the world
        masses = list(self._link_masses)
        held = {a.body for a in self.attachments.values()}
        for side in FINGER_LINKS:
            held |= self.held_by_both_paddles(side)
        for body in held:
            points.append(np.array(pybullet.getBasePositionAndOrientation(body, physicsClientId=c)[0]))
            masses.append(self.mass_of(body))
        com = np.average(np.array(points), axis=0, weights=np.array(masses))
        x, y, yaw = self.true_pose
        cy, sy = math.cos(yaw), math.sin(yaw)
        dx, dy = com[0] - x, com[1] - y
        return np.array([cy * dx + sy * dy, -sy * dx + cy * dy, com[2]])

    @in_world_thread
    def mass_of(self, body: int) -> float:
        return pybullet.getDynamicsInfo(body, -1, physicsClientId=self.client)[0]

    # ----------------------------------------------------- floor sensors --

    @in_world_thread
    def ray_distances(self, origins_base: np.ndarray, directions_base: np.ndarray, max_m: float) -> np.ndarray:
        """Distance along each ray (base frame origins and unit directions) to the first thing it meets that is
        not the robot itself, or inf within `max_m`."""
        T = self.T_world_base()
        origins = origins_base @ T[:3, :3].T + T[:3, 3]
        directions = directions_base @ T[:3, :3].T
        travelled = np.zeros(len(origins))
        distances = np.full(len(origins), np.inf)
        pending = np.arange(len(origins))
        for _ in range(4):  # a ray that starts inside the skirt meets the robot first: go on from there
            if not len(pending):
                break
            starts = origins[pending] + directions[pending] * travelled[pending, None]
            ends = origins[pending] + directions[pending] * max_m
            hits = pybullet.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=self.client)
            again = []
            for i, hit in zip(pending, hits, strict=True):
                if hit[0] < 0:
                    continue
                along = travelled[i] + hit[2] * (max_m - travelled[i])
                if hit[0] == self.robot:
                    travelled[i] = along + 1e-3
                    again.append(i)
                else:
                    distances[i] = along
            pending = np.array(again, dtype=int)
        return distances

    # ---------------------------------------------------------- cameras --

    @in_world_thread
    def render(self, camera: PinholeCamera, T_world_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Draw the world as it is now, in this process (holding the GIL throughout)."""
        if self.use_egl:
            with silenced_stdio():  # the EGL plugin names its GL vendor on stdout now and then
                return render(self.client, camera, T_world_camera, self.lights, use_egl=True)
        return render(self.client, camera, T_world_camera, self.lights, use_egl=False)

    @in_world_thread
    def poses_for_twin(self) -> ScenePoses | None:
        """The scene's poses now, for the render twin to draw; None when this world must draw the frame
        itself: `[sim] render_process` rules the twin out, it is still starting or has died, or the world holds a
        body the twin lacks. The first call starts the twin (in the background: frames go on meanwhile)."""
        mode = self.settings.render_process
        if self._closed or mode == "never" or (mode == "realtime" and self.settings.realtime_factor == 0):
            return None
        twin = self._twin
        if twin is None or not twin.alive:
            if twin is None and self._twin_starting is None:
                self._twin_starting = threading.Thread(target=self._start_twin, name="sim-twin-start", daemon=True)
                self._twin_starting.start()
            return None
        if body_ids(self.client) != twin.bodies:
            return None
        return scene_poses(self.client, self.robot, self._moving_joints)

    def _start_twin(self) -> None:
        try:
            twin = RenderTwin(self.spec, self.settings.renderer, self._asset_dir)
        except (RuntimeError, OSError) as error:
            log.warning("no render twin (%s); the world draws its own frames", error)
            return
        if twin.bodies != self.run(body_ids, self.client) or twin.use_egl != self.use_egl:
            log.warning("the render twin's scene differs from the world's; the world draws its own frames")
            twin.close()
            return
        self._twin = twin
        if self._closed:
            twin.close()

    def render_posed(
        self, poses: ScenePoses, camera: PinholeCamera, T_world_camera: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw the scene as `poses` has it, in the twin (no lock, no GIL held while it draws); should the twin
        fail, as the world is now."""
        twin = self._twin
        drawn = None if twin is None else twin.draw(poses, camera, T_world_camera, self.lights)
        return drawn if drawn is not None else self.render(camera, T_world_camera)

    # ------------------------------------------------------------ truth --

    @in_world_thread
    def prop_pose(self, prop: props.Prop) -> Matrix:
        """Pose of an object's own frame (centre of its base); pybullet reports its centre of mass."""
        pos, orn = pybullet.getBasePositionAndOrientation(prop.body, physicsClientId=self.client)
        T_world_com = make_transform(quaternion_xyzw_to_matrix(orn), pos)
        return T_world_com @ make_transform(translation=-np.asarray(prop.com_offset_m))

    def close(self) -> None:
        self._closed = True
        if self._twin_starting is not None:
            self._twin_starting.join(timeout=TWIN_START_TIMEOUT_S)
        if self._twin is not None:
            self._twin.close()
        self.run(self._disconnect)
        self._executor.shutdown(wait=True)

    def _disconnect(self) -> None:
        if pybullet.isConnected(self.client):
            with silenced_stdio():  # the EGL plugin says goodbye on stdout
                pybullet.disconnect(self.client)
