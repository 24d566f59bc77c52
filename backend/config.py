"""Every tunable of the backend, in one place, with its unit in its name.

The sections of the command-line tools (calibration, the doctor) are in `backend/tool_settings.py`, perception's
in `backend/perception_settings.py` (imported from here as well), the sections' base and field marks in
`backend/settings_base.py`. Values come from the defaults below, then a TOML file (path given, or
$PEPPER_GRASP_CONFIG, or ./pepper-grasp.toml), section by section. Unknown keys are an error, so a typo cannot
silently leave a default in force.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, Field

from backend.pepper import CAMERA_HFOV_DEG, CAMERA_VFOV_DEG, HEAD_YAW_LIMITS_RAD
from backend.perception_settings import ClickSegmentSettings as ClickSegmentSettings  # re-exported
from backend.perception_settings import ClickTrackSettings as ClickTrackSettings
from backend.perception_settings import DepthBackend as DepthBackend
from backend.perception_settings import DepthCalibration as DepthCalibration
from backend.perception_settings import DetectorBackend as DetectorBackend
from backend.perception_settings import PerceptionSettings
from backend.perception_settings import TextReadingSettings as TextReadingSettings
from backend.settings_base import SECRET, START_ONLY, _Section
from backend.tool_settings import CameraCalibrationSettings, DoctorSettings, TimingCalibrationSettings

CONFIG_ENV = "PEPPER_GRASP_CONFIG"
DEFAULT_CONFIG_NAME = "pepper-grasp.toml"


# A zenoh key chunk (the robot's id) and a prefix of chunks: no wildcards, no empty chunk.
KEY_CHUNK = r"^[A-Za-z0-9_.\-]+$"
KEY_CHUNKS = r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$"
HeadYaw = Annotated[float, Field(ge=HEAD_YAW_LIMITS_RAD[0], le=HEAD_YAW_LIMITS_RAD[1])]
# A zenoh endpoint such as tcp/127.0.0.1:7447 or tls/robot.lan:7447.
Endpoint = Annotated[str, Field(min_length=3, max_length=200, pattern=r"^[a-z]+/\S+$")]


class CameraSettings(_Section):
    hfov_deg: float = Field(CAMERA_HFOV_DEG, ge=10, le=170)
    vfov_deg: float = Field(CAMERA_VFOV_DEG, ge=10, le=170)
    width_px: int = Field(320, ge=16, le=4096)
    height_px: int = Field(240, ge=16, le=4096)


class IkSettings(_Section):
    max_iterations: int = Field(60, ge=1, le=10_000)
    # A target counts as reached within these; the solver keeps going to the tighter pair.
    position_tolerance_m: float = Field(1e-3, gt=0, le=0.1)
    orientation_tolerance_rad: float = Field(math.radians(1.0), gt=0, le=math.pi)
    converged_position_m: float = Field(1e-4, gt=0, le=0.1)
    converged_orientation_rad: float = Field(1e-3, gt=0, le=math.pi)
    position_weight: float = Field(1.0, gt=0, le=1e6)
    orientation_weight: float = Field(1.0, gt=0, le=1e6)
    # 1e-3 avoids the stuck solves that 1e-5 gives on Pepper.
    regularization_weight: float = Field(1e-3, gt=0, le=1.0)
    # Stop when the error has not dropped by stall_improvement_m in stall_iterations steps.
    stall_iterations: int = Field(6, ge=1, le=1000)
    stall_improvement_m: float = Field(1e-6, ge=0, le=0.01)
    # Range of the virtual omnidirectional base joints in one whole-body solve.
    base_translation_limit_m: float = Field(1.0, gt=0, le=10.0)
    base_yaw_limit_rad: float = Field(math.pi, gt=0, le=math.pi)
    # Balance: every solve with the base still keeps the centre of mass (robot + held object) this far inside
    # the wheels' support triangle (placo's CoM polygon constraint); off only to measure what it costs.
    constrain_com: bool = True
    com_margin_m: float = Field(0.04, ge=0.0, le=0.08)


class CcdSettings(_Section):
    """Cyclic coordinate descent, the reference's IK method, kept as a baseline."""

    max_sweeps: int = Field(200, ge=1, le=100_000)
    # Orientation error is weighed as a displacement of this lever arm (1 rad ~ 10 cm).
    orientation_lever_m: float = Field(0.1, gt=0, le=10.0)
    stall_sweeps: int = Field(10, ge=1, le=10_000)


class RobotSettings(_Section):
    """Adapter-side safety, for every robot backend."""

    # Continuing motion stops when the controlling side goes quiet this long (field practice: 0.3-0.6 s).
    watchdog_timeout_s: float = Field(0.4, ge=0.1, le=2.0)
    # The reach may switch the arm's external-collision protection off (NAOqi 2.5 only; 2.9 refuses), so
    # the arm moves at full speed over the table. Off unless the robot's owner allows it here.
    allow_disabling_arm_protection: bool = False
    # This robot's camera calibration (`pepper-grasp calibrate camera` writes it): both adapters report its
    # intrinsics and distortion with every frame instead of the datasheet's. None: nominal cameras.
    camera_file: str | None = Field(None, min_length=1, max_length=4096, json_schema_extra=START_ONLY)


class NaoqiSettings(_Section):
    """A real Pepper (or the virtual one) through libqi."""

    user: str = Field("nao", min_length=1, max_length=64)
    connect_timeout_s: float = Field(5.0, gt=0, le=120)
    call_timeout_s: float = Field(2.0, gt=0, le=60)  # a small call; motions wait as long as they need plus this
    # Long base moves go out as segments no longer than these, so a lost client leaves at most one running.
    move_segment_m: float = Field(0.5, gt=0, le=5.0)
    move_segment_rad: float = Field(0.8, gt=0, le=math.pi)
    # A velocity command (a jog) is sent as a moveTo that has braked to a stop this long after it starts unless
    # a newer one replaces it: if the link drops mid-jog, NAOqi itself stops the base. It covers the page's
    # renewal (every 0.2 s) plus braking from the top jog speed (0.3 m/s at 0.8 m/s², 0.375 s), so a held jog
    # cruises; the robot's braking rates shorten each piece so that it ends within the horizon.
    jog_horizon_s: float = Field(0.6, gt=0.1, le=2.0)
    jog_braking_mps2: float = Field(0.8, gt=0, le=5.0)
    jog_yaw_braking_rad_s2: float = Field(3.0, gt=0, le=30.0)
    camera_fps: int = Field(15, ge=1, le=30)  # the camera's subscription: the most images it hands out per second
    # ALVideoDevice's colour space: kYUV422 (2 bytes a pixel, decoded here with OpenCV) or kRGB (3 bytes).
    camera_color_space: Literal["yuv422", "rgb"] = "yuv422"
    # The live feed's own rate over NAOqi: each image crosses the robot's Wi-Fi (QVGA kYUV422: 1.23 Mbit/s per
    # frame a second; 12 keeps it under 15 Mbit/s). The planner's frames keep the subscription's rate.
    live_camera_fps: float = Field(12.0, gt=0, le=30)
    # Frames are paired with the joints and odometry at their capture: the state is polled this often while
    # a camera streams, and the robot's image delay (capture to getImageRemote's answer) is this, unless the
    # robot's camera file holds one measured by `pepper-grasp calibrate timing`.
    state_sample_hz: float = Field(25.0, ge=1.0, le=100.0)
    camera_latency_s: float = Field(0.06, ge=0, le=1.0)
    # Arm speed clipping near furniture can stretch a joint trajectory this much (to a tenth of its speed).
    clipped_motion_slowdown: float = Field(10.0, ge=1.0, le=100.0)
    # A base move that NAOqi stops without saying why, with the battery's charge (0..1) under this, is put down
    # to the battery (ALBattery: a low battery can be empty within 30 s of walking). Not a refusal NAOqi documents.
    low_battery_fraction: float = Field(0.1, ge=0, le=1)
    # closeHand cuts the hand motor's current once the hand is closed (NAOqi's description of the method): a hand
    # read below this stiffness afterwards is stiffened to it again and told to stay closed (setAngles at this
    # fraction of its speed), so it keeps squeezing what it closed on. 1.0: the stiffness closeHand closes with.
    hand_hold_stiffness: float = Field(1.0, ge=0.2, le=1.0)
    hand_hold_speed_fraction: float = Field(0.5, gt=0, le=1.0)
    # The heartbeat asks whether Autonomous Life or an autonomous ability (BasicAwareness...) came back on at
    # most this often (two small calls a poll): a chest-button press or the tablet can turn them on mid-session.
    autonomy_poll_s: float = Field(1.0, ge=0.1, le=60.0)


class SimSettings(_Section):
    """The simulated Pepper (pybullet)."""

    physics_dt_s: float = Field(1 / 250, ge=1e-4, le=0.02)
    control_dt_s: float = Field(0.02, ge=1e-3, le=0.2)  # ALMotion's 50 Hz
    # 1.0 runs in step with the wall clock (the app); 0 steps only while a call waits (tests, benchmarks).
    realtime_factor: float = Field(1.0, ge=0, le=100)
    renderer: Literal["auto", "tiny", "egl"] = "auto"
    # Cameras drawn by a copy of the world in a process of its own (robot_adapters/sim/render_twin.py), so
    # that drawing, which holds the GIL, stalls neither the physics nor the app. "realtime": when the robot
    # runs with the wall clock (the app, the virtual Pepper); a stepped run (tests, benchmarks) waits for each
    # frame anyway and draws it itself, sparing the copy's start.
    render_process: Literal["realtime", "always", "never"] = "realtime"
    camera_fps: float = Field(15.0, gt=0, le=60)
    camera_switch_s: float = Field(0.2, ge=0, le=5.0)  # top and bottom cannot stream together; switching takes time
    # The virtual Pepper hands an image out this long after its capture stamp (the camera pipeline's delay;
    # NAOqi does not document it: about one frame at 15 fps is our choice).
    camera_latency_s: float = Field(0.06, ge=0, le=1.0)
    # ... plus the image's bytes over the robot's Wi-Fi at this rate (NAOqi does not document it: an 802.11n
    # link's useful 100 Mbit/s is our choice), so an image's delay grows with its size as on a real robot.
    image_link_mbit_s: float = Field(100.0, gt=0, le=10_000, json_schema_extra=START_ONLY)
    # The virtual Pepper started with the fault `autonomous_life`: Autonomous Life comes back on this long after
    # a client disabled it, as a person pressing the chest button does (our choice).
    autonomous_life_return_s: float = Field(1.0, ge=0, le=600)
    # Joint motors: documented effort times this, to hold the arm like Pepper's geared motors do.
    joint_torque_scale: float = Field(4.0, gt=0, le=100)
    # Per paddle, squeezing. With the friction below, a friction grasp holds the scenario bottles
    # (<= 0.2 kg) and lets a 0.45 kg one slip, as Pepper's hand does.
    hand_grip_force_n: float = Field(5.0, gt=0, le=100)
    hand_payload_kg: float = Field(0.2, gt=0, le=5.0)  # Pepper's hand lifts about 200 g at most
    grasp_mode: Literal["attach", "friction"] = "attach"
    finger_friction: float = Field(1.5, gt=0, le=10)
    base_speed_mps: float = Field(0.35, gt=0, le=0.55)  # moveTo's cruise speed
    base_yaw_rate_rad_s: float = Field(1.0, gt=0, le=2.0)
    base_accel_mps2: float = Field(0.8, gt=0, le=10)
    base_yaw_accel_rad_s2: float = Field(3.0, gt=0, le=30)
    # Contact: the body (skirt, hips, chest) stops this close to anything solid, a table top included.
    obstacle_stop_distance_m: float = Field(0.05, ge=0, le=1.0)
    # NAOqi's external-collision reflexes (robot_adapters/sim/reflexes.py says where each figure comes from).
    # The base's security distances, NAOqi's documented defaults on Pepper, against what its floor-level
    # sensors see (walls, furniture, table legs).
    tangential_security_distance_m: float = Field(0.10, ge=0, le=1.0)
    orthogonal_security_distance_m: float = Field(0.40, ge=0, le=2.0)
    # Arm speed clipping near furniture (the table, top included): full speed from this far, down to
    # the floor fraction at contact.
    arm_clip_full_speed_distance_m: float = Field(0.15, gt=0, le=1.0)
    arm_clip_floor_fraction: float = Field(0.1, gt=0, le=1.0)
    # NAOqi 2.5 lets a client switch arm protection off (setExternalCollisionProtectionEnabled); 2.9 does not.
    arm_protection_can_be_disabled: bool = True
    move_position_tolerance_m: float = Field(0.005, gt=0, le=0.5)
    move_yaw_tolerance_rad: float = Field(0.01, gt=0, le=1.0)
    joint_settled_rad: float = Field(0.01, gt=0, le=0.5)  # a blocking joint command is done within this
    hand_stall_s: float = Field(0.15, gt=0, le=5.0)  # a closing hand that has not moved for this long is done
    # Tipping (robot_adapters/sim/tipping.py): the CoM's acceleration is low-passed this much, and a ZMP outside
    # the wheels' support this long tips the robot.
    balance_filter_s: float = Field(0.05, ge=0, le=1.0)
    tip_persistence_s: float = Field(0.1, gt=0, le=2.0)


class MappingSettings(_Section):
    """How looks update the world map (`backend/mapping/`)."""

    # A detection at most this far from a mapped object of its label (or 3 sigma of both, if wider) is it.
    gate_m: float = Field(0.15, gt=0, le=5.0)
    # Looks in a row that should have seen an object (in view, within range) and did not: then it is forgotten.
    forget_after_misses: int = Field(3, ge=1, le=100)
    # The detector finds bottle-sized objects out to about this range; a miss further out says nothing.
    expect_seen_within_m: float = Field(2.5, gt=0, le=20.0)
    max_objects: int = Field(200, ge=1, le=10_000)
    max_obstacles: int = Field(500, ge=1, le=100_000)
    obstacle_merge_m: float = Field(0.05, gt=0, le=1.0)  # an obstacle point this close to a mapped one is that one


class GraspSettings(_Section):
    """The grasp phases: search, approach, refine, reach, grasp, verify, lift. Reference values in comments."""

    # search: turn the base in steps, scanning with the head at each stop (reference: pi/3 turns, no head scan).
    rotation_step_rad: float = Field(math.pi / 3, gt=0, le=math.pi)
    head_scan_yaws_rad: tuple[HeadYaw, ...] = Field((0.0, -0.5, 0.5), min_length=1, max_length=9)
    head_scan_pitch_rad: float = Field(0.15, ge=-0.7, le=0.63)  # tables 0.5-3 m away fill the top camera's view
    head_scan_near_pitch_rad: float = Field(0.45, ge=-0.7, le=0.63)  # and, after driving to a lead, the near ones
    head_move_s: float = Field(0.35, gt=0, le=5.0)  # each head motion of a look or a scan
    # A bottle confirmed, then not found again when faced, this often: it is not there.
    max_lost_in_search: int = Field(3, ge=1, le=20)
    # With no bottle in sight but a table, drive towards it and look again, ending this far from it.
    table_look_distance_m: float = Field(1.1, gt=0.3, le=5.0)
    max_table_approaches: int = Field(3, ge=0, le=20)
    # A bottle seen but not confirmed: drive until it (or, unmeasured, the table it stands on) is this far.
    bottle_look_distance_m: float = Field(0.7, gt=0.3, le=3.0)
    # The top camera's resolution for the looks after the search drove up to a lead (a table, an unconfirmed
    # object) and on through the approach: a can or a paper cup a table away spans 10-15 QVGA pixels, too few for
    # the detector; VGA doubles them (NAOqi serves kVGA at a lower rate; a look is one frame).
    near_search_resolution: Literal["qvga", "vga"] = "vga"
    lead_max_travel_m: float = Field(1.5, gt=0, le=10.0)  # at most this far towards a table or an unconfirmed bottle
    # A target named by its print, at a table: the objects on it (boxes of any class, at the name check's low
    # score, standing on a table's box of read_table_score_min or more) visited, nearest first, at most
    # max_read_visits, each read by the bottom camera from read_look_distance_m (print reads up to 0.6-0.8 m).
    read_look_distance_m: float = Field(0.6, gt=0.3, le=2.0)
    read_table_score_min: float = Field(0.3, gt=0, lt=1)
    max_read_visits: int = Field(4, ge=1, le=20)
    read_route_clearance_m: float = Field(0.35, gt=0.1, le=1.0)  # the base's centre from the table's sides, on the way
    # A lead's measured distance counts when this certain (one look on an assumed plane is not).
    lead_trust_m: float = Field(0.2, ge=0, le=5.0)
    unknown_lead_distance_m: float = Field(2.0, gt=0, le=10.0)  # an unconfirmed bottle with no table under it
    turn_back_off_m: float = Field(0.2, gt=0, le=1.0)  # a turn refused by collision protection: again this far away
    # approach: the top camera steers the base to a stand-off; a new look every approach_step_m.
    approach_step_m: float = Field(0.8, gt=0.1, le=5.0)
    # Stand-off: the grasp point this far ahead of the base centre before refining (reference: proximity 0.5 m).
    approach_standoff_m: float = Field(0.6, gt=0.3, le=2.0)
    standoff_reached_m: float = Field(0.05, gt=0, le=0.5)  # the approach ends this close to its stand-off
    # A leg passes every obstacle the floor sensors mapped at least this far from the base centre (Pepper's
    # skirt is about 0.25 m in radius, NAOqi's tangential security distance 0.1 m), else goes round it.
    route_clearance_m: float = Field(0.4, ge=0.2, le=1.5)
    # Walks round the target when furniture shuts the way in, before giving up. Shut: back off slide_back_off_m
    # from what stopped the base and step slide_step_m (times the attempt) sideways away from it; an obstacle
    # within slide_dead_ahead_m of dead ahead: alternate the sides instead.
    max_approach_detours: int = Field(3, ge=0, le=20)
    slide_back_off_m: float = Field(0.3, ge=0, le=1.5)
    slide_step_m: float = Field(0.45, gt=0, le=2.0)
    slide_dead_ahead_m: float = Field(0.03, ge=0, le=0.5)
    # refine: the bottom camera; small moves until the grasp point is within max_error_m of the ideal one.
    hand: Literal["right", "left", "auto"] = "right"  # auto: the hand on the target's side
    switch_hand_when_blocked: bool = True  # an arm stopped by clutter: retry with the other hand
    ideal_grasp_x_m: float = Field(0.33, gt=0.2, lt=0.6)  # ahead of the base centre
    ideal_grasp_lateral_m: float = Field(0.14, ge=0.0, lt=0.4)  # to the grasping hand's side
    max_error_m: float = Field(0.03, gt=0, le=0.2)  # reference: max_error (a few cm)
    max_heading_error_rad: float = Field(0.08, gt=0, le=1.0)  # square to the table's edge within this
    # With the table's edge measured: the base centre this far back from it (skirt 0.225 m + collision
    # margin), the grasp point between ideal_grasp_x_m and max_grasp_x_m ahead.
    edge_clearance_m: float = Field(0.34, gt=0.2, le=1.0)
    max_grasp_x_m: float = Field(0.46, gt=0.2, lt=0.6)
    # Nearer than this ahead of the base centre, the hand has no room beside the body: no stance brings it closer.
    min_grasp_x_m: float = Field(0.25, gt=0.0, lt=0.6)
    via_point_m: float = Field(0.2, gt=0, le=1.0)  # long refine moves back out this far square to the stance first
    # A move stopped by the base's security distance finishes at this speed (NAOqi's MaxVelXY: 0.1 and up).
    final_approach_speed_mps: float = Field(0.12, ge=0.1, le=0.55)
    orbit_step_rad: float = Field(0.5, gt=0, lt=1.6)  # blocked with no table edge seen: circle the target this much
    orbit_back_off_m: float = Field(0.2, ge=0, le=1.0)  # out from the table before walking round the target
    beside_m: float = Field(0.1, ge=0, le=1.0)  # an obstacle this far to one side of the base centre is beside it
    # A table edge's ends further than this from the target are not the table's seen extent (a grazing ray).
    map_surface_reach_m: float = Field(1.5, gt=0, le=10.0)
    # Refine looks go on while they converge: stopped when `refine_stall_looks` looks in a row bring the target
    # neither refine_min_progress_m closer to the stance nor refine_min_progress_rad squarer to it (a newly
    # measured edge starts the count afresh); max_refine_iterations only caps a run-away.
    max_refine_iterations: int = Field(12, ge=1, le=50)
    refine_min_progress_m: float = Field(0.01, ge=0, le=0.2)
    refine_min_progress_rad: float = Field(0.03, ge=0, le=0.5)
    refine_stall_looks: int = Field(2, ge=1, le=10)
    # An edge measured this much rotated from the last is a different goal, not noise on the same one.
    edge_turn_new_goal_rad: float = Field(0.15, gt=0, le=math.pi)
    refine_range_m: float = Field(0.8, gt=0.3, le=3.0)  # a target further than this is approached again first
    # Out of refine moves but this close to the stance: grasp if the IK reaches the target from here.
    refine_accept_m: float = Field(0.08, gt=0, le=0.5)
    # reach: a pre-grasp point this far back along the approach, then the grasp, then a lift.
    pregrasp_backoff_m: float = Field(0.10, gt=0, le=0.3)
    grasp_below_mid_height_m: float = Field(0.02, ge=-0.1, le=0.1)  # below the middle the estimators report
    # An IK this far off is a target out of reach, not a solver failure.
    unreachable_residual_m: float = Field(0.05, ge=0, le=1.0)
    # A balance-limited reach brings the stance at most this much closer, over attempts.
    max_stance_closer_m: float = Field(0.12, ge=0, le=0.5)
    # The arm first goes to the reference's preliminary posture with the elbow bent this far instead of
    # 1.0 rad: unbent, the fingers reach 0.3 m ahead at chest height, into a bottle at the grasp stance.
    tuck_elbow_roll_rad: float = Field(1.45, ge=1.0, le=1.56)
    lift_m: float = Field(0.10, gt=0, le=0.3)
    settle_after_lift_s: float = Field(0.5, ge=0, le=10.0)  # a slipping object shows itself in this time
    # The lift's balance counts a held object this heavy (Pepper's hand lifts about 0.2 kg at most).
    held_mass_allowance_kg: float = Field(0.25, ge=0.0, le=2.0)
    # Payload (backend/planner/payload.py): the reach refuses a target confidently heavier than this, "the weight
    # that the hand joint can support does not exceed 200 grams" (the reference thesis, on its Pepper). Without a
    # mass the operator declared, the last look's size bounds it: the container at least min_fill_fraction full
    # of a filling of fill_density_kg_per_l (water), at most full (a note, not a refusal). 0: a size never refuses,
    # since a box is a poor measure of volume (a bottle knocked on its side, seen from above by the bottom camera,
    # measured 0.15 x 0.14 m: 2.4 L); raise it where the targets stand upright and the looks are trusted.
    max_payload_kg: float = Field(0.2, gt=0, le=2.0)
    fill_density_kg_per_l: float = Field(1.0, gt=0, le=20.0)
    min_fill_fraction: float = Field(0.0, ge=0, le=1.0)
    arm_move_s: float = Field(1.2, gt=0.2, le=10.0)  # each arm motion
    # Arm-and-leg swings last long enough that the ZMP stays this close to the CoM (a quasi-static swing).
    max_swing_zmp_shift_m: float = Field(0.01, gt=0.0, le=0.05)
    # A hand further than this from its goal (by FK of the measured joints) was stopped by something. Above what a
    # settled arm may be off: the adapters count a joint within 0.01 rad of its goal as on it, which at the reach's
    # poses leaves the hand up to 2.5 cm off when the errors add up (1.0 cm at random); the simulator's arm sags
    # 0.1 cm at most there (measured over 12 free-air reaches). No NAOqi document gives Pepper's arm sag.
    arm_blocked_m: float = Field(0.03, gt=0, le=0.2)
    # Step-through: the reach waits for the operator to approve the IK preview; autonomous runs approve it.
    auto_approve_preview: bool = True
    # verify: a hand that closes below this on nothing is empty (Pepper's hand closes to 0.02).
    empty_hand_opening: float = Field(0.12, gt=0, lt=1)
    # recovery
    max_grasp_attempts: int = Field(2, ge=1, le=10)
    max_searches: int = Field(2, ge=1, le=10)
    backoff_after_miss_m: float = Field(0.15, ge=0, le=1.0)
    # A reach that failed (no IK, out of reach, arm blocked): this small step back before refining again.
    backoff_after_failed_reach_m: float = Field(0.05, ge=0, le=1.0)
    # Every phase ends with "timeout" after this much robot time.
    phase_timeout_s: float = Field(90.0, ge=1.0, le=3600.0)
    session_timeout_s: float = Field(240.0, ge=1.0, le=86_400.0)
    keep_frames: bool = True  # store the frames each phase decided on
    # The perceiver: looks kept per camera for two-view estimates (enough for a baseline, few enough that the
    # odometry between them is fresh); a detected box this close to the image's bottom edge is cut off by it.
    history_looks: int = Field(6, ge=1, le=50)
    cut_off_margin_px: int = Field(2, ge=0, le=100)
    operator_point_uncertainty_m: float = Field(0.01, gt=0, le=1.0)  # how certain an operator's 3D target is
    # An operator's click on an object cut off by the image's edge: the head turns (over click_look_head_move_s)
    # to the click's ray this far along it and the click is tried again, click_cut_off_tries times in all.
    click_look_distance_m: float = Field(1.5, gt=0, le=10.0)
    click_look_head_move_s: float = Field(0.4, gt=0, le=5.0)
    click_cut_off_tries: int = Field(3, ge=1, le=10)


class AppSettings(_Section):
    """The operator's app: HTTP API and pages, the 3D view, the state bus. Loopback unless told otherwise."""

    host: str = Field("127.0.0.1", min_length=1, max_length=253, json_schema_extra=START_ONLY)
    port: int = Field(8000, ge=0, le=65535, json_schema_extra=START_ONLY)  # 0 picks a free port
    # The 3D view (viser), served through the app's port at /view/; its own server on loopback (0 picks a port).
    viewer_enabled: bool = Field(True, json_schema_extra=START_ONLY)
    viewer_port: int = Field(0, ge=0, le=65535, json_schema_extra=START_ONLY)
    # The control token; empty: one is generated at start and printed ($PEPPER_GRASP_TOKEN overrides).
    token: str = Field("", max_length=256, json_schema_extra=SECRET)
    # Host names the app answers besides the loopback ones (localhost, 127.0.0.1, ::1); any other Host
    # header is refused (DNS rebinding). Add the robot PC's name when the app listens beyond loopback.
    allowed_hosts: tuple[
        Annotated[str, Field(min_length=1, max_length=253, pattern=r"^[A-Za-z0-9.\-:\[\]]+$")], ...
    ] = Field((), max_length=32, json_schema_extra=START_ONLY)
    # A request body larger than this is refused (413) before it is read whole.
    max_body_bytes: int = Field(1024 * 1024, ge=1024, le=64 * 1024 * 1024, json_schema_extra=START_ONLY)
    # A websocket message from a browser (the 3D view's) larger than this closes the socket.
    max_websocket_message_bytes: int = Field(1024 * 1024, ge=1024, le=64 * 1024 * 1024, json_schema_extra=START_ONLY)
    # Request headers not complete this long after a connection opens (or its next request starts): closed.
    header_timeout_s: float = Field(10.0, ge=1.0, le=60.0, json_schema_extra=START_ONLY)
    # A request body not all arrived this long after its headers ended: closed, so stalled uploads hold no socket.
    request_body_timeout_s: float = Field(10.0, ge=1.0, le=120.0, json_schema_extra=START_ONLY)
    # Open HTTP connections at most; past it the oldest waiting (headers, body) goes, so slow sockets lock no one out.
    max_connections: int = Field(4096, ge=16, le=100_000, json_schema_extra=START_ONLY)
    # A login not used for this long ends (the browser must log in again).
    login_idle_timeout_s: float = Field(1800.0, ge=10.0, le=7 * 86_400.0, json_schema_extra=START_ONLY)
    state_rate_hz: float = Field(15.0, gt=0, le=50)
    camera_rate_hz: float = Field(15.0, gt=0, le=30)  # the cameras' own rate: the page shows every frame
    jpeg_quality: int = Field(80, ge=10, le=95)
    # While a session runs, the live camera is also kept with it at this rate (0: key frames only), until
    # the session's recorded frames reach the budget: enough to review a failure frame by frame.
    record_frames_hz: float = Field(2.0, ge=0, le=30)
    record_budget_mb: float = Field(200.0, ge=0, le=100_000, json_schema_extra=START_ONLY)
    # The 3D view's depth point cloud, when the camera's depth estimator is dense (depth-anything-v2); 0: off.
    depth_cloud_rate_hz: float = Field(1.0, ge=0, le=10)
    depth_cloud_stride_px: int = Field(4, ge=1, le=32)  # every n-th pixel of each row and column
    depth_cloud_max_range_m: float = Field(4.0, gt=0, le=20)
    # A jog ends by itself this long after the last renewal: a browser that goes away stops the base.
    jog_deadman_s: float = Field(0.5, gt=0.05, le=2.0)
    # The robot watch (backend/app/live/robot_watch.py) looks at the robot's health this often. A robot that
    # has not answered for link_silence_s counts as lost (a half-open Wi-Fi link: libqi notices only after
    # ~30 s); a lost link is tried again after reconnect_backoff_s, the wait doubling to reconnect_max_backoff_s.
    robot_watch_period_s: float = Field(0.25, ge=0.05, le=5.0)
    link_silence_s: float = Field(3.0, ge=0.5, le=60.0)
    reconnect_backoff_s: float = Field(0.5, ge=0.1, le=10.0)
    reconnect_max_backoff_s: float = Field(10.0, ge=0.5, le=120.0)
    # An autonomous session that nobody holds control of for this long pauses, unless started as unattended.
    unattended_pause_s: float = Field(120.0, ge=5.0, le=3600.0)
    max_jog_speed_mps: float = Field(0.3, gt=0, le=0.55)
    max_jog_yaw_rate_rad_s: float = Field(0.8, gt=0, le=2.0)
    # zenoh: peer mode on loopback, multicast scouting off; list routers in bus_connect to reach other machines.
    bus_enabled: bool = Field(True, json_schema_extra=START_ONLY)
    bus_key_prefix: str = Field(
        "pepper-grasp", min_length=1, max_length=100, pattern=KEY_CHUNKS, json_schema_extra=START_ONLY
    )
    robot_id: str = Field("pepper", min_length=1, max_length=64, pattern=KEY_CHUNK, json_schema_extra=START_ONLY)
    bus_listen: tuple[Endpoint, ...] = Field(("tcp/127.0.0.1:0",), max_length=8, json_schema_extra=START_ONLY)
    bus_connect: tuple[Endpoint, ...] = Field((), max_length=8, json_schema_extra=START_ONLY)
    bus_multicast: bool = Field(False, json_schema_extra=START_ONLY)
    # Each login that asks GET /api/bus gets a face of its own (a zenoh listener with its own user and password,
    # closed when the login ends): at most this many at once.
    bus_watchers_max: int = Field(16, ge=1, le=256, json_schema_extra=START_ONLY)
    # Per face (a login's, the router's): commands queued or running at most, and a token bucket of this
    # rate and burst; past either a command gets 429 at once, so one client's flood queues little for others.
    bus_pending_commands_max: int = Field(8, ge=1, le=1024, json_schema_extra=START_ONLY)
    bus_command_rate_per_s: float = Field(50.0, gt=0, le=10_000, json_schema_extra=START_ONLY)
    bus_command_burst: float = Field(50.0, ge=1, le=10_000, json_schema_extra=START_ONLY)
    # TLS (PEM files), needed for any bus endpoint off loopback: the listener's certificate and private key,
    # and the CA that signed it (for a self-signed certificate, the certificate itself), which GET /api/bus
    # hands to clients and which checks the routers of bus_connect.
    bus_tls_certificate_path: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    bus_tls_private_key_path: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    bus_tls_root_ca_path: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    # Joining a router of bus_connect (`pepper-grasp router`): the user this app presents there (empty: the
    # robot's own, `robot-{robot_id}`, which may publish under its prefix only; a console presents
    # `console`), and its password ($PEPPER_GRASP_ROUTER_PASSWORD overrides; the router's users file holds it).
    bus_router_user: str = Field("", max_length=64, pattern=r"^$|^[A-Za-z0-9_.\-]+$", json_schema_extra=START_ONLY)
    bus_router_password: str = Field("", max_length=128, pattern=r"^$|^[!-~]{16,128}$", json_schema_extra=SECRET)
    # zenoh's lease: a link silent this long is closed (keep-alives go 4 times as often). The robot stops
    # when its last router link closes; the router drops the robot's liveliness, and consoles show it
    # unreachable.
    bus_link_lease_ms: int = Field(1000, ge=200, le=60_000, json_schema_extra=START_ONLY)
    # A console shows a robot unreachable once its state has been silent this long (or its liveliness ends).
    robot_unreachable_after_s: float = Field(1.0, ge=0.2, le=60.0)
    # A remote robot's command gets this long for its reply (over the router) before the console gives up.
    remote_command_timeout_s: float = Field(10.0, ge=0.5, le=120.0)
    # `serve --foxglove`: the live streams over the Foxglove WebSocket protocol, read-only, on loopback.
    foxglove_enabled: bool = Field(False, json_schema_extra=START_ONLY)
    foxglove_host: str = Field("127.0.0.1", min_length=1, max_length=253, json_schema_extra=START_ONLY)
    foxglove_port: int = Field(8765, ge=0, le=65535, json_schema_extra=START_ONLY)  # 0 picks a free port
    # Guessing the control token: a client (an HTTP client's address, a bus client) with this many wrong tokens
    # within the window gets 429 for every login until the window allows again; at most this many clients are
    # tracked (the longest quiet go first).
    login_failures_allowed: int = Field(10, ge=1, le=1000, json_schema_extra=START_ONLY)
    login_failure_window_s: float = Field(60.0, ge=1.0, le=86_400.0, json_schema_extra=START_ONLY)
    login_throttle_max_clients: int = Field(4096, ge=1, le=1_000_000, json_schema_extra=START_ONLY)
    # Live logins at most: a new one beyond this ends the longest unused one (never the controller's).
    max_logins: int = Field(256, ge=2, le=100_000, json_schema_extra=START_ONLY)


class RouterSettings(_Section):
    """`pepper-grasp router`: zenoh's own router, for several robots and consoles on several hosts."""

    listen: tuple[Endpoint, ...] = Field(
        ("tcp/127.0.0.1:7447",), min_length=1, max_length=8, json_schema_extra=START_ONLY
    )
    # zenoh's usrpwd dictionary, `user:password` lines (mode 600). A user named `robot-<id>` may publish and
    # answer under `{bus_key_prefix}/<id>/` only; every other user (consoles) may subscribe and query.
    users_path: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    # PEM; needed for any listener off loopback
    tls_certificate_path: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    tls_private_key_path: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    link_lease_ms: int = Field(1000, ge=200, le=60_000, json_schema_extra=START_ONLY)  # a silent link closes then


class Settings(_Section):
    camera: CameraSettings = CameraSettings()
    ik: IkSettings = IkSettings()
    ccd: CcdSettings = CcdSettings()
    sim: SimSettings = SimSettings()
    robot: RobotSettings = RobotSettings()
    naoqi: NaoqiSettings = NaoqiSettings()
    perception: PerceptionSettings = PerceptionSettings()
    mapping: MappingSettings = MappingSettings()
    grasp: GraspSettings = GraspSettings()
    app: AppSettings = AppSettings()
    router: RouterSettings = RouterSettings()
    camera_calibration: CameraCalibrationSettings = CameraCalibrationSettings()
    timing_calibration: TimingCalibrationSettings = TimingCalibrationSettings()
    doctor: DoctorSettings = DoctorSettings()


def marked_fields(section: type[BaseModel], mark: str) -> frozenset[str]:
    """The names of a settings section's fields that carry `mark` ("start_only", "secret")."""
    return frozenset(
        name
        for name, info in section.model_fields.items()
        if isinstance(info.json_schema_extra, dict) and info.json_schema_extra.get(mark)
    )


SECRET_SHOWN_AS = "********"


def shown_settings(model: BaseModel) -> dict:
    """The settings as JSON for a reply: every secret field (at any depth) masked, set or not; the model
    decides what is secret, so a new secret field is masked without a list to keep up to date."""
    shown = model.model_dump(mode="json")
    secrets_here = marked_fields(type(model), "secret")
    for name in type(model).model_fields:
        value = getattr(model, name)
        if name in secrets_here:
            shown[name] = SECRET_SHOWN_AS
        elif isinstance(value, BaseModel):
            shown[name] = shown_settings(value)
    return shown


def config_path(path: str | Path | None = None) -> Path | None:
    if path is not None:
        return Path(path)
    if os.environ.get(CONFIG_ENV):
        return Path(os.environ[CONFIG_ENV])
    local = Path.cwd() / DEFAULT_CONFIG_NAME
    return local if local.exists() else None


def load_settings(path: str | Path | None = None) -> Settings:
    chosen = config_path(path)
    if chosen is None:
        return Settings()
    with open(chosen, "rb") as f:
        return Settings.model_validate(tomllib.load(f))
