"""search, for a target named by the text printed on it: from afar its print is unreadable and its class seldom
confirmed (a carton stood on end is rarely a "Box" to the SSD), so at a table the robot comes up close and reads
what stands on it with the bottom camera; the object bearing the text starts the track."""

from __future__ import annotations

import numpy as np

from backend.planner.context import PhaseContext
from backend.planner.perceiver import Sighting
from backend.planner.phases.common import careful_move, look_at, sight, triangulate


def read_at_table(ctx: PhaseContext, table_m: float) -> Sighting | None:
    """Come up to the table ahead (its near legs `table_m` off), read across its top: the look that found the
    named object (the track now on it), or None."""
    g = ctx.settings.grasp
    names = ctx.perceiver.names
    assert names is not None
    forward = table_m - g.read_look_distance_m
    if forward > 0.05:
        careful_move(ctx, forward, 0.0, 0.0)  # the security distance stops it short of the table if need be
    ctx.perceiver.reset_track()  # what is read here starts the track afresh
    height = ctx.perceiver.support_height_m()
    ahead = g.read_look_distance_m + 0.15  # a little past the table's edge, where things stand
    for yaw in g.read_yaws_rad:
        ctx.check_time()
        look_at(ctx, "bottom", np.array([ahead * np.cos(yaw), ahead * np.sin(yaw), height]))
        seen = sight(ctx, "bottom", keep_as="search-read")
        if names.found_in_last_look and seen.estimate is None:  # one view does not measure it: a second, aside
            seen = triangulate(ctx, "bottom", seen, come_back=False, keep_as="search-read")
        ctx.observe({"read": {"head_yaw_rad": round(yaw, 3), "found": names.verified}})
        if seen.target is not None and seen.estimate is not None and names.verified:
            return seen
    ctx.observe({"note": f"nothing on this table reads {names.text!r}"})
    return None
