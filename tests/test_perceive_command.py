"""`pepper-grasp perceive IMAGE [--target NAME] [--text TEXT] [--json]` on image files."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from backend.cli.main import main
from backend.perception.text_match import fold
from backend.util.images import encode_png

pytest.importorskip("rapidocr")

NAMES = ("IBUPROFEN", "PARACETAMOL")
# Several of OpenCV's faces, sizes and ink colours (BGR), as different labels print them.
PRINTS = [
    (cv2.FONT_HERSHEY_SIMPLEX, 0.8, (40, 40, 200)),
    (cv2.FONT_HERSHEY_DUPLEX, 0.7, (20, 20, 20)),
    (cv2.FONT_HERSHEY_TRIPLEX, 0.9, (150, 60, 20)),
    (cv2.FONT_HERSHEY_COMPLEX_SMALL, 1.1, (30, 120, 30)),
]


def two_medicine_boxes(font: int, scale: float, ink: tuple[int, int, int]) -> np.ndarray:
    """Two white boxes of one shape side by side, differing only by the name printed on them (RGB)."""
    image = np.full((480, 640, 3), 185, np.uint8)
    for left, name in zip((40, 350), NAMES, strict=True):
        cv2.rectangle(image, (left, 150), (left + 250, 330), (245, 245, 245), -1)
        cv2.rectangle(image, (left, 150), (left + 250, 330), (90, 90, 90), 2)
        cv2.putText(image, name, (left + 12, 230), font, scale, ink, 2, cv2.LINE_AA)
        cv2.putText(image, "400 mg", (left + 60, 285), font, 0.7, (30, 30, 30), 1, cv2.LINE_AA)
    return image[:, :, ::-1].copy()


def perceive(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["perceive", *args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def boxes_photo(tmp_path_factory):
    path = tmp_path_factory.mktemp("photos") / "boxes.png"
    path.write_bytes(encode_png(two_medicine_boxes(*PRINTS[0])))
    return path


@pytest.mark.parametrize("prints", PRINTS, ids=["simplex", "duplex", "triplex", "complex-small"])
def test_printed_drug_names_are_read_in_several_faces_and_inks(tmp_path, capsys, prints):
    path = tmp_path / "boxes.png"
    path.write_bytes(encode_png(two_medicine_boxes(*prints)))
    code, out, _ = perceive(capsys, str(path), "--json")
    assert code == 0
    read = {fold(t["text"]) for t in json.loads(out)["texts"]}
    assert {fold(name) for name in NAMES} <= read


@pytest.mark.parametrize(("asked", "left_box"), [("ibuprofen", True), ("Paracétamol", False), ("IBUPR0FEN", True)])
def test_of_two_boxes_that_differ_by_name_the_named_one_is_the_match(boxes_photo, capsys, asked, left_box):
    code, out, _ = perceive(capsys, str(boxes_photo), "--text", asked, "--json")
    assert code == 0
    report = json.loads(out)
    match = report["match"]
    assert match is not None and report["query"] == {"label": None, "text": asked}
    x_centre = (match["box_xyxy_px"][0] + match["box_xyxy_px"][2]) / 2
    assert (x_centre < 320) == left_box
    assert all(isinstance(v, float) for v in match["box_xyxy_px"])
    assert report["image"] == {"path": str(boxes_photo), "width_px": 640, "height_px": 480}


def test_a_name_printed_nowhere_matches_nothing(boxes_photo, capsys):
    code, out, _ = perceive(capsys, str(boxes_photo), "--text", "Amoxicillin", "--json")
    assert code == 0 and json.loads(out)["match"] is None


@pytest.mark.needs_model
def test_a_photograph_of_the_bottle_gets_its_box_and_the_bottle_is_the_match(tmp_path, capsys):
    from tests.test_ssd_detector import render_scene

    scene = render_scene(0, 0.7)
    path = tmp_path / "table.png"
    path.write_bytes(encode_png(scene.image_rgb))
    code, out, _ = perceive(capsys, str(path), "--target", "BOTTLE", "--json")
    assert code == 0
    report = json.loads(out)
    assert any(d["label"] == "Bottle" for d in report["detections"])
    match = report["match"]
    assert match["label"] == "Bottle"  # spelt as the detector's label map spells it
    x0, y0, x1, y1 = match["box_xyxy_px"]
    assert x0 <= scene.bottle_centre_px[0] <= x1 and y0 <= scene.bottle_centre_px[1] <= y1


def test_the_plain_report_names_the_texts_and_the_match(boxes_photo, capsys):
    code, out, _ = perceive(capsys, str(boxes_photo), "--text", "ibuprofen")
    assert code == 0
    assert "'IBUPROFEN'" in out and "match: (no class) 'IBUPROFEN'" in out


def test_an_unknown_class_is_refused_with_the_classes_the_detector_knows(boxes_photo, capsys):
    code, _, err = perceive(capsys, str(boxes_photo), "--target", "spoon")
    assert code == 2 and "no class 'spoon'" in err and "'Bottle'" in err


@pytest.mark.parametrize("kind", ["missing", "not-an-image", "folder", "device", "empty", "cut-short"])
def test_a_bad_file_is_a_clear_one_line_error_not_a_traceback(tmp_path, capsys, boxes_photo, kind):
    path = {
        "missing": tmp_path / "nowhere.png",
        "not-an-image": tmp_path / "notes.png",
        "folder": tmp_path,
        "device": "/dev/zero",
        "empty": tmp_path / "empty.jpg",
        "cut-short": tmp_path / "half.png",
    }[kind]
    if kind == "not-an-image":
        path.write_text("these are words, not pixels")
    if kind == "empty":
        path.write_bytes(b"")
    if kind == "cut-short":
        path.write_bytes(boxes_photo.read_bytes()[:300])
    code, out, err = perceive(capsys, str(path), "--json")
    assert code == 2 and out == ""
    assert err.startswith("pepper-grasp: ") and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


@pytest.mark.parametrize("bad", [["--text", ""], ["--text=-.-"], ["--target", "x" * 101]])
def test_a_query_with_nothing_to_look_for_is_refused(boxes_photo, capsys, bad):
    code, _, err = perceive(capsys, str(boxes_photo), *bad)
    assert code == 2 and "target" in err


def test_a_click_cuts_out_the_object_under_it_with_no_class_and_a_bad_click_is_a_clear_error(tmp_path, capsys):
    image = np.full((240, 320, 3), (130, 90, 50), np.uint8)
    image[90:150, 100:140] = (40, 60, 170)  # an object no detector names
    path = tmp_path / "object.png"
    path.write_bytes(encode_png(image))
    code, out, _ = perceive(capsys, str(path), "--click", "120,120", "--json")
    assert code == 0
    cut = json.loads(out)["click"]
    assert cut["box_xyxy_px"] == [100.0, 90.0, 140.0, 150.0] and cut["area_px"] == 40 * 60
    for bad in ("120", "a,b", "999,10", "nan,10"):
        code, out, err = perceive(capsys, str(path), "--click", bad)
        assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
