"""A copy of the simulated world, in a process of its own, that draws the cameras' images.

pybullet holds Python's GIL for the whole of `getCameraImage`: about 25 ms for a QVGA frame with Mesa's
software EGL, 60 ms with TinyRenderer. A camera at 15 fps rendered in the app's process would stall the API,
the pushed stream and the physics for over a third of every second, on one core. The twin holds the same
bodies, built from the same `WorldSpec` in the same order (so the ids in its segmentation masks are the
world's), and draws on the other core: before each frame the world hands it the pose of every body and the
robot's joint angles, taken at the shutter, and waits for the image without holding the GIL.

The twin knows only the bodies of the spec. While the world holds one more (a calibration board in front of
the camera), `SimWorld` draws in its own process, as it does when the twin cannot start or has died.
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from backend.geometry.camera import PinholeCamera
from backend.util.quiet_import import import_quietly, silenced_stdio
from robot_adapters.sim.rendering import Lights, load_egl, render, warm_up
from robot_adapters.sim.scenario import WorldSpec

log = logging.getLogger(__name__)

TWIN_START_TIMEOUT_S = 60.0  # importing pybullet and building the bodies; a cold asset cache takes longest
TWIN_FRAME_TIMEOUT_S = 10.0  # a frame takes tens of milliseconds; this long means the twin is stuck
PROJECT_ROOT = Path(__file__).resolve().parents[2]


Vector3 = tuple[float, float, float]
QuaternionXYZW = tuple[float, float, float, float]


@dataclass(frozen=True)
class ScenePoses:
    """Where everything is at one instant: each body's base pose, and the robot's joint angles."""

    bodies: tuple[tuple[int, Vector3, QuaternionXYZW], ...]
    robot: int
    joints: tuple[tuple[int, float], ...]  # (joint index, angle rad) of the robot's moving joints


def scene_poses(client: int, robot: int, joint_indices: tuple[int, ...]) -> ScenePoses:
    """The poses of a pybullet client's bodies now (call on the client's own thread)."""
    pybullet = import_quietly("pybullet")
    bodies = []
    for i in range(pybullet.getNumBodies(physicsClientId=client)):
        body = pybullet.getBodyUniqueId(i, physicsClientId=client)
        position, orientation = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
        bodies.append((body, tuple(position), tuple(orientation)))
    states = pybullet.getJointStates(robot, list(joint_indices), physicsClientId=client)
    return ScenePoses(tuple(bodies), robot, tuple((j, s[0]) for j, s in zip(joint_indices, states, strict=True)))


def body_ids(client: int) -> tuple[int, ...]:
    pybullet = import_quietly("pybullet")
    count = pybullet.getNumBodies(physicsClientId=client)
    return tuple(sorted(pybullet.getBodyUniqueId(i, physicsClientId=client) for i in range(count)))


def _pose_scene(client: int, poses: ScenePoses) -> None:
    pybullet = import_quietly("pybullet")
    for body, position, orientation in poses.bodies:
        pybullet.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=client)
    for joint, angle in poses.joints:
        pybullet.resetJointState(poses.robot, joint, angle, physicsClientId=client)


def _serve(conn: Connection) -> None:
    """The twin's process: build the bodies of the spec it is sent, then draw each request until the world
    hangs up."""
    from robot_adapters.sim.world import lights_of, spawn_scene  # here: the world module imports this one

    spec, renderer, asset_dir = conn.recv()
    pybullet = import_quietly("pybullet")
    client = pybullet.connect(pybullet.DIRECT)
    use_egl = renderer in ("auto", "egl") and load_egl(client) is not None  # before any body
    spawn_scene(client, spec, asset_dir)
    warm_up(client, lights_of(spec), use_egl)
    conn.send(("ready", use_egl, body_ids(client)))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):  # the world is gone
            break
        if request is None:
            break
        poses, camera, T_world_camera, lights = request
        try:
            _pose_scene(client, poses)
            with silenced_stdio():  # the EGL plugin names its GL vendor on stdout now and then
                rgb, segmentation = render(client, camera, T_world_camera, lights, use_egl=use_egl)
            conn.send(("frame", rgb, segmentation))
        except Exception as error:  # this frame only; the world draws it itself
            conn.send(("error", f"{type(error).__name__}: {error}"))
    with silenced_stdio():
        pybullet.disconnect(client)


class RenderTwin:
    """The world's end of the twin: `draw()` one frame from a set of poses; thread-safe, one frame at a time."""

    def __init__(self, spec: WorldSpec, renderer: str, asset_dir: Path) -> None:
        # A plain child process on one end of a socket pair: unlike multiprocessing's spawn, it never
        # re-imports the parent's main script.
        ours, theirs = socket.socketpair()
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join(filter(None, (str(PROJECT_ROOT), os.environ.get("PYTHONPATH")))),
        }
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-m", __name__, str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,  # the EGL plugin talks on stdout (its GL vendor); errors go to stderr
                env=env,
            )
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self._conn.send((spec, renderer, asset_dir))
        self._lock = threading.Lock()
        self.bodies: tuple[int, ...] = ()
        self.use_egl = False
        self.alive = False
        if not self._conn.poll(TWIN_START_TIMEOUT_S):
            self.close()
            raise RuntimeError(f"the render twin did not start within {TWIN_START_TIMEOUT_S:.0f} s")
        try:
            _, self.use_egl, self.bodies = self._conn.recv()
        except (EOFError, OSError) as error:
            self.close()
            raise RuntimeError(f"the render twin died while starting (exit code {self._process.poll()})") from error
        self.alive = True

    def draw(
        self, poses: ScenePoses, camera: PinholeCamera, T_world_camera: np.ndarray, lights: Lights
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(RGB image, segmentation) of the scene posed so, or None when the twin could not draw it."""
        with self._lock:
            if not self.alive:
                return None
            try:
                self._conn.send((poses, camera, np.asarray(T_world_camera, float), lights))
                if not self._conn.poll(TWIN_FRAME_TIMEOUT_S):
                    raise TimeoutError(f"no frame within {TWIN_FRAME_TIMEOUT_S:.0f} s")
                reply = self._conn.recv()
            except (EOFError, OSError, TimeoutError) as error:
                log.warning("the render twin is gone (%s); the world draws its own frames from now on", error)
                self._stop()
                return None
        if reply[0] != "frame":
            log.warning("the render twin could not draw a frame: %s", reply[1])
            return None
        return reply[1], reply[2]

    def _stop(self) -> None:
        self.alive = False
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        try:
            self._process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait(timeout=5.0)
        self._conn.close()

    def close(self) -> None:
        with self._lock:
            if not self._conn.closed:
                self._stop()
            self.alive = False


if __name__ == "__main__":
    _serve(Connection(int(sys.argv[1])))
