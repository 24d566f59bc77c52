"""ALVideoDevice backed by the simulated Pepper: camera subscriptions and images, as NAOqi 2.5's."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from backend.errors import NaoqiCallError, PepperGraspError
from backend.pepper import CAMERAS
from robot_adapters.interface import RobotAdapter
from robot_adapters.qi_runtime import load_qi
from robot_adapters.virtual_naoqi.arguments import _integer, _string

qi = load_qi()

# NAOqi's camera indices (kTopCamera 0, kBottomCamera 1); 2 (depth) and 3 (stereo) do not exist on this Pepper.
CAMERA_BY_INDEX = dict(enumerate(CAMERAS))
RESOLUTIONS = {1: "qvga", 2: "vga"}
# kYUV422ColorSpace 9 (2 bytes a pixel: Y0 U Y1 V for each pair of pixels), kRGB 11, kBGR 13.
COLOR_SPACES = {9: "YUV422", 11: "RGB", 13: "BGR"}
LAYERS = {9: 2, 11: 3, 13: 3}  # ALImage's "layers": bytes per pixel
IMAGE_SIGNATURE = "(iiiiiiriffff)"  # ALImage: w, h, layers, colorspace, s, us, data, camera, 4 angles
# getImageRemote answers an ALImage or null ("+": optional keeps the buffer a buffer, where a dynamic value
# would turn it into its repr text).
OPTIONAL_IMAGE_SIGNATURE = "+" + IMAGE_SIGNATURE


@dataclass(frozen=True)
class ImageDelay:
    """How late an image reaches the client: the pipeline's fixed delay after the capture (the image becomes
    the newest one then), plus its bytes over the robot's link, paid by every getImageRemote answer."""

    fixed_s: float = 0.0
    link_mbps: float | None = None  # None: no transfer time

    def transfer_s(self, size_bytes: int) -> float:
        return 0.0 if self.link_mbps is None else size_bytes * 8 / (self.link_mbps * 1e6)


def encoded(image_rgb: np.ndarray, space: int) -> np.ndarray:
    """The image in NAOqi's byte layout for this colour space (YUV422 packed Y0 U Y1 V, as OpenCV's YUYV)."""
    if space == 9:
        return cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2YUV_YUYV)
    return image_rgb if space == 11 else image_rgb[:, :, ::-1]


@qi.multiThreaded()
class ALVideoDevice:
    """Subscriptions and images, as NAOqi's ALVideoDevice gives them.

    Like the robot's, one camera streams at a time into a buffer at its frame rate, and getImageRemote
    hands out the newest image at once, or null while there is none: right after subscribing, and after
    asking for the other camera, until the stream has switched. Subscriptions are named `name_0`,
    `name_1`... (the lowest free index); a name has at most `MAX_SUBSCRIBERS_PER_NAME` working ones, and
    images for the subscriptions beyond come back null. A client that dies leaves its subscriptions
    behind (getSubscribers lists them). Sources: NAOqi's ALVideoDevice documentation (subscribeCamera,
    getImageRemote, getSubscribers) and the field reports gathered in the project's facts sheet.

    Each image carries the robot's clock at its capture (ALImage's seconds and microseconds), becomes the
    newest only `delay.fixed_s` later (the camera pipeline's delay, so the newest image is always a little
    old), and its answer takes its bytes' time over the link (`delay.link_mbps`): a VGA image comes later
    than a QVGA one, a kRGB one later than a kYUV422 one.
    """

    MAX_SUBSCRIBERS_PER_NAME = 6

    def __init__(self, robot: RobotAdapter, delay: ImageDelay | float = 0.0) -> None:
        self._robot = robot
        self._delay = delay if isinstance(delay, ImageDelay) else ImageDelay(float(delay))
        self._subscribers: dict[str, tuple[str, str, int]] = {}  # handle -> camera, resolution, colour space
        self._lock = threading.Condition()
        self._stream: tuple[str, str] | None = None  # what the capture thread records
        self._recent: deque[tuple[tuple[str, str], Any, float]] = deque(maxlen=8)  # (stream, frame, stamp)
        self._closed = False
        # Per "resolution/colour space", the youngest image an answer carried: capture to answer, as this robot
        # delivered it (longer than the pipeline's delay when drawing an image takes longer on a busy machine).
        self._youngest_answer_s: dict[str, float] = {}
        self._thread = threading.Thread(target=self._capture_loop, name="virtual-camera", daemon=True)
        self._thread.start()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._lock.notify_all()

    def _capture_loop(self) -> None:
        while True:
            with self._lock:
                while self._stream is None and not self._closed:
                    self._lock.wait()
                if self._closed:
                    return
                stream = self._stream
            try:
                self._robot.select_camera(*stream)
                frame = self._robot.camera_frame()  # paced by the camera's frame rate
            except PepperGraspError:
                time.sleep(0.1)
                continue
            # The robot's clock at the exposure, as ALImage stamps it: not when the render was done.
            stamp = getattr(self._robot, "last_capture_epoch_s", None) or time.time()
            with self._lock:
                self._recent.append((stream, frame, stamp))
                self._lock.notify_all()

    def _deliverable(self, wanted: tuple[str, str]) -> tuple[Any, float] | None:
        """The newest image of this stream that has come through the pipeline by now."""
        now = time.time()
        for stream, frame, stamp in reversed(self._recent):
            if stream == wanted and stamp <= now - self._delay.fixed_s:
                return frame, stamp
        return None

    @qi.bind(qi.String, (qi.String, qi.Int32, qi.Int32, qi.Int32, qi.Int32))
    def subscribeCamera(self, name: Any, cameraIndex: Any, resolution: Any, colorSpace: Any, fps: Any) -> str:
        method = "ALVideoDevice.subscribeCamera"
        base = _string(method, "name", name)
        camera = _integer(method, "cameraIndex", cameraIndex)
        res = _integer(method, "resolution", resolution)
        space = _integer(method, "colorSpace", colorSpace)
        rate = _integer(method, "fps", fps)
        if camera not in CAMERA_BY_INDEX:
            raise NaoqiCallError(f"{method}: camera {camera} does not exist here; use 0 (top) or 1 (bottom)")
        if res not in RESOLUTIONS:
            raise NaoqiCallError(f"{method}: resolution {res} is not served; use 1 (kQVGA) or 2 (kVGA)")
        if space not in COLOR_SPACES:
            raise NaoqiCallError(
                f"{method}: colour space {space} is not served; use 9 (kYUV422), 11 (kRGB) or 13 (kBGR)"
            )
        if not 1 <= rate <= 30:
            raise NaoqiCallError(f"{method}: fps must be within 1..30, got {rate}")
        with self._lock:
            n = 0
            while f"{base}_{n}" in self._subscribers:  # NAOqi names each subscription name_N, lowest N free
                n += 1
            handle = f"{base}_{n}"
            self._subscribers[handle] = (CAMERA_BY_INDEX[camera], RESOLUTIONS[res], space)
        return handle

    @qi.bind(qi.Bool, (qi.String,))
    def unsubscribe(self, nameId: Any) -> bool:
        with self._lock:
            removed = self._subscribers.pop(_string("ALVideoDevice.unsubscribe", "nameId", nameId), None)
            if not self._subscribers:
                self._stream = None
            return removed is not None

    def youngest_answers_s(self) -> dict[str, float]:
        """For the owner: per "resolution/colour space", the youngest image an answer has carried (seconds)."""
        with self._lock:
            return dict(self._youngest_answer_s)

    @qi.bind(qi.List(qi.String), ())
    def getSubscribers(self) -> list[str]:
        with self._lock:
            return list(self._subscribers)

    @qi.bind(OPTIONAL_IMAGE_SIGNATURE, (qi.String,))
    def getImageRemote(self, nameId: Any) -> tuple | None:
        method = "ALVideoDevice.getImageRemote"
        handle = _string(method, "nameId", nameId)
        with self._lock:
            if handle not in self._subscribers:
                raise NaoqiCallError(f"{method}: no subscriber {handle!r}; call subscribeCamera first")
            _, _, index = handle.rpartition("_")
            if int(index) >= self.MAX_SUBSCRIBERS_PER_NAME:
                return None  # past the per-name cap: null images
            camera, resolution, space = self._subscribers[handle]
            wanted = (camera, resolution)
            if self._stream != wanted:
                self._stream = wanted
                self._recent.clear()
                self._lock.notify_all()
            deliverable = self._deliverable(wanted)
            if deliverable is None:
                return None  # the stream has not delivered this camera's first image yet
            frame, stamp = deliverable
        image = encoded(frame.image_rgb, space)
        seconds = int(stamp)
        h, w = image.shape[:2]
        half_h = math.atan(w / 2 / frame.intrinsics.fx_px)
        half_v = math.atan(h / 2 / frame.intrinsics.fy_px)
        data = np.ascontiguousarray(image).tobytes()
        time.sleep(self._delay.transfer_s(len(data)))  # the answer's bytes over the robot's link
        key = f"{resolution}/{COLOR_SPACES[space].lower()}"
        with self._lock:
            age = time.time() - stamp
            self._youngest_answer_s[key] = min(age, self._youngest_answer_s.get(key, math.inf))
        return (
            w,
            h,
            LAYERS[space],
            space,
            seconds,
            int((stamp - seconds) * 1e6),
            data,
            0 if camera == "top" else 1,
            half_h,
            -half_v,
            -half_h,
            half_v,
        )
