"""`pepper-grasp perceive IMAGE [--target NAME] [--text TEXT] [--click U,V] [--json]`: what the robot would see in
a photograph.

The active detector (`[perception] detector`) and the text reader (`[perception.text]`) run on one image file;
the target and text select the object the robot would fetch. Boxes are in the input image's pixels.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

from backend.config import Settings
from backend.errors import TargetRejected, TextReaderError
from backend.perception.click_segment import segment_at
from backend.perception.object_query import ObjectQuery, select
from backend.perception.object_text import read_scene
from backend.util.images import read_image


def _box(box) -> list[float]:
    return [round(float(v), 1) for v in box]


def perceive(
    path: Path, query: ObjectQuery | None, settings: Settings, click: tuple[float, float] | None = None
) -> dict:
    """The detections, texts and match of one image file, as the command prints them with --json."""
    from backend.perception.factory import BACKGROUND_LABELS, build_detector
    from backend.perception.text_reader import build_text_reader

    image = read_image(path)
    perception = settings.perception
    detector = build_detector(perception)
    labels = [label for label in getattr(detector, "labels", ()) if label not in BACKGROUND_LABELS]
    if query is not None and labels:
        query = query.resolved(labels)
    reader = build_text_reader(perception.text)
    if reader is None and query is not None and query.text is not None:
        raise TextReaderError("--text needs a text reader: [perception.text] reader is 'none'")
    t0 = time.perf_counter()
    detections = detector.detect(image)
    t1 = time.perf_counter()
    objects = [d for d in detections if d.label not in BACKGROUND_LABELS]
    reads = read_scene(reader, image, objects, perception.text) if reader is not None else []
    t2 = time.perf_counter()
    match = select(query, detections, reads, perception.text.match_min_similarity) if query is not None else None
    cut = segment_at(image, click, perception.click) if click is not None else None
    return {
        "image": {"path": str(path), "width_px": int(image.shape[1]), "height_px": int(image.shape[0])},
        "detector": detector.name,
        "text_reader": reader.name if reader is not None else None,
        "query": None if query is None else {"label": query.label, "text": query.text},
        "detections": [
            {"label": d.label, "score": round(d.score, 4), "box_xyxy_px": _box(d.box_xyxy_px)} for d in detections
        ],
        "texts": [{"text": r.text, "score": r.score, "box_xyxy_px": _box(r.box_xyxy_px)} for r in reads],
        "match": None if match is None else {**asdict(match), "box_xyxy_px": _box(match.box_xyxy_px)},
        "click": None
        if cut is None
        else {
            "click_px": [round(float(c), 1) for c in click],
            "box_xyxy_px": _box(cut.box_xyxy_px),
            "area_px": cut.area_px,
        },
        "ms": {"detect": round((t1 - t0) * 1e3, 1), "read_text": round((t2 - t1) * 1e3, 1)},
    }


def run_perceive_command(args: argparse.Namespace, settings: Settings) -> int:
    query = None
    if args.target is not None or args.text is not None:
        query = ObjectQuery(args.target, args.text)
    report = perceive(Path(args.image), query, settings, _click(args.click))
    if args.json:
        print(json.dumps(report))
        return 0
    size = report["image"]
    took = report["ms"]["detect"]
    print(f"{size['path']}: {size['width_px']}x{size['height_px']} px, {report['detector']} in {took} ms")
    for d in report["detections"]:
        print(f"  {d['label']:<16} {d['score']:.2f}  {d['box_xyxy_px']}")
    if report["text_reader"] is not None:
        print(f"texts ({report['text_reader']}, {report['ms']['read_text']} ms):")
        for t in report["texts"]:
            print(f"  {t['text']!r:<24} {t['score']:.2f}  {t['box_xyxy_px']}")
    if report["click"] is not None:
        cut = report["click"]
        print(f"clicked at {cut['click_px']}: an object of {cut['area_px']} px in {cut['box_xyxy_px']}")
    if query is not None:
        match = report["match"]
        if match is None:
            print("match: none")
        else:
            print(
                f"match: {match['label'] or '(no class)'} {match['text']!r} {match['score']:.2f} {match['box_xyxy_px']}"
            )
    return 0


def _click(text: str | None) -> tuple[float, float] | None:
    """ "U,V" as two finite numbers, or TargetRejected saying what a click is."""
    if text is None:
        return None
    try:
        u, v = (float(part) for part in text.split(","))
    except ValueError:
        raise TargetRejected(f"--click takes a pixel as U,V (two numbers), got {text!r}") from None
    return u, v


def add_perceive_parser(commands: argparse._SubParsersAction) -> None:
    perceive_parser = commands.add_parser(
        "perceive", help="run the detector and the text reader on one image file, and pick the named object"
    )
    perceive_parser.add_argument("image", help="a PNG, JPEG or BMP file")
    perceive_parser.add_argument("--target", metavar="NAME", help="a class of the active detector (any case)")
    perceive_parser.add_argument("--text", metavar="TEXT", help="text printed on the object (e.g. a drug's name)")
    perceive_parser.add_argument(
        "--click", metavar="U,V", help="a pixel on an object: cut it out with no class (its box and size)"
    )
    perceive_parser.add_argument("--json", action="store_true", help="print one JSON object")
    perceive_parser.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    from backend.config import load_settings

    return run_perceive_command(args, load_settings(args.config))
