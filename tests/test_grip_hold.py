"""A grip that holds: NAOqi's closeHand cuts the hand's current once it is closed, a hand without stiffness lets
go of what it lifted, and the NAOqi adapter stiffens a closed hand again so that it keeps squeezing."""

from __future__ import annotations

import pytest

from backend.benchmarks.scripted_grasp import run_episode
from backend.config import NaoqiSettings, SimSettings
from backend.kinematics.ik import Kinematics
from robot_adapters.naoqi.adapter import NaoqiRobotAdapter
from robot_adapters.sim.scenario import generate_world, load_scenario
from robot_adapters.sim.session import SimSession
from tests.support.virtual_pepper import virtual_pepper

STEPPED = SimSettings(realtime_factor=0.0)


@pytest.mark.parametrize("grasp_mode", ["attach", "friction"])
def test_a_lifted_bottle_slips_out_of_a_hand_whose_stiffness_is_cut_and_stays_while_it_is_stiff(grasp_mode, tmp_path):
    world = generate_world(load_scenario(), 1)
    settings = STEPPED.model_copy(update={"grasp_mode": grasp_mode})
    with SimSession(world, settings, tmp_path) as sim:
        sim.adapter.connect()
        assert run_episode(sim.adapter, sim.truth, Kinematics()).success
        sim.adapter.wait(0.5)
        assert sim.truth.held_by() == "right"  # stiff: it holds

        sim.adapter.set_hand_stiffness("right", 0.0)  # what closeHand leaves on a real Pepper
        sim.adapter.wait(1.0)

        assert sim.truth.held_by() is None
        assert sim.truth.target_height_above_table_m() < 0.03  # fell back to the table


@pytest.fixture(scope="module")
def endpoint():
    pytest.importorskip("qi")
    with virtual_pepper() as (process, url):
        yield process, url


@pytest.fixture(scope="module")
def motion(endpoint):
    qi = pytest.importorskip("qi")
    session = qi.Session()
    session.connect(endpoint[1])
    yield session.service("ALMotion")
    session.close()


def test_open_and_close_hand_leave_the_hand_without_stiffness_as_naoqi_documents(motion):
    motion.wakeUp()
    for method in ("openHand", "closeHand"):
        getattr(motion, method)("RHand")
        assert motion.getStiffnesses("RHand") == [0.0]  # "then cuts motor current to conserve energy"
    assert motion.getStiffnesses("LHand") == [1.0]  # the other hand untouched
    motion.setStiffnesses("RHand", 0.7)
    assert motion.getStiffnesses("RHand") == pytest.approx([0.7])


def test_the_adapter_holds_a_closed_hand_stiff_and_closed(endpoint, motion):
    settings = NaoqiSettings(call_timeout_s=2.0)
    robot = NaoqiRobotAdapter(endpoint[1], settings=settings)
    robot.connect()
    try:
        robot.wake_up()
        robot.open_hand("right")
        assert motion.getStiffnesses("RHand") == [0.0]  # an open hand holds nothing: left as NAOqi leaves it

        command = robot.close_hand("right")

        assert command.completed and command.achieved_opening < 0.1
        assert motion.getStiffnesses("RHand") == pytest.approx([settings.hand_hold_stiffness])
        assert motion.getAngles("RHand", False) == pytest.approx([0.02], abs=1e-3)  # told to stay closed
    finally:
        robot.close()
