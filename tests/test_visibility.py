"""The space one view leaves unknown, and the occlusion test of Algorithm 1."""

import numpy as np

from s4g_drake.contact.visibility import HIDDEN_LIMIT, MARGIN, OcclusionTest, RangeImage, hand_samples
from s4g_drake.grasping.selection import MAX_GRASPS, SelectionPolicy, executable_set
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER

CAMERA = np.array([0.0, 0.0, 1.0])


def _wall(x: float = 0.0, half: float = 0.15, step: float = 0.004) -> np.ndarray:
    """A square grid of points in the plane z = `x`, facing a camera above it."""
    u = np.arange(-half, half, step)
    a, b = np.meshgrid(u, u)
    return np.column_stack([a.ravel(), b.ravel(), np.full(a.size, x)])


def test_points_behind_the_surface_are_hidden_and_in_front_are_not():
    image = RangeImage.of(_wall(), CAMERA)
    probes = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, -MARGIN / 2], [0.0, 0.0, -2 * MARGIN], [0.05, -0.03, -0.1], [2.0, 0.0, -0.1]])
    np.testing.assert_array_equal(image.hidden(probes), [False, False, True, True, False])


def test_hand_samples_fill_the_fingers_and_the_palm():
    samples, _ = hand_samples()
    centres, halves = GRIPPER.finger_boxes()
    palm_centre, palm_half = GRIPPER.palm_box()
    boxes = [*zip(centres, halves), (palm_centre, palm_half)]
    inside = [np.all(np.abs(samples - c) <= h + 1e-9, axis=1) for c, h in boxes]
    assert np.logical_or.reduce(inside).all() and all(m.sum() > 20 for m in inside)


def _top_down(z: float, x: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]])
    pose[:3, 3] = [x, 0.0, z]
    return pose


def test_a_hand_reaching_under_the_seen_surface_fails_and_one_above_passes():
    test = OcclusionTest.of(_wall(), CAMERA)
    above, through = _top_down(GRIPPER.finger_length + 0.02), _top_down(0.03)
    fractions = test.hidden_fraction(np.stack([above, through]))
    assert fractions[0] == 0.0 and fractions[1] > HIDDEN_LIMIT
    np.testing.assert_array_equal(test.passes(np.stack([above, through])), [True, False])


def _box_seen_from_above() -> np.ndarray:
    """A 12 cm box, 8 cm tall, on a table, as a camera right above sees it: its top and the table around."""
    top = _wall(0.08, half=0.06, step=0.004)
    table = _wall(0.0, half=0.2, step=0.004)
    return np.concatenate([top, table[np.abs(table[:, :2]).max(axis=1) > 0.06]])


def _side_grasp(x: float) -> GraspArray:
    """A grasp approaching along +x with its finger base at (x, 0, 0.07), closing vertically."""
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    pose[:3, 3] = [x, 0.0, 0.07]
    return GraspArray(pose[None], np.ones(1), np.full(1, 0.05))


def test_algorithm_1_with_a_viewpoint_drops_a_finger_inside_the_unseen_box():
    """A side grasp closing vertically on the box's top edge: its lower finger runs through the box's
    body, which the camera cannot see, so the observed cloud alone passes it and the viewpoint drops it."""
    grasps = _side_grasp(-0.065)
    pose = grasps.poses[0]
    cloud = _box_seen_from_above()
    assert len(executable_set(grasps, cloud, 0.0)) == 1
    assert len(executable_set(grasps, cloud, 0.0, viewpoint=CAMERA)) == 0
    assert OcclusionTest.of(cloud, CAMERA).hidden_fraction(pose[None])[0] > 0.1


def test_the_selector_applies_the_occlusion_filter_from_the_proposals_viewpoint():
    from s4g_drake.systems.perception import Proposal
    from s4g_drake.systems.selector import GraspSelector

    proposal = Proposal(1, _side_grasp(-0.065), _box_seen_from_above(), viewpoint=CAMERA)
    assert not GraspSelector(0.0).select(proposal).empty
    assert GraspSelector(0.0, policy=SelectionPolicy(occlusion_filter=True)).select(proposal).empty


def test_repaired_grasps_are_occlusion_tested():
    """The side grasp above, 1 cm deeper, so its palm meets the box's top edge: the repair backs it out to
    moves that are collision-free on the cloud, all with the lower finger inside the unseen box, so the
    fallback's occlusion test leaves none."""
    from s4g_drake.grasping.selection import repair

    deeper = _side_grasp(-0.055)
    cloud = _box_seen_from_above()
    assert len(executable_set(deeper, cloud, 0.0)) == 0
    assert len(repair(deeper, cloud, CAMERA)) == 1
    repair_only = SelectionPolicy(cone_filter=False, align=False, seen_preference=False, repair=True)
    assert len(repair_only.executable(deeper, cloud, 0.0, MAX_GRASPS, CAMERA).grasps) == 0


def _box_and_bar_seen_from_above() -> np.ndarray:
    """The box above, and a 4 cm bar (x 0.12-0.16 m, 10 cm long, 4 cm tall) beside it on the table."""
    cloud = _box_seen_from_above()
    on_bar = (np.abs(cloud[:, 0] - 0.14) < 0.02) & (np.abs(cloud[:, 1]) < 0.05) & (cloud[:, 2] == 0.0)
    bar = _wall(0.04, half=0.05, step=0.004)
    bar = bar[np.abs(bar[:, 0]) < 0.02] + [0.14, 0.0, 0.0]
    return np.concatenate([cloud[~on_bar], bar])


def _side_and_top_down(side_score: float = 0.9) -> GraspArray:
    """The hidden-finger side grasp on the box (`side_score`) and a top-down grasp across the bar, in view (0.5)."""
    side = _side_grasp(-0.065)
    top = _top_down(GRIPPER.finger_length + 0.01, x=0.14)
    return GraspArray(np.stack([side.poses[0], top]), np.r_[side_score, 0.5], np.full(2, 0.05))


def test_algorithm_1_prefers_the_grasp_whose_hand_stays_in_view():
    """Both grasps clear the observed cloud; the side grasp scores higher but its lower finger runs through the
    unseen box. With the camera as `seen_camera` the set is the grasp in view alone, not both."""
    cloud, grasps = _box_and_bar_seen_from_above(), _side_and_top_down()
    test = OcclusionTest.of(cloud, CAMERA)
    np.testing.assert_array_equal(test.passes(grasps.poses), [False, True])
    plain = executable_set(grasps, cloud, 0.0)
    np.testing.assert_array_equal(plain.scores, [0.9, 0.5])
    seen = executable_set(grasps, cloud, 0.0, seen_camera=CAMERA)
    np.testing.assert_array_equal(seen.poses, grasps.poses[1:])


def test_the_visibility_preference_falls_back_to_the_whole_tier():
    """With only the hidden-finger grasp, the preference changes nothing: the grasp stays (the hard
    occlusion filter, `viewpoint`, drops it)."""
    cloud, side = _box_and_bar_seen_from_above(), _side_grasp(-0.065)
    np.testing.assert_array_equal(executable_set(side, cloud, 0.0, seen_camera=CAMERA).poses, side.poses)
    assert len(executable_set(side, cloud, 0.0, viewpoint=CAMERA)) == 0


def test_the_friction_cone_comes_before_the_visibility_preference():
    """The side grasp's seen contacts (the box top) lie in the cone, the top-down grasp's (the bar top, across
    its closing axis) do not: the in-cone tier leads though its hand is partly hidden, and the grasp in
    view follows it in the clearing's tiered set."""
    from s4g_drake.grasping.selection import tiered_executable_set

    cloud, grasps = _box_and_bar_seen_from_above(), _side_and_top_down(side_score=0.4)
    coned = executable_set(grasps, cloud, 0.0, cone_camera=CAMERA, seen_camera=CAMERA)
    np.testing.assert_array_equal(coned.poses, grasps.poses[:1])
    tiers, lead, first = tiered_executable_set(grasps, cloud, 0.0, 10, None, None, None, CAMERA, seen_camera=CAMERA)
    assert lead == first == 1
    np.testing.assert_array_equal(tiers.poses, grasps.poses)


def _tilted_top_down_grasps(seed: int, n: int = 60) -> GraspArray:
    """`n` top-down grasps over the box and the bar, at random heights, places, tilts, widths and scores."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    poses = np.stack([_top_down(GRIPPER.finger_length + rng.uniform(-0.04, 0.02), x=rng.uniform(-0.1, 0.18)) for _ in range(n)])
    poses[:, 1, 3] = rng.uniform(-0.08, 0.08, n)
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.4, (n, 3))).as_matrix() @ poses[:, :3, :3]
    return GraspArray(poses, rng.uniform(0.0, 1.0, n), rng.uniform(0.02, 0.08, n))


def test_the_tiered_sets_first_tier_is_the_untiered_set():
    """`Executable.first_tier` of the tiered call is what the untiered call returns, under every policy, both
    where an in-cone tier leads and where the plain grasps in view lead the hidden ones."""
    cloud, branches = _box_and_bar_seen_from_above(), set()
    policies = [SelectionPolicy(), SelectionPolicy(align=False), SelectionPolicy(seen_preference=False),
                SelectionPolicy(occlusion_filter=True, align=False), SelectionPolicy(cone_filter=False, align=False)]
    for seed in range(6):
        grasps = _tilted_top_down_grasps(seed)
        for policy in policies:
            tiered = policy.executable(grasps, cloud, 0.0, 10, CAMERA, tiered=True)
            np.testing.assert_array_equal(tiered.first_tier.poses, policy.executable(grasps, cloud, 0.0, 10, CAMERA).grasps.poses)
            branches.add("cone" if tiered.preferred else "in view" if 0 < len(tiered.first_tier) < len(tiered.grasps) else "other")
    assert branches == {"cone", "in view", "other"}


def test_the_selector_draws_from_the_grasps_in_view_unless_told_otherwise():
    from s4g_drake.systems.perception import Proposal
    from s4g_drake.systems.selector import GraspSelector

    cloud, grasps = _box_and_bar_seen_from_above(), _side_and_top_down()
    system = GraspSelector(0.0, policy=SelectionPolicy(cone_filter=False, align=False))
    context = system.CreateDefaultContext()
    system.get_proposal_input_port().FixValue(context, Proposal(1, grasps, cloud, viewpoint=CAMERA))
    chosen = system.get_selection_output_port().Eval(context)
    np.testing.assert_array_equal(chosen.executable.poses, grasps.poses[1:])
    blind = GraspSelector(0.0, policy=SelectionPolicy(cone_filter=False, align=False, seen_preference=False))
    context = blind.CreateDefaultContext()
    blind.get_proposal_input_port().FixValue(context, Proposal(1, grasps, cloud, viewpoint=CAMERA))
    np.testing.assert_array_equal(blind.get_selection_output_port().Eval(context).executable.poses, grasps.poses)


def test_the_visibility_preference_asks_for_clearance_from_the_seen_surface():
    """Two top-down grasps across the bar, both collision-free on the cloud and in view. The better one is
    off-centre, its pad 2 mm from the bar's edge, within SEEN_CLEARANCE: the preferred set is the centred one."""
    from s4g_drake.grasping.selection import SEEN_CLEARANCE

    cloud = _box_and_bar_seen_from_above()
    bar_edge = cloud[cloud[:, 2] == 0.04, 0].min()
    tight_x = bar_edge - 0.002 + float(GRIPPER.pregrasp_opening(0.05)) / 2
    assert 0.002 < SEEN_CLEARANCE
    z = GRIPPER.finger_length + 0.01
    grasps = GraspArray(np.stack([_top_down(z, x=tight_x), _top_down(z, x=0.14)]), [0.9, 0.5], np.full(2, 0.05))
    assert OcclusionTest.of(cloud, CAMERA).passes(grasps.poses, grasps.widths).all()
    np.testing.assert_array_equal(executable_set(grasps, cloud, 0.0).poses, grasps.poses[:1])
    np.testing.assert_array_equal(executable_set(grasps, cloud, 0.0, seen_camera=CAMERA).poses, grasps.poses[1:])
