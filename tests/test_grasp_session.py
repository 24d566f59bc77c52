"""Whole grasp sessions in the simulator: autonomous and stepped through, recovered, paused, taken over,
recorded in the session store, and cut off by a killed process.

Sessions use the sim-oracle perception (exact and fast) except one, which runs the embedded detector
and depth as shipped. The simulator's ground truth says whether the bottle was really lifted.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from backend import cli
from backend.benchmarks.sim_runs import run_sim_session, with_perception
from backend.cli.operator_console import step_through
from backend.config import Settings
from backend.geometry.transforms import apply, invert, planar_transform
from backend.kinematics.ik_problem import FullOrientation, IkRequest
from backend.mapping.world_map import MapSnapshot
from backend.pepper import ARMS, REPO_ROOT
from backend.planner.records import (
    PHASE_ORDER,
    FailureCause,
    Phase,
    PhaseOutcome,
    PhaseRecord,
    RunMode,
    SessionEvent,
    SessionStatus,
)
from backend.sessions.store import INTERRUPTED_MESSAGE, SessionStore
from backend.util.images import JPEG_MAGIC, read_image
from robot_adapters.sim.scenario import generate_world, load_scenario
from tests.support.grasp_sim import (
    DATASHEET_SCENARIO,
    ORACLE,
    EventLog,
    PreviewAnswerer,
    grasp_sim,
    last_with,
    world_before_bottle,
)

G = ORACLE.grasp
ORACLE_TRIAL = 2
EMBEDDED_TRIAL = 0
ARM_JOINTS = ARMS["right"].joints


def phase_names(records) -> list[str]:
    return [r.phase.value for r in records]


# -- autonomous, and what the store keeps of it ----------------------------------------------------------


@pytest.fixture(scope="module")
def oracle_session(tmp_path_factory):
    """One autonomous session with oracle perception, kept in a store; the machine's records beside it."""
    store = SessionStore(tmp_path_factory.mktemp("store"))
    records: dict[int, PhaseRecord] = {}
    log = EventLog()

    def keep(item):
        if isinstance(item, PhaseRecord):
            records[item.seq] = item
        log(item)

    result = run_sim_session(DATASHEET_SCENARIO, ORACLE_TRIAL, ORACLE, store, listeners=(keep,))
    yield result, store, [records[seq] for seq in sorted(records)], log
    store.close()


def test_an_autonomous_session_with_oracle_perception_lifts_the_bottle(oracle_session):
    result, store, records, _ = oracle_session
    assert result.success, result
    assert result.status == "succeeded" and result.cause is None
    assert result.lifted_m >= 0.05
    assert phase_names(records) == [p.value for p in PHASE_ORDER]
    assert all(r.outcome is PhaseOutcome.SUCCEEDED for r in records)
    assert 0 < result.robot_time_s < G.session_timeout_s


def test_the_store_keeps_the_session_and_its_phases_as_the_machine_recorded_them(oracle_session):
    result, store, records, _ = oracle_session
    session = store.get_session(result.session_id)
    assert session.status is SessionStatus.SUCCEEDED and session.message == "lifted"
    assert session.mode is RunMode.AUTONOMOUS and session.robot == "sim" and session.trial == ORACLE_TRIAL
    assert session.parameters == ORACLE.grasp.model_dump(mode="json")
    assert store.phases(result.session_id) == records
    for record in records:
        assert record.ended_robot_s >= record.started_robot_s and record.ended_wall_s >= record.started_wall_s
        assert {"target_base_m", "target_source", "base_odometry"} <= set(record.inputs)


def test_the_store_keeps_every_observation_and_every_command_as_sent_as_events(oracle_session):
    result, store, records, log = oracle_session
    events = store.events(result.session_id)
    # All the machine emitted, in order; the store logs each frame it keeps, and listeners hear of it too.
    assert [e.kind for e in events if e.kind != "frame"] == [e.kind for e in log.events if e.kind != "frame"]
    assert sum(e.kind == "frame" for e in events) == sum(e.kind == "frame" for e in log.events) > 0
    for kind, field in (("observation", "observations"), ("command", "commands")):
        stored = store.events(result.session_id, kind)
        assert [e.data for e in stored] == [item for r in records for item in getattr(r, field)]
        assert [e.phase for e in stored] == [r.phase for r in records for _ in getattr(r, field)]
    commands = [e.data for e in store.events(result.session_id, "command")]
    assert commands and all("sent" in c for c in commands)  # what the adapter reported it sent
    moves = [c for c in commands if c["command"] == "move_to"]
    assert moves and all({"completed", "achieved", "blocked_by_obstacle"} <= set(c["sent"]) for c in moves)
    kinds = [e.kind for e in events]
    assert kinds[0] == "session_started" and kinds[-1] == "session_ended"
    assert kinds.count("phase_started") == kinds.count("phase_ended") == len(records)
    assert all(e.robot_time_s is not None for e in events)


def test_the_store_keeps_the_key_frames_as_pictures_beside_it(oracle_session):
    result, store, _, _ = oracle_session
    session = store.get_session(result.session_id)
    frames = store.events(result.session_id, "frame")
    assert session.frames_dir == f"frames/{result.session_id}"
    names = [f.data["name"] for f in frames]
    assert any(n.startswith("search-") for n in names) and any(n.startswith("refine-") for n in names)
    assert any(n.startswith("lift-lifted") for n in names)
    for frame in frames:
        path = store.folder / frame.data["path"]
        assert path.read_bytes()[:2] == JPEG_MAGIC
        assert read_image(path).shape[:2] == (frame.data["height"], frame.data["width"])


@pytest.mark.needs_model
def test_the_world_map_after_each_phase_is_stored_and_has_the_target_where_the_bottle_stood(oracle_session):
    result, store, _, log = oracle_session
    maps = store.events(result.session_id, kinds=["map"])
    assert [e.phase for e in maps] == list(PHASE_ORDER)  # one after every phase
    assert len(log.of("map")) == len(maps)  # heard by the listeners too
    snapshot = MapSnapshot.model_validate(maps[-1].data)
    (target,) = [o for o in snapshot.objects if o.is_target]
    # Truth in the odometry frame: it starts at the robot's start pose. Taken before the lift moved the bottle.
    before_reach = MapSnapshot.model_validate(next(e for e in maps if e.phase is Phase.REFINE).data)
    (mapped,) = [o for o in before_reach.objects if o.is_target]
    world = generate_world(DATASHEET_SCENARIO, ORACLE_TRIAL)
    truth = apply(invert(planar_transform(*world.robot_start)), world.target.position_m)
    assert np.linalg.norm(np.array(mapped.point_odom_m[:2]) - truth[:2]) < 0.05
    assert target.label.lower() == "bottle" and target.looks >= 2


def test_the_recorded_session_exports_to_mcap_a_message_per_row(oracle_session, tmp_path):
    from mcap.reader import make_reader

    from backend.foxglove.mcap_export import export_mcap

    result, store, _, _ = oracle_session
    counts = export_mcap(store, result.session_id, tmp_path / "session.mcap")
    events = store.events(result.session_id)
    with open(tmp_path / "session.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
    per_topic = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
    assert per_topic == counts
    assert per_topic["/events"] == len(events) and per_topic["/phases"] == len(store.phases(result.session_id))
    frames = [e for e in events if e.kind == "frame"]
    assert sum(n for t, n in per_topic.items() if t.endswith("/image")) == len(frames) > 0
    assert per_topic["/map"] == len([e for e in events if e.kind == "map"]) > 0
    schema = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schema["/map"] == "foxglove.SceneUpdate" and schema["/tf"] == "foxglove.FrameTransform"


def test_an_autonomous_session_with_the_embedded_perception_lifts_the_bottle(tmp_path):
    with SessionStore(tmp_path) as store:
        result = run_sim_session(load_scenario(), EMBEDDED_TRIAL, with_perception(Settings(), "embedded"), store)
        assert result.success, result
        assert result.lifted_m >= 0.05
        session = store.get_session(result.session_id)
        assert session.status is SessionStatus.SUCCEEDED
        assert phase_names(store.phases(result.session_id))[-1] == "lift"
        # The map's surface is the table the looks measured, its front edge and the extent seen on it.
        last = MapSnapshot.model_validate(store.events(result.session_id, kinds=["map"])[-1].data)
        world = generate_world(load_scenario(), EMBEDDED_TRIAL)
        table = world.table
        assert last.surface is not None and abs(last.surface.height_m - table.height_m) < 0.03
        assert last.surface.edge_point_odom_m is not None and last.surface.seen_min_xy_m is not None
        # The lasers put the room's walls, furniture and table legs on the map: all of it inside the room.
        lasers = np.array([o.point_odom_m for o in last.obstacles if o.source == "lasers"])
        assert len(lasers) >= 10
        in_world = apply(planar_transform(*world.robot_start), np.column_stack([lasers, np.zeros(len(lasers))]))
        half_room = np.array(world.room_size_m) / 2
        assert np.all(np.abs(in_world[:, :2]) <= half_room + 0.05)


# -- step-through ------------------------------------------------------------------------------------------


def test_a_step_through_reach_waits_for_approval_and_the_phases_follow_the_operators_target():
    log = EventLog()
    with grasp_sim(world_before_bottle(trial=1, distance_m=1.5), mode=RunMode.STEP, listeners=(log,)) as (
        sim,
        machine,
    ):
        assert machine.run_phase().phase is Phase.SEARCH
        detected = machine.perceiver.target_in_base()
        picked = sim.truth.target_point_in_base(0.5) + np.array([0.0, 0.01, 0.0])  # the operator's own point
        machine.set_target_point(picked)
        with PreviewAnswerer(machine, approve=True) as operator:
            while not machine.finished:
                machine.run_phase()

        assert machine.session.status is SessionStatus.SUCCEEDED, machine.session.message
        assert sim.truth.held_by() == "right"
        assert len(operator.answered) == 1
        sources = [r.inputs["target_source"] for r in machine.phases]
        assert sources == ["detector"] + ["operator"] * (len(machine.phases) - 1)
        approach = machine.phases[1]
        assert np.allclose(approach.inputs["target_base_m"], picked, atol=1e-3)
        assert not np.allclose(approach.inputs["target_base_m"], detected, atol=5e-3)
        # The preview, then the operator's yes, then the first arm command.
        kinds = [(e.kind, e.data.get("action")) for e in log.events]
        preview_at = kinds.index(("preview", None))
        approved_at = kinds.index(("operator", "approve"))
        first_reach_command = next(
            i for i, e in enumerate(log.events) if e.kind == "command" and e.phase is Phase.REACH
        )
        assert preview_at < approved_at < first_reach_command
        approach_started = next(
            i for i, e in enumerate(log.events) if e.kind == "phase_started" and e.phase is Phase.APPROACH
        )
        assert kinds.index(("operator", "target")) < approach_started


def test_a_rejected_preview_ends_the_reach_as_stopped_by_the_operator_without_moving_the_arm():
    with grasp_sim(world_before_bottle(trial=1, distance_m=1.5), mode=RunMode.STEP) as (sim, machine):
        for phase in (Phase.SEARCH, Phase.APPROACH, Phase.REFINE):
            assert machine.run_phase().phase is phase
        before = sim.adapter.state()
        with PreviewAnswerer(machine, approve=False) as operator:
            record = machine.run_phase()

        assert len(operator.answered) == 1
        assert record.phase is Phase.REACH
        assert record.outcome is PhaseOutcome.FAILED and record.cause is FailureCause.STOPPED_BY_OPERATOR
        assert record.commands == []
        after = sim.adapter.state()
        assert max(abs(after.joints_rad[n] - before.joints_rad[n]) for n in ARM_JOINTS) < 1e-3
        assert after.hand_opening["right"] == pytest.approx(before.hand_opening["right"], abs=1e-3)
        assert machine.session.status is SessionStatus.STOPPED
        assert machine.session.cause is FailureCause.STOPPED_BY_OPERATOR


def test_the_console_asks_about_each_reach_preview_once():
    prompts: list[str] = []
    lock = threading.Lock()

    def operator(prompt: str) -> str:
        with lock:
            prompts.append(prompt)
        return "y" if "approve" in prompt else ""

    with grasp_sim(world_before_bottle(trial=1, distance_m=1.5), mode=RunMode.STEP) as (sim, machine):
        step_through(machine, read=operator, out=io.StringIO())
        assert machine.session.status is SessionStatus.SUCCEEDED
    assert sum("approve" in p for p in prompts) == 1


# -- recovery ---------------------------------------------------------------------------------------------


def test_a_missed_grasp_is_recovered_by_backing_off_refining_and_reaching_again():
    """The first reach is made to close its hand 10 cm short of the bottle; the second one must grasp it."""
    shifted = []
    with grasp_sim(world_before_bottle(trial=1, distance_m=1.5)) as (sim, machine):

        def close_short_the_first_time(item):
            if shifted or not (
                isinstance(item, SessionEvent) and item.kind == "observation" and "preview" in item.data
            ):
                return
            plan = machine.plan.reach
            T = machine.kinematics.fk(ARMS[plan.hand].grasp_frame, plan.grasp.joints)
            along = T[:3, 0] * np.array([1.0, 1.0, 0.0])
            along /= np.linalg.norm(along)
            short = np.array(plan.target_base_m) - 0.10 * along
            orientation = FullOrientation(tuple(map(tuple, T[:3, :3])))

            def solve(point):
                return machine.kinematics.solve(
                    IkRequest(
                        plan.hand, tuple(point), orientation, start=plan.grasp.joints, use_preliminary_posture=False
                    )
                )

            plan.pregrasp, plan.grasp = solve(short - G.pregrasp_backoff_m * along), solve(short)
            plan.lift = solve(short + np.array([0.0, 0.0, G.lift_m]))
            assert plan.pregrasp.reached and plan.grasp.reached and plan.lift.reached
            shifted.append(short)

        machine.listeners.append(close_short_the_first_time)
        machine.run()

        assert shifted
        outcomes = [(r.phase.value, r.cause.value if r.cause else None) for r in machine.phases]
        missed = outcomes.index(("verify", "grasp_missed"))
        assert outcomes[missed + 1][0] == "refine"
        assert [p for p, _ in outcomes].count("reach") == 2
        verify = machine.phases[missed]
        assert "recovery" in last_with(verify, "recovery")
        backs = [c for c in verify.commands if c["command"] == "move_to"]
        assert backs and backs[-1]["args"][0] == pytest.approx(-G.backoff_after_miss_m)
        first_grasp = machine.phases[missed - 1]
        assert last_with(first_grasp, "hand_opening")["hand_opening"] < G.empty_hand_opening  # closed on air
        second_reach = [r for r in machine.phases if r.phase is Phase.REACH][1]
        assert second_reach.attempt == 2 and second_reach.inputs["grasp_attempts"] == 1
        assert machine.session.status is SessionStatus.SUCCEEDED, outcomes
        assert sim.truth.held_by() == "right" and sim.truth.target_height_above_table_m() > 0.05


# -- operator controls on an autonomous run -------------------------------------------------------------


def wait_for(condition, timeout_s: float = 30.0, what: str = "the condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_pause_holds_an_autonomous_run_after_the_current_phase_and_resume_carries_it_on():
    log = EventLog()
    with grasp_sim(world_before_bottle(trial=1, distance_m=1.5), listeners=(log,)) as (sim, machine):

        def pause_during_the_search(item):
            if isinstance(item, SessionEvent) and item.kind == "phase_started" and item.phase is Phase.SEARCH:
                machine.pause()

        machine.listeners.append(pause_during_the_search)
        runner = threading.Thread(target=machine.run, daemon=True)
        runner.start()
        wait_for(lambda: machine.phases and machine.phases[0].outcome is not None, what="the search to end")
        held_at = sim.adapter.state().time_s
        time.sleep(0.5)
        assert len(machine.phases) == 1 and machine.phases[0].outcome is PhaseOutcome.SUCCEEDED
        assert runner.is_alive() and not machine.finished
        assert sim.adapter.state().time_s == held_at  # nothing ran while it was paused

        machine.resume()
        runner.join(timeout=60)

        assert not runner.is_alive()
        assert machine.session.status is SessionStatus.SUCCEEDED
        assert phase_names(machine.phases) == [p.value for p in PHASE_ORDER]
        actions = [e.data["action"] for e in log.of("operator")]
        assert actions == ["pause", "resume"]


def test_take_over_turns_an_autonomous_run_into_step_through_after_the_current_phase(tmp_path):
    with SessionStore(tmp_path) as store:
        with grasp_sim(world_before_bottle(trial=1, distance_m=1.5), store=store) as (sim, machine):

            def take_over_during_the_approach(item):
                if isinstance(item, SessionEvent) and item.kind == "phase_started" and item.phase is Phase.APPROACH:
                    machine.take_over()

            machine.listeners.append(take_over_during_the_approach)
            session = machine.run()  # returns once the approach has ended

            assert session.status is SessionStatus.RUNNING and session.mode is RunMode.STEP
            assert phase_names(machine.phases) == ["search", "approach"]
            assert machine.phases[-1].outcome is PhaseOutcome.SUCCEEDED
            assert machine.next_phase is Phase.REFINE
            assert store.get_session(session.id).mode is RunMode.STEP

            with PreviewAnswerer(machine) as operator:  # step mode: the reach now waits for approval
                while not machine.finished:
                    machine.run_phase()

            assert len(operator.answered) == 1
            assert machine.session.status is SessionStatus.SUCCEEDED
            assert sim.truth.held_by() == "right"
        actions = [e.data["action"] for e in store.events(session.id, "operator")]
        assert actions == ["take_over", "approve"]
        assert store.get_session(session.id).status is SessionStatus.SUCCEEDED


# -- a killed process ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    """`pepper-grasp run` on the simulator, SIGKILLed once the store shows its second phase under way."""
    folder = tmp_path_factory.mktemp("killed")
    store_dir, log_path = folder / "store", folder / "run.log"
    with open(log_path, "wb") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "backend.cli", "run", "--robot", "sim", "--perception", "oracle"]
            + ["--store", str(store_dir)],
            cwd=REPO_ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        wait_for(lambda: (store_dir / "sessions.sqlite3").exists() or process.poll() is not None, 60, "a store")
        with SessionStore(store_dir) as watcher:

            def the_second_phase_is_under_way() -> bool:
                assert process.poll() is None, log_path.read_text()
                sessions = watcher.list_sessions()
                return bool(sessions) and len(watcher.phases(sessions[0].id)) >= 2

            wait_for(the_second_phase_is_under_way, 60, "the second phase to begin")
            os.kill(process.pid, signal.SIGKILL)
            assert process.wait(timeout=30) == -signal.SIGKILL
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return store_dir


def test_a_killed_run_reads_back_interrupted_with_its_phases_and_events(killed_run):
    with SessionStore(killed_run) as store:  # opening the store notices the dead process
        (session,) = store.list_sessions()
        assert session.status is SessionStatus.INTERRUPTED and session.message == INTERRUPTED_MESSAGE
        assert session.ended_wall_s is not None and session.ended_wall_s >= session.started_wall_s
        phases = store.phases(session.id)
        assert len(phases) >= 2 and phases[0].phase is Phase.SEARCH
        assert phases[0].outcome is PhaseOutcome.SUCCEEDED and phases[0].commands and phases[0].observations
        assert all(p.outcome is not None for p in phases[:-1])
        cut = phases[-1]
        assert cut.outcome is None and cut.ended_wall_s is not None  # cut off, closed at its last moment
        events = store.events(session.id)
        kinds = [e.kind for e in events]
        assert kinds[:2] == ["session_started", "phase_started"] and "session_ended" not in kinds
        commands = [e.data for e in events if e.kind == "command"]
        assert commands and all("sent" in c or "error" in c for c in commands)
        assert max(e.wall_time_s for e in events) <= session.ended_wall_s
        assert store.mark_interrupted() == []  # marked once


def test_sessions_list_and_show_print_the_interrupted_session(killed_run, capsys):
    with SessionStore(killed_run) as store:
        (session,) = store.list_sessions()
        phases = store.phases(session.id)

    assert cli.main(["sessions", "list", "--store", str(killed_run)]) == 0
    listing = capsys.readouterr().out
    assert session.id in listing and "interrupted" in listing

    assert cli.main(["sessions", "show", session.id, "--store", str(killed_run)]) == 0
    shown = capsys.readouterr().out
    assert session.id in shown and "interrupted" in shown
    for phase in phases:
        assert phase.phase.value in shown
    assert "events:" in shown and "command" in shown
