"""The 3D view's pictures and text: camera images with the planner's boxes, the phase list."""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.app.runtime import FramePacket
from backend.app.schemas import (
    PlanInfo,
)
from backend.planner.records import PHASE_ORDER, PhaseOutcome, PhaseRecord
from backend.util.images import decode_image, draw_box, draw_text


def annotate(packet: FramePacket) -> np.ndarray:
    """The frame as RGB, with the planner's detections boxed and scored and the target's box highlighted."""
    image = decode_image(packet.jpeg)
    info = packet.info
    for d in info.detections:
        box = [float(v) for v in d.box_xyxy_px]
        draw_box(image, box, (255, 210, 0), 1)
        draw_text(image, (box[0] + 2, max(0.0, box[1] - 11)), f"{d.label} {d.score:.2f}", (255, 210, 0))
    if info.target is not None:
        box = [float(v) for v in info.target.box_xyxy_px]
        draw_box(image, box, (255, 40, 40), 3)
        draw_text(image, (box[0] + 2, box[3] + 2), f"target {info.target.score:.2f}", (255, 40, 40))
    return image


# Geometric-shape marks: they render with the fonts every browser has (emoji may not).
OUTCOME_MARK = {PhaseOutcome.SUCCEEDED: "●", PhaseOutcome.FAILED: "■", PhaseOutcome.SKIPPED: "□"}


def phase_markdown(plan: PlanInfo | None) -> str:
    """The session's phases, in order: outcome (and cause) of each done, the running one and the next marked."""
    if plan is None or plan.session_id is None:
        return "**No session.** Start one below."
    mode = plan.mode.value if plan.mode is not None else "?"
    lines = [f"**Session** `{plan.session_id}`: {plan.status} ({mode})", ""]
    latest: dict[str, PhaseRecord] = {}
    for record in plan.phases:
        latest[record.phase.value] = record
    for phase in PHASE_ORDER:
        record = latest.get(phase.value)
        if phase == plan.running_phase and (record is None or record.outcome is None):
            mark, text = "▶", "**running**"
        elif record is not None and record.outcome is not None:
            mark = OUTCOME_MARK.get(record.outcome, "•")
            text = record.outcome.value if record.outcome == PhaseOutcome.SUCCEEDED else f"**{record.outcome.value}**"
            if record.cause is not None:
                text += f": {record.cause.value}"
            if record.attempt > 1:
                text += f" (attempt {record.attempt})"
            if record.message and record.outcome != PhaseOutcome.SUCCEEDED:
                text += f" · {record.message[:80]}"
        else:
            mark, text = "○", ""
        if phase == plan.next_phase and mark != "▶":
            text = ("**next**" + (f" · {text}" if text else "")).strip()
        lines.append(f"- {mark} {phase.value} {text}".rstrip())
    if plan.preview_pending:
        lines += ["", "**Reach preview waiting**: approve or reject it."]
        balance = balance_line(plan.preview)
        if balance:
            lines.append(balance)
    return "\n".join(lines)


def balance_line(preview: Any) -> str:
    """The grasp posture's balance, for the operator judging the preview."""
    if preview is None or preview.grasp.com_margin_m is None:
        return ""
    line = f"Centre of mass {preview.grasp.com_margin_m * 100:.1f} cm inside the wheels"
    if preview.com_margin_required_m is not None:
        line += f" (at least {preview.com_margin_required_m * 100:.1f} cm kept)"
    return line + "."


def fmt_point(values: Any) -> str:
    """A point for a notification: (x, y, z) to the centimetre."""
    return "(" + ", ".join(f"{float(v):.2f}" for v in values) + ")"
