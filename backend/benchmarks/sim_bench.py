"""`pepper-grasp bench sim` and `pepper-grasp sim --snapshot`: figures and pictures of the simulator."""

from __future__ import annotations

import math
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from backend.config import Settings
from backend.geometry.camera import PinholeCamera
from backend.kinematics.ik import Kinematics
from backend.pepper import CAMERAS
from robot_adapters.sim.rendering import look_at
from robot_adapters.sim.scenario import ScenarioSpec, generate_world
from robot_adapters.sim.session import SimSession

RENDER_FRAMES = 20
PHYSICS_STEPS = 2000


def _stepped(settings: Settings, renderer: str | None = None):
    update = {"realtime_factor": 0.0}
    if renderer:
        update["renderer"] = renderer
    return settings.sim.model_copy(update=update)


def _render_ms(spec: ScenarioSpec, settings: Settings, renderer: str) -> float | None:
    with SimSession(generate_world(spec, 0), _stepped(settings, renderer)) as sim:
        if renderer == "egl" and not sim.world.use_egl:
            return None
        sim.adapter.connect()
        sim.adapter.select_camera("top")
        frame = sim.adapter.camera_frame()  # warm-up, and the camera's real pose
        T_world_camera = sim.world.T_world_base() @ frame.T_base_camera
        times = []
        for _ in range(RENDER_FRAMES):
            t0 = time.perf_counter()
            sim.world.render(frame.intrinsics, T_world_camera)
            times.append((time.perf_counter() - t0) * 1e3)
        return round(float(np.median(times)), 2)


def _physics_steps_per_s(spec: ScenarioSpec, settings: Settings) -> float:
    with SimSession(generate_world(spec, 0), _stepped(settings)) as sim:
        t0 = time.perf_counter()
        sim.world.step_physics(PHYSICS_STEPS)
        return round(PHYSICS_STEPS / (time.perf_counter() - t0), 1)


def run_sim_bench(
    spec: ScenarioSpec, settings: Settings | None = None, episodes: int = 50, quiet: bool = False
) -> dict:
    from backend.benchmarks.scripted_grasp import run_episode

    settings = settings or Settings()
    by_renderer = {"tiny": _render_ms(spec, settings, "tiny"), "egl": _render_ms(spec, settings, "egl")}
    report: dict = {
        "scenario": spec.name,
        "seed": spec.seed,
        "render_size_px": [320, 240],
        # What a camera frame costs with the renderer the simulator picks by default.
        "render_ms_median": by_renderer["egl"] if by_renderer["egl"] is not None else by_renderer["tiny"],
        "render_ms_median_by_renderer": by_renderer,
        "physics_steps_per_s": _physics_steps_per_s(spec, settings),
        "physics_dt_s": settings.sim.physics_dt_s,
    }
    kinematics = Kinematics(settings.ik)
    for mode in ("attach", "friction"):
        results = []
        bar = tqdm(
            range(min(episodes, spec.trials)),
            desc=f"scripted grasps ({mode})",
            file=sys.stderr,
            disable=True if quiet else None,
            leave=False,
        )
        mode_settings = _stepped(settings).model_copy(update={"grasp_mode": mode})
        for trial in bar:
            with SimSession(generate_world(spec, trial), mode_settings) as sim:
                sim.adapter.connect()
                results.append(run_episode(sim.adapter, sim.truth, kinematics))
        key = "scripted_grasp" if mode == settings.sim.grasp_mode else f"scripted_grasp_{mode}"
        report[key] = {"grasp_mode": mode, **_episode_figures(results)}
    report["machine"] = f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}"
    return report


def _episode_figures(results) -> dict:
    if not results:
        return {"episodes": 0}
    successes = sum(r.success for r in results)
    return {
        "episodes": len(results),
        "successes": successes,
        "success_rate": round(successes / len(results), 4),
        "failure_causes": dict(Counter(r.failure for r in results if not r.success)),
        "median_robot_time_s": round(float(np.median([r.robot_time_s for r in results])), 2),
        "median_wall_time_s": round(float(np.median([r.wall_time_s for r in results])), 2),
    }


def snapshot(spec: ScenarioSpec, trial: int, out: Path, settings: Settings | None = None) -> Path:
    """Top and bottom camera after turning to face the bottle, and an overview of the room, side by side."""
    from backend.util.images import draw_text, write_png

    settings = settings or Settings()
    with SimSession(generate_world(spec, trial), _stepped(settings)) as sim:
        adapter, truth = sim.adapter, sim.truth
        adapter.connect()
        bottle = truth.target_in_base()
        adapter.move_to(0.0, 0.0, math.atan2(bottle[1], bottle[0]))
        # Tilt the head so the top camera looks at the bottle (clamped to the joint's range).
        bottle = truth.target_in_base()
        pitch = math.atan2(1.15 - bottle[2], math.hypot(bottle[0], bottle[1]))
        adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [0.0, pitch], 0.5)
        panels = []
        for camera in CAMERAS:
            adapter.select_camera(camera, "vga")
            panels.append((f"{camera} camera", adapter.camera_frame().image_rgb))
        room_x, room_y = spec.room_size_m
        target = truth.target_centre_world()
        eye = (-room_x / 2 + 0.4, -room_y / 2 + 0.4, 2.2)
        overview, _ = sim.world.render(PinholeCamera.from_fov(640, 480, 70.0, 55.0), look_at(eye, target))
        panels.append(("overview", overview))
    sheet = np.concatenate([image for _, image in panels], axis=1)
    x = 0
    for title, image in panels:
        draw_text(sheet, (x + 8, 8), title, (255, 255, 0))
        x += image.shape[1]
    return write_png(out, sheet)
