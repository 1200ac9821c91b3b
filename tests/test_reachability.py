"""IK reachability: joint paths for reachable grasps, rejections, and the filter system through its ports."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from s4g_drake.grasping.selection import EMPTY_SELECTION, Selection
from s4g_drake.motion.reachability import ANGLE_TOLERANCE, POSITION_TOLERANCE, SOLVER_SLACK, ReachabilityChecker
from s4g_drake.motion.trajectory import plan_through
from s4g_drake.systems.reachability_filter import NO_SELECTION, FilterResult, ReachabilityFilter, try_order
from s4g_drake.world.arm import ARM
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.grasp import Grasp, GraspArray
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.station import add_robot

TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
HOME = np.array(ARM.home)


@pytest.fixture(scope="module")
def workcell():
    return load_workcell_config()


@pytest.fixture(scope="module")
def checker(workcell) -> ReachabilityChecker:
    return ReachabilityChecker(workcell)


@pytest.fixture(scope="module")
def forward_kinematics(workcell):
    """X_W(grasp_frame) of an arm configuration, from a plant of the robot alone (independent of the checker)."""
    plant = MultibodyPlant(0.0)
    robot = add_robot(plant, workcell)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("grasp_frame", robot.gripper)

    def pose(q: np.ndarray) -> np.ndarray:
        plant.SetPositions(context, robot.arm, q)
        return plant.CalcRelativeTransform(context, plant.world_frame(), frame).GetAsMatrix4()

    return pose


def top_down(xyz) -> Grasp:
    pose = np.eye(4)
    pose[:3, :3] = TOP_DOWN
    pose[:3, 3] = xyz
    return Grasp(pose, 1.0, 0.04)


def bin_grasp(workcell) -> Grasp:
    """Straight down over the bin centre, the fingertips 2 cm above its floor (the origin is the finger base)."""
    return top_down([*workcell.bin.center_xy, workcell.bin.floor_z + GRIPPER.finger_length + 0.02])


def assert_at(pose: np.ndarray, target: np.ndarray) -> None:
    assert np.linalg.norm(pose[:3, 3] - target[:3, 3]) <= POSITION_TOLERANCE + SOLVER_SLACK
    cos = (np.trace(pose[:3, :3].T @ target[:3, :3]) - 1) / 2
    assert np.arccos(np.clip(cos, -1, 1)) <= ANGLE_TOLERANCE + SOLVER_SLACK


def test_top_down_bin_grasp_is_planned_along_straight_lines(checker, workcell, forward_kinematics):
    grasp = bin_grasp(workcell)
    plan = checker.plan(grasp, HOME)
    assert plan is not None
    assert np.allclose(plan.grasp.pose, grasp.pose) or np.allclose(plan.grasp.pose, grasp.symmetric().pose)
    assert_at(forward_kinematics(plan.q_grasp), plan.grasp.pose)
    pregrasp = plan.grasp.as_matrix()
    pregrasp[:3, 3] -= checker.approach_distance * plan.grasp.approach
    assert_at(forward_kinematics(plan.q_pregrasp), pregrasp)
    lift = pregrasp.copy()
    lift[2, 3] += checker.lift_height
    assert_at(forward_kinematics(plan.q_lift), lift)
    for path in (plan.approach, plan.retreat):
        assert path.shape[1] == 7 and len(path) >= 3
        assert np.all(path >= np.array(ARM.joint_lower)) and np.all(path <= np.array(ARM.joint_upper))
        assert np.abs(np.diff(path, axis=0)).max() <= checker.max_joint_step
    np.testing.assert_allclose(plan.retreat[0], plan.q_grasp)


def test_the_approach_is_a_straight_line(checker, workcell, forward_kinematics):
    plan = checker.plan(bin_grasp(workcell), HOME)
    origins = np.array([forward_kinematics(q)[:3, 3] for q in plan.approach])
    start = origins[0]
    along = plan.grasp.approach
    off_line = (origins - start) - np.outer((origins - start) @ along, along)
    assert np.linalg.norm(off_line, axis=1).max() <= 2 * POSITION_TOLERANCE
    assert np.all(np.diff((origins - start) @ along) > 0)


def _off_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (m) of `points` from the segment a-b."""
    t = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(points - (a + np.outer(t, b - a)), axis=1)


def test_the_executed_approach_and_lift_stay_on_their_lines_with_few_stops(checker, workcell, forward_kinematics):
    """The arm stops at every waypoint, so the plan keeps only the waypoints its straight lines need: the
    timed joint motion, sampled every 10 ms, keeps the grasp frame on the approach line and then on the
    vertical lift, within the IK tolerance, with fewer stops than one every `max_line_step`."""
    plan = checker.plan(bin_grasp(workcell), HOME)
    grasp, pregrasp, lift = (forward_kinematics(q)[:3, 3] for q in (plan.q_grasp, plan.q_pregrasp, plan.q_lift))
    dense = int(np.ceil(checker.approach_distance / checker.max_line_step)) + int(np.ceil(checker.lift_height / checker.max_line_step))
    assert len(plan.retreat) < dense
    for path, segments in ((plan.approach, [(pregrasp, grasp)]), (plan.retreat, [(grasp, pregrasp), (pregrasp, lift)])):
        motion = plan_through(path, path[0], np.zeros(7), np.zeros(7))
        points = np.array([forward_kinematics(motion.sample(t)[0])[:3, 3] for t in np.arange(0.0, motion.duration, 0.01)])
        off = np.min([_off_segment(points, a, b) for a, b in segments], axis=0)
        assert off.max() <= POSITION_TOLERANCE + SOLVER_SLACK


def _pose_error(pose: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(mm, degrees) between two poses."""
    cos = (np.trace(pose[:3, :3].T @ target[:3, :3]) - 1) / 2
    return 1000 * np.linalg.norm(pose[:3, 3] - target[:3, 3]), np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_the_hand_goes_to_the_grasp_not_to_the_edge_of_the_tolerance(workcell, forward_kinematics):
    """A tilted grasp away from home: with the pose costs the grasp configuration is nearly exact; priced at
    nothing, the pull towards the seed leaves it at the tolerance's edge (2 mm, 2°)."""
    tilt = np.radians(30.0)
    R = np.column_stack([[np.sin(tilt), 0.0, -np.cos(tilt)], [0.0, 1.0, 0.0], [np.cos(tilt), 0.0, np.sin(tilt)]])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = R, [workcell.bin.center_xy[0] + 0.05, workcell.bin.center_xy[1] - 0.05, workcell.bin.floor_z + 0.12]
    grasp = Grasp(pose, 1.0, 0.04)
    errors = {}
    for weights in ((0.0, 0.0), None):
        checker = ReachabilityChecker(workcell) if weights is None else ReachabilityChecker(workcell, pose_weights=weights)
        plan = checker.plan(grasp, HOME)
        assert plan is not None
        errors[weights] = _pose_error(forward_kinematics(plan.q_grasp), plan.grasp.pose)
    mm, deg = errors[None]
    assert mm < 0.5 and deg < 0.5
    assert max(errors[(0.0, 0.0)]) > 1.0


def test_a_narrow_grasp_beside_a_wall_is_planned_with_the_hand_at_its_pre_grasp_opening(checker, workcell):
    """Fingers across the -y wall's normal, 5.5 cm from it, low in the bin: at the grasp's pre-grasp opening
    (2 cm + 1 cm a side) the outer finger clears the wall by 12 mm; fully open it would reach 10 mm into it."""
    grasp = top_down([workcell.bin.center_xy[0], -workcell.bin.inner_size[1] / 2 + 0.055,
                      workcell.bin.floor_z + GRIPPER.finger_length + 0.02])
    grasp = Grasp(grasp.pose, 1.0, 0.02)
    assert GRIPPER.pregrasp_opening(grasp.width) / 2 + GRIPPER.finger_width < 0.055 - checker.min_distance
    assert checker.plan(grasp, HOME) is not None
    assert ReachabilityChecker(workcell, finger_opening=GRIPPER.max_opening).plan(grasp, HOME) is None
    assert checker.plan(Grasp(grasp.pose, 1.0, GRIPPER.max_opening - 2 * GRIPPER.pregrasp_margin), HOME) is None


def test_grasp_far_outside_the_workspace_is_rejected(checker):
    assert checker.plan(top_down([2.0, 0.0, 0.12]), HOME) is None


def test_grasp_inside_the_table_is_rejected(checker):
    assert checker.plan(top_down([0.45, 0.42, 0.12]), HOME) is not None
    assert checker.plan(top_down([0.45, 0.42, -0.03]), HOME) is None


def test_configuration_above_the_dropoff_bin_points_down(checker, workcell, forward_kinematics):
    xyz = np.array([*workcell.dropoff_bin.center_xy, 0.3])
    q = checker.configuration_above(xyz, HOME)
    assert q is not None
    pose = forward_kinematics(q)
    assert np.linalg.norm(pose[:3, 3] - xyz) <= POSITION_TOLERANCE + SOLVER_SLACK
    assert pose[:3, 0] @ [0.0, 0.0, -1.0] >= np.cos(ANGLE_TOLERANCE + SOLVER_SLACK)


def test_try_order_starts_with_the_drawn_grasp_and_never_repeats():
    probabilities = np.array([0.1, 0.4, 0.2, 0.3])
    selection = Selection(GraspArray.from_grasps([top_down([0.5, 0.0, 0.1])] * 4), probabilities, 2)
    order = list(try_order(selection, np.random.default_rng(3)))
    assert order[0] == 2 and sorted(order) == [0, 1, 2, 3]
    assert order == list(try_order(selection, np.random.default_rng(3)))


def test_try_order_spends_the_preferred_tier_before_the_rest():
    """Two preferred grasps (the in-cone tier) and three others: over many draws, the first two tried
    are always the preferred ones, and the others then follow in every order."""
    grasps = GraspArray.from_grasps([top_down([0.5, 0.0, 0.1])] * 5)
    selection = Selection(grasps, np.array([0.5, 0.5, 0.0, 0.0, 0.0]), 1, preferred=2)
    orders = {tuple(try_order(selection, np.random.default_rng(seed))) for seed in range(60)}
    assert all(sorted(o[:2]) == [0, 1] and sorted(o[2:]) == [2, 3, 4] for o in orders)
    assert len({o[2] for o in orders}) == 3


def _evaluate(system: ReachabilityFilter, selection: Selection) -> FilterResult:
    context = system.CreateDefaultContext()
    system.get_selection_input_port().FixValue(context, selection)
    return system.get_plan_output_port().Eval(context)


def test_filter_skips_an_unreachable_drawn_grasp(checker, workcell):
    reachable = bin_grasp(workcell)
    grasps = GraspArray.from_grasps([top_down([2.0, 0.0, 0.12]), reachable])
    result = _evaluate(ReachabilityFilter(checker, seed=1), Selection(grasps, np.array([0.7, 0.3]), 0))
    assert result.plan is not None
    assert np.allclose(result.plan.grasp.translation, reachable.translation)
    assert (result.tried, result.unreachable) == (2, 1)
    assert result.planning_ms > 0


def test_filter_gives_up_after_max_tries(checker):
    far = GraspArray.from_grasps([top_down([2.0, y, 0.12]) for y in (-0.2, 0.0, 0.2)])
    result = _evaluate(ReachabilityFilter(checker, max_tries=2), Selection(far, np.full(3, 1 / 3), 1))
    assert result.plan is None and (result.tried, result.unreachable) == (2, 2)


def test_no_selection_gives_no_plan(checker):
    assert _evaluate(ReachabilityFilter(checker), EMPTY_SELECTION) == NO_SELECTION == FilterResult(None, 0, 0, 0.0)


def test_each_release_spot_is_reached_pointing_down_well_inside_the_dropoff_bin(checker, workcell, forward_kinematics):
    from s4g_drake.clearing.diagram import DROPOFF_SPOTS, dropoff_configurations, dropoff_spots

    spots, configurations = dropoff_spots(workcell), dropoff_configurations(checker, workcell)
    assert spots.shape == (len(DROPOFF_SPOTS), 3) and configurations.shape == (len(DROPOFF_SPOTS), 7)
    b = workcell.dropoff_bin
    margin = np.array(b.inner_size) / 2 - np.abs(spots[:, :2] - b.center_xy)
    assert margin.min() >= 0.1, "a toppling object must not reach the walls"
    for xyz, q in zip(spots, configurations):
        pose = forward_kinematics(q)
        assert np.linalg.norm(pose[:3, 3] - xyz) <= POSITION_TOLERANCE + SOLVER_SLACK
        assert pose[:3, 0] @ [0.0, 0.0, -1.0] >= np.cos(ANGLE_TOLERANCE + SOLVER_SLACK)


@pytest.mark.parametrize("name", ["workcell.yaml", "workcell_table.yaml"])
def test_every_release_is_on_the_branch_of_home_so_no_carry_swings_behind_the_arm(name):
    from s4g_drake import SIMS_DIR
    from s4g_drake.clearing.diagram import dropoff_configurations

    config = load_workcell_config(SIMS_DIR / name)
    releases = dropoff_configurations(ReachabilityChecker(config), config)
    assert np.degrees(np.abs(releases[:, 0] - HOME[0])).max() < 45.0


# A carry from a grasp solved on the far IK branch (base at -1.72 rad) to the first release (base at
# +0.93 rad) sweeps links 3-4 through the camera pole: the arm stalls there, object in hand
# (docs/benchmarks.md, "Bin clearing": checked free motions).
FAR_BRANCH_LIFT = np.array([-1.7174, -0.699, 0.6906, 2.2115, -2.1707, -1.0916, 1.8882])


def test_a_motion_through_the_camera_pole_is_not_clear(checker, workcell):
    from s4g_drake.clearing.diagram import dropoff_configurations

    release = dropoff_configurations(checker, workcell)[0]
    assert checker.motion_is_clear(FAR_BRANCH_LIFT, FAR_BRANCH_LIFT) and checker.motion_is_clear(release, release)
    assert not checker.motion_is_clear(FAR_BRANCH_LIFT, release)
    # home is behind the pole from there too, so `plan` refuses such a grasp (its lift must reach home)
    assert not checker.motion_is_clear(FAR_BRANCH_LIFT, HOME) and checker.motion_is_clear(HOME, release)


def test_a_plan_with_releases_carries_to_each_along_clear_lines(checker, workcell):
    from s4g_drake.clearing.diagram import dropoff_configurations

    releases = dropoff_configurations(checker, workcell)
    plan = checker.plan(bin_grasp(workcell), HOME, releases)
    assert plan is not None and len(plan.carries) == len(releases)
    for route, release in zip(plan.carries, releases):
        np.testing.assert_array_equal(route[-1], release)
        legs = np.vstack([plan.q_lift, route])
        assert all(checker.motion_is_clear(a, b) for a, b in zip(legs[:-1], legs[1:]))
    assert checker.plan(bin_grasp(workcell), HOME).carries == ()


def test_the_carry_goes_by_way_of_home_when_the_straight_line_is_blocked(checker, workcell):
    from s4g_drake.clearing.diagram import dropoff_configurations

    releases = dropoff_configurations(checker, workcell)
    routes = checker.carry_routes(FAR_BRANCH_LIFT, HOME, releases)
    np.testing.assert_array_equal(routes[0], np.vstack([HOME, releases[0]]))


def test_a_release_the_arm_cannot_reach_from_home_along_a_clear_line_is_refused(workcell):
    from s4g_drake.clearing.diagram import ClearingError, dropoff_configurations

    class Blocked(ReachabilityChecker):
        def motion_is_clear(self, q_from, q_to) -> bool:
            return False

    with pytest.raises(ClearingError, match="without hitting the workcell; move the drop-off bin"):
        dropoff_configurations(Blocked(workcell), workcell)
