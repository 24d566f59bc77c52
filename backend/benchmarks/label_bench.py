"""`pepper-grasp bench labels`: drug names read off medicine cartons by the bottom camera at 0.4-0.8 m, and the
named carton told apart from look-alikes.

Each scene is a seeded world with two or three cartons standing near the table's edge (the scenario's
`cartons`, or look-alikes of one size, colour and font when it has none), one of them named. The robot stands
facing the named carton, its camera 0.4-0.8 m from it, its head aimed with the bottom camera, and takes one
VGA frame and one QVGA frame. Scored, per distance band:

- `read_exact`: the named carton's name read exactly (letter case aside) around its true box (the
  simulator's segmentation), at VGA and at QVGA; and read from the whole VGA frame, the single-pass figure.
- `right_object`: asked for the name, which carton `object_query.select` picks, among the true boxes of every
  carton in view (the reader's part alone) and among the embedded detector's boxes (the product's pipeline:
  detect, read the frame and around each box, select). A pick is right when the carton whose true box it
  overlaps most is the named one, wrong when that is another carton or it overlaps none, none when nothing
  matched.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import sys
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from backend.config import Settings
from backend.pepper import HEAD_PITCH_LIMITS_RAD
from backend.perception.detection import Detection, box_iou
from backend.perception.factory import BACKGROUND_LABELS, build_detector
from backend.perception.object_query import ObjectQuery, select
from backend.perception.object_text import read_on_box, read_scene
from backend.perception.oracles import BODY_ID_MASK
from backend.perception.text_match import fold
from backend.perception.text_reader import TextRead, TextReader, build_text_reader
from robot_adapters.sim.scenario import CartonSpec, ScenarioSpec, generate_world
from robot_adapters.sim.session import SimSession

BANDS_M = ((0.40, 0.60), (0.60, 0.80))
LOOK_ALIKE_CARTONS = CartonSpec(count=(2, 3), look_alike=True)
BOTTOM_CAMERA_PITCH_RAD = 0.698132  # its optical axis below the head's
BOTTOM_CAMERA_HEIGHT_M = 1.02  # above the floor with the head level, near enough to place the robot
CAMERA_AHEAD_M = 0.06  # of the base's centre
MIN_CARTON_PIXELS = 150  # at VGA: a carton showing less is not in view
RESOLUTIONS = ("vga", "qvga")


@dataclass(frozen=True)
class LabelScene:
    band: str
    distance_m: float
    name: str
    frames: dict[str, np.ndarray]  # resolution -> RGB image
    boxes: dict[str, dict[int, tuple[float, float, float, float]]]  # resolution -> carton body -> true box
    target: int  # the named carton's body
    names: dict[int, str]  # every carton's body -> its name


def band_name(band: tuple[float, float]) -> str:
    return f"{band[0]:.2f}-{band[1]:.2f}"


def band_of(distance_m: float) -> str | None:
    for band in BANDS_M:
        if band[0] <= distance_m < band[1]:
            return band_name(band)
    return None


def exact_read(name: str, reads: list[TextRead]) -> bool:
    """Whether a read, or one of its words, is the name letter for letter (case and accents aside)."""
    wanted = fold(name)
    return any(wanted == fold(r.text) or wanted in (fold(w) for w in r.text.split()) for r in reads)


def _boxes_of(mask: np.ndarray, bodies) -> dict[int, tuple[float, float, float, float]]:
    ids = mask & BODY_ID_MASK
    boxes = {}
    for body in bodies:
        rows, cols = np.nonzero(ids == body)
        qvga_to_vga = 4 if mask.shape[1] < 640 else 1  # the pixel floor is a VGA count
        if len(rows) * qvga_to_vga >= MIN_CARTON_PIXELS:
            boxes[body] = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
    return boxes


def make_label_scene(spec: ScenarioSpec, trial: int, rng: np.random.Generator, settings: Settings):
    """One scene, or None when the drawn stance leaves the named carton out of view or out of the bands."""
    world = generate_world(spec, trial % spec.trials)
    cartons = [d for d in (world.target, *world.distractors) if d.kind == "carton"]
    if not cartons:
        return None
    named = cartons[int(rng.integers(len(cartons)))]
    wanted = float(rng.uniform(BANDS_M[0][0], BANDS_M[-1][1]))
    drop = BOTTOM_CAMERA_HEIGHT_M - (named.position_m[2] + named.height_m / 2)
    horizontal = math.sqrt(max(wanted * wanted - drop * drop, 0.0)) + CAMERA_AHEAD_M
    facing = world.table.yaw_rad + math.pi
    lateral = float(rng.uniform(-0.08, 0.08))
    x = named.position_m[0] - horizontal * math.cos(facing) - lateral * math.sin(facing)
    y = named.position_m[1] - horizontal * math.sin(facing) + lateral * math.cos(facing)
    world = dataclasses.replace(world, robot_start=(x, y, facing))
    with SimSession(world, settings.sim.model_copy(update={"realtime_factor": 0.0})) as sim:
        adapter, truth = sim.adapter, sim.truth
        adapter.connect()
        names = truth.printed_objects()
        target = next(body for body, text in names.items() if text == named.label_text)
        point = truth.object_centre_in_base(target)
        neck_height = 0.820 + 0.1699
        pitch = math.atan2(neck_height + 0.11 - point[2], math.hypot(point[0], point[1])) - BOTTOM_CAMERA_PITCH_RAD
        pitch = min(max(pitch, HEAD_PITCH_LIMITS_RAD[0]), HEAD_PITCH_LIMITS_RAD[1])
        adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [math.atan2(point[1], point[0]), pitch], 0.4)
        frames, boxes, distance = {}, {}, 0.0
        for resolution in RESOLUTIONS:
            adapter.select_camera("bottom", resolution)
            frame = adapter.camera_frame()
            _, _, mask = truth.last_segmentation()
            frames[resolution] = frame.image_rgb
            boxes[resolution] = _boxes_of(mask, names)
            distance = float(np.linalg.norm(point - frame.T_base_camera[:3, 3]))
    band = band_of(distance)
    if band is None or target not in boxes["vga"] or target not in boxes["qvga"]:
        return None
    return LabelScene(band, distance, named.label_text, frames, boxes, target, names)


def _pick(match, boxes: dict[int, tuple[float, float, float, float]], target: int) -> str:
    """right, wrong or none: the carton whose true box overlaps the picked box most (wrong when none does)."""
    if match is None:
        return "none"
    bodies = list(boxes)
    overlaps = box_iou(match.box_xyxy_px, [boxes[b] for b in bodies]) if bodies else np.zeros(0)
    if not bodies or float(overlaps.max()) <= 0.0:
        return "wrong"  # a pick on no carton at all
    return "right" if bodies[int(np.argmax(overlaps))] == target else "wrong"


def score_scene(scene: LabelScene, reader: TextReader, detector, settings: Settings) -> dict:
    text = settings.perception.text
    outcome: dict = {"band": scene.band, "distance_m": round(scene.distance_m, 3), "name": scene.name}
    times = []
    for resolution in RESOLUTIONS:
        t0 = time.perf_counter()
        reads = read_on_box(reader, scene.frames[resolution], scene.boxes[resolution][scene.target], text)
        times.append(time.perf_counter() - t0)
        outcome[f"read_object_{resolution}"] = exact_read(scene.name, reads)
    image = scene.frames["vga"]
    whole = reader.read(image)
    outcome["read_frame_vga"] = exact_read(scene.name, whole)
    query = ObjectQuery(text=scene.name)
    vga_boxes = scene.boxes["vga"]
    true_boxes = [Detection("Box", 1.0, box) for box in vga_boxes.values()]
    reads = [r for d in true_boxes for r in read_on_box(reader, image, d.box_xyxy_px, text)]
    match = select(query, true_boxes, reads, text.match_min_similarity)
    outcome["pick_true_boxes"] = _pick(match, vga_boxes, scene.target)
    detections = [d for d in detector.detect(image) if d.label not in BACKGROUND_LABELS]
    reads = read_scene(reader, image, detections, text)
    match = select(query, detections, reads, text.match_min_similarity)
    outcome["pick_detector"] = _pick(match, vga_boxes, scene.target)
    outcome["cartons_in_view"] = len(vga_boxes)
    outcome["object_read_ms"] = round(1e3 * float(np.mean(times)), 1)
    return outcome


def _rate(outcomes: list[dict], key: str, value=True) -> float | None:
    return round(sum(o[key] == value for o in outcomes) / len(outcomes), 3) if outcomes else None


def summarise(outcomes: list[dict]) -> dict:
    by_band: dict[str, list[dict]] = defaultdict(list)
    for o in outcomes:
        by_band[o["band"]].append(o)
    figures = {}
    for band, group in sorted({**by_band, "0.40-0.80": outcomes}.items()):
        several = [o for o in group if o["cartons_in_view"] >= 2]
        figures[band] = {
            "scenes": len(group),
            "read_exact": {
                "object_vga": _rate(group, "read_object_vga"),
                "object_qvga": _rate(group, "read_object_qvga"),
                "frame_vga": _rate(group, "read_frame_vga"),
            },
            "right_object": {
                "scenes_with_look_alikes": len(several),
                **{
                    f"{boxes}_{verdict}": _rate(several, f"pick_{boxes}", verdict)
                    for boxes in ("true_boxes", "detector")
                    for verdict in ("right", "wrong", "none")
                },
            },
        }
    return figures


def run_label_bench(
    spec: ScenarioSpec, settings: Settings, scenes: int, names: tuple[str, ...] | None = None, quiet: bool = False
) -> dict:
    if spec.cartons.count[1] == 0:
        spec = spec.model_copy(update={"cartons": LOOK_ALIKE_CARTONS})
    if names:
        cartons = spec.cartons.model_copy(update={"names": tuple(names)})
        spec = spec.model_copy(update={"cartons": CartonSpec.model_validate(cartons.model_dump())})
    reader = build_text_reader(settings.perception.text)
    if reader is None:
        raise SystemExit("pepper-grasp: bench labels needs a text reader ([perception.text] reader is 'none')")
    detector = build_detector(settings.perception)
    rng = np.random.default_rng([spec.seed, 7])
    outcomes: list[dict] = []
    skipped, trial = 0, 0
    started = time.perf_counter()
    with tqdm(total=scenes, desc="label scenes", disable=quiet, file=sys.stderr) as bar:
        while len(outcomes) < scenes and trial < 20 * scenes:
            scene = make_label_scene(spec, trial, rng, settings)
            trial += 1
            if scene is None:
                skipped += 1
                continue
            outcomes.append(score_scene(scene, reader, detector, settings))
            bar.update(1)
    return {
        "bench": "labels",
        "scenario": spec.name,
        "seed": spec.seed,
        "camera": "bottom",
        "text_reader": reader.name,
        "detector": detector.name,
        "scenes": len(outcomes),
        "stances_skipped": skipped,
        "figures": summarise(outcomes),
        "misread": [{k: o[k] for k in ("band", "distance_m", "name")} for o in outcomes if not o["read_object_vga"]],
        "wall_s": round(time.perf_counter() - started, 1),
        "machine": f"{platform.machine()}, {platform.python_version()}",
    }
