"""The planner's eyes: take frames, find the target in them, measure it, and keep one track of it.

Looks from each camera are kept (a few) so that a two-view estimate can use an earlier one; the
base is stepped sideways between looks when a phase wants a triangulation. Every estimate goes
into one `TargetTrack` in the odometry frame, so later phases plan from all the looks so far.
An operator can override the target with a 3D point or a pixel.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from backend.config import Settings
from backend.errors import DepthError, GeometryError, MapError, ObjectCutOff, RobotError, TargetRejected
from backend.geometry.rays import intersect_plane
from backend.geometry.transforms import apply, invert
from backend.mapping.looks import seen_in_look
from backend.mapping.world_map import WorldMap
from backend.perception.click_segment import Segment, plane_window, segment_at
from backend.perception.clicked_object import ClickedLook, ClickedObject
from backend.perception.depth import DepthEstimate, DepthEstimator, Observation, SupportPlaneDepth
from backend.perception.detection import Detection
from backend.perception.look import LookResult, TargetLook
from backend.perception.object_query import SUPPORT_LABELS
from backend.perception.support_plane import SupportPlane
from backend.perception.tracking import TargetTrack
from backend.planner.name_check import BoxReading, NameCheck
from backend.planner.records import BoxRecord, EstimateRecord, LookRecord
from robot_adapters.interface import BasePose, CameraFrame, RobotAdapter

log = logging.getLogger(__name__)

OTHER_LABELS_FOR_TABLES = ("table", "desk")
CLICKED_LABEL = "clicked"  # an object cut out under the operator's click, which no class names
CLICKED_WIDTH_TRUST_M = 0.15  # a look measures the clicked object's width once the track is this certain
CLICKED_WIDTH_SLACK = 1.4  # a clicked object's cut may show this much wider than it measured (range errors)
CLICK_PLANE_SIGMA_M = 0.3  # how far off a plane a click assumes may be (tables stand 0.3-1.0 m)
CLICK_RAY_RANGES_M = tuple(float(r) for r in np.geomspace(0.3, 6.0, 16))  # along a look's ray, where it may be


@dataclass(frozen=True)
class Sighting:
    """One look: the frame, what the detector made of it, the target box chosen, and its depth if measured."""

    frame: CameraFrame
    look: LookResult
    target: Detection | None
    estimate: DepthEstimate | None = None
    depth_error: str | None = None  # why no estimate, or why the track refused it
    track_gap_m: float | None = None  # how far the estimate landed from the track before this look
    refused: bool = False  # the track took the estimate for another object's: the target is where it was

    def record(self) -> LookRecord:
        """What a phase records about the look."""

        def box(d: Detection, label: str | None) -> BoxRecord:
            return BoxRecord(label=label, score=round(d.score, 3), box_xyxy_px=[round(v, 1) for v in d.box_xyxy_px])

        estimate = self.estimate
        return LookRecord(
            camera=self.frame.camera,
            capture_time_s=self.frame.capture_time_s,
            detections=[box(d, d.label) for d in self.look.detections[:12]],
            target=None if self.target is None else box(self.target, None),
            estimate=None
            if estimate is None
            else EstimateRecord(
                point_base_m=tuple(round(float(v), 4) for v in estimate.point_base_m),
                distance_m=round(estimate.distance_m, 4),
                uncertainty_m=round(estimate.uncertainty_m, 4),
                method=estimate.method,
                support_height_m=estimate.support_height_m,
            ),
            depth_error=self.depth_error,
            track_gap_m=None if self.track_gap_m is None else round(self.track_gap_m, 4),
        )


@dataclass
class Perceiver:
    adapter: RobotAdapter
    look: TargetLook
    depth: dict[str, DepthEstimator]  # per camera
    settings: Settings
    track: TargetTrack = field(default_factory=TargetTrack)
    operator_point_odom: NDArray[np.float64] | None = None
    # The plane the target stands on: the looks measure it here, the depth estimators read it.
    support: SupportPlane = field(default_factory=SupportPlane)
    world_map: WorldMap = field(default_factory=WorldMap)  # what the looks saw, kept for the session
    _history: dict[str, deque[Observation]] = field(default_factory=dict)
    _track_has_bottom: bool = False  # whether the track holds a bottom-camera look yet
    _held_handover: NDArray[np.float64] | None = None  # a first bottom look far from the track (odometry frame)
    # An object the operator clicked that no class covers: found again in each look by its appearance, and
    # tracked like a detected target (None: the target is the detector's class, or an operator's point).
    clicked: ClickedLook | None = None
    clicked_camera: str = "top"  # the camera it was clicked in
    # The text the target bears, read on the bottom camera's close looks (None: the class alone decides).
    names: NameCheck | None = None
    _click_plane_m: float | None = None  # the plane a click on a table assumed (None: the support's)

    # -- frames and looks --------------------------------------------------------

    def capture(self, camera: str, resolution: str = "qvga") -> CameraFrame:
        self.adapter.select_camera(camera, resolution)  # type: ignore[arg-type]
        return self.adapter.camera_frame()

    def sight(self, camera: str, measure: bool = True, resolution: str = "qvga") -> Sighting:
        """A look from `camera`: the target box (the confirmed box nearest the track whose depth agrees with it,
        else the nearest) and, if asked, its depth, fused into the track.

        The bottom camera's first looks take the track over from the top camera's, which they measure far
        better; one that lands more than `bottom_handover_gate_m` from it is held instead, since a single
        look can be of a look-alike. The next bottom look decides: beside the held one, the two are the
        target (the top camera's track was of something else); beside the track, the held one was not."""
        # A target named by its print is looked for by its print in the close looks, which decide, and in the top
        # camera's once tracked (which read little from afar, but find it again by its cut where it is expected).
        reading = self.names is not None and (camera == "bottom" or self.track.point_odom_m is not None)
        close = reading and camera == "bottom"
        if close:
            resolution = self.settings.perception.text.session_read_resolution
        frame = self.capture(camera, resolution)
        result = self.look.look(frame.image_rgb)
        if self.clicked is not None:
            result = self._find_clicked(frame, result)
        boxes = self._by_expected_pixel(frame, result)
        bearing: list[Detection] = []
        on_tracked = None
        if reading:  # the print decides which object is the named one
            bearing, boxes, on_tracked = self._read_names(frame, result, boxes)
            self.names.found_in_last_look = bool(bearing)
        if not boxes or not measure:  # nothing measured: the map learns only what this look did not see
            self._map(frame, result, None, None, False, [])
            return Sighting(frame, result, boxes[0] if boxes else None)
        history = list(self._history.get(camera, ()))
        handover = camera == "bottom" and not self._track_has_bottom
        pose = frame.base_odometry
        measured: list[tuple[Detection, DepthEstimate | None, str | None]] = []
        agreeing = None
        for box in boxes[: self.settings.perception.max_boxes_measured]:
            try:
                estimate = self.depth[camera].estimate(frame, box, history)
            except DepthError as exc:
                try:  # the object the print names, seen once: where it stands on the support, as a click is placed
                    if not bearing:
                        raise
                    estimate = SupportPlaneDepth(self.table_height_m()).estimate(frame, box)
                except DepthError:
                    measured.append((box, None, str(exc)))
                    continue
            if self.names is not None and not bearing and not self._may_be_named(frame, box, estimate):
                continue  # (one bearing the name is the named one, however wide its box at a slant up close)
            measured.append((box, estimate, None))
            if bearing or self._agrees(estimate, pose, handover):
                agreeing = measured[-1]
                break
        if not measured:
            self._map(frame, result, None, None, False, [])
            return Sighting(frame, result, None, None, "every object in view was read before and set aside")
        # The box that agrees, else the one nearest the track (which the track then weighs as a refusal).
        target, estimate, error = agreeing or measured[0]
        gap_m, refused = None, False
        if close:
            assert self.names is not None
            self.names.looked(on_tracked, bool(bearing) and estimate is not None)
        if estimate is not None:
            gap_m = self.track.gap_m(estimate, pose)
            if bearing:
                # The print says this is the named object: the track takes it, wherever it was (on a look-alike).
                if handover or not self.track.update(estimate, pose):
                    if not handover:
                        self.forget_views()  # the looks kept were of the other object
                    self.track.restart(estimate, pose)
                    self._track_has_bottom, self._held_handover = True, None
            elif handover:
                refused = not self._hand_over(estimate, pose, agreeing is not None)
            else:
                refused = not self.track.update(estimate, pose)
            if refused:
                error = f"refused: {gap_m:.2f} m from where the looks so far put the target"
            elif estimate.support_height_m is not None:  # this look measured the plane
                self.support.measure(estimate.support_height_m, estimate.uncertainty_m)
            if not refused and self.clicked is not None and self.track.uncertainty_m <= CLICKED_WIDTH_TRUST_M:
                self.clicked.target.width_m = target.width_px * estimate.distance_m / frame.intrinsics.fx_px
        if not refused:  # a later two-view estimate pairs its box with this one: never with another object's
            kept = self._history.setdefault(camera, deque(maxlen=self.settings.grasp.history_looks))
            kept.append(Observation(frame, target))
        gap = None if gap_m is None or math.isinf(gap_m) else gap_m
        self._map(frame, result, target, estimate, refused, [(box, e) for box, e, _ in measured])
        return Sighting(frame, result, target, estimate, error, gap, refused)

    def _map(
        self,
        frame: CameraFrame,
        result: LookResult,
        target: Detection | None,
        estimate: DepthEstimate | None,
        refused: bool,
        measured: list[tuple[Detection, DepthEstimate | None]],
    ) -> None:
        seen = seen_in_look(
            frame,
            result.detections,
            target,
            estimate,
            refused,
            measured,
            self.support,
            self.settings.perception.search_score_min,
        )
        try:
            self.world_map.observe(frame, seen, boxes=result.detections)
        except MapError:  # the map loses this look; the grasp goes on
            log.exception("the world map refused a look")
        self.scan_floor()

    def scan_floor(self) -> int:
        """What the base's lasers see now, onto the map; the number of returns (0 when the scan failed: the
        map then keeps what it had)."""
        try:
            scan = self.adapter.floor_scan()
            T_odom_base = self.adapter.state().base_odometry.T_odom_base()
            return self.world_map.observe_floor(scan, T_odom_base)
        except (RobotError, MapError) as error:
            log.warning("no floor scan on the map: %s", error)
            return 0

    def _read_names(
        self, frame: CameraFrame, result: LookResult, boxes: list[Detection]
    ) -> tuple[list[Detection], list[Detection], BoxReading | None]:
        """The object bearing the session's text ([] when none does), the boxes to measure (it, else the class's,
        else the object cut out where the track expects it) and what the one the track expects bears."""
        assert self.names is not None
        label = self.look.target_label
        expected = self.expected_pixel(frame)
        regions = [] if expected is None else [self._read_window(frame, expected)]
        found, reads = self.names.find(
            frame.image_rgb, result.detections, regions, lambda px: self._cut_at(frame, px), label
        )
        if found is not None:
            return [found], [found], None
        height, width = frame.image_rgb.shape[:2]
        if not boxes and expected is not None and 0 <= expected[0] < width and 0 <= expected[1] < height:
            cut = self._cut_at(frame, expected)
            boxes = [] if cut is None else [Detection(label, cut.score, cut.box_xyxy_px)]
        return [], boxes, self.names.reading_on(boxes[0], reads) if boxes else None

    def _may_be_named(self, frame: CameraFrame, box: Detection, estimate: DepthEstimate) -> bool:
        """Whether a measured object may be the one the session's text names: not read before and set aside, and
        not wider than the hand could take."""
        assert self.names is not None
        width_m = box.width_px * estimate.distance_m / frame.intrinsics.fx_px
        if width_m > self.settings.perception.text.widest_named_m:
            return False
        return not self.names.is_set_aside(apply(frame.base_odometry.T_odom_base(), estimate.point_base_m))

    def _read_window(self, frame: CameraFrame, pixel: tuple[float, float]) -> tuple[float, float, float, float]:
        """A square round `pixel` as wide as `[perception.text] read_window_m` at the track's range."""
        point = self.target_in_base(frame.base_odometry)
        range_m = 1.0 if point is None else float(np.linalg.norm(point - frame.T_base_camera[:3, 3]))
        half = 0.5 * self.settings.perception.text.read_window_m * frame.intrinsics.fx_px / max(range_m, 0.1)
        return (pixel[0] - half, pixel[1] - half, pixel[0] + half, pixel[1] + half)

    def _agrees(self, estimate: DepthEstimate, pose: BasePose, handover: bool) -> bool:
        if not handover:
            return self.track.agrees(estimate, pose)
        gate = self.settings.perception.bottom_handover_gate_m
        held = self._held_handover
        beside_held = (
            held is not None and float(np.linalg.norm(apply(pose.T_odom_base(), estimate.point_base_m) - held)) <= gate
        )
        return self.track.agrees(estimate, pose, gate) or beside_held

    def _hand_over(self, estimate: DepthEstimate, pose: BasePose, agrees: bool) -> bool:
        """The bottom camera's look at the hand-over: True when it took the track over, False when held."""
        if not agrees:
            self._held_handover = apply(pose.T_odom_base(), estimate.point_base_m)
            return False
        # Up close the bottom camera measures to about 2 cm; the top camera's looks from afar carry
        # biases of several cm along their rays, which turning towards the table makes lateral.
        self.track.restart(estimate, pose)
        self._track_has_bottom, self._held_handover = True, None
        return True

    def _find_clicked(self, frame: CameraFrame, result: LookResult) -> LookResult:
        """The look with the clicked object, found by its appearance, as its one confirmed box."""
        assert self.clicked is not None
        found = self.clicked.find(
            frame,
            self.expected_pixel(frame),
            self._window_plane_m(),
            CLICKED_LABEL,
            self._last_ray_seen(frame),
            self._clicked_widest_px(frame),
        )
        if found is None:
            return LookResult(result.detections, (), ())
        return LookResult((*result.detections, found), (found,), (found,))

    def _clicked_widest_px(self, frame: CameraFrame) -> float | None:
        """How wide the clicked object can show in `frame`, from its measured width and the track's range (None
        until a look has measured both): CLICKED_WIDTH_SLACK times as wide."""
        assert self.clicked is not None
        width_m, point = self.clicked.target.width_m, self.target_in_base(frame.base_odometry)
        if width_m is None or point is None:
            return None
        range_m = float(np.linalg.norm(point - frame.T_base_camera[:3, 3]))
        return CLICKED_WIDTH_SLACK * width_m * frame.intrinsics.fx_px / max(range_m, 0.1)

    def _last_ray_seen(self, frame: CameraFrame) -> tuple[float, float, float, float] | None:
        """The box in `frame` that holds the last look's ray through the target, from CLICK_RAY_RANGES_M: where the
        target can be when its range is not measured yet (None: no look yet, or the ray out of view)."""
        kept = [o for looks in self._history.values() for o in looks]
        if not kept:
            return None
        last = max(kept, key=lambda o: o.frame.capture_time_s)
        T_now_then = invert(frame.base_odometry.T_odom_base()) @ last.frame.base_odometry.T_odom_base()
        height, width = frame.image_rgb.shape[:2]
        seen = []
        for range_m in CLICK_RAY_RANGES_M:
            point = apply(T_now_then, last.frame.point_base(last.detection.centre_px, range_m))
            if apply(invert(frame.T_base_camera), point)[2] <= 0.05:
                continue
            u, v = frame.image_px(point)
            if -width <= u <= 2 * width and -height <= v <= 2 * height:
                seen.append((u, v))
        if not seen:
            return None
        us, vs = zip(*seen, strict=True)
        box = (max(min(us), 0.0), max(min(vs), 0.0), min(max(us), width - 1.0), min(max(vs), height - 1.0))
        return box if box[2] >= box[0] and box[3] >= box[1] else None

    def _window_plane_m(self) -> float:
        """The plane a click's window is sized on: the measured support, else the one the click assumed."""
        if self.support.measured or self._click_plane_m is None:
            return self.support_height_m()
        return self._click_plane_m

    def candidates(self, sighting: Sighting) -> list[Detection]:
        """Target-label boxes seen but not confirmed: leads worth a closer look."""
        return [d for d in sighting.look.candidates if d not in sighting.look.confirmed]

    def tables(self, sighting: Sighting) -> list[Detection]:
        return [d for d in sighting.look.detections if d.label.casefold() in OTHER_LABELS_FOR_TABLES and d.score >= 0.3]

    def _by_expected_pixel(self, frame: CameraFrame, result: LookResult) -> list[Detection]:
        """The confirmed boxes, nearest where the track says the target is first: another bottle is not this one."""
        expected = self.expected_pixel(frame)
        if expected is None:
            return list(result.confirmed)
        return sorted(result.confirmed, key=lambda d: math.dist(d.centre_px, expected))

    def expected_pixel(self, frame: CameraFrame) -> tuple[float, float] | None:
        point = self.target_in_base(frame.base_odometry)
        if point is None:
            return None
        if apply(invert(frame.T_base_camera), point)[2] <= 0:
            return None
        return frame.image_px(point)

    # -- the target ----------------------------------------------------------------

    def forget_views(self) -> None:
        """Drop the kept looks (after the target was lost, or moved)."""
        self._history.clear()

    def reset_track(self) -> None:
        self.track = TargetTrack(self.track.settings)
        self._track_has_bottom = False
        self._held_handover = None
        self.operator_point_odom = None
        self.support.reset()
        self.forget_views()
        if self.names is not None:
            self.names.restart()

    def target_in_base(self, odometry: BasePose | None = None) -> NDArray[np.float64] | None:
        """The target in the current base frame: the operator's point if set, else the track's."""
        pose = odometry or self.adapter.state().base_odometry
        if self.operator_point_odom is not None:
            return apply(invert(pose.T_odom_base()), self.operator_point_odom)
        if self.track.point_odom_m is None:
            return None
        return self.track.in_base(pose)

    def target_uncertainty_m(self) -> float:
        if self.operator_point_odom is not None:
            return self.settings.grasp.operator_point_uncertainty_m
        return self.track.uncertainty_m

    def set_operator_point(self, point_base: NDArray[np.float64]) -> None:
        """An operator's 3D target, in the current base frame; it stands until the track is reset."""
        self.clicked = None
        pose = self.adapter.state().base_odometry
        self.operator_point_odom = apply(pose.T_odom_base(), np.asarray(point_base, dtype=float))

    def support_height_m(self) -> float:
        """The plane the target stands on: the looks' measurements weighed by certainty, else the configured one."""
        return self.support.height_m

    def table_height_m(self) -> float:
        """The plane an object seen on a table stands on: the measured support, else a table's height assumed
        (`[perception.click] assumed_plane_height_m`), as for a click on a table."""
        return self.support.height_m if self.support.measured else self.settings.perception.click.assumed_plane_height_m

    def point_from_pixel(self, frame: CameraFrame, pixel: tuple[float, float]) -> NDArray[np.float64]:
        """An operator's click: the object under it on the support plane, its box the smallest detected one that
        holds the click, else the object cut out round the click with no class (`click_segment`); the click's ray
        on that plane when nothing stands out there."""
        plane = SupportPlaneDepth(self.support_height_m())  # taken as known: a click names its plane
        under = self._objects_under(frame, pixel)
        try:
            box = min(under, key=lambda d: d.width_px * d.height_px) if under else self._cut_at(frame, pixel)
            if box is not None:
                if box.box_xyxy_px[3] >= frame.image_rgb.shape[0] - self.settings.grasp.cut_off_margin_px:
                    # The box ends at the image's edge, not where the object stands: no distance from it.
                    raise ObjectCutOff("the object under that pixel runs off the bottom of the image")
                return plane.estimate(frame, box).point_base_m
            point, _ = intersect_plane(frame.ray_base(pixel), (0.0, 0.0, self.support_height_m()), (0.0, 0.0, 1.0))
        except (DepthError, GeometryError) as exc:
            raise TargetRejected(f"no target under that pixel: {exc}") from None
        return np.asarray(point, dtype=float)

    def _objects_under(self, frame: CameraFrame, pixel: tuple[float, float]) -> list[Detection]:
        """The detected objects whose boxes hold the pixel: not the table or chair everything stands on."""
        detections = self.look.look(frame.image_rgb).detections
        return [d for d in detections if d.contains(pixel) and d.label.casefold() not in SUPPORT_LABELS]

    def _cut_at(self, frame: CameraFrame, pixel: tuple[float, float]) -> Detection | None:
        """The object under the click cut out of the frame, as a box with no class; None when nothing is cut."""
        cut = self._segment_at(frame, pixel)
        return None if cut is None else Detection(CLICKED_LABEL, 1.0, cut.box_xyxy_px)

    def _segment_at(self, frame: CameraFrame, pixel: tuple[float, float]) -> Segment | None:
        click = self.settings.perception.click
        placed = plane_window(frame, pixel, self._window_plane_m(), click)
        if placed is None:
            return None
        window, widest_px = placed
        try:
            return segment_at(frame.image_rgb, pixel, click, window, widest_px)
        except TargetRejected:
            return None

    def click_object(self, frame: CameraFrame, pixel: tuple[float, float]) -> NDArray[np.float64] | None:
        """An operator's click on an object, of a class or of none: it becomes the target, found again in each
        later look by its appearance (so that of two look-alikes the one clicked is fetched) and measured as a
        detected one would be (the track starts afresh). Returns where it stands on the plane assumed (a first
        guess, which the track starts from: the search measures it from two views); None when nothing stands
        out under the click.

        Until a look has measured the plane, a click inside a detected table's box is on a table (`[perception.click]
        assumed_plane_height_m`), any other on the plane assumed for every object (the floor by default)."""
        detections = self.look.look(frame.image_rgb).detections
        on_table = any(d.contains(pixel) and d.label.casefold() in OTHER_LABELS_FOR_TABLES for d in detections)
        self._click_plane_m = self.settings.perception.click.assumed_plane_height_m if on_table else None
        cut = self._segment_at(frame, pixel)
        if cut is None:
            return None
        # Placed by the smallest detected box that holds the click, if any (a cut is made in a window sized for
        # what a hand holds: of a cabinet it takes a drawer), else by the cut; tracked by the cut's looks.
        under = [d for d in detections if d.contains(pixel) and d.label.casefold() not in SUPPORT_LABELS]
        box = min(under, key=lambda d: d.width_px * d.height_px).box_xyxy_px if under else cut.box_xyxy_px
        if box[3] >= frame.image_rgb.shape[0] - self.settings.grasp.cut_off_margin_px:
            raise ObjectCutOff("the object under that pixel runs off the bottom of the image")
        sigma_m = 0.0 if self.support.measured else CLICK_PLANE_SIGMA_M
        plane = SupportPlaneDepth(self._window_plane_m(), assumed_uncertainty_m=sigma_m)
        try:
            estimate = plane.estimate(frame, Detection(CLICKED_LABEL, 1.0, box))
        except DepthError as exc:
            raise TargetRejected(f"no target under that pixel: {exc}") from None
        self.reset_track()
        self.track.restart(estimate, frame.base_odometry)
        self.clicked = ClickedLook(
            ClickedObject.from_segment(frame.image_rgb, cut, pixel),
            self.settings.perception.click,
            self.settings.perception.click_track,
        )
        self.clicked_camera = frame.camera
        return np.asarray(estimate.point_base_m, dtype=float)
