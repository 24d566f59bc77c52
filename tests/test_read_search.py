"""Finding a target named by its print at a table: the table's top and what stands on it found with no class
(perception/support_objects.py), and where to stand to read each object (planner/read_stance.py)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from backend.perception.detection import Detection
from backend.perception.support_objects import objects_on_table, table_top
from backend.planner.read_stance import nearest_side, read_stance, side_points, table_footprint

TABLE = np.array([[0.0, 0.0], [1.2, 0.0], [1.2, 0.8], [0.0, 0.8]])  # 1.2 x 0.8 m, its front edge along y = 0


def test_a_tables_footprint_is_the_smallest_rectangle_round_the_points_seen_of_its_top():
    rng = np.random.default_rng(1)
    points = rng.uniform([0.0, 0.0], [1.2, 0.8], (200, 2))
    corners = table_footprint(np.vstack([points, TABLE]))
    assert corners is not None
    assert sorted(np.round(np.linalg.norm(corners - corners.mean(axis=0), axis=1), 2)) == [0.72] * 4
    assert table_footprint(points[:3]) is None  # too few points outline nothing
    assert table_footprint(np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.2, 0.001]])) is None  # a line
    assert table_footprint(np.array([[np.nan, 0.0]] * 8)) is None


def test_an_object_near_the_front_edge_is_read_from_in_front_of_it_facing_it():
    place = np.array([0.9, 0.05])  # 5 cm in from the front edge, near the right end
    distance, normal = nearest_side(TABLE, place)
    assert distance == pytest.approx(0.05) and normal == pytest.approx([0.0, -1.0])
    stance, heading = read_stance(TABLE, place, 0.6)
    assert stance == pytest.approx([0.9, -0.55]) and heading == pytest.approx(math.pi / 2)
    # One near a short end is read from that end.
    stance, heading = read_stance(TABLE, np.array([1.15, 0.4]), 0.6)
    assert stance == pytest.approx([1.75, 0.4]) and heading == pytest.approx(math.pi)


def test_a_tables_sides_as_route_obstacles_run_all_round_it():
    points = side_points(TABLE, 0.1)
    assert len(points) == 40
    assert np.all((points >= -1e-9) & (points <= [1.2 + 1e-9, 0.8 + 1e-9]))


def _table_scene() -> tuple[np.ndarray, Detection, list[tuple[int, int, int, int]]]:
    """A wooden table top seen a metre off (a quadrilateral of brown grain), legs below, on a grey floor, with
    a white carton, a blue mug and a red can on it, each a few hundred pixels."""
    rng = np.random.default_rng(5)
    image = np.full((480, 640, 3), (190, 186, 178), np.uint8)  # floor and wall
    image[:150] = (150, 150, 148)
    top = np.array([[120, 170], [520, 170], [600, 330], [40, 330]], np.int32)
    grain = np.clip(np.array([120, 72, 38]) + rng.normal(0, 9, (480, 640, 1)), 0, 255).astype(np.uint8)
    mask = np.zeros((480, 640), np.uint8)
    cv2.fillPoly(mask, [top], 1)
    image[mask > 0] = grain[mask > 0]
    for x in (60, 570):
        image[330:460, x : x + 14] = (96, 58, 30)  # legs, the top's colour darker
    objects = [(200, 230, 220, 275), (330, 250, 354, 278), (450, 215, 466, 245)]  # as small as a table away
    for (x0, y0, x1, y1), colour in zip(objects, ((245, 245, 240), (40, 70, 200), (200, 30, 35)), strict=True):
        image[y0:y1, x0:x1] = colour
    return image, Detection("Table", 0.6, (30.0, 160.0, 610.0, 465.0)), objects


def test_what_stands_on_a_table_is_found_with_no_class_as_what_breaks_up_its_top():
    image, table, objects = _table_scene()
    found = objects_on_table(image, table)
    for x0, y0, x1, y1 in objects:
        overlaps = [
            max(0.0, min(x1, b.box_xyxy_px[2]) - max(x0, b.box_xyxy_px[0]))
            * max(0.0, min(y1, b.box_xyxy_px[3]) - max(y0, b.box_xyxy_px[1]))
            / ((x1 - x0) * (y1 - y0))
            for b in found
        ]
        assert max(overlaps) >= 0.7, (x0, y0, [d.box_xyxy_px for d in found])
    assert len(found) <= 5  # the grain, the legs and the floor are no objects


def test_the_tops_outline_leaves_out_its_legs_and_a_box_with_no_top_in_it_has_none():
    image, table, _ = _table_scene()
    top = table_top(image, table)
    assert top is not None
    assert top.outline_px[:, 1].max() <= 340  # the legs below the top (to 460 px) are not in its outline
    assert top.outline_px[:, 1].min() >= 160
    floor_only = Detection("Table", 0.6, (0.0, 340.0, 30.0, 470.0))
    assert table_top(image, Detection("Table", 0.6, (0.0, 0.0, 10.0, 10.0))) is None
    assert objects_on_table(image, floor_only) == [] or table_top(image, floor_only) is not None
