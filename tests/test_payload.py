"""The hand's payload: a target heavier than Pepper's hand lifts is refused before the reach, with nothing moving;
a light one goes on. Its mass is the operator's word, or bounded by its size as the looks measured it."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from backend.app.schemas import TargetPointCommand
from backend.errors import TargetRejected
from backend.planner.payload import estimate_mass, perceived_size, too_heavy
from backend.planner.records import FailureCause, Phase, PhaseOutcome, SessionStatus
from tests.support.grasp_sim import ORACLE, grasp_sim, last_with, world_before_bottle

G = ORACLE.grasp
MOVES = ("interpolate_angles", "set_angles", "open_hand", "close_hand", "move_to")


def _in_the_hands_reach(sim) -> tuple[float, float, float]:
    """A point the right hand reaches from where the robot stands (in the air, 1.5 m short of the table)."""
    return (G.ideal_grasp_x_m, -G.ideal_grasp_lateral_m, sim.truth.world_spec.table.height_m + 0.1)


def test_a_declared_mass_over_the_payload_ends_the_session_too_heavy_before_anything_moves():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        machine.set_target_point(_in_the_hands_reach(sim))
        machine.declare_target_mass(0.5)

        record = machine.run_phase(Phase.REACH)

        assert record.outcome is PhaseOutcome.FAILED and record.cause is FailureCause.TOO_HEAVY
        assert "500 g as declared" in record.message and "200 g" in record.message
        assert [c for c in record.commands if c["command"] in MOVES] == []
        assert not any("preview" in o for o in record.observations)
        assert machine.session.status is SessionStatus.FAILED and machine.session.cause is FailureCause.TOO_HEAVY


def test_a_light_declared_target_goes_on_to_the_reach_and_the_arm_moves():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        machine.set_target_point(_in_the_hands_reach(sim))
        machine.declare_target_mass(0.15)

        record = machine.run_phase(Phase.REACH)

        assert record.outcome is PhaseOutcome.SUCCEEDED, (record.cause, record.message)
        payload = last_with(record, "payload")["payload"]
        assert payload["source"] == "declared" and payload["at_least_kg"] == 0.15
        assert any(c["command"] == "interpolate_angles" for c in record.commands)

        machine.set_target_point(_in_the_hands_reach(sim))  # a new target: the mass said of the last is forgotten
        assert machine.plan.declared_mass_kg is None
        with pytest.raises(TargetRejected, match="finite"):
            machine.declare_target_mass(float("nan"))


def test_the_simulators_bottles_are_within_the_payload_by_their_perceived_size_and_a_huge_one_is_not():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        assert machine.run_phase(Phase.SEARCH).outcome is PhaseOutcome.SUCCEEDED
        size = perceived_size(machine.plan.last_sighting)
        bottle = sim.truth.world_spec.target
        assert size is not None
        assert 0.6 * bottle.width_m < size.width_m < 1.1 * bottle.width_m
        assert 0.6 * bottle.height_m < size.height_m < 1.2 * bottle.height_m

        estimate = estimate_mass(None, size, G)
        assert estimate.source == "perceived size" and estimate.at_least_kg < G.max_payload_kg
        assert too_heavy(estimate, G) is None  # graspable: the reach goes on
        assert estimate.at_most_kg > G.max_payload_kg  # though it would be too heavy full of water

        # By default a size never refuses; a site that trusts its looks says how full a container is at least.
        # Then the same look, were it of a much bigger object, is over the payload even a tenth full.
        huge = type(size)(width_m=size.width_m * 3, height_m=size.height_m * 2)
        assert too_heavy(estimate_mass(None, huge, G), G) is None
        trusting = G.model_copy(update={"min_fill_fraction": 0.1})
        assert too_heavy(estimate_mass(None, size, trusting), trusting) is None
        assert "by its size" in too_heavy(estimate_mass(None, huge, trusting), trusting)


@pytest.mark.parametrize("mass_kg", [0.0, -0.1, 51.0, float("nan"), float("inf")])
def test_a_declared_mass_must_be_positive_finite_and_bounded(mass_kg):
    with pytest.raises(ValidationError, match="mass_kg"):
        TargetPointCommand(point_base_m=(0.4, 0.0, 0.8), mass_kg=mass_kg)
