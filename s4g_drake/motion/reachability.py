"""Grasp reachability: Drake InverseKinematics finds the arm's joint path for a grasp, or says there is none.

A grasp is reachable when the arm can bring the grasp frame to a pre-grasp pose `approach_distance`
back along the approach axis, move in a straight line to the grasp, retrace that line and lift the
hand `lift_height` straight up in world z, all within the joint limits and at least `min_distance`
clear of the static workcell (table, bins, camera mount) and of itself.

The IK scene holds the arm, the open gripper and the static workcell only. Collisions of the gripper
with the objects are judged from the point cloud by the grasp detector (Algorithm 1's collision
filter); the objects' true shapes are unknown to a real robot, so they do not belong here.

The free motions between those paths (home to the pre-grasp, the lift back home, the carry to a release
configuration) are single ruckig segments, straight lines in joint space; `motion_is_clear` samples each
line at most `PATH_STEP` apart. A carry whose straight line would sweep the arm through the workcell (an
IK branch change that swings the base past the camera pole) goes by way of home instead.

A push (s4g_drake.motion.push) is planned the same way (`plan_push`): straight lines down to its start,
along it and up again, and clear free motions from and back home, by a checker whose IK hand holds its
fingers nearly closed (`finger_opening`), as the pushing hand does.

Straight lines are enforced by solving IK at evenly spaced poses along them (at most `max_line_step`
apart), each seeded from (and pulled towards) the previous solution, and rejecting any path whose
consecutive configurations jump by more than `max_joint_step` in a joint: such a jump is an IK branch
flip, not a straight-line motion.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.solvers import SnoptSolver, Solve, SolverOptions
from pydrake.systems.framework import DiagramBuilder

from s4g_drake.motion.push import Push
from s4g_drake.world.arm import ARM
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.grasp import Grasp, GraspArray
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.station import add_robot
from s4g_drake.world.workcell import add_workcell

APPROACH_DISTANCE = 0.10
LIFT_HEIGHT = 0.15
POSITION_TOLERANCE = 0.002
ANGLE_TOLERANCE = np.radians(2.0)
SOLVER_SLACK = 1e-6
POSE_WEIGHTS = (1.0e5, 1.0e3)
DOWN = np.array([0.0, 0.0, -1.0])
APPROACH_AXIS = np.array([1.0, 0.0, 0.0])
SEED_HEIGHT = 0.25
LINE_SAMPLES = 4  # FK samples per dense line step when a chord replaces a stretch of a straight-line path
PATH_STEP = 0.03  # rad: the largest joint move between two configurations checked along a free motion


@dataclass(frozen=True, eq=False)
class GraspPlan:
    """A reachable grasp and its joint paths (rows are arm configurations, joint_1..joint_7).

    `grasp` is the grasp actually executed: the one asked for or its symmetric twin.
    `approach` runs from the pre-grasp to the grasp; `retreat` from the grasp back along the
    approach line to the pre-grasp distance, then up to the lift pose. `carries[k]` are the waypoints from
    the lift pose to release configuration k, clear of the workcell (empty when planned without releases).
    """

    grasp: Grasp
    approach: np.ndarray
    retreat: np.ndarray
    carries: tuple[np.ndarray, ...] = ()

    @property
    def q_pregrasp(self) -> np.ndarray:
        return self.approach[0]

    @property
    def q_grasp(self) -> np.ndarray:
        return self.approach[-1]

    @property
    def q_lift(self) -> np.ndarray:
        return self.retreat[-1]


@dataclass(frozen=True, eq=False)
class PushPlan:
    """A reachable push and its joint paths (rows are arm configurations): `approach` down to the push's
    start (the first row above it, the last at it), `stroke` along the push, `retreat` up from its end;
    the free motions from home to the approach and from the retreat home are clear."""

    push: Push
    approach: np.ndarray
    stroke: np.ndarray
    retreat: np.ndarray


@dataclass(frozen=True)
class ApproachLimit:
    """Grasps the arm can come at: the approach may point back toward the arm's base only a little.

    `admissible` keeps a grasp when its approach axis, projected on the floor, has a component of at least
    `min_outward` along the direction from the base to the grasp (−0.2: up to about 12° of tilt back toward
    the base). In the S4G executable sets of four 10-object scenes, 9 of 23 grasps had no IK solution even
    without the clearance constraint, and each of them approached the object from the far side, with that
    component between −0.25 and −0.89; the selector drops such grasps before NMS so that it keeps
    reachable ones in their place. It is the arm's limit, not the detector's: Table 1 does not apply it.
    """

    base_xy: tuple[float, float]
    min_outward: float = -0.2

    def admissible(self, grasps: GraspArray) -> np.ndarray:
        """Boolean mask (N,) of the grasps within the limit."""
        outward = grasps.poses[:, :2, 3] - np.asarray(self.base_xy, float)
        outward /= np.maximum(np.linalg.norm(outward, axis=1, keepdims=True), 1e-9)
        return np.einsum("ij,ij->i", grasps.poses[:, :2, 0], outward) >= self.min_outward


def within_tolerance(position_error: float, angle_error: float) -> bool:
    """Whether an achieved pose error is within the IK tolerances (plus the solver's feasibility slack)."""
    return position_error <= POSITION_TOLERANCE + SOLVER_SLACK and angle_error <= ANGLE_TOLERANCE + SOLVER_SLACK


def translated(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """A copy of the 4 × 4 `pose` moved by `offset` (world frame)."""
    moved = pose.copy()
    moved[:3, 3] += offset
    return moved


def line_poses(pose: np.ndarray, offset: np.ndarray, max_step: float) -> list[np.ndarray]:
    """Evenly spaced poses, at most `max_step` apart, after `pose` on the straight line to `pose` moved by `offset`."""
    steps = max(1, int(np.ceil(np.linalg.norm(offset) / max_step)))
    return [translated(pose, offset * k / steps) for k in range(1, steps + 1)]


class ReachabilityChecker:
    """Solves the joint paths that execute grasps in the workcell of `config` (see the module docstring).

    Its own plant holds the arm (welded at `config.arm_base_xyz`), the gripper held open, and the
    static workcell. The plant's collision filters already exclude bodies that share a joint or a
    weld (link_7 and the palm, the palm and its fingers, everything welded to the world); every other
    pair is checked, including the arm's self collisions. link_6 stops 15 mm short of the palm in every
    configuration, so no extra filter declaration is needed. `min_distance` (4 mm) is small because the
    gripper's own clearance at the grasp is the detector's business (its collision filter sees the bin
    and table in the cloud): fingertips a few mm above the bin floor are a good grasp of a low object.

    The tolerances bound the pose error; `pose_weights` (per m² of position error, per unit of 1 − cos of the
    angle error) price it against the pull towards the seed configuration, so the hand goes where the
    grasp is, not to the edge of the tolerance nearest the seed: without them the executed grasps of a
    clearing trial stood a median 2.0 mm and 2.0° off (every one at the tolerance); with (1e5, 1e3),
    0.07 mm and 0.23° on 145 executed grasps of three trials, of which 142 stay reachable.

    SNOPT stops after `max_iterations` major iterations (default 200). In a sweep of 60 random bin
    grasps, 200 kept all but one of the 30 reachable grasps and cut the mean time spent on an
    unreachable one from 0.31 s to 0.09 s.

    The IK hand's fingers stand as the executed hand's do. By default (`finger_opening` None) a grasp is
    planned with them at its pre-grasp opening (`GRIPPER.pregrasp_opening` of its width), the opening the
    planner commands, and every other query with them fully open. A wider IK hand would refuse grasps
    whose fingers clear a wall only at their sized opening: of the 7 admissible grasps on a plate a bin
    round left against a wall, the full-open hand reached none and the sized one 2. A checker for
    pushes holds them nearly closed (`finger_opening=push.PUSH_OPENING`) throughout.
    """

    def __init__(
        self,
        config: WorkcellConfig,
        *,
        min_distance: float = 0.004,
        approach_distance: float = APPROACH_DISTANCE,
        lift_height: float = LIFT_HEIGHT,
        max_line_step: float = 0.025,
        max_joint_step: float = 0.3,
        max_iterations: int = 200,
        pose_weights: tuple[float, float] = POSE_WEIGHTS,
        finger_opening: float | None = None,
    ):
        self.min_distance = float(min_distance)
        self.approach_distance = float(approach_distance)
        self.lift_height = float(lift_height)
        self.max_line_step = float(max_line_step)
        self.max_joint_step = float(max_joint_step)
        self.pose_weights = (float(pose_weights[0]), float(pose_weights[1]))
        self._solver_options = SolverOptions()
        self._solver_options.SetOption(SnoptSolver.id(), "Major iterations limit", int(max_iterations))
        builder = DiagramBuilder()
        plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
        add_workcell(plant, config)
        self._robot = add_robot(plant, config)
        plant.Finalize()
        self.plant: MultibodyPlant = plant
        self._diagram = builder.Build()
        self._diagram_context = self._diagram.CreateDefaultContext()
        self._context = plant.GetMyMutableContextFromRoot(self._diagram_context)
        self._grasp_frame = plant.GetFrameByName("grasp_frame", self._robot.gripper)
        self._finger_opening = finger_opening
        self._fingers_open = self._finger_positions(GRIPPER.max_opening if finger_opening is None else finger_opening)
        self._finger_indices = self._position_indices(self._robot.gripper)
        over_bin = np.array([*config.bin.center_xy, config.bin.floor_z + SEED_HEIGHT])
        self._extra_seeds = [q for q in [self.configuration_above(over_bin, np.asarray(ARM.home))] if q is not None]

    def plan(self, grasp: Grasp, q_seed: np.ndarray, releases: np.ndarray | None = None) -> GraspPlan | None:
        """The joint paths for `grasp` or its symmetric twin, or None when neither is reachable.

        `q_seed` is where the arm starts and returns to (home): the motions from it to the pre-grasp and
        from the lift back to it must be clear. Both twins' grasp configurations are solved; the one
        closer to `q_seed` is tried first and the other when its paths fail. With `releases` (k, 7), the
        plan holds a clear carry to each of them.
        """
        q_seed = np.asarray(q_seed, float)
        if self._finger_opening is not None:
            return self._plan_grasp(grasp, q_seed, releases)
        held, self._fingers_open = self._fingers_open, self._finger_positions(float(GRIPPER.pregrasp_opening(grasp.width)))
        try:
            return self._plan_grasp(grasp, q_seed, releases)
        finally:
            self._fingers_open = held

    def _plan_grasp(self, grasp: Grasp, q_seed: np.ndarray, releases: np.ndarray | None) -> GraspPlan | None:
        """`plan` with the fingers as they stand now."""
        solved = []
        for candidate in (grasp, grasp.symmetric()):
            q = self._solve_from_seeds(candidate.pose, q_seed)
            if q is not None:
                solved.append((float(np.linalg.norm(q - q_seed)), candidate, q))
        for _, candidate, q_grasp in sorted(solved, key=lambda item: item[0]):
            plan = self._plan_paths(candidate, q_grasp)
            if plan is not None and self.motion_is_clear(q_seed, plan.q_pregrasp) and self.motion_is_clear(plan.q_lift, q_seed):
                return replace(plan, carries=self.carry_routes(plan.q_lift, q_seed, releases))
        return None

    def plan_push(self, push: Push, q_seed: np.ndarray) -> PushPlan | None:
        """The joint path of `push` with the hand or its twin turned about the approach, or None when
        neither is reachable: straight lines down to the start, along the push and up, and clear free
        motions from and back to `q_seed` (home)."""
        q_seed = np.asarray(q_seed, float)
        travel, rise = push.end - push.start, push.lift * np.array([0.0, 0.0, 1.0])
        for pose in push.hand_poses():
            q_start = self._solve_from_seeds(pose, q_seed)
            if q_start is None:
                continue
            down = self._follow_line(pose, rise, q_start)
            along = self._follow_line(pose, travel, q_start)
            up = self._follow_line(translated(pose, travel), rise, along[-1]) if along is not None else None
            if down is None or up is None:
                continue
            approach = self.thin_line(np.vstack([down[::-1], q_start]))
            if self.motion_is_clear(q_seed, approach[0]) and self.motion_is_clear(up[-1], q_seed):
                return PushPlan(push, approach, self.thin_line(np.vstack([q_start, along]))[1:],
                                self.thin_line(np.vstack([along[-1], up]))[1:])
        return None

    def motion_is_clear(self, q_from: np.ndarray, q_to: np.ndarray) -> bool:
        """Whether the straight joint-space motion keeps the arm and the open gripper out of the workcell
        and of themselves (sampled at most PATH_STEP apart in every joint)."""
        q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
        steps = max(1, int(np.ceil(np.abs(q_to - q_from).max() / PATH_STEP)))
        query = self.plant.get_geometry_query_input_port()
        for fraction in np.linspace(0.0, 1.0, steps + 1):
            self.plant.SetPositions(self._context, self._full_positions(q_from + fraction * (q_to - q_from)))
            if query.Eval(self._context).HasCollisions():
                return False
        return True

    def carry_routes(self, q_lift: np.ndarray, q_home: np.ndarray, releases: np.ndarray | None) -> tuple[np.ndarray, ...]:
        """Each release straight from the lift when that line is clear, else by way of home (the lift to
        home is checked by `plan`, home to each release by `clearing.dropoff_configurations`)."""
        if releases is None:
            return ()
        return tuple(r[None] if self.motion_is_clear(q_lift, r) else np.vstack([q_home, r]) for r in np.atleast_2d(releases))

    def _solve_from_seeds(self, pose: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        """`_solve_pose` from `q_seed`, then from a configuration over the bin: SNOPT is local, and a
        second start recovers grasps the first misses (about a third of the bin floor from home alone)."""
        for seed in [q_seed, *self._extra_seeds]:
            q = self._solve_pose(pose, seed)
            if q is not None:
                return q
        return None

    def configuration_above(self, xyz: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        """An arm configuration with the grasp frame at `xyz` pointing straight down (any yaw), or None.

        For carrying an object over the drop-off bin, where the turn about the vertical is free.
        """
        ik = self._ik(np.asarray(q_seed, float))
        ik.AddPositionConstraint(self._grasp_frame, np.zeros(3), self.plant.world_frame(), *self._position_box(xyz))
        world = self.plant.world_frame()
        ik.AddAngleBetweenVectorsConstraint(world, DOWN, self._grasp_frame, APPROACH_AXIS, 0.0, ANGLE_TOLERANCE)
        q = self._solve(ik)
        if q is None:
            return None
        X = self._grasp_frame_pose(q)
        angle_error = np.arccos(np.clip(X.rotation().col(0) @ DOWN, -1.0, 1.0))
        position_error = np.linalg.norm(X.translation() - np.asarray(xyz, float))
        return q if within_tolerance(position_error, angle_error) else None

    def _plan_paths(self, grasp: Grasp, q_grasp: np.ndarray) -> GraspPlan | None:
        """Approach and lift for a grasp whose grasp configuration is solved.

        The retreat retraces the approach line, whose configurations are already solved (the IK scene
        holds no object, so carrying one changes nothing here), then continues with the lift.
        """
        back = -self.approach_distance * grasp.approach
        backwards = self._follow_line(grasp.pose, back, q_grasp)
        if backwards is None:
            return None
        approach = np.vstack([backwards[::-1], q_grasp])
        lift = self._follow_line(translated(grasp.pose, back), np.array([0.0, 0.0, self.lift_height]), approach[0])
        if lift is None:
            return None
        approach = self.thin_line(approach)
        return GraspPlan(grasp, approach, np.vstack([approach[::-1], self.thin_line(np.vstack([approach[0], lift]))[1:]]))

    def thin_line(self, path: np.ndarray) -> np.ndarray:
        """The fewest rows of `path` (K, 7), configurations along one straight line of the grasp frame, whose
        joint-space chords keep the frame within the IK tolerances of that line; the ends are always kept.

        The arm stops at every waypoint (ruckig's rest-to-rest segments), so a dense line costs a stop every
        `max_line_step`; a chord runs straight in joint space, and is kept only where FK along it, sampled
        LINE_SAMPLES times per dense step, stays on the line to POSITION_TOLERANCE and ANGLE_TOLERANCE.
        """
        path = np.atleast_2d(np.asarray(path, float))
        frames = [self._grasp_frame_pose(q) for q in path]
        kept, start = [0], 0
        while start < len(path) - 1:
            end = len(path) - 1
            while end > start + 1 and not self._chord_on_line(path[start], path[end], frames[start], frames[end], end - start):
                end -= 1
            kept.append(end)
            start = end
        return path[kept]

    def _chord_on_line(self, q_a: np.ndarray, q_b: np.ndarray, X_a: RigidTransform, X_b: RigidTransform, steps: int) -> bool:
        """Whether the joint-space chord q_a → q_b keeps the grasp frame on the segment X_a → X_b, turned as X_a."""
        p_a, p_b = X_a.translation(), X_b.translation()
        axis = p_b - p_a
        length = max(np.linalg.norm(axis), 1e-12)
        for s in np.linspace(0.0, 1.0, LINE_SAMPLES * steps + 1)[1:-1]:
            X = self._grasp_frame_pose(q_a + s * (q_b - q_a))
            offset = X.translation() - p_a
            along = np.clip(offset @ axis / length, 0.0, length)
            angle = abs((X_a.rotation().inverse() @ X.rotation()).ToAngleAxis().angle())
            if not within_tolerance(np.linalg.norm(offset - along * axis / length), angle):
                return False
        return True

    def _follow_line(self, pose: np.ndarray, offset: np.ndarray, q_start: np.ndarray) -> np.ndarray | None:
        """Configurations (steps, 7) along the straight line from `pose` by `offset`, or None on a failure or flip."""
        path = []
        q = q_start
        for target in line_poses(pose, offset, self.max_line_step):
            q_next = self._solve_pose(target, q)
            if q_next is None or np.abs(q_next - q).max() > self.max_joint_step:
                return None
            path.append(q_next)
            q = q_next
        return np.array(path)

    def _solve_pose(self, pose: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        """Arm configuration putting the grasp frame at `pose` (within the tolerances), nearest `q_seed`."""
        ik = self._ik(q_seed)
        world = self.plant.world_frame()
        ik.AddPositionConstraint(self._grasp_frame, np.zeros(3), world, *self._position_box(pose[:3, 3]))
        ik.AddOrientationConstraint(world, RotationMatrix(pose[:3, :3]), self._grasp_frame, RotationMatrix(), ANGLE_TOLERANCE)
        ik.AddPositionCost(world, pose[:3, 3], self._grasp_frame, np.zeros(3), self.pose_weights[0] * np.eye(3))
        ik.AddOrientationCost(world, RotationMatrix(pose[:3, :3]), self._grasp_frame, RotationMatrix(), self.pose_weights[1])
        q = self._solve(ik)
        return q if q is not None and self._reaches(q, pose) else None

    def _ik(self, q_seed: np.ndarray) -> InverseKinematics:
        """A fresh IK problem: joint limits, gripper open, clearance, cost and initial guess at the seed."""
        ik = InverseKinematics(self.plant, self._context, with_joint_limits=True)
        q_full = self._full_positions(q_seed)
        prog = ik.get_mutable_prog()
        fingers = ik.q()[self._finger_indices]
        prog.AddBoundingBoxConstraint(self._fingers_open, self._fingers_open, fingers)
        ik.AddMinimumDistanceLowerBoundConstraint(self.min_distance)
        prog.AddQuadraticErrorCost(np.eye(len(q_full)), q_full, ik.q())
        prog.SetInitialGuess(ik.q(), q_full)
        return ik

    def _solve(self, ik: InverseKinematics) -> np.ndarray | None:
        """The arm's joint values of a successful solve, else None.

        They are clipped into the joint limits: SNOPT may end up to its feasibility tolerance (~1e-6)
        outside, and the trajectory generator rightly refuses any waypoint beyond a limit.
        """
        result = Solve(ik.prog(), None, self._solver_options)
        if not result.is_success():
            return None
        q = self.plant.GetPositionsFromArray(self._robot.arm, result.GetSolution(ik.q()))
        return np.clip(q, ARM.joint_lower, ARM.joint_upper)

    def _reaches(self, q: np.ndarray, pose: np.ndarray) -> bool:
        """Whether FK of `q` puts the grasp frame at `pose` within the tolerances (guards the solver's word)."""
        X = self._grasp_frame_pose(q)
        position_error = np.linalg.norm(X.translation() - pose[:3, 3])
        R_error = X.rotation().inverse() @ RotationMatrix(pose[:3, :3])
        angle_error = abs(R_error.ToAngleAxis().angle())
        return within_tolerance(position_error, angle_error)

    def _grasp_frame_pose(self, q: np.ndarray) -> RigidTransform:
        """X_W(grasp_frame) at arm configuration `q`, gripper open."""
        self.plant.SetPositions(self._context, self._full_positions(q))
        return self.plant.CalcRelativeTransform(self._context, self.plant.world_frame(), self._grasp_frame)

    def _full_positions(self, q_arm: np.ndarray) -> np.ndarray:
        """The plant's position vector for arm joints `q_arm` and the gripper open."""
        q = np.zeros(self.plant.num_positions())
        self.plant.SetPositionsInArray(self._robot.arm, np.asarray(q_arm, float), q)
        self.plant.SetPositionsInArray(self._robot.gripper, self._fingers_open, q)
        return q

    def _finger_positions(self, opening: float) -> np.ndarray:
        """The gripper's joint positions with the pads `opening` apart."""
        return np.full(self.plant.num_positions(self._robot.gripper), opening / 2)

    def _position_indices(self, instance) -> np.ndarray:
        """Where a model instance's joint positions sit in the plant's position vector."""
        indices = np.arange(self.plant.num_positions(), dtype=float)
        return self.plant.GetPositionsFromArray(instance, indices).astype(int)

    @staticmethod
    def _position_box(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of an axis-aligned box whose corners are POSITION_TOLERANCE from `xyz`."""
        half = POSITION_TOLERANCE / np.sqrt(3.0)
        xyz = np.asarray(xyz, float)
        return xyz - half, xyz + half
