"""A target named by the text printed on it ("the box that says Ibuprofen"): medicine cartons standing on end as
targets among look-alikes (target_kinds.py, scenario.py, meshes/cartons.py), the print read on the close looks
to tell the named one from the others (planner/name_check.py), and the session that asks for it."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from backend.config import Settings
from backend.errors import DetectorConfigError
from backend.perception.click_segment import segment_at
from backend.perception.detection import Detection, box_iou
from backend.perception.text_match import fold
from backend.planner.name_check import NameCheck, name_check
from backend.planner.records import FailureCause
from robot_adapters.sim.meshes.cartons import CartonPrint, carton_texture
from robot_adapters.sim.scenario import CartonSpec, ScenarioSpec, TargetSpec, generate_world

pytest.importorskip("rapidocr")

SETTINGS = Settings()
LOOK_ALIKES = CartonSpec(count=(1, 2), look_alike=True)


def _cartons_spec(seed: int = 4) -> ScenarioSpec:
    return ScenarioSpec(seed=seed, target=TargetSpec(kinds=("carton",)), cartons=LOOK_ALIKES)


@pytest.fixture(scope="module")
def checker() -> NameCheck:
    return name_check(SETTINGS, "placeholder")


def test_a_carton_target_stands_on_end_where_the_bottle_would_its_face_narrow_enough_for_the_hand():
    plain, cartons = ScenarioSpec(seed=4), ScenarioSpec(seed=4, target=TargetSpec(kinds=("carton",)))
    for trial in range(8):
        before, world = generate_world(plain, trial), generate_world(cartons, trial)
        target = world.target
        assert target.kind == "carton" and target.standing and target.label_text in CartonSpec().names
        assert target.position_m == before.target.position_m
        assert dataclasses.replace(world, target=before.target) == before  # nothing else in the world moved
        assert 0.085 <= target.height_m <= 0.125 and 0.05 <= target.width_m <= 0.075  # long side up
        assert 0.018 <= target.depth_m <= 0.035 and 0.02 <= target.mass_kg <= 0.08
        # Its printed face turned within the spread of facing the room, either way round.
        off = math.degrees(math.remainder(target.yaw_rad - world.table.yaw_rad, math.pi))
        assert abs(off) <= 35.0 + 1e-6


def test_look_alikes_of_a_carton_target_share_its_look_and_stance_and_bear_other_names_beside_it():
    spec = _cartons_spec()
    seen = 0
    for trial in range(10):
        world = generate_world(spec, trial)
        target = world.target
        others = [d for d in world.distractors if d.kind == "carton"]
        seen += len(others)
        for other in others:
            assert other.label_text != target.label_text
            look = ("depth_m", "width_m", "height_m", "colour", "label_colour", "ink_colour", "font", "standing")
            assert all(getattr(other, k) == getattr(target, k) for k in look)
            assert math.dist(other.position_m[:2], target.position_m[:2]) <= LOOK_ALIKES.cluster_m + 0.1
    assert seen >= 10


def test_a_standing_cartons_name_runs_up_its_long_side_and_reads_back_turned_upright(checker):
    size = (0.025, 0.06, 0.11)  # thickness, face width, long side up
    atlas = carton_texture(CartonPrint("Omeprazole", font="sans-bold"), size, standing=True)
    rows, cols = atlas.shape[:2]
    face = atlas[: rows // 2, : cols // 3]
    seen = cv2.resize(face, (int(face.shape[0] * size[1] / size[2]), face.shape[0]))  # the face as printed
    upright = np.ascontiguousarray(np.rot90(seen, k=-1))
    assert "omeprazole" in {fold(r.text) for r in checker.reader.read(upright)}
    # Laid on its edge, the same carton's print runs along it: the standing print is not the lying one.
    assert not np.array_equal(carton_texture(CartonPrint("Omeprazole"), size), atlas)


@pytest.fixture(scope="module")
def named_scene():
    """The bottom camera's VGA view, 0.4-0.8 m off, of a standing carton target with a look-alike beside it."""
    from backend.benchmarks.label_bench import make_label_scene

    spec = _cartons_spec(seed=31)
    rng = np.random.default_rng([spec.seed, 3])
    for trial in range(12):
        scene = make_label_scene(spec, trial, rng, SETTINGS)
        if scene is not None and len(scene.boxes["vga"]) >= 2 and scene.distance_m < 0.6:
            return scene
    pytest.fail("no scene of seed 31 shows two cartons within 0.6 m")


def _found(scene, text: str, near_body: int) -> tuple[Detection | None, list]:
    """What the close look finds for `text`, the track expecting the target about where `near_body` stands."""
    from backend.perception.factory import build_detector

    image = scene.frames["vga"]
    checker = name_check(SETTINGS, text)
    detections = build_detector(SETTINGS.perception).detect(image)
    x0, y0, x1, y1 = scene.boxes["vga"][near_body]
    half = 0.75 * max(x1 - x0, y1 - y0)  # about the 0.2 m read window at this range
    region = ((x0 + x1) / 2 - half, (y0 + y1) / 2 - half, (x0 + x1) / 2 + half, (y0 + y1) / 2 + half)
    click = SETTINGS.perception.click

    def cut(pixel):
        return Detection("cut", 1.0, segment_at(image, pixel, click).box_xyxy_px)

    return checker.find(image, detections, [region], cut, "Box")


def _carton_under(scene, box: Detection) -> int:
    boxes = scene.boxes["vga"]
    bodies = list(boxes)
    overlaps = box_iou(box.box_xyxy_px, [boxes[b] for b in bodies])
    return bodies[int(np.argmax(overlaps))]


def test_the_close_look_finds_the_carton_that_bears_the_name_among_look_alikes_whichever_is_asked(named_scene):
    scene = named_scene
    right = 0
    for body in scene.boxes["vga"]:
        found, reads = _found(scene, scene.names[body], near_body=body)
        if found is not None:
            assert found.label == "Box" and _carton_under(scene, found) == body, [r.text for r in reads]
            right += 1
        # The track on a look-alike beside it: never taken for the one named.
        for other in scene.boxes["vga"]:
            if other != body:
                found, _ = _found(scene, scene.names[body], near_body=other)
                assert found is None or _carton_under(scene, found) == body
    assert right >= 1
    found, _ = _found(scene, "Zolmitriptan", near_body=scene.target)  # a name on no carton in view
    assert found is None


def test_a_name_read_on_the_tracked_object_counts_for_it_and_a_look_without_it_counts_against(checker):
    box = Detection("Box", 0.5, (100.0, 100.0, 160.0, 220.0))
    check = NameCheck("Ibuprofen", checker.reader, SETTINGS.perception.text)
    from backend.perception.text_reader import TextRead

    reading = check.reading_on(box, [TextRead("Paracetamol", 0.9, (110.0, 120.0, 150.0, 200.0))])
    assert reading.similarity < SETTINGS.perception.text.match_min_similarity
    check.looked(reading, found=False)
    check.looked(None, found=False)
    assert not check.verified and check.unread_looks == 2
    assert "'Paracetamol'" in check.why_not() and "2 close looks" in check.why_not()
    check.looked(None, found=True)
    assert check.verified and check.unread_looks == 0


def test_an_object_set_aside_is_left_out_near_where_it_stood_and_nowhere_else(checker):
    check = NameCheck("Ibuprofen", checker.reader, SETTINGS.perception.text)
    check.verified = True
    check.set_aside(np.array([1.0, 0.5, 0.72]))
    assert not check.verified  # the next object is checked afresh
    radius = SETTINGS.perception.text.set_aside_radius_m
    assert check.is_set_aside(np.array([1.0 + 0.7 * radius, 0.5, 0.7]))
    assert not check.is_set_aside(np.array([1.0, 0.5 + 1.5 * radius, 0.72]))


def test_a_text_no_print_could_carry_or_no_reader_to_read_it_is_refused():
    for text in ("", "   ", "!!!", "x" * 201, "two\nlines"):
        with pytest.raises(DetectorConfigError):
            name_check(SETTINGS, text)
    unread = SETTINGS.model_copy(
        update={
            "perception": SETTINGS.perception.model_copy(
                update={"text": SETTINGS.perception.text.model_copy(update={"reader": "none"})}
            )
        }
    )
    with pytest.raises(DetectorConfigError, match="needs a text reader"):
        name_check(unread, "Ibuprofen")


def test_a_named_object_not_found_sends_the_session_back_to_search_while_searches_remain():
    from backend.planner.machine import GraspMachine
    from backend.planner.records import Phase

    class Ctx:
        def observe(self, item):
            pass

    machine = GraspMachine.__new__(GraspMachine)
    machine.settings = SETTINGS
    machine.plan = type("Plan", (), {"searches": 1, "grasp_attempts": 0, "hand": "right"})()
    assert machine._recover(Ctx(), Phase.REFINE, FailureCause.TEXT_NOT_FOUND) is Phase.SEARCH
    machine.plan.searches = SETTINGS.grasp.max_searches
    assert machine._recover(Ctx(), Phase.REFINE, FailureCause.TEXT_NOT_FOUND) is None
