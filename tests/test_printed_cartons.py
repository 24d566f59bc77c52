"""Medicine cartons with real printed names: their print, their place in a scenario, and their names read back
off the simulated bottom camera (meshes/printed_text.py, meshes/cartons.py, scenario.CartonSpec,
perception/object_text.py, benchmarks/label_bench.py)."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from backend.config import Settings
from backend.errors import ScenarioError
from backend.perception.detection import Detection
from backend.perception.object_text import crop_around, merged, read_on_box, read_scene
from backend.perception.text_match import fold
from backend.perception.text_reader import TextRead, build_text_reader
from robot_adapters.sim.meshes.cartons import CartonPrint, carton_texture
from robot_adapters.sim.meshes.printed_text import PRINT_FONTS, print_line
from robot_adapters.sim.scenario import CartonSpec, ScenarioSpec, generate_world, parse_scenario

pytest.importorskip("rapidocr")

SETTINGS = Settings()
TEXT = SETTINGS.perception.text


@pytest.fixture(scope="module")
def reader():
    return build_text_reader(TEXT)


def label(text: str, font: str, size_px: tuple[int, int] = (120, 400)) -> np.ndarray:
    canvas = np.full((*size_px, 3), 240, np.uint8)
    print_line(canvas, text, (10, 10, size_px[1] - 10, size_px[0] - 10), (25, 30, 60), font)
    return canvas


@pytest.mark.parametrize("font", sorted(PRINT_FONTS))
def test_a_printed_name_is_real_text_that_the_reader_reads_back_in_every_font(reader, font):
    reads = reader.read(label("Amlodipine", font))
    assert [fold(r.text) for r in reads] == [fold("Amlodipine")]


def test_print_is_fitted_to_its_box_and_refuses_what_no_label_could_carry():
    canvas = np.zeros((100, 300, 3), np.uint8)
    x0, y0, x1, y1 = print_line(canvas, "Ibuprofen", (20, 30, 280, 70), (255, 255, 255))
    assert 20 <= x0 and x1 <= 280 and 30 <= y0 and y1 <= 72
    inked = np.argwhere(canvas.max(axis=2) > 0)
    assert inked[:, 0].min() >= 28 and inked[:, 0].max() <= 72  # nothing drawn outside the box
    for text in ("", "x" * 41, "Paracétamol", "two\nlines"):
        with pytest.raises(ValueError):
            print_line(canvas, text, (0, 0, 300, 100), (255, 255, 255))
    with pytest.raises(ValueError, match="unknown print font"):
        CartonPrint("Ibuprofen", font="comic")


def test_a_carton_carries_its_name_on_both_broad_faces_at_true_proportions(reader):
    size = (0.025, 0.11, 0.06)  # thickness, width, height
    atlas = carton_texture(CartonPrint("Omeprazole", font="serif"), size)
    rows, cols = atlas.shape[:2]
    # +x is the atlas's first cell of the top row, -x the first of the bottom row.
    for face in (atlas[: rows // 2, : cols // 3], atlas[rows // 2 :, : cols // 3]):
        # The mesh stretches the square cell to 0.11 x 0.06 m: undo that to see the face as it is printed.
        seen = cv2.resize(face, (face.shape[1], int(face.shape[1] * size[2] / size[1])))
        assert "omeprazole" in {fold(r.text) for r in reader.read(seen)}


def test_scenarios_put_no_cartons_on_the_table_unless_asked_and_cartons_leave_the_rest_of_a_world_as_it_was():
    plain = ScenarioSpec(seed=3)
    assert all(d.kind != "carton" for t in range(10) for d in generate_world(plain, t).distractors)
    with_cartons = plain.model_copy(update={"cartons": CartonSpec(count=(2, 3))})
    for trial in range(10):
        before, after = generate_world(plain, trial), generate_world(with_cartons, trial)
        assert after.target == before.target and after.table == before.table
        assert after.robot_start == before.robot_start
        assert after.distractors[: len(before.distractors)] == before.distractors


def test_look_alike_cartons_differ_by_name_only_stand_near_the_edge_and_clear_of_the_bottle():
    spec = ScenarioSpec(seed=8, cartons=CartonSpec(count=(3, 3), look_alike=True))
    for trial in range(12):
        world = generate_world(spec, trial)
        cartons = [d for d in world.distractors if d.kind == "carton"]
        assert 1 <= len(cartons) <= 3
        names = [c.label_text for c in cartons]
        assert len(set(names)) == len(names) and set(names) <= set(spec.cartons.names)
        looks = {(c.width_m, c.depth_m, c.height_m, c.colour, c.label_colour, c.font) for c in cartons}
        assert len(looks) == 1
        table = world.table
        normal = np.array([math.cos(table.yaw_rad), math.sin(table.yaw_rad)])
        edge = np.array(table.centre_m) + normal * table.depth_m / 2
        for c in cartons:
            inside = float((edge - np.array(c.position_m[:2])) @ normal)
            assert spec.cartons.edge_offset_m[0] - 1e-9 <= inside <= spec.cartons.edge_offset_m[1] + 1e-9
            assert math.dist(c.position_m[:2], world.target.position_m[:2]) > 0.1
            assert 0 < c.mass_kg <= 0.08
        along = [float((np.array(c.position_m[:2]) - edge) @ np.array([-normal[1], normal[0]])) for c in cartons]
        assert max(along) - min(along) <= 2 * spec.cartons.cluster_m + 1e-9


@pytest.mark.parametrize(
    ("cartons", "field"),
    [
        ({"count": [0, 7]}, "count"),
        ({"count": [3, 3], "names": ["Ibuprofen", "Aspirin"]}, "names"),
        ({"names": ["Ibuprofen", "Ibuprofen"]}, "names"),
        ({"names": ["<script>alert(1)</script>" * 2]}, "names"),
        ({"fonts": ["gothic"]}, "fonts"),
        ({"width_m": [0.12, 0.08]}, "width_m"),
    ],
)
def test_impossible_carton_specs_name_the_field(cartons, field):
    with pytest.raises(ScenarioError, match=field):
        parse_scenario({"cartons": cartons})


def test_a_box_is_read_from_a_crop_round_it_and_its_reads_come_back_in_the_whole_images_pixels(reader):
    image = np.full((480, 640, 3), 120, np.uint8)
    image[300:360, 400:560] = label("Naproxen", "sans-bold", (60, 160))
    box = Detection("Box", 0.9, (400.0, 300.0, 560.0, 360.0))
    reads = read_on_box(reader, image, box.box_xyxy_px, TEXT)
    assert [fold(r.text) for r in reads] == ["naproxen"]
    assert box.contains(reads[0].centre_px)
    assert read_on_box(reader, image, (10, 10, 18, 18), TEXT) == []  # too small to hold print
    assert read_on_box(reader, image, (float("nan"), 0, 5, 5), TEXT) == []
    assert crop_around((600, 440, 700, 520), image.shape, 0.15) == (585, 428, 640, 480)  # clipped to the image
    # The same print read whole and around its box is one read.
    whole_and_close = read_scene(reader, image, [box], TEXT)
    assert [fold(r.text) for r in whole_and_close] == ["naproxen"]


def test_reads_of_one_print_are_merged_and_reads_of_two_are_kept():
    a = TextRead("Aspirin", 0.9, (0, 0, 100, 20))
    again = TextRead("ASPIRIN", 0.95, (2, 1, 101, 21))
    elsewhere = TextRead("Aspirin", 0.8, (300, 0, 400, 20))
    assert merged([a, again, elsewhere]) == [again, elsewhere]


@pytest.fixture(scope="module")
def label_scene():
    from backend.benchmarks.label_bench import LOOK_ALIKE_CARTONS, make_label_scene

    spec = ScenarioSpec(seed=21, cartons=LOOK_ALIKE_CARTONS)
    rng = np.random.default_rng([spec.seed, 7])
    for trial in range(10):
        scene = make_label_scene(spec, trial, rng, SETTINGS)
        if scene is not None and len(scene.boxes["vga"]) >= 2:
            return scene
    pytest.fail("no scene of seed 21 shows two cartons")


def test_the_bottom_camera_reads_the_named_cartons_name_and_the_name_picks_it_among_look_alikes(label_scene, reader):
    from backend.benchmarks.label_bench import score_scene
    from backend.perception.factory import build_detector

    scene = label_scene
    assert 0.4 <= scene.distance_m < 0.8
    assert set(scene.names.values()) >= {scene.name} and len(set(scene.names.values())) == len(scene.names)
    outcome = score_scene(scene, reader, build_detector(SETTINGS.perception), SETTINGS)
    assert outcome["read_object_vga"] is True
    assert outcome["pick_true_boxes"] == "right"
    assert outcome["pick_detector"] in ("right", "none")  # never another carton


def test_bench_labels_prints_its_figures_for_names_of_the_callers_choosing(capsys):
    from backend.cli.main import main

    names = ("Zolpidem", "Tamsulosin", "Fluoxetine")
    assert main(["bench", "labels", "--scenes", "1", "--seed", "21", "--names", ",".join(names), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scenes"] == 1 and report["camera"] == "bottom"
    overall = report["figures"]["0.40-0.80"]
    assert set(overall["read_exact"]) == {"object_vga", "object_qvga", "frame_vga"}
    assert all(m["name"] in names for m in report["misread"])
