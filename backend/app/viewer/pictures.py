"""The 3D view's pictures and text: camera images with the planner's boxes, the phase list."""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.app.live.feed import FramePacket
from backend.app.schemas import (
    PlanInfo,
)
from backend.planner.records import PHASE_ORDER, PhaseOutcome, PhaseRecord
from backend.util.images import decode_image, draw_box, draw_text
from backend.util.markup import Markdown, join_markdown, markdown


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


def phase_markdown(plan: PlanInfo | None) -> Markdown:
    """The session's phases, in order: outcome (and cause) of each done, the running one and the next marked.
    Everything in a plan may come from another robot's bus keys: each value goes in escaped."""
    if plan is None or plan.session_id is None:
        return markdown("**No session.** Start one below.")
    mode = plan.mode.value if plan.mode is not None else "?"
    lines = [markdown("**Session** {id}: {status} ({mode})", id=plan.session_id, status=plan.status, mode=mode)]
    lines.append(markdown(""))
    latest: dict[str, PhaseRecord] = {}
    for record in plan.phases:
        latest[record.phase.value] = record
    for phase in PHASE_ORDER:
        record = latest.get(phase.value)
        if phase == plan.running_phase and (record is None or record.outcome is None):
            mark, text = "▶", markdown("**running**")
        elif record is not None and record.outcome is not None:
            mark = OUTCOME_MARK.get(record.outcome, "•")
            if record.outcome == PhaseOutcome.SUCCEEDED:
                text = markdown("{outcome}", outcome=record.outcome)
            else:
                text = markdown("**{outcome}**", outcome=record.outcome)
            if record.cause is not None:
                text = markdown("{text}: {cause}", text=text, cause=record.cause)
            if record.attempt > 1:
                text = markdown("{text} (attempt {attempt})", text=text, attempt=record.attempt)
            if record.message and record.outcome != PhaseOutcome.SUCCEEDED:
                text = markdown("{text} · {message}", text=text, message=record.message[:80])
        else:
            mark, text = "○", markdown("")
        if phase == plan.next_phase and mark != "▶":
            text = markdown("**next** · {text}", text=text) if text else markdown("**next**")
        line = markdown("- {mark} {phase}", mark=mark, phase=phase)
        lines.append(markdown("{line} {text}", line=line, text=text) if text else line)
    if plan.preview_pending:
        lines += [markdown(""), markdown("**Reach preview waiting**: approve or reject it.")]
        balance = balance_line(plan.preview)
        if balance:
            lines.append(balance)
    return join_markdown(lines)


def balance_line(preview: Any) -> Markdown:
    """The grasp posture's balance, for the operator judging the preview."""
    if preview is None or preview.grasp.com_margin_m is None:
        return markdown("")
    line = markdown("Centre of mass {margin:.1f} cm inside the wheels", margin=preview.grasp.com_margin_m * 100)
    if preview.com_margin_required_m is not None:
        line = markdown("{line} (at least {kept:.1f} cm kept)", line=line, kept=preview.com_margin_required_m * 100)
    return markdown("{line}.", line=line)


def fmt_point(values: Any) -> str:
    """A point for a notification: (x, y, z) to the centimetre."""
    return "(" + ", ".join(f"{float(v):.2f}" for v in values) + ")"
