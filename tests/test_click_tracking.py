"""An object the operator clicks that no class covers becomes the target, and every later look finds it again by
its appearance: the first cut's colours, a patch renewed at each look, along the last look's ray."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from backend.benchmarks.sim_runs import click_target, face_target
from backend.config import Settings
from backend.errors import TargetRejected
from backend.perception.clicked_object import colour_histogram, histogram_similarity, template_peaks
from backend.perception.detection import box_iou
from backend.perception.oracles import BODY_ID_MASK
from backend.planner.perceiver import CLICKED_LABEL
from backend.planner.records import SessionStatus
from robot_adapters.sim.scenario import TargetSpec, generate_world
from tests.support.grasp_sim import DATASHEET_SCENARIO, grasp_sim, remove_bottle, world_before_bottle

CAN_TRIAL = 2  # a can standing clear of its neighbours: a click on it cuts out the can alone


def _scene(rng: np.random.Generator) -> np.ndarray:
    image = rng.integers(90, 140, (240, 320, 3)).astype(np.uint8)
    image[:, :, 2] //= 2  # a brownish, noisy table
    return image


def test_the_patch_is_found_where_it_moved_and_at_the_size_it_now_shows():
    rng = np.random.default_rng(0)
    image = _scene(rng)
    image[100:140, 60:80] = (200, 30, 30)
    image[100:110, 60:80] = (220, 220, 225)
    patch = image[95:145, 55:85].copy()
    later = _scene(rng)
    later[90:150, 200:230] = (200, 30, 30)  # 1.5 times as large, elsewhere
    later[90:105, 200:230] = (220, 220, 225)
    (centre, score, _), *_ = template_peaks(later, patch, (0.7, 1.0, 1.5), 3)
    assert score > 0.6 and math.dist(centre, (215, 120)) < 8


def test_colours_match_the_same_object_and_not_the_table():
    rng = np.random.default_rng(1)
    image = _scene(rng)
    image[100:140, 60:80] = (200, 30, 30)
    mask = np.zeros(image.shape[:2], bool)
    mask[100:140, 60:80] = True
    table = np.zeros_like(mask)
    table[150:200, 100:200] = True
    again = _scene(rng)
    again[50:70, 10:20] = (195, 35, 28)
    moved = np.zeros_like(mask)
    moved[50:70, 10:20] = True
    reference = colour_histogram(image, mask)
    assert histogram_similarity(reference, colour_histogram(again, moved)) > 0.8
    assert histogram_similarity(reference, colour_histogram(image, table)) < 0.2


def _click_the_cup(sim, machine):
    """Aim the head at the bottle's table, click the middle of the cup beside it (no class: the oracle boxes the
    bottle only); the cup's body id."""
    p = sim.truth.target_in_base()
    tilt = math.atan2(1.15 - p[2], math.hypot(p[0], p[1]))
    sim.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [math.atan2(p[1], p[0]), tilt], 0.4)
    sim.adapter.select_camera("top")
    sim.adapter.camera_frame()
    _, _, mask = sim.truth.last_segmentation()
    cups = [prop.body for prop in sim.world.distractors if prop.kind == "cup"]
    cup = next(body for body in cups if ((mask & BODY_ID_MASK) == body).sum() >= 100)
    rows, cols = np.nonzero((mask & BODY_ID_MASK) == cup)
    machine.set_target_pixel("top", (float(np.median(cols)), float(np.median(rows))))
    return cup


def _true_box(sim, body):
    _, _, mask = sim.truth.last_segmentation()
    rows, cols = np.nonzero((mask & BODY_ID_MASK) == body)
    return (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)


def test_a_clicked_object_of_no_class_is_found_again_after_the_robot_steps_aside_and_turns():
    events = []
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.3), listeners=(events.append,)) as (sim, machine):
        cup = _click_the_cup(sim, machine)
        perceiver = machine.perceiver
        assert perceiver.clicked is not None and perceiver.operator_point_odom is None
        clicked = [e for e in events if getattr(e, "kind", None) == "operator"]
        assert clicked[-1].data["action"] == "target_clicked"
        assert machine.plan_info().target_source == "click"  # the page says "fetching: the object clicked"
        first = perceiver.sight("top")
        assert first.target is not None and first.target.label == CLICKED_LABEL
        sim.adapter.move_to(0.0, 0.2, 0.15)  # a side step and a turn: the cup moves across the image
        seen = perceiver.sight("top")
        assert seen.target is not None and seen.target.label == CLICKED_LABEL
        assert float(box_iou(seen.target.box_xyxy_px, [_true_box(sim, cup)])[0]) > 0.3


def test_a_clicked_object_is_not_found_where_it_is_no_longer():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.3)) as (sim, machine):
        cup = _click_the_cup(sim, machine)
        machine.perceiver.sight("top")
        remove_bottle(sim, cup)
        assert machine.perceiver.sight("top").target is None


def test_a_new_target_point_ends_the_click_and_a_click_behind_the_robot_is_refused_whole():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.3)) as (sim, machine):
        _click_the_cup(sim, machine)
        machine.set_target_point((1.0, 0.0, 0.8))
        assert machine.perceiver.clicked is None and machine.perceiver.operator_point_odom is not None
        assert machine.plan_info().target_source == "operator"
        with pytest.raises(TargetRejected):
            machine.set_target_point((-1.0, 0.0, 0.8))


def test_a_can_no_class_covers_is_fetched_from_a_click_on_it():
    """The whole session on the embedded perception: the SSD has no class for cans; the click is the target."""
    spec = DATASHEET_SCENARIO.model_copy(update={"target": TargetSpec(kinds=("can",))})
    world = generate_world(spec, CAN_TRIAL)
    x, y, _ = world.target.position_m
    world = dataclasses.replace(world, robot_start=(x - 1.2, y, 0.3))
    with grasp_sim(world, Settings()) as (sim, machine):
        face_target(sim)
        assert click_target(sim, machine) is None
        assert machine.perceiver.clicked is not None
        machine.run()
        assert machine.session.status is SessionStatus.SUCCEEDED, machine.session.message
        assert sim.truth.held_by() is not None
