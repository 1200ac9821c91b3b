"""The bin-clearing diagram: plant, noisy camera, perception, selection, IK filter, ruckig, planner.

    camera → DepthNoise → cloud → GraspPerception → GraspSelector → ReachabilityFilter ─┐
                                       ▲ request    └──────→ PushPlanner ─── push ─────┤
                                       │                                              ▼
    plant ◄── PD + gravity ◄── JointTrajectorySource ◄── arm_command ── BinPickingPlanner
      └──────── body poses, finger state ──────────────────────────────────────────────┘

`build_clearing_diagram` is the one builder; the trial runner (s4g_drake.clearing.trials) poses the settled
clutter in its context and simulates until the planner is done.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from s4g_drake.clearing.planner import MAX_IDLE, MAX_PUSHES, PUSH_AFTER, BinPickingPlanner, PlannerTiming
from s4g_drake.grasping.selection import SelectionPolicy
from s4g_drake.motion.push import PUSH_OPENING
from s4g_drake.motion.reachability import ApproachLimit, ReachabilityChecker
from s4g_drake.systems.gravity import GravityCompensation
from s4g_drake.systems.joint_trajectory import JointTrajectorySource
from s4g_drake.systems.perception import GraspPerception
from s4g_drake.systems.push_planner import PushPlanner
from s4g_drake.systems.reachability_filter import ReachabilityFilter
from s4g_drake.systems.replay_recorder import ReplayRecorder
from s4g_drake.systems.selector import GraspSelector
from s4g_drake.world.arm import ARM
from s4g_drake.world.cloud_ops import bin_interior
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.replay import Replay
from s4g_drake.world.scene_cloud import sample_workcell_cloud
from s4g_drake.world.station import OBJECT_BODY, StationParts, add_station

DROPOFF_HEIGHT = 0.25
DROPOFF_SPOTS = (0.0, -0.2, 0.2)  # release points along the drop-off bin's long (x) side, as fractions of its inner length


class ClearingError(ValueError):
    """The workcell cannot run a clearing trial (e.g. the drop-off bin is out of reach)."""


@dataclass
class ClearingCell:
    """A built clearing diagram and the handles a trial needs."""

    diagram: Diagram
    parts: StationParts
    planner: BinPickingPlanner
    perception: GraspPerception

    @property
    def plant(self) -> MultibodyPlant:
        return self.parts.plant

    def set_object_poses(self, context: Context, poses: np.ndarray) -> None:
        """Place the objects (n, 4, 4 world poses) in the diagram's context."""
        plant = self.plant
        plant_context = plant.GetMyMutableContextFromRoot(context)
        for instance, X in zip(self.parts.instances, poses):
            plant.SetFreeBodyPose(plant_context, plant.GetBodyByName(OBJECT_BODY, instance), RigidTransform(X))

    def object_poses(self, context: Context) -> np.ndarray:
        plant = self.plant
        plant_context = plant.GetMyContextFromRoot(context)
        return np.array([plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName(OBJECT_BODY, i)).GetAsMatrix4()
                         for i in self.parts.instances]).reshape(-1, 4, 4)


def dropoff_spots(config: WorkcellConfig) -> np.ndarray:
    """(k, 3) release points DROPOFF_HEIGHT above the drop-off bin's floor, spread along its long side
    (DROPOFF_SPOTS): objects all released over the centre piled up there, and the last ones slid off the
    pile over the wall or came to rest above the height that counts as delivered (docs/benchmarks.md)."""
    b = config.dropoff_bin
    x = b.center_xy[0] + np.asarray(DROPOFF_SPOTS) * b.inner_size[0]
    return np.column_stack([x, np.full(len(x), b.center_xy[1]), np.full(len(x), b.floor_z + DROPOFF_HEIGHT)])


def dropoff_configurations(checker: ReachabilityChecker, config: WorkcellConfig) -> np.ndarray:
    """(k, 7) arm joints holding the gripper pointing down over each of `dropoff_spots`, in that order,
    each reached from home along a clear straight joint line (a carry falls back on that route).

    Each spot is solved from home and from the spot solved before it, and the solution nearest home is
    kept: SNOPT is local, and from home alone it once put the open table's second spot on the far branch
    (base joint at 222° against home's 46°), so every carry there swung the object round behind the arm,
    10 s of creep in the grip, and dropped it there (docs/benchmarks.md,
    "The open table's losses, traced").
    """
    home = np.asarray(ARM.home)
    configurations: list[np.ndarray] = []
    for spot in dropoff_spots(config):
        solved = (checker.configuration_above(spot, seed) for seed in [home, *configurations[-1:]])
        q = min((q for q in solved if q is not None), key=lambda q: float(np.linalg.norm(q - home)), default=None)
        if q is None:
            raise ClearingError(f"no IK solution {DROPOFF_HEIGHT} m above the drop-off bin at {spot[:2].round(3).tolist()}; "
                                "move the bin within the arm's reach")
        if not (checker.motion_is_clear(home, q) and checker.motion_is_clear(q, home)):
            raise ClearingError(f"the arm cannot move between home and its release over {spot[:2].round(3).tolist()} "
                                "without hitting the workcell; move the drop-off bin")
        configurations.append(q)
    return np.array(configurations)


def clearing_selector(config: WorkcellConfig, min_quality: float, seed: int = 0, *,
                      policy: SelectionPolicy = SelectionPolicy()) -> GraspSelector:
    """Algorithm 1 under `policy` as the clearing runs it: the arm's `ApproachLimit`, and either the
    policy's workcell filter (both bins and the table sampled as the known environment) or, without it, grasps
    centred inside the bin's walls only.

    The region test exists because the observed cloud has no object ids: a grasp pinching a wall looks
    like one on an object. The environment rejects such a grasp itself (wall points in its closing
    region), so with it the region goes: it would also drop the top of a tall object leaning over a
    wall, whose grasps are centred above the wall and clear of it (as the boxes' labels showed,
    docs/benchmarks.md), and Table 1's evaluation has no region either.
    """
    limit = ApproachLimit(tuple(config.arm_base_xyz[:2]))
    environment = sample_workcell_cloud(config).points if policy.workcell_filter else None
    return GraspSelector(min_quality, seed, region=None if policy.workcell_filter else bin_interior(config.bin),
                         admissible=limit.admissible, environment=environment, policy=policy, source_bin=config.bin)


def build_clearing_diagram(
    config: WorkcellConfig,
    objects: Sequence[ObjectModel],
    proposer,
    checker: ReachabilityChecker,
    q_dropoff: np.ndarray,
    *,
    max_attempts: int,
    seed: int = 0,
    noise_sigma: float | None = None,
    meshcat: Meshcat | None = None,
    meshcat_prefix: str = "workcell",
    replay: Replay | None = None,
    timing: PlannerTiming = PlannerTiming(),
    policy: SelectionPolicy = SelectionPolicy(),
    avoid_failed: bool = False,
    max_idle: int = MAX_IDLE,
    max_pushes: int = MAX_PUSHES,
    push_after: int = PUSH_AFTER,
) -> ClearingCell:
    """Wire the clearing diagram of the module docstring around `proposer` (a proposer.Proposer; one that
    `needs_scene`, the label oracle, also gets the plant's true object poses).

    The selector selects under `policy` (`clearing_selector`; with its workcell filter the collision
    filter also checks the bin and table, `scene_cloud.sample_workcell_cloud`). With `avoid_failed` the
    selector leaves out grasps near those of this round that closed on nothing or lifted nothing (the
    planner's `failed_grasps`); by default, as the paper's Algorithm 1, such a grasp can be drawn again (the option
    ended rounds sooner in its one measured trial, docs/benchmarks.md). With the policy's repair, the
    selector also gets the planner's `failed_repairs`, so a repaired grasp that failed keeps the repair off
    its object for the round (`GraspSelector`). With `max_pushes` > 0
    (the default), a detection without an executable grasp may push an object aside, at most that many
    times a round, on the `push_after`-th such detection in a row (PushPlanner, planned with a closed-hand
    ReachabilityChecker of its own); 0 gives the paper's protocol. The camera's noise is keyed on (`seed`, simulated time); a trial starts each
    round's simulation at t = 0. With a `replay` (on `meshcat`), a ReplayRecorder samples the moving
    bodies into it, at the paths the visualizer draws them under `meshcat_prefix`.
    """
    builder = DiagramBuilder()
    parts = add_station(builder, config, objects, with_robot=True, hold_robot=False, noise_sigma=noise_sigma,
                        noise_seed=seed, meshcat=meshcat, meshcat_prefix=meshcat_prefix)
    plant, robot = parts.plant, parts.robot
    bodies = [int(plant.GetBodyByName(OBJECT_BODY, i).index()) for i in parts.instances]
    perception = builder.AddNamedSystem("perception", GraspPerception(proposer, config.bin, objects, bodies))
    selector = builder.AddNamedSystem("selector", clearing_selector(config, proposer.min_quality, seed, policy=policy))
    reachability = builder.AddNamedSystem("reachability", ReachabilityFilter(checker, seed=seed, releases=q_dropoff))
    trajectory = builder.AddNamedSystem("trajectory", JointTrajectorySource(period=plant.time_step()))
    gravity = builder.AddNamedSystem("gravity", GravityCompensation(plant, robot.arm))
    grasp_frame = plant.GetFrameByName("grasp_frame", robot.gripper)
    hand = (int(grasp_frame.body().index()), grasp_frame.GetFixedPoseInBodyFrame().GetAsMatrix4())
    planner = builder.AddNamedSystem("planner", BinPickingPlanner(
        bodies, config.bin, config.dropoff_bin, np.asarray(ARM.home), q_dropoff, max_attempts, timing, max_idle, hand_frame=hand,
        object_names=tuple(o.name for o in objects), max_pushes=max_pushes, push_after=push_after))
    connect = builder.Connect
    connect(parts.to_cloud.point_cloud_output_port(), perception.get_point_cloud_input_port())
    connect(parts.camera.body_pose_in_world_output_port(), perception.get_camera_pose_input_port())
    connect(planner.get_request_output_port(), perception.get_request_input_port())
    connect(perception.get_proposal_output_port(), selector.get_proposal_input_port())
    connect(perception.get_proposal_output_port(), planner.get_proposal_input_port())
    connect(selector.get_selection_output_port(), reachability.get_selection_input_port())
    connect(selector.get_selection_output_port(), planner.get_selection_input_port())
    connect(reachability.get_plan_output_port(), planner.get_plan_input_port())
    if avoid_failed:
        connect(planner.get_failed_grasps_output_port(), selector.get_avoid_input_port())
    if policy.repair:
        connect(planner.get_failed_repairs_output_port(), selector.get_failed_repairs_input_port())
    if max_pushes > 0:
        pusher = builder.AddNamedSystem("pusher", PushPlanner(ReachabilityChecker(config, finger_opening=PUSH_OPENING), config.bin,
                                                              proposer.min_quality, ApproachLimit(tuple(config.arm_base_xyz[:2])).admissible))
        connect(perception.get_proposal_output_port(), pusher.get_proposal_input_port())
        connect(pusher.get_push_output_port(), planner.get_push_input_port())
        connect(planner.get_push_history_output_port(), pusher.get_push_history_input_port())
    connect(planner.get_arm_command_output_port(), trajectory.get_command_input_port())
    connect(trajectory.get_desired_state_output_port(), plant.get_desired_state_input_port(robot.arm))
    connect(trajectory.get_done_output_port(), planner.get_trajectory_done_input_port())
    connect(trajectory.get_command_id_output_port(), planner.get_trajectory_id_input_port())
    connect(planner.get_gripper_command_output_port(), plant.get_desired_state_input_port(robot.gripper))
    connect(plant.get_state_output_port(), gravity.get_plant_state_input_port())
    connect(gravity.get_actuation_output_port(), plant.get_actuation_input_port(robot.arm))
    connect(plant.get_body_poses_output_port(), planner.get_body_poses_input_port())
    if perception.reads_scene:
        connect(plant.get_body_poses_output_port(), perception.get_body_poses_input_port())
    connect(plant.get_state_output_port(robot.gripper), planner.get_finger_state_input_port())
    if replay is not None:
        recorder = builder.AddNamedSystem("replay", ReplayRecorder(plant, parts.scene_graph, replay, meshcat_prefix))
        connect(plant.get_body_poses_output_port(), recorder.get_body_poses_input_port())
    diagram = builder.Build()
    diagram.set_name("s4g_clearing")
    return ClearingCell(diagram, parts, planner, perception)
