"""The simulated cameras drawn by a copy of the world in its own process (robot_adapters/sim/render_twin.py).

The twin must be invisible to everything but the clock: the same image and the same segmentation as the world
would draw itself, and when it cannot draw (a body it lacks, a dead process) the world draws, without a
frame lost.
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from backend.config import SimSettings
from backend.geometry.transforms import make_transform
from backend.paths import cache_dir
from robot_adapters.sim.board import HeldBoard
from robot_adapters.sim.scenario import ScenarioSpec, generate_world
from robot_adapters.sim.session import SimSession
from tests.support.served import wait_for

TRIAL = 5


def session(render_process: str) -> SimSession:
    settings = SimSettings(render_process=render_process, realtime_factor=0.0)
    sim = SimSession(generate_world(ScenarioSpec(), TRIAL), settings)
    sim.adapter.connect()
    sim.adapter.wake_up()
    return sim


def twin_up(sim: SimSession) -> bool:
    sim.adapter.camera_frame()  # the first frame asks for the twin
    return wait_for(lambda: sim.world._twin is not None and sim.world._twin.alive, 60.0)


@pytest.fixture
def twinned():
    sim = session(render_process="always")
    try:
        assert twin_up(sim), "the render twin did not come up"
        yield sim
    finally:
        sim.close()


def frames(sim: SimSession, count: int) -> list[tuple[float, np.ndarray, np.ndarray]]:
    taken = []
    for i in range(count):
        if i == 2:  # the robot moves between frames: the twin must follow the joints and the base
            sim.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [0.3, 0.1], 0.5)
        frame = sim.adapter.camera_frame()
        taken.append((frame.capture_time_s, frame.image_rgb, sim.truth.last_segmentation()[2]))
    return taken


def test_the_twin_draws_what_the_world_would_draw_itself(twinned: SimSession):
    here = session(render_process="never")
    try:
        here.adapter.camera_frame()  # both worlds at the same step before counting
        theirs, ours = frames(twinned, 5), frames(here, 5)
    finally:
        here.close()
    assert twinned.world._twin.alive and here.world._twin is None
    for (t_a, image_a, seg_a), (t_b, image_b, seg_b) in zip(theirs, ours, strict=True):
        assert t_a == pytest.approx(t_b)
        # The same picture (a shadow's edge may fall a pixel apart: the shadow map is drawn per frame).
        assert (np.abs(image_a.astype(int) - image_b).max(axis=2) <= 3).mean() > 0.99
        assert (seg_a == seg_b).mean() > 0.999  # the same body ids where they show


@pytest.mark.parametrize("render_process", ["never", "always"])
def test_the_first_frames_of_a_world_or_a_twin_are_lit_as_every_later_one(render_process):
    sim = session(render_process)
    try:
        if render_process == "always":
            assert twin_up(sim), "the render twin did not come up"
        images = [sim.adapter.camera_frame().image_rgb.astype(int) for _ in range(4)]  # the robot stands still
    finally:
        sim.close()
    for image in images[1:]:  # before, the first two were brighter by up to 32 levels over a tenth of the view
        assert (np.abs(image - images[0]).max(axis=2) > 3).mean() < 0.001  # an edge pixel or two may move


def test_the_world_draws_a_body_the_twin_lacks(twinned: SimSession):
    before = twinned.adapter.camera_frame().image_rgb
    frame = twinned.adapter.camera_frame()
    board = HeldBoard(twinned.world, 9, 6, 0.04, cache_dir("sim-assets"))
    T_world_board = twinned.world.T_world_base() @ frame.T_base_camera @ make_transform(translation=(0, 0, 0.5))
    board.place(T_world_board)
    try:
        with_board = twinned.adapter.camera_frame().image_rgb
    finally:
        board.remove()
    assert np.abs(with_board.astype(int) - before).mean() > 10, "the board was not drawn"
    assert twinned.world.poses_for_twin() is not None, "the twin draws again once the board is gone"


def test_frames_go_on_when_the_twin_dies(twinned: SimSession):
    os.kill(twinned.world._twin._process.pid, signal.SIGKILL)
    images = [twinned.adapter.camera_frame().image_rgb for _ in range(3)]
    assert not twinned.world._twin.alive
    assert all(image.shape == (240, 320, 3) and image.std() > 5 for image in images)


def test_closing_the_world_ends_the_twin():
    sim = session(render_process="always")
    assert twin_up(sim)
    process = sim.world._twin._process
    sim.close()
    assert process.poll() is not None, "the twin's process outlived its world"


@pytest.mark.parametrize("mode", ["never", "realtime"])
def test_a_stepped_world_or_one_told_never_starts_no_twin(mode):
    sim = session(render_process=mode)  # stepped: realtime_factor 0
    try:
        sim.adapter.camera_frame()
        assert sim.world.poses_for_twin() is None and sim.world._twin is None
    finally:
        sim.close()
