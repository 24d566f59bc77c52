"""Targets of other kinds than a bottle: empty drink cans and paper cups at their real sizes, drawn per trial on a
stream of their own, asked for by the class the detector has for them, and benched per kind."""

from __future__ import annotations

import dataclasses
import math

import pytest

from backend.benchmarks.grasp_bench import kind_label, parse_targets, per_kind
from backend.benchmarks.sim_runs import TrialResult
from backend.config import Settings
from robot_adapters.sim.meshes.profiles import can_profile, lathe_centroid_z_m
from robot_adapters.sim.scenario import CanSpec, PaperCupSpec, ScenarioSpec, TargetSpec, generate_world, parse_scenario
from robot_adapters.sim.session import SimSession

SSD_LABELS = ["???", "Box", "Mug", "Coffee cup", "Table", "Bottle"]
COCO_LABELS = ["person", "bottle", "wine glass", "cup", "dining table"]


def _mixed(seed: int = 3) -> ScenarioSpec:
    return ScenarioSpec(seed=seed, target=TargetSpec(kinds=("bottle", "can", "cup")))


def test_a_target_of_another_kind_stands_where_the_bottle_would_and_leaves_the_rest_of_the_world_as_it_was():
    plain, mixed = ScenarioSpec(seed=3), _mixed()
    kinds = set()
    for trial in range(12):
        before, after = generate_world(plain, trial), generate_world(mixed, trial)
        kinds.add(after.target.kind)
        assert dataclasses.replace(after, target=before.target) == before
        assert after.target.position_m == before.target.position_m
        if after.target.kind == "can":
            assert (after.target.height_m, after.target.width_m) in CanSpec().sizes_m
            assert 0.010 <= after.target.mass_kg <= 0.016 and after.target.friction == CanSpec().friction
        elif after.target.kind == "cup":
            assert (after.target.height_m, after.target.width_m) in PaperCupSpec().sizes_m
            assert after.target.mass_kg <= 0.012
        else:
            assert after.target == before.target
    assert kinds == {"bottle", "can", "cup"}


def test_unknown_target_kinds_and_sizes_no_can_has_are_refused_with_the_field_named():
    for data, field in (
        ({"target": {"kinds": ["piano"]}}, "kinds"),
        ({"target": {"kinds": []}}, "kinds"),
        ({"can": {"sizes_m": [[0.5, 0.066]]}}, "sizes_m"),
        ({"paper_cup": {"sizes_m": [[0.09, 0.3]]}}, "sizes_m"),
    ):
        with pytest.raises(Exception, match=field):
            parse_scenario(data)


def test_a_can_is_a_straight_wall_with_a_narrower_lid_at_its_true_height():
    profile = can_profile(0.115, 0.066)
    assert profile.height_m == pytest.approx(0.115) and profile.max_radius_m == pytest.approx(0.033)
    assert not profile.is_open and profile.radii_m[-2] < 0.9 * profile.max_radius_m
    assert 0.45 * 0.115 < lathe_centroid_z_m(profile) < 0.55 * 0.115
    with pytest.raises(ValueError, match="can height"):
        can_profile(0.4, 0.066)


def test_the_simulator_stands_a_can_and_a_cup_upright_on_the_table_at_their_size(sim_settings):
    spec = _mixed()
    seen = {}
    for trial in range(12):
        world = generate_world(spec, trial)
        if world.target.kind in seen or world.target.kind == "bottle":
            continue
        with SimSession(world, sim_settings) as sim:
            sim.adapter.connect()
            sim.adapter.wait(0.5)
            assert sim.truth.target_upright()
            assert sim.truth.target_height_above_table_m() == pytest.approx(0.0, abs=0.003)
            assert sim.truth.target_height_m() == pytest.approx(world.target.height_m)
            seen[world.target.kind] = True
    assert set(seen) == {"can", "cup"}


def test_each_kind_is_asked_for_by_the_class_the_detector_has_for_it():
    assert [kind_label(k, SSD_LABELS) for k in ("bottle", "can", "cup")] == ["Bottle", "Bottle", "Coffee cup"]
    assert [kind_label(k, COCO_LABELS) for k in ("bottle", "can", "cup")] == ["bottle", "bottle", "cup"]
    with pytest.raises(ValueError, match="no class for a cup"):
        kind_label("cup", ["Bottle"])


def test_targets_are_parsed_from_a_list_of_known_kinds():
    assert parse_targets("can, Cup,can") == ("can", "cup")
    for bad in ("", "can,piano", ","):
        with pytest.raises(ValueError, match="bottle, can, cup"):
            parse_targets(bad)


def test_the_figures_are_given_for_each_kind():
    def trial(i, kind, success, cause=None, time_s=30.0):
        return TrialResult(i, success, "x", cause, "", time_s, 1.0, target_kind=kind, target_label=kind.title())

    figures = per_kind([trial(0, "can", True), trial(1, "can", False, "not_found"), trial(2, "cup", True, time_s=40.0)])
    assert figures["can"]["success_rate"] == 0.5 and figures["can"]["failure_causes"] == {"not_found": 1}
    assert figures["cup"] == {
        "label": "Cup",
        "trials": 1,
        "successes": 1,
        "success_rate": 1.0,
        "failure_causes": {},
        "median_time_s": 40.0,
        "p90_time_s": 40.0,
    }


@pytest.fixture
def sim_settings():
    return Settings().sim.model_copy(update={"realtime_factor": 0.0})


def test_a_can_world_is_drawn_the_same_way_twice():
    assert generate_world(_mixed(), 5) == generate_world(_mixed(), 5)
    assert math.isfinite(generate_world(_mixed(), 5).target.mass_kg)
