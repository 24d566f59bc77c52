"""A look: the detector's pass over a frame, each candidate confirmed in zoomed crops of it."""

from __future__ import annotations

import numpy as np
import pytest

from backend.config import PerceptionSettings
from backend.errors import DetectorConfigError
from backend.perception.detection import Detection
from backend.perception.factory import build_depth, build_look
from backend.perception.look import TargetLook, iou, zoom_window


class ScriptedDetector:
    """The whole frame gets `frame`; a crop gets `crop` (in crop pixels) only where the image is lit."""

    name = "scripted"

    def __init__(self, frame: list[Detection], crop: list[Detection]) -> None:
        self.frame, self.crop, self.calls = frame, crop, []

    def detect(self, image):
        self.calls.append(image.shape)
        if image.shape[:2] == (240, 320):
            return self.frame
        return self.crop if image.max() > 0 else []


IMAGE = np.zeros((240, 320, 3), np.uint8)


def test_zoom_windows_are_squares_around_the_box_that_stay_inside_the_image():
    assert zoom_window((150, 100, 170, 140), 2.0, 320, 240) == (120, 80, 200, 160)
    left, top, right, bottom = zoom_window((300, 200, 320, 240), 3.0, 320, 240)
    assert (right, bottom) == (320, 240) and right - left == bottom - top == 120
    assert zoom_window((0, 0, 300, 240), 3.0, 320, 240) == (30, 0, 270, 240)  # never larger than the image
    assert iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(1 / 3)


def test_a_candidate_is_confirmed_when_the_crops_agree_and_dropped_when_they_do_not():
    bottle = Detection("Bottle", 0.35, (150, 100, 170, 140))
    vase = Detection("Bottle", 0.38, (40, 100, 60, 140))
    # In a crop around the bottle the detector sees it big and sure; nothing in the vase's crop overlaps it.
    image = IMAGE.copy()
    image[100:140, 150:170] = 255  # only the bottle is there to be seen up close
    crop_detector = ScriptedDetector([], [Detection("Bottle", 0.8, (20, 20, 60, 60))])
    look = TargetLook(ScriptedDetector([bottle, vase], []), "bottle", 0.3, 0.4, (2.0,), crop_detector)
    result = look.look(image)
    assert [d.box_xyxy_px for d in result.confirmed] == [bottle.box_xyxy_px]
    assert result.best.score == pytest.approx((0.35 + 0.8) / 2)
    assert {d.box_xyxy_px for d in result.candidates} == {bottle.box_xyxy_px, vase.box_xyxy_px}
    assert len(result.detections) == 2


def test_other_labels_and_weak_boxes_are_seen_but_never_candidates():
    detections = [Detection("Mug", 0.9, (10, 10, 50, 50)), Detection("bottle", 0.2, (100, 100, 120, 140))]
    result = TargetLook(ScriptedDetector(detections, []), "Bottle", 0.3, 0.4, (2.0,)).look(IMAGE)
    assert result.candidates == () and result.best is None and len(result.detections) == 2


def test_look_settings_are_checked():
    with pytest.raises(ValueError, match="above 1"):
        TargetLook(ScriptedDetector([], []), "bottle", zoom_factors=(1.0,))
    with pytest.raises(ValueError, match="lie in"):
        TargetLook(ScriptedDetector([], []), "bottle", search_score_min=0.0)


def test_oracle_backends_refuse_to_run_outside_the_simulator():
    with pytest.raises(DetectorConfigError, match="only in simulation"):
        build_look(PerceptionSettings(detector="sim-oracle"))
    with pytest.raises(DetectorConfigError, match="only in simulation"):
        build_depth(PerceptionSettings(depth_top="sim-oracle"), "top")


def test_learned_backends_without_a_local_model_say_what_to_configure():
    from backend.errors import DepthError

    with pytest.raises(DetectorConfigError, match="detector_model_path"):
        build_look(PerceptionSettings(detector="yolo-onnx"))
    with pytest.raises(DepthError, match="depth_anything_model_dir"):
        build_depth(PerceptionSettings(depth_bottom="depth-anything-v2"), "bottom")
    with pytest.raises(ValueError, match="'top' or 'bottom'"):
        build_depth(PerceptionSettings(), "side")


def test_each_camera_gets_its_configured_depth_with_its_calibration():
    settings = PerceptionSettings(
        depth_top="support-plane",
        depth_bottom="two-view",
        depth_calibration_top={"scale": 1.2, "offset_m": 0.01},
    )
    top, bottom = build_depth(settings, "top"), build_depth(settings, "bottom")
    assert (top.name, top.scale, top.offset_m) == ("support-plane", 1.2, 0.01)
    assert (bottom.name, bottom.scale) == ("two-view", 1.0)
    assert build_depth(settings, "top", calibrated=False).name == "support-plane"


@pytest.mark.needs_model
def test_the_embedded_look_confirms_a_rendered_bottle(tmp_path):
    import dataclasses
    import math

    from backend.config import SimSettings
    from robot_adapters.sim.scenario import generate_world, load_scenario
    from robot_adapters.sim.session import SimSession

    world = generate_world(load_scenario(), 1)
    bx, by, _ = world.target.position_m
    world = dataclasses.replace(world, robot_start=(bx - 0.7, by, 0.0))
    look = build_look(PerceptionSettings())
    with SimSession(world, SimSettings(realtime_factor=0.0), tmp_path) as sim:
        sim.adapter.connect()
        bottle = sim.truth.target_in_base()
        sim.adapter.move_to(0.0, 0.0, math.atan2(bottle[1], bottle[0]))
        sim.adapter.interpolate_angles(["HeadPitch"], [math.atan2(1.15 - world.table.height_m, 0.7)], 0.5)
        result = look.look(sim.adapter.camera_frame().image_rgb)
    assert result.best is not None and result.best.label == "Bottle"
    assert result.best.score >= PerceptionSettings().confirm_score_min
