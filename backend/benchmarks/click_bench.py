"""`pepper-grasp bench click`: objects cut out of the camera image under an operator's click, with no class.

Each scene is a seeded world (the scenario's, with a medicine carton or two added when it has none) seen by
the top camera from 0.5-1.5 m, the head aimed at the bottle. Every object on the table showing at least
MIN_OBJECT_PIXELS is clicked where an operator would, at the pixel of its silhouette nearest the silhouette's
centre, and cut out by `click_segment.segment_at` in the window `plane_window` sizes from the support plane's
height (the table's, as the map measures it). Scored per kind against the simulator's segmentation: the box's
intersection over union with the true box (a cut at 0.5 or more counts as found), the mask's IoU, and the
time per cut.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import sys
import time
from collections import defaultdict

import numpy as np
from tqdm import tqdm

from backend.config import Settings
from backend.errors import TargetRejected
from backend.perception.click_segment import plane_window, segment_at
from backend.perception.detection import box_iou
from backend.perception.oracles import BODY_ID_MASK
from robot_adapters.sim.scenario import CartonSpec, ScenarioSpec, generate_world
from robot_adapters.sim.session import SimSession

DISTANCE_M = (0.5, 1.5)
MIN_OBJECT_PIXELS = 60  # at QVGA: smaller silhouettes are too far or too hidden to click on
FOUND_IOU = 0.5
CLICK_CARTONS = CartonSpec(count=(1, 2), look_alike=False)


def click_point(rows: np.ndarray, cols: np.ndarray) -> tuple[float, float]:
    """Where an operator clicks an object: on its silhouette, as near its centre as the silhouette allows."""
    i = int(np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2))
    return float(cols[i]) + 0.5, float(rows[i]) + 0.5


def scene_cuts(spec: ScenarioSpec, trial: int, rng: np.random.Generator, settings: Settings) -> list[dict]:
    world = generate_world(spec, trial % spec.trials)
    x, y, _ = world.target.position_m
    facing = world.table.yaw_rad + math.pi + float(rng.uniform(-0.3, 0.3))
    distance = float(rng.uniform(*DISTANCE_M))
    world = dataclasses.replace(
        world, robot_start=(x - distance * math.cos(facing), y - distance * math.sin(facing), facing)
    )
    with SimSession(world, settings.sim.model_copy(update={"realtime_factor": 0.0})) as sim:
        adapter, truth = sim.adapter, sim.truth
        adapter.connect()
        p = truth.target_in_base()
        tilt = math.atan2(1.15 - p[2], math.hypot(p[0], p[1]))
        adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [math.atan2(p[1], p[0]), tilt], 0.4)
        adapter.select_camera("top")
        frame = adapter.camera_frame()
        _, _, mask = truth.last_segmentation()
        kinds = {truth.target_body: "bottle"}
        kinds.update(
            {prop.body: placed.kind for prop, placed in zip(sim.world.distractors, world.distractors, strict=True)}
        )
    ids = mask & BODY_ID_MASK
    cuts = []
    for body, kind in kinds.items():
        object_pixels = ids == body
        rows, cols = np.nonzero(object_pixels)
        if len(rows) < MIN_OBJECT_PIXELS:
            continue
        click = click_point(rows, cols)
        true_box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
        t0 = time.perf_counter()
        try:
            window, widest_px = plane_window(frame, click, world.table.height_m, settings.perception.click)
            segment = segment_at(frame.image_rgb, click, settings.perception.click, window, widest_px)
            box_overlap = float(box_iou(segment.box_xyxy_px, [true_box])[0])
            mask_overlap = float((segment.mask & object_pixels).sum() / (segment.mask | object_pixels).sum())
        except TargetRejected:
            box_overlap = mask_overlap = 0.0
        cuts.append(
            {
                "kind": kind,
                "trial": trial,
                "pixels": int(len(rows)),
                "box_iou": round(box_overlap, 3),
                "mask_iou": round(mask_overlap, 3),
                "ms": round(1e3 * (time.perf_counter() - t0), 1),
            }
        )
    return cuts


def summarise(cuts: list[dict]) -> dict:
    by_kind: dict[str, list[dict]] = defaultdict(list)
    for cut in cuts:
        by_kind[cut["kind"]].append(cut)
    figures = {}
    for kind, group in sorted({**by_kind, "all": cuts}.items()):
        figures[kind] = {
            "clicks": len(group),
            "found": round(sum(c["box_iou"] >= FOUND_IOU for c in group) / len(group), 3) if group else None,
            "box_iou_mean": round(float(np.mean([c["box_iou"] for c in group])), 3) if group else None,
            "mask_iou_mean": round(float(np.mean([c["mask_iou"] for c in group])), 3) if group else None,
            "ms_median": round(float(np.median([c["ms"] for c in group])), 1) if group else None,
        }
    return figures


def run_click_bench(spec: ScenarioSpec, settings: Settings, scenes: int, quiet: bool = False) -> dict:
    if spec.cartons.count[1] == 0:
        spec = spec.model_copy(update={"cartons": CLICK_CARTONS})
    rng = np.random.default_rng([spec.seed, 11])
    cuts: list[dict] = []
    started = time.perf_counter()
    for trial in tqdm(range(scenes), desc="click scenes", disable=quiet, file=sys.stderr):
        cuts += scene_cuts(spec, trial, rng, settings)
    return {
        "bench": "click",
        "scenario": spec.name,
        "seed": spec.seed,
        "camera": "top",
        "scenes": scenes,
        "figures": summarise(cuts),
        "missed": [c for c in cuts if c["box_iou"] < FOUND_IOU],
        "wall_s": round(time.perf_counter() - started, 1),
        "machine": f"{platform.machine()}, {platform.python_version()}",
    }
