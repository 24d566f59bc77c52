"""Cutting the clicked object out of the image with no class (perception/click_segment.py, bench click)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.config import Settings
from backend.errors import TargetRejected
from backend.geometry.rays import intersect_plane
from backend.perception.click_segment import plane_window, segment_at
from backend.perception.detection import box_iou
from backend.perception.oracles import BODY_ID_MASK
from tests.support.grasp_sim import grasp_sim, world_before_bottle

CLICK = Settings().perception.click


def table_with_a_mug() -> np.ndarray:
    """A wood-like table top (streaks of two browns) with a blue mug and a white carton standing on it."""
    rng = np.random.default_rng(3)
    image = np.empty((240, 320, 3), np.uint8)
    streaks = (np.sin(np.arange(320) / 7.0) > 0)[None, :, None]
    image[:] = np.where(streaks, (120, 80, 45), (140, 95, 55))
    image = np.clip(image + rng.normal(0, 6, image.shape), 0, 255).astype(np.uint8)
    image[90:150, 100:140] = (40, 60, 170)  # the mug
    image[100:135, 200:260] = (235, 235, 230)  # the carton beside it
    return image


def test_a_click_on_an_object_cuts_out_that_object_and_not_its_neighbour():
    image = table_with_a_mug()
    mug = segment_at(image, (120, 120), CLICK)
    assert float(box_iou(mug.box_xyxy_px, [(100, 90, 140, 150)])[0]) >= 0.9
    carton = segment_at(image, (230, 118), CLICK)
    assert float(box_iou(carton.box_xyxy_px, [(200, 100, 260, 135)])[0]) >= 0.9
    assert not (mug.mask & carton.mask).any()


@pytest.mark.parametrize("click", [(-1, 10), (320, 10), (10, 240), (float("nan"), 5), (5, float("inf"))])
def test_a_click_off_the_image_is_refused_with_the_reason(click):
    with pytest.raises(TargetRejected, match="outside"):
        segment_at(table_with_a_mug(), click, CLICK)


def test_a_window_that_does_not_hold_the_click_or_leaves_no_background_is_refused():
    with pytest.raises(TargetRejected, match="window"):
        segment_at(table_with_a_mug(), (120, 120), CLICK, (0, 0, 50, 50))
    all_object = CLICK.model_copy(update={"core_share": 1.0})
    with pytest.raises(TargetRejected, match="could not be cut out"):
        segment_at(table_with_a_mug(), (160, 120), all_object, (0, 0, 320, 240))


def test_on_the_robot_the_window_is_as_wide_as_a_graspable_object_where_the_click_meets_the_support_plane():
    from backend.geometry.camera import PinholeCamera
    from backend.geometry.transforms import make_transform
    from robot_adapters.interface import BasePose, CameraFrame

    # A camera 1 m up looking straight down (optical z along -z of the base): the plane 0.7 m up is 0.3 m away.
    down = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    camera = PinholeCamera(320, 240, 300.0, 300.0, 160.0, 120.0)
    frame = CameraFrame(
        "top", np.zeros((240, 320, 3), np.uint8), camera, 0.0, {}, BasePose(0, 0, 0), make_transform(down, (0, 0, 1.0))
    )
    (x0, y0, x1, y1), widest_px = plane_window(frame, (160.0, 120.0), 0.7, CLICK)
    assert (x1 - x0) == pytest.approx(300.0 * CLICK.window_side_m / 0.3, abs=2)
    assert widest_px == pytest.approx(300.0 * CLICK.object_max_width_m / 0.3, rel=1e-3)
    assert (x0 + x1) / 2 == pytest.approx(160.0, abs=1) and (y0 + y1) / 2 == pytest.approx(120.0, abs=1)
    assert plane_window(frame, (160.0, 120.0), 1.5, CLICK) is None  # the plane is behind the camera


def test_bench_click_cuts_out_the_objects_of_a_simulated_table_and_prints_figures_per_kind(capsys):
    from backend.cli.main import main

    assert main(["bench", "click", "--scenes", "2", "--seed", "5", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    overall = report["figures"]["all"]
    assert overall["clicks"] >= 3 and "bottle" in report["figures"]
    assert overall["found"] >= 0.6 and overall["box_iou_mean"] > 0.5


def test_a_click_on_an_object_no_detector_boxes_places_it_at_its_foot_not_where_its_ray_meets_the_table():
    # The sim-oracle detector boxes the bottle only: the cup beside it is an object of no class.
    with grasp_sim(world_before_bottle(trial=0, distance_m=0.9)) as (sim, machine):
        # The table's height as a look at it measures it (two views give it to about a centimetre).
        machine.perceiver.support.measure(sim.truth.support_height_m() + 0.005, 0.01)
        p = sim.truth.target_in_base()
        tilt = math.atan2(1.15 - p[2], math.hypot(p[0], p[1]))
        sim.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [math.atan2(p[1], p[0]), tilt], 0.4)
        frame = machine.perceiver.capture("top")
        _, _, mask = sim.truth.last_segmentation()
        cups = [prop.body for prop in sim.world.distractors if prop.kind == "cup"]
        visible = [body for body in cups if ((mask & BODY_ID_MASK) == body).sum() >= 100]
        assert visible, "world 0 shows a cup beside the bottle"
        rows, cols = np.nonzero((mask & BODY_ID_MASK) == visible[0])
        click = (float(np.median(cols)), float(np.median(rows)))
        truth = sim.truth.object_centre_in_base(visible[0])
        point = machine.perceiver.point_from_pixel(frame, click)
        behind, _ = intersect_plane(frame.ray_base(click), (0, 0, sim.truth.support_height_m()), (0, 0, 1))
    off = float(np.linalg.norm(point[:2] - truth[:2]))
    assert off <= 0.04
    assert off < 0.5 * float(np.linalg.norm(behind[:2] - truth[:2]))
