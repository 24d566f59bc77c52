"""Scenario specs: seeded, reproducible worlds; impossible specs refused with the field named."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.errors import ScenarioError
from robot_adapters.sim.scenario import BOTTLE_MAX_MASS_KG, generate_world, load_scenario, parse_scenario


@pytest.fixture(scope="module")
def spec():
    return load_scenario()


def test_the_same_spec_and_seed_give_the_same_worlds(spec):
    assert generate_world(spec, 4) == generate_world(load_scenario(), 4)
    assert generate_world(spec, 4) != generate_world(spec, 5)
    reseeded = spec.model_copy(update={"seed": spec.seed + 1})
    assert generate_world(reseeded, 4) != generate_world(spec, 4)


def test_every_default_world_is_a_graspable_bottle_near_a_table_edge(spec):
    for trial in range(spec.trials):
        world = generate_world(spec, trial)
        table, bottle = world.table, world.target
        normal = np.array([math.cos(table.yaw_rad), math.sin(table.yaw_rad)])
        edge = np.array(table.centre_m) + normal * table.depth_m / 2
        inside = float((edge - np.array(bottle.position_m[:2])) @ normal)
        assert spec.bottle.edge_offset_m[0] - 1e-9 <= inside <= spec.bottle.edge_offset_m[1] + 1e-9
        assert bottle.position_m[2] == table.height_m
        assert 0 < bottle.mass_kg <= BOTTLE_MAX_MASS_KG
        distance = math.dist(world.robot_start[:2], bottle.position_m[:2])
        assert spec.robot.distance_m[0] - 1e-9 <= distance <= spec.robot.distance_m[1] + 1e-9
        for other in world.distractors:
            assert math.dist(other.position_m[:2], bottle.position_m[:2]) >= spec.distractors.min_gap_m


def test_start_headings_cover_every_direction(spec):
    headings = [generate_world(spec, t).robot_start[2] for t in range(spec.trials)]
    assert max(headings) - min(headings) > 5.0


@pytest.mark.parametrize(
    "data, field",
    [
        ({"bottle": {"mass_kg": [0.15, 0.1]}}, "mass_kg"),
        ({"bottle": {"mass_kg": [0.1, 0.5]}}, "mass_kg"),
        ({"table": {"height_m": [0.9, 0.5]}}, "height_m"),
        ({"table": {"height_m": [1.5, 1.6]}}, "height_m"),
        ({"robot": {"distance_m": [0.0, 1.0]}}, "distance_m"),
        ({"bottle": {"shapes": ["teapot"]}}, "shapes"),
        ({"distractors": {"kinds": ["piano"]}}, "kinds"),
        ({"trials": 0}, "trials"),
        ({"lighting": {"ambient": ["dim", 1]}}, "ambient"),
        ({"tables": {}}, "tables"),
    ],
)
def test_impossible_specs_name_the_field(data, field):
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(data)


def test_missing_and_malformed_files_are_clear_errors(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(ScenarioError, match="not valid JSON"):
        load_scenario(bad)


def test_a_trial_outside_the_scenario_is_refused(spec):
    with pytest.raises(ScenarioError, match="trial"):
        generate_world(spec, spec.trials)


def test_the_default_spec_file_round_trips(spec, repo_root):
    path = repo_root / "robot_adapters" / "sim" / "scenarios" / "default.json"
    assert parse_scenario(json.loads(path.read_text())) == spec
