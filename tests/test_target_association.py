"""Which box is the target: one look at a look-alike elsewhere on the table (a mug the detector calls a
bottle) must neither replace the target's track nor be measured in its place; two bottom looks that agree
with each other, not with a top-camera track, take it over (the top camera had the wrong object).

The simulator renders the real scene; the detector boxes the bottle and, labelled "Bottle" too, a box
standing 0.35 m beside it on the table, from the segmentation mask; depth is the support plane's geometry.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.perception.depth import TARGET_HEIGHT_FRACTION, SupportPlaneDepth
from backend.perception.detection import Detection, check_image
from backend.perception.look import TargetLook
from backend.perception.oracles import BODY_ID_MASK
from backend.planner.grasp_geometry import aim_head
from robot_adapters.sim.scenario import Placed
from tests.support.grasp_sim import grasp_sim, world_before_bottle

LOOK_ALIKE_BESIDE_M = 0.35  # beyond the hand-over gate (0.15 m), inside the bottom camera's view at 0.7 m


class LookAlikeDetector:
    """Boxes from the last rendered frame's segmentation: the bottle, and the look-alike, both "Bottle"."""

    name = "look-alike"

    def __init__(self, truth, look_alike_body: int) -> None:
        self.truth, self.look_alike_body = truth, look_alike_body
        self.show = {"bottle", "look-alike"}

    def detect(self, image_rgb: np.ndarray) -> list[Detection]:
        check_image(image_rgb)
        _, _, mask = self.truth.last_segmentation()
        found = []
        for what, body in (("bottle", self.truth.target_body), ("look-alike", self.look_alike_body)):
            rows, cols = np.nonzero((mask & BODY_ID_MASK) == body)
            if what in self.show and len(rows) >= 4:
                found.append(Detection("Bottle", 0.9, (cols.min(), rows.min(), cols.max() + 1.0, rows.max() + 1.0)))
        return found


@pytest.fixture()
def scene():
    world = world_before_bottle(trial=0, distance_m=0.7)
    x, y, z = world.target.position_m
    mug = Placed("box", (x, y + LOOK_ALIKE_BESIDE_M, z), 0.0, 0.12, 0.08, 0.3, (0.9, 0.9, 0.9))
    world = dataclasses.replace(world, distractors=(mug,))
    with grasp_sim(world) as (sim, machine):
        perceiver = machine.perceiver
        detector = LookAlikeDetector(sim.truth, sim.world.distractors[0].body)
        perceiver.look = TargetLook(detector, "bottle", zoom_factors=())
        table = SupportPlaneDepth(z)
        perceiver.depth = {"top": table, "bottom": table}
        yield sim, machine, detector


def true_target(sim) -> np.ndarray:
    return sim.truth.target_point_in_base(TARGET_HEIGHT_FRACTION)


def look(scene, camera: str, shown: set[str]):
    """A look from `camera`, aimed at the bottle, with the detector boxing only what `shown` names."""
    sim, machine, detector = scene
    detector.show = shown
    adapter = machine.perceiver.adapter
    yaw, pitch = aim_head(machine.model, adapter.state().joints_rad, camera, true_target(sim))
    adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], 0.35)
    return machine.perceiver.sight(camera)


def test_a_first_bottom_look_that_sees_only_a_far_look_alike_is_refused_and_the_track_stays(scene):
    perceiver = scene[1].perceiver
    assert look(scene, "top", {"bottle"}).estimate is not None
    before = perceiver.target_in_base().copy()

    seen = look(scene, "bottom", {"look-alike"})

    assert seen.refused and seen.track_gap_m > 0.3
    assert "refused" in seen.depth_error
    assert np.linalg.norm(perceiver.target_in_base() - before) < 1e-6


def test_with_the_bottle_and_a_look_alike_in_view_the_bottle_is_measured(scene):
    sim, perceiver = scene[0], scene[1].perceiver
    look(scene, "top", {"bottle"})

    seen = look(scene, "bottom", {"bottle", "look-alike"})

    assert len(seen.look.confirmed) == 2
    assert not seen.refused
    assert np.linalg.norm(seen.estimate.point_base_m[:2] - true_target(sim)[:2]) < 0.05
    assert np.linalg.norm(perceiver.target_in_base()[:2] - true_target(sim)[:2]) < 0.05


def test_two_bottom_looks_at_the_bottle_take_over_a_track_the_top_camera_had_of_a_look_alike(scene):
    sim, perceiver = scene[0], scene[1].perceiver
    look(scene, "top", {"look-alike"})
    assert np.linalg.norm(perceiver.target_in_base()[:2] - true_target(sim)[:2]) > 0.3

    first, second = look(scene, "bottom", {"bottle"}), look(scene, "bottom", {"bottle"})

    assert first.refused  # one look alone could be of a look-alike
    assert not second.refused
    assert np.linalg.norm(perceiver.target_in_base()[:2] - true_target(sim)[:2]) < 0.05
