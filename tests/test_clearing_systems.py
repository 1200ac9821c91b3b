"""The clearing diagram's systems through their ports: perception, selector, gravity compensation, the
gripper's grip, and the whole diagram's wiring. No checkpoint: a stub proposer stands in for the network."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, DiscreteContactApproximation, MultibodyPlant, MultibodyPlantConfig
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from s4g_drake.clearing.diagram import ClearingCell, build_clearing_diagram, clearing_selector, dropoff_configurations
from s4g_drake.clearing.planner import PUSH_AFTER
from s4g_drake.grasping.methods import make_proposer
from s4g_drake.grasping.proposer import DetectionTiming
from s4g_drake.grasping.selection import EMPTY_SELECTION, MAX_GRASPS, PolicyError, SelectionPolicy, grasp_distance, grasp_distances
from s4g_drake.motion.push import PUSH_OPENING, PushHistory
from s4g_drake.motion.reachability import ApproachLimit, ReachabilityChecker
from s4g_drake.systems.gravity import GravityCompensation
from s4g_drake.systems.joint_trajectory import NO_COMMAND, JointCommand, JointTrajectorySource
from s4g_drake.systems.perception import POLL_PERIOD, GraspPerception, Proposal
from s4g_drake.systems.push_planner import PushPlanner
from s4g_drake.systems.reachability_filter import ReachabilityFilter, try_order
from s4g_drake.systems.selector import GraspSelector
from s4g_drake.world.arm import ARM
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER, GRIPPER_SDF_PATH
from s4g_drake.world.objects import default_library
from s4g_drake.world.replay import Replay, start_meshcat
from s4g_drake.world.scene_cloud import sample_workcell_cloud
from s4g_drake.world.station import add_robot
from tests.conftest import make_box_object

CONFIG = WorkcellConfig()
HOME = np.asarray(ARM.home)
EMPTY = GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))


class StubProposer:
    """A proposer that records its calls and returns fixed grasps (or raises `error`)."""

    min_quality = 0.3

    def __init__(self, grasps: GraspArray = EMPTY, error: str = ""):
        self.grasps, self.error = grasps, error
        self.timing = DetectionTiming(preprocessing=3.0, forward=7.0, nms=1.0)
        self.calls: list[tuple[np.ndarray, np.ndarray, tuple]] = []

    def propose(self, points, camera_position, workspace):
        self.calls.append((points.copy(), np.array(camera_position), workspace))
        if self.error:
            raise ValueError(self.error)
        return self.grasps, points


class SceneStub(StubProposer):
    """A stub proposer that reads the true scene: GraspPerception then declares its `body_poses` input."""

    needs_scene = True


# --- GraspPerception -------------------------------------------------------------------------------

CAMERA = RigidTransform([0.1, -0.2, 0.9])
FINITE = np.array([[0.5, 0.0, 0.05], [0.52, 0.01, 0.06], [0.48, -0.02, 0.07]])


def _cloud_with_invalid_pixels() -> PointCloud:
    xyz = np.vstack([FINITE[:1], [np.nan] * 3, FINITE[1:2], [np.inf, 0.0, 0.0], FINITE[2:]])
    cloud = PointCloud(len(xyz), Fields(BaseField.kXYZs))
    cloud.mutable_xyzs()[:] = xyz.T
    return cloud


class PerceptionRig:
    """GraspPerception alone in a simulator, its inputs fixed."""

    def __init__(self, proposer: StubProposer):
        self.system = GraspPerception(proposer, CONFIG.bin)
        self.simulator = Simulator(self.system)
        self.context = self.simulator.get_mutable_context()
        self.system.get_point_cloud_input_port().FixValue(self.context, _cloud_with_invalid_pixels())
        self.system.get_camera_pose_input_port().FixValue(self.context, CAMERA)
        self.request(-1)

    def request(self, request_id: int) -> None:
        self.system.get_request_input_port().FixValue(self.context, [float(request_id)])

    def run(self, seconds: float) -> Proposal:
        self.simulator.AdvanceTo(self.context.get_time() + seconds)
        return self.system.get_proposal_output_port().Eval(self.context)


def test_perception_runs_the_proposer_once_per_new_request():
    proposer = StubProposer()
    rig = PerceptionRig(proposer)
    rig.run(10 * POLL_PERIOD)
    assert proposer.calls == []
    rig.request(4)
    rig.run(10 * POLL_PERIOD)
    assert len(proposer.calls) == 1
    rig.run(10 * POLL_PERIOD)
    assert len(proposer.calls) == 1
    rig.request(5)
    rig.run(10 * POLL_PERIOD)
    assert len(proposer.calls) == 2


def test_perception_passes_finite_points_and_the_camera_position():
    proposer = StubProposer()
    rig = PerceptionRig(proposer)
    rig.request(1)
    rig.run(3 * POLL_PERIOD)
    (points, camera, workspace), = proposer.calls
    np.testing.assert_allclose(points, FINITE, atol=1e-6)
    np.testing.assert_allclose(camera, CAMERA.translation())
    assert workspace is rig.system.workspace


def test_proposal_carries_the_request_id_grasps_and_timing():
    grasps = GraspArray(np.eye(4)[None], [0.8], [0.03])
    proposer = StubProposer(grasps)
    rig = PerceptionRig(proposer)
    rig.request(7)
    proposal = rig.run(3 * POLL_PERIOD)
    assert proposal.request_id == 7 and proposal.error == ""
    np.testing.assert_array_equal(proposal.grasps.poses, grasps.poses)
    np.testing.assert_array_equal(proposal.grasps.scores, grasps.scores)
    np.testing.assert_allclose(proposal.cloud, FINITE, atol=1e-6)
    assert proposal.inference_ms == proposer.timing.forward
    assert proposer.timing.preprocessing <= proposal.processing_ms < proposer.timing.preprocessing + 50.0


def test_perception_refuses_an_input_of_the_wrong_type_when_it_is_fixed():
    """Its inputs carry bound C++ types (PointCloud, RigidTransform), which pydrake checks itself."""
    rig = PerceptionRig(StubProposer())
    with pytest.raises(TypeError, match="PointCloud"):
        rig.system.get_point_cloud_input_port().FixValue(rig.context, FINITE)
    with pytest.raises(TypeError, match="RigidTransform"):
        rig.system.get_camera_pose_input_port().FixValue(rig.context, CAMERA.GetAsMatrix4())


def test_proposer_value_error_gives_an_empty_proposal_with_the_error():
    rig = PerceptionRig(StubProposer(error="cloud too small"))
    rig.request(2)
    proposal = rig.run(3 * POLL_PERIOD)
    assert proposal.request_id == 2
    assert proposal.error == "cloud too small"
    assert len(proposal.grasps) == 0 and len(proposal.cloud) == 0


# --- GraspSelector ---------------------------------------------------------------------------------

BOX_SIZE = np.array([0.03, 0.03, 0.04])
BOX_CENTRES_XY = np.array([[-0.1, 0.0], [0.0, 0.0], [0.1, 0.05]])
FINGER_BASE_Z = BOX_SIZE[2] + 0.06  # fingertips 1 cm above the plane, the box inside the closing region
MIN_QUALITY = 0.3


def _surface_points(lo: np.ndarray, hi: np.ndarray, step: float = 0.004) -> np.ndarray:
    """Points on the faces of the box [lo, hi] (its bottom face left out: it rests on the plane)."""
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_face = (np.isclose(grid, lo).any(axis=1) & ~np.isclose(grid[:, 2], lo[2])) | np.isclose(grid, hi).any(axis=1)
    return grid[on_face]


def _scene_cloud() -> np.ndarray:
    """A 40 cm plane at z = 0 with three small boxes standing on it."""
    g = np.arange(-0.2, 0.2 + 1e-9, 0.005)
    plane = np.stack(np.meshgrid(g, g, [0.0], indexing="ij"), axis=-1).reshape(-1, 3)
    boxes = [_surface_points(np.r_[c - BOX_SIZE[:2] / 2, 0.0], np.r_[c + BOX_SIZE[:2] / 2, BOX_SIZE[2]]) for c in BOX_CENTRES_XY]
    return np.vstack([plane, *boxes])


def _top_down(xy, yaw: float) -> np.ndarray:
    """A grasp pose pointing straight down over `xy`, closing along the yaw direction."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    pose[:3, 3] = [*xy, FINGER_BASE_Z]
    return pose


def _grasps(rng: np.random.Generator, per_box: int = 12) -> GraspArray:
    """Per box: top-down grasps jittered by up to 1 cm and any yaw (many near-duplicates), plus empty-air ones."""
    poses, scores = [], []
    for c in BOX_CENTRES_XY:
        for _ in range(per_box):
            poses.append(_top_down(c + rng.uniform(-0.01, 0.01, 2), rng.uniform(0, np.pi)))
            scores.append(rng.uniform(0.35, 1.0))
    for xy in ([0.15, -0.15], [-0.15, 0.15]):  # nothing between the fingers: not executable
        poses.append(_top_down(xy, 0.0))
        scores.append(1.0)
    return GraspArray(np.array(poses), scores, np.full(len(scores), 0.03))


def _select(selector: GraspSelector, proposal: Proposal):
    context = selector.CreateDefaultContext()
    selector.get_proposal_input_port().FixValue(context, proposal)
    return selector.get_selection_output_port().Eval(context)


def _near_box(poses: np.ndarray, k: int) -> np.ndarray:
    return np.linalg.norm(poses[:, :2, 3] - BOX_CENTRES_XY[k], axis=1) < 0.02


@pytest.fixture(scope="module")
def proposal() -> Proposal:
    return Proposal(3, _grasps(np.random.default_rng(0)), _scene_cloud())


def test_executable_set_is_sorted_distinct_and_covers_every_box(proposal):
    selection = _select(GraspSelector(MIN_QUALITY), proposal)
    executable = selection.executable
    assert 3 <= len(executable) <= MAX_GRASPS
    assert np.all(np.diff(executable.scores) <= 0)
    for k in range(len(executable)):
        others = np.delete(executable.poses, k, axis=0)
        assert grasp_distance(executable.poses[k], others).min() >= 1.0
    assert all(_near_box(executable.poses, k).any() for k in range(len(BOX_CENTRES_XY)))
    np.testing.assert_allclose(selection.probabilities.sum(), 1.0)
    assert 0 <= selection.chosen < len(executable)


def test_grasps_below_min_quality_are_dropped(proposal):
    lone = GraspArray(_top_down(BOX_CENTRES_XY[0], 0.0)[None], [0.4], [0.03])
    assert len(_select(GraspSelector(0.3), Proposal(1, lone, proposal.cloud)).executable) == 1
    assert _select(GraspSelector(0.5), Proposal(1, lone, proposal.cloud)).empty
    executable = _select(GraspSelector(0.8), proposal).executable
    assert len(executable) >= 1 and executable.scores.min() >= 0.8


def test_grasps_centred_outside_the_region_are_dropped(proposal):
    region = (np.array([-0.15, -0.05, 0.0]), np.array([0.05, 0.05, 0.2]))  # boxes 0 and 1, not 2
    executable = _select(GraspSelector(MIN_QUALITY, region=region), proposal).executable
    assert _near_box(executable.poses, 0).any() and _near_box(executable.poses, 1).any()
    assert not _near_box(executable.poses, 2).any()


def _over_wall(xy, yaw: float, fingertip_z: float) -> np.ndarray:
    pose = _top_down(xy, yaw)
    pose[2, 3] = fingertip_z + GRIPPER.finger_length
    return pose


def test_with_the_workcell_filter_the_top_of_an_object_over_a_wall_is_graspable_and_the_wall_is_not():
    """A tall object leaning over the bin's +y wall shows its top 4-8 cm above the wall: a grasp there,
    fingertips 1 cm above the wall, is centred outside the bin's interior but clear of it; a grasp whose
    closing region straddles the wall's top edge pinches the wall. Without the filter, only grasps
    centred inside the interior count."""
    b = CONFIG.bin
    xy = np.array([b.center_xy[0], b.center_xy[1] + b.inner_size[1] / 2 + b.wall_thickness / 2])
    top = b.floor_z + b.wall_height
    wall = sample_workcell_cloud(CONFIG).points
    cloud = np.vstack([_surface_points(np.r_[xy - 0.02, top + 0.04], np.r_[xy + 0.02, top + 0.08]),
                       wall[np.linalg.norm(wall[:, :2] - xy, axis=1) < 0.08]])
    over, pinch = _over_wall(xy, 0.0, top + 0.01), _over_wall(xy, np.pi / 2, top - 0.03)
    proposal = Proposal(1, GraspArray(np.stack([over, pinch]), [0.9, 0.8], [0.04, 0.01]), cloud)
    selection = _select(clearing_selector(CONFIG, MIN_QUALITY), proposal)
    np.testing.assert_allclose(selection.executable.poses, over[None])
    assert _select(clearing_selector(CONFIG, MIN_QUALITY, policy=SelectionPolicy(workcell_filter=False)), proposal).empty


@pytest.fixture(scope="module")
def small_proposal(proposal) -> Proposal:
    """Two grasps per box over the boxes' points alone: a quick executable set for many draws."""
    return Proposal(0, _grasps(np.random.default_rng(1), per_box=2), proposal.cloud[proposal.cloud[:, 2] > 0])


def _draws(selector: GraspSelector, proposal: Proposal, requests: int) -> list[int]:
    return [_select(selector, Proposal(r, proposal.grasps, proposal.cloud)).chosen for r in range(requests)]


def test_draw_is_reproducible_for_the_same_seed_and_request(small_proposal):
    first, second = (_draws(GraspSelector(MIN_QUALITY, seed=9), small_proposal, 20) for _ in range(2))
    assert first == second
    assert len(set(first)) > 1


def test_draws_over_request_ids_follow_the_probabilities(small_proposal):
    selector, draws = GraspSelector(MIN_QUALITY, seed=1), 1000
    selection = _select(selector, small_proposal)
    assert len(selection.executable) >= 3
    frequencies = np.bincount(_draws(selector, small_proposal, draws), minlength=len(selection.executable)) / draws
    p = selection.probabilities
    assert np.all(np.abs(frequencies - p) <= 4 * np.sqrt(p * (1 - p) / draws) + 1e-3)


def test_empty_proposal_gives_no_selection():
    assert _select(GraspSelector(MIN_QUALITY), Proposal()).empty


# --- GravityCompensation ---------------------------------------------------------------------------
#
# A SAP plant's PD actuator applies u = clamp(−Kp(q − q_d) − Kd(v − v_d) + u_ff, ±effort), u_ff being
# the actuation input port (zero when unconnected), so gravity compensation enters as u_ff.


def _arm_hold_error(gravity_compensation: bool, seconds: float = 1.0) -> float:
    """Largest |q − home| of the arm (with the gripper) held at home by its PD actuators after `seconds`."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(CONFIG.settle.time_step))
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    robot = add_robot(plant, CONFIG)
    plant.Finalize()
    half_open = GRIPPER.max_opening / 2
    plant.SetDefaultPositions(robot.arm, HOME)
    plant.SetDefaultPositions(robot.gripper, [half_open] * 2)
    for instance, state in ((robot.arm, [*HOME, *np.zeros(7)]), (robot.gripper, [half_open, half_open, 0.0, 0.0])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(state)).get_output_port(), plant.get_desired_state_input_port(instance))
    if gravity_compensation:
        gravity = builder.AddSystem(GravityCompensation(plant, robot.arm))
        builder.Connect(plant.get_state_output_port(), gravity.get_plant_state_input_port())
        feed_forward = gravity.get_actuation_output_port()
    else:
        feed_forward = builder.AddSystem(ConstantVectorSource(np.zeros(7))).get_output_port()
    builder.Connect(feed_forward, plant.get_actuation_input_port(robot.arm))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(seconds)
    q = plant.GetPositions(plant.GetMyContextFromRoot(simulator.get_context()), robot.arm)
    return float(np.abs(q - HOME).max())


def test_gravity_compensation_cuts_the_steady_state_error():
    without, with_compensation = _arm_hold_error(False), _arm_hold_error(True)
    assert without > np.radians(0.05)  # gravity visibly sags the arm under PD alone
    assert with_compensation < without / 5


def test_gravity_compensation_ignores_loose_objects_and_refuses_a_diverged_arm(tmp_path):
    """A free object's state does not enter τ_g, so a blown-up object (NaN pose) leaves the output as
    it was; a non-finite arm raises a RuntimeError the trial isolates, not Drake's process abort."""
    plant = MultibodyPlant(CONFIG.settle.time_step)
    robot = add_robot(plant, CONFIG)
    Parser(plant).AddModelsFromString(make_box_object(tmp_path, (0.03, 0.03, 0.03)).sdf("box"), "sdf")
    plant.Finalize()
    gravity = GravityCompensation(plant, robot.arm)
    context = gravity.CreateDefaultContext()
    plant_context = plant.CreateDefaultContext()
    plant.SetPositions(plant_context, robot.arm, HOME)
    state = plant.GetPositionsAndVelocities(plant_context)
    gravity.get_plant_state_input_port().FixValue(context, state)
    expected = gravity.get_actuation_output_port().Eval(context).copy()
    assert np.abs(expected).max() > 0.1
    (box,) = [plant.get_body(i) for i in plant.GetFloatingBaseBodies()]
    blown = state.copy()
    blown[box.floating_positions_start():box.floating_positions_start() + 7] = np.nan
    gravity.get_plant_state_input_port().FixValue(context, blown)
    np.testing.assert_allclose(gravity.get_actuation_output_port().Eval(context), expected)
    blown[plant.GetJointByName("joint_1", robot.arm).position_start()] = np.nan
    gravity.get_plant_state_input_port().FixValue(context, blown)
    with pytest.raises(RuntimeError, match="not finite"):
        gravity.get_actuation_output_port().Eval(context)


# --- The gripper's grip ----------------------------------------------------------------------------

BOX_WIDTH = 0.04


def _gripper_closed_on_box(tmp_path, seconds: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Finger (q, v) after closing for `seconds` on a box welded between the pads (palm welded at the origin),
    as the planner closes them: from the box's pre-grasp opening, a ramp at the finger speed down to 0."""
    builder = DiagramBuilder()
    plant_config = MultibodyPlantConfig(time_step=CONFIG.settle.time_step, discrete_contact_approximation="sap",
                                        contact_model="hydroelastic_with_fallback")
    plant, _ = AddMultibodyPlant(plant_config, builder)
    parser = Parser(plant)
    (gripper,) = parser.AddModels(str(GRIPPER_SDF_PATH))
    box = make_box_object(tmp_path, (0.03, BOX_WIDTH, 0.03))
    (box_instance,) = parser.AddModelsFromString(box.sdf("box"), "sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("palm", gripper))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("body", box_instance), RigidTransform([0.06, 0.0, 0.0]))
    plant.Finalize()
    half = float(GRIPPER.pregrasp_opening(BOX_WIDTH)) / 2
    plant.SetDefaultPositions(gripper, [half] * 2)
    ramp, speed = half / GRIPPER.finger_speed, GRIPPER.finger_speed
    desired = PiecewisePolynomial.FirstOrderHold([0.0, ramp, ramp + 1e-3, ramp + 10.0],
                                                np.array([[half, half, -speed, -speed], [0, 0, -speed, -speed],
                                                          [0, 0, 0, 0], [0, 0, 0, 0]]).T)
    closed = builder.AddSystem(TrajectorySource(desired))
    builder.Connect(closed.get_output_port(), plant.get_desired_state_input_port(gripper))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(seconds)
    context = plant.GetMyContextFromRoot(simulator.get_context())
    return plant.GetPositions(context, gripper), plant.GetVelocities(context, gripper)


def test_gripper_closes_on_a_box_to_its_width(tmp_path):
    q, v = _gripper_closed_on_box(tmp_path)
    assert abs(q.sum() - BOX_WIDTH) < 0.002
    assert np.abs(v).max() < 0.05 * GRIPPER.finger_speed


# --- The clearing diagram --------------------------------------------------------------------------

SUBSYSTEMS = ("perception", "selector", "reachability", "pusher", "trajectory", "gravity", "planner")


@pytest.fixture(scope="module")
def checker() -> ReachabilityChecker:
    return ReachabilityChecker(CONFIG)


def _clearing_simulator(proposer: StubProposer, checker: ReachabilityChecker, **options) -> tuple[ClearingCell, Simulator]:
    """The clearing diagram with one library object resting over the bin's centre, initialised."""
    cell = build_clearing_diagram(CONFIG, default_library()[:1], proposer, checker, dropoff_configurations(checker, CONFIG),
                                  max_attempts=1, **options)
    simulator = Simulator(cell.diagram)
    cell.set_object_poses(simulator.get_mutable_context(), RigidTransform([*CONFIG.bin.center_xy, 0.1]).GetAsMatrix4()[None])
    simulator.Initialize()
    return cell, simulator


def test_clearing_diagram_is_fully_wired_and_simulates(checker):
    cell, simulator = _clearing_simulator(StubProposer(), checker, avoid_failed=True,  # the selector's optional inputs too
                                          policy=SelectionPolicy(repair=True))
    simulator.AdvanceTo(0.2)
    context = simulator.get_context()
    for name in SUBSYSTEMS:
        system = cell.diagram.GetSubsystemByName(name)
        system_context = system.GetMyContextFromRoot(context)
        assert all(system.get_input_port(i).HasValue(system_context) for i in range(system.num_input_ports())), name
    plant, robot = cell.plant, cell.parts.robot
    plant_context = plant.GetMyContextFromRoot(context)
    for port in (plant.get_desired_state_input_port(robot.arm), plant.get_desired_state_input_port(robot.gripper),
                 plant.get_actuation_input_port(robot.arm)):
        assert port.HasValue(plant_context), port.get_name()


def _state_after_an_attempt(checker: ReachabilityChecker, meshcat) -> np.ndarray:
    """The plant's positions and velocities 20 s into an antipodal attempt on a cylinder over the bin."""
    cylinder = [o for o in default_library() if o.name == "cylinder_001"]
    cell = build_clearing_diagram(CONFIG, cylinder, make_proposer("antipodal", seed=1), checker, dropoff_configurations(checker, CONFIG),
                                  max_attempts=1, seed=1, meshcat=meshcat, replay=None if meshcat is None else Replay(meshcat))
    simulator = Simulator(cell.diagram)
    cell.set_object_poses(simulator.get_mutable_context(), RigidTransform([*CONFIG.bin.center_xy, 0.06]).GetAsMatrix4()[None])
    simulator.AdvanceTo(20.0)
    assert cell.planner.planner_state(cell.planner.GetMyContextFromRoot(simulator.get_context())).records, "an attempt ran"
    return cell.plant.get_state_output_port().Eval(cell.plant.GetMyContextFromRoot(simulator.get_context()))


def test_a_visualizer_does_not_change_the_run(checker):
    """Meshcat's publishes and the replay's samples add simulator steps; the run must be the same to the
    bit (the arm's trajectory source read its command at every step, so a replay showed another run than
    its report's)."""
    np.testing.assert_array_equal(_state_after_an_attempt(checker, start_meshcat()), _state_after_an_attempt(checker, None))


def test_retrying_failed_grasps_leaves_the_selectors_avoid_input_unconnected(checker):
    for avoid_failed in (True, False):
        cell, simulator = _clearing_simulator(StubProposer(), checker, avoid_failed=avoid_failed)
        selector = cell.diagram.GetSubsystemByName("selector")
        assert selector.get_avoid_input_port().HasValue(selector.GetMyContextFromRoot(simulator.get_context())) == avoid_failed


def test_the_repair_fallback_connects_the_planners_failed_repairs_to_the_selector(checker):
    for repair in (True, False):
        cell, simulator = _clearing_simulator(StubProposer(), checker, policy=SelectionPolicy(repair=repair))
        selector = cell.diagram.GetSubsystemByName("selector")
        assert selector.get_failed_repairs_input_port().HasValue(selector.GetMyContextFromRoot(simulator.get_context())) == repair


def test_without_pushes_the_diagram_has_no_push_planner_and_the_planner_never_pushes(checker):
    cell, simulator = _clearing_simulator(StubProposer(), checker, max_pushes=0)
    assert not cell.diagram.HasSubsystemNamed("pusher")
    assert not cell.planner.get_push_input_port().HasValue(cell.planner.GetMyContextFromRoot(simulator.get_context()))


def test_the_clearing_selector_prefers_grasps_in_view_unless_told_otherwise(checker):
    for preference in (True, False):
        cell, _ = _clearing_simulator(StubProposer(), checker, policy=SelectionPolicy(seen_preference=preference))
        assert cell.diagram.GetSubsystemByName("selector").policy.seen_preference is preference


def test_proposer_waits_for_the_planners_first_request(checker):
    proposer = StubProposer()
    cell, simulator = _clearing_simulator(proposer, checker)
    simulator.AdvanceTo(0.2)
    assert cell.planner.planner_state(cell.planner.GetMyContextFromRoot(simulator.get_context())).mode == "observe"
    assert proposer.calls == []


def test_inadmissible_grasps_are_dropped_before_nms_and_others_take_their_place(proposal):
    def away_from_box_0(grasps: GraspArray) -> np.ndarray:  # a robot that cannot reach box 0
        return ~_near_box(grasps.poses, 0)

    executable = _select(GraspSelector(MIN_QUALITY, admissible=away_from_box_0), proposal).executable
    assert not _near_box(executable.poses, 0).any()
    assert _near_box(executable.poses, 1).any() and _near_box(executable.poses, 2).any()
    assert _select(GraspSelector(MIN_QUALITY, admissible=lambda g: np.zeros(len(g), bool)), proposal).empty


def test_a_grasp_that_failed_is_not_drawn_again_and_others_take_its_place(proposal):
    selector = GraspSelector(MIN_QUALITY)
    before = _select(selector, proposal)
    failed = before.executable.poses[before.chosen][None]
    context = selector.CreateDefaultContext()
    selector.get_proposal_input_port().FixValue(context, proposal)
    selector.get_avoid_input_port().FixValue(context, failed)
    after = selector.get_selection_output_port().Eval(context)
    assert grasp_distances(after.executable.poses, failed).min() >= 1.0
    assert len(after.executable) >= len(before.executable) - 1 and all(_near_box(after.executable.poses, k).any() for k in range(3))
    selector.get_avoid_input_port().FixValue(context, proposal.grasps.poses)
    assert selector.get_selection_output_port().Eval(context).empty


def test_approach_limit_rejects_grasps_coming_back_toward_the_base():
    def tilted(xy, approach_xy):
        pose = np.eye(4)
        x = np.array([*approach_xy, -1.0]) / np.linalg.norm([*approach_xy, -1.0])
        y = np.cross(x, [0.0, 1.0, 0.0]) if abs(x[1]) < 0.9 else np.cross(x, [1.0, 0.0, 0.0])
        y /= np.linalg.norm(y)
        pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
        pose[:3, 3] = [*xy, 0.1]
        return pose

    limit = ApproachLimit((0.0, 0.0))
    poses = np.array([tilted([0.5, 0.0], [0.0, 0.0]),    # straight down
                      tilted([0.5, 0.0], [1.0, 0.0]),    # 45° away from the base
                      tilted([0.5, 0.0], [-1.0, 0.0]),   # 45° back toward the base
                      tilted([0.0, 0.5], [0.0, -1.0]),   # the same, on the base's side axis
                      tilted([0.5, 0.0], [0.0, 1.0])])   # 45° sideways
    mask = limit.admissible(GraspArray(poses, np.ones(5), np.full(5, 0.03)))
    assert mask.tolist() == [True, True, False, False, True]


def test_the_selector_repairs_a_proposal_without_an_executable_grasp_through_its_ports():
    """A grasp whose fingertips reach 1 cm into the known floor: no selection without the repair (and
    the alignment); with it, one grasp, retreated along its approach."""
    rng = np.random.default_rng(0)
    cube = rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.04], (3000, 3))
    floor = np.column_stack([rng.uniform(-0.2, 0.2, (8000, 2)), np.zeros(8000)])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]])
    pose[:3, 3] = [0.0, 0.0, GRIPPER.finger_length - 0.01]
    proposal = Proposal(3, GraspArray(pose[None], np.full(1, 0.9), np.full(1, 0.05)), cube, viewpoint=np.array([0.0, 0.0, 1.0]))
    assert _select(GraspSelector(0.3, environment=floor, policy=SelectionPolicy(align=False, repair=False)), proposal).empty
    selection = _select(GraspSelector(0.3, environment=floor, policy=SelectionPolicy(align=False)), proposal)
    assert len(selection.executable) == 1 and selection.chosen == 0
    assert selection.executable.poses[0, 2, 3] > pose[2, 3]
    assert selection.repaired
    assert not _select(GraspSelector(0.3), proposal).repaired
    aligned = _select(GraspSelector(0.3, environment=floor), proposal)
    assert not aligned.repaired and aligned.executable.poses[0, 2, 3] == pytest.approx(pose[2, 3] + 0.01), \
        "the default alignment's 1 cm retreat along the approach clears the floor too"


def test_a_repaired_grasp_that_failed_keeps_the_repair_off_its_object_but_not_off_others_or_plain_grasps():
    """Two cubes in the bin, a grasp on each whose fingertips reach 1 cm into the floor: both repaired. Once
    the repaired grasp on the first has failed, the repair offers only the second; grasps Algorithm 1 accepts
    as they are stay on the first."""
    rng = np.random.default_rng(0)
    origin = np.r_[CONFIG.bin.center_xy, CONFIG.bin.floor_z]
    cube = lambda x: origin + [x, 0.0, 0.0] + rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.04], (3000, 3))
    cloud = np.vstack([cube(0.0), cube(0.1)])
    floor = np.column_stack([origin[:2] + rng.uniform(-0.2, 0.2, (8000, 2)), np.full(8000, origin[2])])
    def down(x: float, lift: float) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]])
        pose[:3, 3] = origin + [x, 0.0, GRIPPER.finger_length + lift]
        return pose
    viewpoint = origin + [0.0, 0.0, 1.0]
    into_floor = Proposal(3, GraspArray(np.stack([down(0.0, -0.01), down(0.1, -0.01)]), np.array([0.9, 0.8]), np.full(2, 0.05)),
                          cloud, viewpoint=viewpoint)
    selector = GraspSelector(0.3, environment=floor, policy=SelectionPolicy(repair=True, align=False), source_bin=CONFIG.bin)
    context = selector.CreateDefaultContext()
    selector.get_proposal_input_port().FixValue(context, into_floor)
    repaired = selector.get_selection_output_port().Eval(context)
    assert repaired.repaired and len(repaired.executable) == 2
    failed = repaired.executable.poses[np.argmin(np.abs(repaired.executable.poses[:, 0, 3] - origin[0]))][None]
    selector.get_failed_repairs_input_port().FixValue(context, failed)
    after = selector.get_selection_output_port().Eval(context)
    assert after.repaired and after.executable.poses[:, 0, 3] == pytest.approx([origin[0] + 0.1], abs=0.01)
    selector.get_proposal_input_port().FixValue(context, Proposal(4, GraspArray(down(0.0, 0.01)[None], np.full(1, 0.9), np.full(1, 0.05)),
                                                                  cloud, viewpoint=viewpoint))
    plain = selector.get_selection_output_port().Eval(context)
    assert not plain.repaired and len(plain.executable) == 1
    with pytest.raises(ValueError, match="failed_repairs needs the bin"):
        GraspSelector(0.3, environment=floor, policy=SelectionPolicy(repair=True, align=False)).select(into_floor, failed_repairs=failed)


def test_the_selector_prefers_grasps_inside_the_friction_cone_through_its_ports():
    """A cube whose top and +x faces the camera sees; a better-scored top-down grasp closing 40° off the
    seen face and a worse one closing across it. With the default cone filter the selector offers only
    the one across the face first and draws only it; the oblique one follows, tried once the first is
    spent. Without the filter, both in score order, the oblique one first. The oblique one alone has no
    in-cone tier without alignment; with it (the default), its turn across the face leads."""
    rng = np.random.default_rng(2)
    top = np.column_stack([rng.uniform(-0.02, 0.02, (2000, 2)), np.full(2000, 0.04)])
    side = np.column_stack([np.full(2000, 0.02), rng.uniform(-0.02, 0.02, 2000), rng.uniform(0.0, 0.04, 2000)])
    across = np.eye(4)
    across[:3, :3] = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]])
    across[:3, 3] = [0.0, 0.0, 0.05]
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    grasps = GraspArray(np.stack([turn @ across, across]), np.array([0.9, 0.5]), np.full(2, 0.05))
    proposal = Proposal(3, grasps, np.concatenate([top, side]), viewpoint=np.array([0.6, 0.0, 0.6]))
    selection = _select(GraspSelector(0.3), proposal)
    np.testing.assert_array_equal(selection.executable.scores, [0.5, 0.9])
    assert selection.preferred == 1 and selection.chosen == 0
    np.testing.assert_array_equal(selection.probabilities, [1.0, 0.0])
    assert list(try_order(selection, np.random.default_rng(0))) == [0, 1]
    plain = _select(GraspSelector(0.3, policy=SelectionPolicy(cone_filter=False, align=False)), proposal).executable
    np.testing.assert_array_equal(plain.scores, [0.9, 0.5])
    oblique = Proposal(4, grasps[np.array([0])], proposal.cloud, viewpoint=proposal.viewpoint)
    assert _select(GraspSelector(0.3, policy=SelectionPolicy(align=False)), oblique).preferred == 0
    aligned = _select(GraspSelector(0.3), oblique)
    assert aligned.preferred == 1 and len(aligned.executable) == 2 and aligned.chosen == 0
    assert abs(aligned.executable.poses[0, 0, 1]) > 0.98, "the drawn grasp closes across the seen +x face"


def test_the_selector_pushes_a_neighbour_only_within_its_allowance_and_never_into_the_workcell():
    """A top-down grasp across a 40 mm cube whose neighbour's face sits 5 mm inside the left finger's
    outer face. With the hand kept clear of the cloud there is no selection; with a 10 mm push
    allowance the grasp is taken and its Selection records the allowance. The same points given as
    the known workcell (a bin wall) stay out of the full hand, allowance or not."""
    rng = np.random.default_rng(3)
    cube = rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.04], (3000, 3))
    face = float(GRIPPER.pregrasp_opening(0.04)) / 2 + GRIPPER.finger_width - 0.005  # the hand opens to the 40 mm width
    neighbour = rng.uniform([face, -0.03, 0.0], [face + 0.03, 0.03, 0.04], (2000, 3))
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]])
    pose[:3, 3] = [0.0, 0.0, 0.06]
    grasps = GraspArray(pose[None], np.full(1, 0.9), np.full(1, 0.04))
    crowded = Proposal(3, grasps, np.concatenate([cube, neighbour]), viewpoint=np.array([0.0, 0.0, 1.0]))
    plain, pushing = SelectionPolicy(cone_filter=False, align=False), SelectionPolicy(cone_filter=False, align=False, push_allowance=0.01)
    assert _select(GraspSelector(0.3, policy=plain), crowded).empty
    pushed = _select(GraspSelector(0.3, policy=pushing), crowded)
    assert len(pushed.executable) == 1 and pushed.allowance == 0.01
    clear = Proposal(4, grasps, cube, viewpoint=crowded.viewpoint)
    assert _select(GraspSelector(0.3, policy=pushing), clear).allowance == 0.0
    walled = Proposal(5, grasps, cube, viewpoint=crowded.viewpoint)
    assert _select(GraspSelector(0.3, environment=neighbour, policy=pushing), walled).empty


@pytest.mark.parametrize("allowance", [-0.001, 0.011])
def test_a_push_allowance_outside_the_fingers_thickness_is_refused(allowance):
    with pytest.raises(PolicyError, match="push-allowance must be between"):
        GraspSelector(0.3, policy=SelectionPolicy(push_allowance=allowance))


# --- Pushing ---------------------------------------------------------------------------------------

WALL_Y = CONFIG.bin.center_xy[1] - CONFIG.bin.inner_size[1] / 2  # the -y wall's inner face
PUSHED_BOX = (0.1201, 0.0381, 0.05)  # too long to grasp along x, 3.8 cm across y, below the 6 cm walls
WALL_GAP = 0.034  # m: room for the closed hand (24 mm, 3 mm from the box, 5 mm from the wall), not for an open finger (35.5 mm)
# m: where along the -y wall the simulated push and drag start, 0.40 m out from the arm's base; at 0.45-0.50 m the
# pushed box tips over and the drag does not free its box (docs/benchmarks.md, "Pushes at the tote's long walls")
WALL_BOX_X = 0.40


@pytest.fixture(scope="module")
def pushed_box(tmp_path_factory):
    return make_box_object(tmp_path_factory.mktemp("pushed_box"), PUSHED_BOX, name="pushed_box", mass=0.09)


@pytest.fixture(scope="module")
def push_checker() -> ReachabilityChecker:
    return ReachabilityChecker(CONFIG, finger_opening=PUSH_OPENING)


DRAGGED_BOX = (0.12, 0.06, 0.03)  # too long to grasp along x; 6 cm across y, graspable across once off the wall


def _push_for(pusher: PushPlanner, proposal: Proposal, history: PushHistory | None = None):
    context = pusher.CreateDefaultContext()
    pusher.get_proposal_input_port().FixValue(context, proposal)
    if history is not None:
        pusher.get_push_history_input_port().FixValue(context, history)
    return pusher.get_push_output_port().Eval(context)


def test_the_push_planner_does_not_make_a_drag_its_history_holds(push_checker):
    """A box 5 mm from the -y wall leaves the hand no room beside it: the push planner drags it off the wall.
    Told that this drag was made (and left the box in place, as the same cloud says), it offers the
    other pushes instead."""
    length, depth, height = 0.12, 0.04, 0.065
    face = WALL_Y + 0.005
    box = _surface_points(np.array([CONFIG.bin.center_xy[0] - length / 2, face, CONFIG.bin.floor_z]),
                          np.array([CONFIG.bin.center_xy[0] + length / 2, face + depth, CONFIG.bin.floor_z + height]))
    pusher = PushPlanner(push_checker, CONFIG.bin, MIN_QUALITY)
    first = _push_for(pusher, Proposal(1, EMPTY, box))
    assert first.plan is not None and first.plan.push.contact == "top"
    drag = first.plan.push
    again = _push_for(pusher, Proposal(2, EMPTY, box), PushHistory([[drag.start, drag.end]], [True]))
    assert again.offered == first.offered - 1
    assert again.plan is None or again.plan.push.contact == "side"


def test_the_push_planner_plans_a_reachable_push_off_the_wall_through_its_ports(push_checker):
    length, depth, height = PUSHED_BOX
    face = WALL_Y + WALL_GAP + 0.001  # exact points: the IK at the wall needs a millimetre the noisy view's voxels give
    box = _surface_points(np.array([CONFIG.bin.center_xy[0] - length / 2, face, CONFIG.bin.floor_z]),
                          np.array([CONFIG.bin.center_xy[0] + length / 2, face + depth, CONFIG.bin.floor_z + height]))
    pusher = PushPlanner(push_checker, CONFIG.bin, MIN_QUALITY)
    result = _push_for(pusher, Proposal(1, EMPTY, box))
    assert result.plan is not None and result.tried == 1 and result.offered >= 1
    np.testing.assert_allclose(result.plan.push.direction, [0.0, 1.0, 0.0])
    plan = result.plan
    assert plan.approach.shape[1] == plan.stroke.shape[1] == plan.retreat.shape[1] == 7
    assert push_checker.motion_is_clear(HOME, plan.approach[0]) and push_checker.motion_is_clear(plan.retreat[-1], HOME)
    empty = _push_for(pusher, Proposal(2, EMPTY, np.zeros((0, 3))))
    assert empty.plan is None and empty.offered == 0


def _box_off_the_wall_until_a_grasp(checker: ReachabilityChecker, box, size: tuple, gap: float):
    """The oracle's clearing of `box` (of `size`), standing `gap` from the -y wall at WALL_BOX_X, run until the planner
    approaches a grasp or 40 s pass: its planner state, the box's start and its pose then."""
    cell = build_clearing_diagram(CONFIG, [box], make_proposer("oracle", config=CONFIG), checker, dropoff_configurations(checker, CONFIG),
                                  max_attempts=1)
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    start = RigidTransform([WALL_BOX_X, WALL_Y + gap + size[1] / 2, CONFIG.bin.floor_z + size[2] / 2 + 0.001])
    cell.set_object_poses(context, start.GetAsMatrix4()[None])
    simulator.Initialize()
    planner_context = cell.planner.GetMyContextFromRoot(context)
    state = cell.planner.planner_state(planner_context)
    while state.mode != "approach" and context.get_time() < 40.0:
        simulator.AdvanceTo(context.get_time() + 0.5)
        state = cell.planner.planner_state(planner_context)
    return state, start.translation(), cell.object_poses(context)[0]


def test_a_push_moves_a_box_off_a_wall_and_the_next_detection_finds_a_grasp_on_it(checker, pushed_box):
    """A box standing WALL_GAP from the -y wall, its 3.8 cm across the wall: too close for a finger beside
    it (the oracle, the contact model's labels on the true scene, has no grasp), room for the closed
    hand's 2.4 cm side. The first PUSH_AFTER detections find nothing and the planner pushes it away from
    the wall; it slides upright, and the next detection finds a grasp the arm can
    reach."""
    state, start, after = _box_off_the_wall_until_a_grasp(checker, pushed_box, PUSHED_BOX, WALL_GAP)
    records = [(r.kind, r.outcome, r.push_contact) for r in state.records]
    assert records[:PUSH_AFTER + 1] == [("grasp", "no_grasp", "")] * PUSH_AFTER + [("push", "pushed", "side")], records
    assert state.mode == "approach", ("the detection after the push found a reachable grasp", records)
    push = state.records[PUSH_AFTER]
    assert push.push_end[1] - push.push_start[1] > 0.05 and push.target == 0
    assert after[1, 3] - start[1] > 0.03, "the box is farther from the wall"
    assert after[2, 2] > 0.99, "and still upright"


def test_a_box_flush_against_a_wall_is_dragged_off_it_and_a_later_detection_finds_a_grasp_on_it(checker, tmp_path):
    """A flat box 2 mm from the -y wall: no room for a finger or the closed hand beside it, so the oracle has
    no grasp and the planner drags it, the closed fingertips pressing on its top. It slides off the wall
    and a detection after the drag finds a grasp the arm can reach."""
    box = make_box_object(tmp_path, DRAGGED_BOX, name="dragged_box", mass=0.1)
    state, start, after = _box_off_the_wall_until_a_grasp(checker, box, DRAGGED_BOX, 0.002)
    records = [(r.kind, r.outcome, r.push_contact) for r in state.records]
    assert records[:PUSH_AFTER + 1] == [("grasp", "no_grasp", "")] * PUSH_AFTER + [("push", "pushed", "top")], records
    assert state.mode == "approach", ("a detection after the drag found a reachable grasp", records)
    drag = state.records[PUSH_AFTER]
    assert drag.push_end[1] - drag.push_start[1] > 0.05 and drag.push_start[2] > CONFIG.bin.floor_z + DRAGGED_BOX[2] / 2
    assert after[1, 3] - start[1] > 0.01, "the box is farther from the wall"


# --- Ports -----------------------------------------------------------------------------------------

PACKAGE_SYSTEMS = {"DepthNoise", "GraspPerception", "GraspSelector", "ReachabilityFilter", "PushPlanner", "JointTrajectorySource",
                   "GravityCompensation", "BinPickingPlanner", "ReplayRecorder"}


def test_every_port_of_every_system_of_the_package_has_its_accessor(checker):
    """Drake's naming: get_<name>_input_port() and get_<name>_output_port() give the port of that name, for
    every port of every system in a clearing diagram with all its options (optional ports included)."""
    meshcat = start_meshcat()
    cell, _ = _clearing_simulator(SceneStub(), checker, avoid_failed=True, meshcat=meshcat, replay=Replay(meshcat))
    systems = [s for s in cell.diagram.GetSystems() if type(s).__module__.startswith("s4g_drake.")]
    assert {type(s).__name__ for s in systems} == PACKAGE_SYSTEMS
    for system in systems:
        for kind, count, port_at in (("input", system.num_input_ports(), system.get_input_port),
                                     ("output", system.num_output_ports(), system.get_output_port)):
            for index in range(count):
                name = port_at(index).get_name()
                port = getattr(system, f"get_{name}_{kind}_port")()
                assert (port.get_name(), port.get_index()) == (name, index), f"{type(system).__name__}.{name}"


def _python_valued_inputs(checker: ReachabilityChecker, push_checker: ReachabilityChecker) -> list[tuple[LeafSystem, dict]]:
    """The systems of this module whose abstract inputs carry Python values, each with {accessor: a value of
    its port's type} for every such input."""
    return [(GraspSelector(MIN_QUALITY), {GraspSelector.get_proposal_input_port: Proposal(),
                                          GraspSelector.get_avoid_input_port: np.zeros((0, 4, 4)),
                                          GraspSelector.get_failed_repairs_input_port: np.zeros((0, 4, 4))}),
            (ReachabilityFilter(checker), {ReachabilityFilter.get_selection_input_port: EMPTY_SELECTION}),
            (PushPlanner(push_checker, CONFIG.bin, MIN_QUALITY), {PushPlanner.get_proposal_input_port: Proposal(),
                                                                  PushPlanner.get_push_history_input_port: PushHistory()}),
            (JointTrajectorySource(), {JointTrajectorySource.get_command_input_port: JointCommand(NO_COMMAND, HOME[None])})]


def _read_every_input(system: LeafSystem, values: dict) -> None:
    """Fix `values` ({accessor: value}) on the system's inputs, run its events for 10 ms and calculate every output."""
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    for accessor, value in values.items():
        accessor(system).FixValue(context, value)
    simulator.AdvanceTo(0.01)
    for index in range(system.num_output_ports()):
        system.get_output_port(index).Eval(context)


def test_a_python_valued_input_of_the_wrong_type_is_refused_where_the_system_reads_it(checker, push_checker):
    """pydrake holds any Python object on such a port (the "nothing" of None included); the system's read
    names the port and the type it takes. The selector's, the filter's and the push planner's outputs read
    their inputs, the trajectory source's update its command (BinPickingPlanner: tests/test_planner.py)."""
    for system, values in _python_valued_inputs(checker, push_checker):
        _read_every_input(system, values)
        for accessor, value in values.items():
            name, expected = accessor(system).get_name(), type(value).__name__
            with pytest.raises(TypeError, match=rf"\({name}\) of System .*{type(system).__name__}.* takes a {expected}, got a NoneType"):
                _read_every_input(system, values | {accessor: None})
