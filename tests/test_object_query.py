"""Picking the object an operator names among detections and the texts read on them (object_query.py)."""

from __future__ import annotations

import pytest

from backend.errors import DetectorConfigError
from backend.perception.detection import Detection
from backend.perception.object_query import ObjectQuery, select
from backend.perception.text_reader import TextRead

MIN = 0.6
LEFT_BOX = Detection("Box", 0.8, (10, 10, 110, 110))
RIGHT_BOX = Detection("Box", 0.9, (200, 10, 300, 110))
BOTTLE = Detection("Bottle", 0.95, (400, 0, 450, 150))
READS = [
    TextRead("IBUPROFEN", 0.99, (20, 40, 100, 60)),
    TextRead("400 mg", 0.97, (30, 70, 90, 90)),
    TextRead("PARACETAMOL", 0.98, (205, 40, 295, 60)),
    TextRead("WATER", 0.9, (405, 60, 445, 80)),
    TextRead("ASPIRIN", 0.96, (600, 300, 660, 320)),  # on nothing the detector found
]


def test_of_two_look_alike_boxes_the_one_that_says_the_name_is_picked_even_if_it_scores_lower():
    match = select(ObjectQuery("Box", "ibuprofen"), [RIGHT_BOX, LEFT_BOX, BOTTLE], READS, MIN)
    assert match is not None and match.box_xyxy_px == LEFT_BOX.box_xyxy_px
    assert match.label == "Box" and match.text == "IBUPROFEN 400 mg"
    assert match.score == pytest.approx(0.8)


def test_a_misread_name_still_picks_its_box_and_a_name_on_no_box_picks_none():
    misread = [TextRead("PARACETAM0L", 0.9, (205, 40, 295, 60))]
    assert (
        select(ObjectQuery("Box", "Paracétamol"), [LEFT_BOX, RIGHT_BOX], misread, MIN).box_xyxy_px
        == RIGHT_BOX.box_xyxy_px
    )
    assert select(ObjectQuery("Box", "Amoxicillin"), [LEFT_BOX, RIGHT_BOX], READS, MIN) is None


def test_a_class_alone_picks_its_best_scoring_object_and_other_classes_never():
    match = select(ObjectQuery("box"), [BOTTLE, LEFT_BOX, RIGHT_BOX], READS, MIN)
    assert match.box_xyxy_px == RIGHT_BOX.box_xyxy_px and match.text == "PARACETAMOL"
    assert select(ObjectQuery("Mug"), [BOTTLE, LEFT_BOX], READS, MIN) is None


def test_a_text_alone_is_looked_for_on_every_object_then_where_it_is_printed():
    assert select(ObjectQuery(text="water"), [LEFT_BOX, BOTTLE], READS, MIN).label == "Bottle"
    unclassed = select(ObjectQuery(text="aspirin"), [LEFT_BOX, BOTTLE], READS, MIN)
    assert unclassed.label is None and unclassed.box_xyxy_px == (600, 300, 660, 320)
    # With a class asked for, the text must be on an object of that class.
    assert select(ObjectQuery("Box", "aspirin"), [LEFT_BOX, BOTTLE], READS, MIN) is None


def test_a_class_is_spelt_as_the_detector_spells_it_and_an_unknown_one_names_the_classes_there_are():
    assert ObjectQuery("coffee CUP").resolved(["Bottle", "Coffee cup"]).label == "Coffee cup"
    with pytest.raises(DetectorConfigError, match="no class 'spoon'.*Bottle"):
        ObjectQuery("spoon").resolved(["Bottle", "Coffee cup"])


@pytest.mark.parametrize(
    ("label", "text"),
    [
        (None, None),
        ("", None),
        ("   ", None),
        ("a" * 101, None),
        ("Box\n", None),
        (None, "x" * 101),
        (None, "--"),
        (3, None),
    ],
)
def test_a_query_with_nothing_to_look_for_or_out_of_bounds_is_refused(label, text):
    with pytest.raises(DetectorConfigError):
        ObjectQuery(label, text)


def test_a_name_is_printed_on_the_innermost_object_that_holds_it_not_on_a_box_drawn_round_several():
    group = Detection("Box", 0.95, (0, 0, 320, 120))  # one detection round both cartons, scoring best
    for query in (ObjectQuery("Box", "paracetamol"), ObjectQuery(text="paracetamol")):
        match = select(query, [group, LEFT_BOX, RIGHT_BOX], READS, MIN)
        assert match.box_xyxy_px == RIGHT_BOX.box_xyxy_px
    # With only the group detected, it is what holds the name.
    assert select(ObjectQuery("Box", "paracetamol"), [group], READS, MIN).box_xyxy_px == group.box_xyxy_px


def test_a_text_with_no_class_is_never_looked_for_on_the_furniture_the_objects_stand_on():
    table = Detection("Table", 0.9, (0, 0, 700, 400))
    # The carton that says Aspirin is not detected: its print is the match, not the table round it.
    match = select(ObjectQuery(text="aspirin"), [table, LEFT_BOX], READS, MIN)
    assert match.label is None and match.box_xyxy_px == (600, 300, 660, 320)
    assert select(ObjectQuery(text="ibuprofen"), [table, LEFT_BOX], READS, MIN).box_xyxy_px == LEFT_BOX.box_xyxy_px
    # Asked for by class, the table is a candidate like any other object.
    assert select(ObjectQuery("table", "aspirin"), [table], READS, MIN).label == "Table"


def test_a_name_is_on_the_box_that_holds_its_print_whole_and_a_box_far_wider_than_a_name_alone_is_not_its_object():
    stray = Detection("Box", 0.9, (50, 0, 250, 120))  # half over the right carton, scoring best
    match = select(ObjectQuery(text="paracetamol"), [stray, RIGHT_BOX], READS, MIN)
    assert match.box_xyxy_px == RIGHT_BOX.box_xyxy_px
    # The carton behind, its box overlapping the named one's and smaller, holds only part of the name.
    behind = Detection("Box", 0.95, (240, 5, 338, 100))
    for query in (ObjectQuery(text="paracetamol"), ObjectQuery("Box", "paracetamol")):
        assert select(query, [behind, RIGHT_BOX], READS, MIN).box_xyxy_px == RIGHT_BOX.box_xyxy_px
    scene_wide = Detection("Box", 0.5, (0, 0, 640, 480))  # the name spans an eighth of it
    alone = select(ObjectQuery(text="paracetamol"), [scene_wide], READS, MIN)
    assert alone.label is None and alone.box_xyxy_px == (205, 40, 295, 60)  # the print itself
    # Asked for as a Box, the wide box is still a box that carries the name.
    assert select(ObjectQuery("Box", "paracetamol"), [scene_wide], READS, MIN).box_xyxy_px == (0, 0, 640, 480)
