"""BinPickingPlanner through its ports, on fixed inputs: each state's transition and its timeout."""

from dataclasses import replace

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import InputPort

from s4g_drake.clearing.planner import MAX_IDLE, PUSH_AFTER, BinPickingPlanner, PlannerTiming, _nested, after_failure
from s4g_drake.clearing.records import LOST_CAUSES, NOT_LIFTED, AttemptRecord
from s4g_drake.grasping.selection import EMPTY_SELECTION, Selection
from s4g_drake.motion.push import TOP, Push
from s4g_drake.motion.reachability import GraspPlan, PushPlan
from s4g_drake.systems.perception import Proposal
from s4g_drake.systems.push_planner import PushResult
from s4g_drake.systems.reachability_filter import FilterResult
from s4g_drake.world.arm import ARM
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.grasp import Grasp, GraspArray
from s4g_drake.world.gripper import GRIPPER

CONFIG = WorkcellConfig()
HOME = np.asarray(ARM.home)
TIMING = PlannerTiming(motion_timeout=2.0)
IN_BIN = np.array([*CONFIG.bin.center_xy, 0.05])
IN_DROPOFF = np.array([*CONFIG.dropoff_bin.center_xy, 0.05])


def _grasp_at(xyz: np.ndarray) -> Grasp:
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    pose[:3, 3] = xyz
    return Grasp.from_matrix(pose, score=0.9)


class Rig:
    """The planner alone in a simulator, every input fixed and re-fixable between steps."""

    def __init__(self, object_xyz: np.ndarray = IN_BIN, hand_frame=None, q_dropoff: np.ndarray = HOME + 0.1, object_names=(),
                 max_pushes: int = 0, push_after: int = PUSH_AFTER):
        bodies = list(range(1, len(np.atleast_2d(object_xyz)) + 1))
        self.planner = BinPickingPlanner(bodies, CONFIG.bin, CONFIG.dropoff_bin, HOME, q_dropoff, max_attempts=3, timing=TIMING,
                                         hand_frame=hand_frame, object_names=object_names, max_pushes=max_pushes,
                                         push_after=push_after)
        self.hand = RigidTransform()
        self.simulator = Simulator(self.planner)
        self.context = self.simulator.get_mutable_context()
        self.plan = GraspPlan(_grasp_at(IN_BIN), np.vstack([HOME + 0.05, HOME + 0.06]), np.vstack([HOME + 0.05, HOME + 0.04]))
        self.move_object(object_xyz)
        self.fingers([GRIPPER.max_opening / 2] * 2 + [0.0, 0.0])
        self.fix(self.planner.get_proposal_input_port(), Proposal())
        self.fix(self.planner.get_selection_input_port(), EMPTY_SELECTION)
        self.fix(self.planner.get_plan_input_port(), FilterResult(None, 0, 0, 0.0))
        self.trajectory(done=True, command_id=-1)

    def fix(self, port: InputPort, value) -> None:
        port.FixValue(self.context, value)

    def fingers(self, state) -> None:
        """The fingers' [q; v] (4,)."""
        self.fix(self.planner.get_finger_state_input_port(), state)

    def move_object(self, xyz: np.ndarray) -> None:
        """Place the object (3,), or each of the objects (n, 3)."""
        self.fix(self.planner.get_body_poses_input_port(), [self.hand, *(RigidTransform(p) for p in np.atleast_2d(np.asarray(xyz, float)))])

    def trajectory(self, done: bool, command_id: int) -> None:
        self.fix(self.planner.get_trajectory_done_input_port(), [float(done)])
        self.fix(self.planner.get_trajectory_id_input_port(), [float(command_id)])

    def run(self, seconds: float) -> str:
        self.simulator.AdvanceTo(self.context.get_time() + seconds)
        return self.state.mode

    @property
    def state(self):
        return self.planner.planner_state(self.context)

    def perceive(self, with_grasp: bool = True, reachable: bool = True, preferred: int | None = None, allowance: float = 0.0) -> None:
        request = int(self.planner.get_request_output_port().Eval(self.context)[0])
        grasps = GraspArray.from_grasps([self.plan.grasp])
        selection = Selection(grasps, np.ones(1), 0, preferred=preferred, allowance=allowance) if with_grasp else EMPTY_SELECTION
        self.fix(self.planner.get_proposal_input_port(), Proposal(request, grasps, np.zeros((0, 3)), 1.0, 2.0))
        self.fix(self.planner.get_selection_input_port(), selection)
        self.fix(self.planner.get_plan_input_port(), FilterResult(self.plan if reachable else None, 1, 0 if reachable else 1, 3.0,
                                                                  0 if reachable else -1))

    def finish_motion(self) -> None:
        self.trajectory(done=True, command_id=self.state.command.id)


def _at_approach(hand_frame=None, preferred: int | None = None, allowance: float = 0.0) -> Rig:
    rig = Rig(hand_frame=hand_frame)
    assert rig.run(0.4) == "detect"
    rig.trajectory(done=False, command_id=-1)
    rig.perceive(preferred=preferred, allowance=allowance)
    assert rig.run(0.1) == "approach"
    return rig


def test_observe_requests_a_detection_once_settled():
    rig = Rig()
    assert rig.run(0.1) == "observe"
    assert rig.run(0.3) == "detect"
    assert rig.planner.get_request_output_port().Eval(rig.context)[0] == 1


def test_an_empty_bin_ends_the_round():
    rig = Rig(object_xyz=IN_DROPOFF)
    assert rig.run(0.5) == "done"
    assert rig.planner.records(rig.context) == ()


def test_detect_commands_the_approach_path():
    rig = _at_approach()
    command = rig.planner.get_arm_command_output_port().Eval(rig.context)
    np.testing.assert_array_equal(command.waypoints, rig.plan.approach)
    assert rig.planner.get_gripper_command_output_port().Eval(rig.context)[0] == pytest.approx(GRIPPER.max_opening / 2)


@pytest.mark.parametrize("with_grasp, reachable, outcome", [(False, False, "no_grasp"), (True, False, "unreachable")])
def test_failed_detections_are_counted_and_observed_again(with_grasp, reachable, outcome):
    rig = Rig()
    rig.run(0.4)
    rig.perceive(with_grasp, reachable)
    assert rig.run(0.1) == "observe"
    (record,) = rig.planner.records(rig.context)
    assert record.outcome == outcome and record.processing_ms == 1.0 and record.planning_ms == 3.0
    assert record.target == -1  # the arm never went for an object


@pytest.mark.parametrize("port, expected", [(BinPickingPlanner.get_proposal_input_port, "Proposal"),
                                            (BinPickingPlanner.get_selection_input_port, "Selection"),
                                            (BinPickingPlanner.get_plan_input_port, "FilterResult")],
                         ids=["proposal", "selection", "plan"])
def test_a_detection_input_of_the_wrong_type_is_refused_where_the_planner_reads_it(port, expected):
    """pydrake holds any Python object on these ports (the "nothing" of None included); the planner's read
    names the port and the type it takes."""
    rig = Rig()
    assert rig.run(0.4) == "detect"
    rig.perceive()
    rig.fix(port(rig.planner), None)
    with pytest.raises(TypeError, match=rf"\({port(rig.planner).get_name()}\) of System .*BinPickingPlanner.* takes a {expected}, got a NoneType"):
        rig.run(0.1)


def test_every_record_names_the_objects_whose_poses_it_logs():
    rig = Rig(np.array([IN_BIN, IN_BIN + [0.05, 0.0, 0.0]]), object_names=("mug_000", "box_001"))
    rig.run(0.4)
    rig.perceive(with_grasp=False)
    rig.run(0.1)
    (record,) = rig.planner.records(rig.context)
    assert record.scene_objects == ("mug_000", "box_001") and np.array(record.scene_poses).shape == (2, 4, 4)
    with pytest.raises(ValueError, match="1 object names for 2 object bodies"):
        Rig(np.array([IN_BIN, IN_BIN]), object_names=("mug_000",))


def test_a_full_successful_attempt():
    rig = _at_approach()
    rig.finish_motion()
    assert rig.run(0.1) == "close"
    rig.fingers([0.02, 0.02, 0.0, 0.0])
    assert rig.run(TIMING.close_time + 0.1) == "lift"
    np.testing.assert_array_equal(rig.planner.get_arm_command_output_port().Eval(rig.context).waypoints, rig.plan.retreat)
    rig.move_object(IN_BIN + [0, 0, 0.15])
    rig.finish_motion()
    assert rig.run(0.1) == "carry"
    rig.move_object(IN_DROPOFF)
    rig.finish_motion()
    assert rig.run(0.1) == "release"
    assert rig.run(TIMING.release_time + 0.1) == "return"
    (record,) = rig.planner.records(rig.context)
    assert record.outcome == "success" and record.target == 0  # the first (only) of the object bodies
    np.testing.assert_allclose(np.array(record.scene_poses)[:, :3, 3], [IN_BIN])  # where it lay when observed
    rig.finish_motion()
    assert rig.run(0.1) == "observe"
    assert rig.run(0.4) == "done"


def test_the_hand_opens_to_the_grasp_s_pre_grasp_opening_and_fully_to_release():
    """A narrow grasp approaches at its width plus the margins; an object turned in the grip can span more,
    so the release opens the hand fully."""
    rig = Rig()
    rig.plan = replace(rig.plan, grasp=Grasp(rig.plan.grasp.pose, 0.9, 0.02))
    rig.run(0.4)
    rig.trajectory(done=False, command_id=-1)
    rig.perceive()
    assert rig.run(0.1) == "approach"
    gripper = rig.planner.get_gripper_command_output_port()
    assert GRIPPER.pregrasp_opening(0.02) < GRIPPER.max_opening
    assert gripper.Eval(rig.context)[0] == pytest.approx(GRIPPER.pregrasp_opening(0.02) / 2)
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.01, 0.01, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    rig.move_object(IN_BIN + [0, 0, 0.15])
    rig.finish_motion()
    assert rig.run(0.1) == "carry" and gripper.Eval(rig.context)[0] == 0.0
    rig.move_object(IN_DROPOFF)
    rig.finish_motion()
    assert rig.run(0.1) == "release"
    assert gripper.Eval(rig.context)[0] == pytest.approx(GRIPPER.max_opening / 2)


def test_the_fingers_close_along_a_ramp_at_the_gripper_speed():
    rig = _at_approach()
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.03, 0.03, -GRIPPER.finger_speed, -GRIPPER.finger_speed])
    start = rig.state.closed_at
    for _ in range(3):
        command = rig.planner.get_gripper_command_output_port().Eval(rig.context)
        expected = GRIPPER.max_opening / 2 - GRIPPER.finger_speed * (rig.context.get_time() - start)
        np.testing.assert_allclose(command, [expected, expected, -GRIPPER.finger_speed, -GRIPPER.finger_speed], atol=1e-12)
        rig.run(0.1)
    rig.run(GRIPPER.max_opening / 2 / GRIPPER.finger_speed)
    np.testing.assert_array_equal(rig.planner.get_gripper_command_output_port().Eval(rig.context), [0.0, 0.0, 0.0, 0.0])


def test_closing_waits_for_the_fingers_to_stop():
    rig = _at_approach()
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.02, 0.02, -0.05, -0.05])
    assert rig.run(TIMING.min_close_time + 0.1) == "close"
    rig.fingers([0.02, 0.02, 0.0, 0.0])
    assert rig.run(0.1) == "lift"


def test_fingers_closing_on_nothing_is_an_empty_grasp():
    rig = _at_approach()
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.0005, 0.0005, 0.0, 0.0])
    assert rig.run(TIMING.close_time + 0.1) == "return"
    assert rig.planner.records(rig.context)[-1].outcome == "empty_grasp"
    assert rig.planner.get_gripper_command_output_port().Eval(rig.context)[0] > 0


def test_an_object_left_behind_on_lift_slipped():
    rig = _at_approach()
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.02, 0.02, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    rig.finish_motion()
    assert rig.run(0.1) == "return"
    assert rig.planner.records(rig.context)[-1].outcome == "slipped"


def _with_grasp_records(rig: Rig, outcomes: list[tuple[str, str, bool]]) -> list[np.ndarray]:
    """Give `rig` one executed grasp record per (outcome, cause, repaired), each at its own pose; returns the poses."""
    poses = [np.eye(4) for _ in outcomes]
    for k, pose in enumerate(poses):
        pose[0, 3] = 0.1 * k
    records = tuple(AttemptRecord(k, outcome, cause, 0.0, 1.0, grasp_pose=_nested(pose), repaired=repaired)
                    for k, ((outcome, cause, repaired), pose) in enumerate(zip(outcomes, poses)))
    rig.planner.set_planner_state(rig.context, replace(rig.state, records=records))
    return poses


def test_the_grasps_that_closed_on_nothing_or_lifted_nothing_are_the_failed_grasps_output():
    rig = Rig()
    assert rig.planner.get_failed_grasps_output_port().Eval(rig.context).shape == (0, 4, 4)
    poses = _with_grasp_records(rig, [("success", "", False), ("empty_grasp", "fingers closed to 0.0 mm", False),
                                      ("slipped", NOT_LIFTED, False), ("slipped", "dropped during the carry", False)])
    np.testing.assert_array_equal(rig.planner.get_failed_grasps_output_port().Eval(rig.context), np.stack(poses[1:3]))


def test_the_failed_grasps_that_came_from_the_repair_are_the_failed_repairs_output():
    rig = Rig()
    assert rig.planner.get_failed_repairs_output_port().Eval(rig.context).shape == (0, 4, 4)
    poses = _with_grasp_records(rig, [("empty_grasp", "fingers closed to 0.0 mm", False), ("empty_grasp", "fingers closed to 0.1 mm", True),
                                      ("success", "", True), ("slipped", NOT_LIFTED, True)])
    np.testing.assert_array_equal(rig.planner.get_failed_repairs_output_port().Eval(rig.context), np.stack([poses[1], poses[3]]))
    np.testing.assert_array_equal(rig.planner.get_failed_grasps_output_port().Eval(rig.context), np.stack([poses[0], poses[1], poses[3]]))


def test_a_stuck_motion_times_out_and_goes_home():
    rig = _at_approach()
    assert rig.run(TIMING.motion_timeout - 0.2) == "approach"
    assert rig.run(0.4) == "return"
    assert rig.planner.records(rig.context)[-1].outcome == "timeout"
    np.testing.assert_array_equal(rig.planner.get_arm_command_output_port().Eval(rig.context).waypoints[-1], HOME)


def test_a_missing_perception_result_times_out():
    rig = Rig()
    assert rig.run(0.4) == "detect"
    assert rig.run(TIMING.detect_timeout + 0.1) == "observe"
    assert rig.planner.records(rig.context)[-1].outcome == "timeout"


def test_max_idle_detections_in_a_row_end_the_round_without_spending_attempts():
    rig = Rig()
    for _ in range(MAX_IDLE):
        assert rig.run(0.4) == "detect"
        rig.perceive(with_grasp=False)
        rig.run(0.1)
    assert rig.run(0.4) == "done"
    records = rig.planner.records(rig.context)
    assert len(records) == MAX_IDLE and not any(r.executed for r in records)


def test_max_executed_attempts_end_the_round():
    rig = Rig()
    for _ in range(3):  # max_attempts: empty grasps, each followed by an idle detection
        rig.run(0.4)
        rig.perceive(with_grasp=False)
        rig.run(0.1)
        rig.run(0.4)
        rig.perceive()
        rig.run(0.1)
        rig.finish_motion()
        rig.run(0.1)
        rig.fingers([0.0, 0.0, 0.0, 0.0])
        rig.run(TIMING.close_time + 0.1)
        rig.finish_motion()
        rig.run(0.1)
        rig.fingers([GRIPPER.max_opening / 2] * 2 + [0.0, 0.0])
    assert rig.run(0.4) == "done"
    outcomes = [r.outcome for r in rig.planner.records(rig.context)]
    assert outcomes == ["no_grasp", "empty_grasp"] * 3


def test_the_record_says_how_far_the_hand_was_from_its_grasp_before_closing():
    offset = np.eye(4)
    offset[:3, 3] = [0.0, 0.0, 0.01]  # the grasp frame 1 cm along body 0's z
    rig = _at_approach(hand_frame=(0, offset))
    twin = rig.plan.grasp.as_matrix() @ np.diag([1.0, -1.0, -1.0, 1.0])  # the symmetric grasp: the same one
    twin[:3, 3] += [0.003, 0.0, 0.0]
    rig.hand = RigidTransform(twin @ np.linalg.inv(offset))
    rig.move_object(IN_BIN)
    rig.finish_motion()
    assert rig.run(TIMING.arrival_timeout + 0.1) == "close"
    rig.fingers([0.0, 0.0, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    (record,) = rig.planner.records(rig.context)
    assert record.outcome == "empty_grasp"
    assert record.hand_error_mm == pytest.approx(3.0, abs=1e-6) and record.hand_error_deg == pytest.approx(0.0, abs=1e-4)


@pytest.mark.parametrize("lag_mm", [0.0, 3.0])
def test_the_hand_closes_once_it_has_caught_up_with_the_grasp_or_after_the_arrival_timeout(lag_mm):
    rig = _at_approach(hand_frame=(0, np.eye(4)))
    lagging = rig.plan.grasp.as_matrix()
    lagging[:3, 3] -= lag_mm / 1000 * rig.plan.grasp.approach
    rig.hand = RigidTransform(lagging)
    rig.move_object(IN_BIN)
    rig.finish_motion()
    if lag_mm:
        assert rig.run(TIMING.arrival_timeout - 2 * TIMING.period) == "approach"
    assert rig.run(2 * TIMING.period + 0.01) == "close"


def test_without_a_hand_frame_the_hand_error_is_not_recorded():
    rig = _at_approach()
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.0, 0.0, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    (record,) = rig.planner.records(rig.context)
    assert record.hand_error_mm is None and record.hand_error_deg is None


@pytest.mark.parametrize("preferred, in_cone", [(None, None), (0, False), (1, True)])
def test_the_record_says_whether_the_grasp_came_from_the_friction_cone_tier(preferred, in_cone):
    """The planned grasp is the selection's grasp 0: inside a one-grasp cone tier, outside an empty one,
    and neither without tiers."""
    rig = _at_approach(preferred=preferred)
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.0005, 0.0005, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    assert rig.planner.records(rig.context)[-1].in_cone is in_cone


@pytest.mark.parametrize("allowance", [0.0, 0.01])
def test_the_record_carries_the_push_allowance_its_selection_needed(allowance):
    rig = _at_approach(allowance=allowance)
    rig.finish_motion()
    rig.run(0.1)
    rig.fingers([0.0, 0.0, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    assert rig.planner.records(rig.context)[-1].allowance == allowance


def _carry_command(spots: np.ndarray, delivered: int, carries: tuple = ()) -> np.ndarray:
    """The arm command's waypoints at the start of the carry, `delivered` objects already in the drop-off bin."""
    dropped = [IN_DROPOFF + [0.05 * k, 0.0, 0.0] for k in range(delivered)]
    rig = Rig(np.array([IN_BIN, *dropped]), q_dropoff=spots)
    rig.plan = replace(rig.plan, carries=carries)
    assert rig.run(0.4) == "detect"
    rig.trajectory(done=False, command_id=-1)
    rig.perceive()
    assert rig.run(0.1) == "approach"
    rig.finish_motion()
    assert rig.run(0.1) == "close"
    rig.fingers([0.02, 0.02, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    rig.move_object(np.array([IN_BIN + [0, 0, 0.15], *dropped]))
    rig.finish_motion()
    assert rig.run(0.1) == "carry"
    assert rig.state.command.speed == TIMING.carry_speed < 1.0
    return rig.state.command.waypoints


@pytest.mark.parametrize("delivered", [0, 1, 2, 3])
def test_the_carry_goes_to_the_next_release_spot_after_the_objects_already_delivered(delivered):
    """Three release configurations: with n objects already in the drop-off bin, the carry goes to spot n mod 3."""
    spots = HOME + np.array([[0.1], [0.2], [0.3]])
    np.testing.assert_array_equal(_carry_command(spots, delivered), spots[delivered % 3][None])


@pytest.mark.parametrize("delivered", [0, 1])
def test_the_carry_follows_the_plans_route_to_the_release_spot(delivered):
    """A plan made with releases carries its own routes (one by way of home); the planner takes route n mod k."""
    spots = HOME + np.array([[0.1], [0.2]])
    routes = (spots[0][None], np.vstack([HOME, spots[1]]))
    np.testing.assert_array_equal(_carry_command(spots, delivered, routes), routes[delivered])


def test_a_plan_with_carries_to_other_releases_is_refused():
    with pytest.raises(ValueError, match="carries to 1 releases"):
        _carry_command(HOME + np.array([[0.1], [0.2]]), 0, (HOME[None],))


# Where an arm stopped against the camera pole held its object (docs/benchmarks.md, "Bin clearing": checked free motions).
HAND_AT = np.array([-0.33, -0.22, 0.37])


def _carrying() -> Rig:
    """A rig (with a hand frame) whose grasp closed and lifted its object, now carrying it."""
    rig = _at_approach(hand_frame=(0, np.eye(4)))
    rig.finish_motion()
    rig.run(TIMING.arrival_timeout + 0.1)
    rig.fingers([0.02, 0.02, 0.0, 0.0])
    rig.run(TIMING.close_time + 0.1)
    rig.move_object(IN_BIN + [0, 0, 0.15])
    rig.finish_motion()
    assert rig.run(0.1) == "carry"
    return rig


@pytest.mark.parametrize("at_carry_end, cause", [
    (IN_DROPOFF + [0.0, 0.0, 0.2], LOST_CAUSES["over"]),
    (np.array([0.45, -0.45, 0.02]), LOST_CAUSES["dropped"]),
    (IN_BIN + [0.1, 0.1, 0.07], LOST_CAUSES["dropped"]),  # fell back onto the clutter, above the drop-off bin's rim height
    (HAND_AT + [-0.04, 0.0, -0.12], LOST_CAUSES["short"]),  # in the hand, but the hand never got over the drop-off bin
])
def test_an_object_lost_after_the_lift_says_where_the_carry_left_it(at_carry_end, cause):
    rig = _carrying()
    rig.hand = RigidTransform(HAND_AT)
    rig.move_object(at_carry_end)
    rig.finish_motion()
    assert rig.run(0.1) == "release"
    rig.move_object(np.array([0.45, -0.45, 0.02]))  # beside the drop-off bin, on the table
    assert rig.run(TIMING.release_time + 0.1) == "return"
    record = rig.planner.records(rig.context)[-1]
    assert (record.outcome, record.cause) == ("slipped", cause)


def test_a_released_object_still_over_the_drop_off_bin_is_waited_for_until_it_lands_or_the_timeout():
    """At the release's first look the object may still be falling, in the hand or on the rim: the planner
    waits for it while it is over the bin, and calls it lost only where it is still not in at the timeout
    (an object beside the bin is lost at the first look: `test_an_object_lost_after_the_lift_says_...`)."""
    for lands in (True, False):
        rig = _carrying()
        rig.move_object(IN_DROPOFF + [0.0, 0.0, 0.25])
        rig.finish_motion()
        assert rig.run(0.1) == "release"
        assert rig.run(TIMING.release_time + 0.2) == "release", "still above the bin: waited for"
        if lands:
            rig.move_object(IN_DROPOFF)
            assert rig.run(0.1) == "return"
            assert rig.planner.records(rig.context)[-1].outcome == "success"
        else:
            assert rig.run(TIMING.release_timeout - TIMING.release_time) == "return"
            record = rig.planner.records(rig.context)[-1]
            assert (record.outcome, record.cause) == ("slipped", LOST_CAUSES["over"])


PUSH = Push(IN_BIN - [0.0, 0.04, 0.03], IN_BIN + [0.0, 0.02, -0.03], np.array([0.0, 1.0, 0.0]), IN_BIN, 0, "wall")
PUSH_PLAN = PushPlan(PUSH, np.vstack([HOME + 0.02, HOME + 0.03]), np.vstack([HOME + 0.04, HOME + 0.05]),
                     np.vstack([HOME + 0.06, HOME + 0.07]))


def _idle_detection(rig: Rig) -> str:
    """Observe, detect nothing; the mode after."""
    assert rig.run(0.4) == "detect"
    rig.trajectory(done=False, command_id=-1)
    rig.perceive(with_grasp=False)
    return rig.run(0.1)


def _pushing(max_pushes: int = 1, offer: PushResult = PushResult(PUSH_PLAN, 2, 1, 5.0), push_after: int = 1) -> Rig:
    """A rig whose first `push_after` detections find no grasp while the push input offers `offer`."""
    rig = Rig(max_pushes=max_pushes, push_after=push_after)
    rig.fix(rig.planner.get_push_input_port(), offer)
    for _ in range(push_after):
        _idle_detection(rig)
    return rig


def _command(rig: Rig):
    return rig.planner.get_arm_command_output_port().Eval(rig.context)


def test_a_detection_without_a_grasp_pushes_with_the_hand_closed_and_logs_the_push_as_its_own_record():
    rig = _pushing()
    assert rig.state.mode == "push"
    (detection,) = rig.planner.records(rig.context)
    assert detection.outcome == "no_grasp" and detection.kind == "grasp"
    np.testing.assert_array_equal(_command(rig).waypoints, PUSH_PLAN.approach)
    rig.run(0.5)
    assert rig.planner.get_gripper_command_output_port().Eval(rig.context)[0] < GRIPPER.max_opening / 2, "the hand closes"
    rig.finish_motion()
    assert rig.run(0.1) == "stroke"
    np.testing.assert_array_equal(_command(rig).waypoints, PUSH_PLAN.stroke)
    assert _command(rig).speed == TIMING.push_speed < 1.0
    rig.move_object(IN_BIN + [0.0, 0.05, 0.0])
    rig.finish_motion()
    assert rig.run(0.1) == "return"
    push = rig.planner.records(rig.context)[-1]
    assert (push.kind, push.outcome, push.cause, push.target) == ("push", "pushed", "target moved 50 mm", 0)
    assert push.push_start == tuple(PUSH.start) and push.push_end == tuple(PUSH.end) and push.planning_ms == 5.0
    assert not push.executed and push.sim_start == detection.sim_end
    history = rig.planner.get_push_history_output_port().Eval(rig.context)
    np.testing.assert_array_equal(history.points, [[PUSH.start, PUSH.end]])
    np.testing.assert_array_equal(history.drags, [False])
    np.testing.assert_array_equal(_command(rig).waypoints, np.vstack([PUSH_PLAN.retreat, HOME]))
    rig.finish_motion()
    assert rig.run(0.1) == "observe"
    assert rig.planner.get_gripper_command_output_port().Eval(rig.context)[0] == pytest.approx(GRIPPER.max_opening / 2)
    assert rig.run(0.4) == "detect", "a push is no idle detection: the round goes on"


def test_the_push_history_marks_a_drag_as_one():
    """The PushPlanner reads the history to not repeat a drag (s4g_drake.motion.push.PushHistory.repeats)."""
    drag = replace(PUSH_PLAN, push=replace(PUSH, contact=TOP))
    rig = _pushing(offer=PushResult(drag, 1, 1, 5.0))
    rig.finish_motion()
    assert rig.run(0.1) == "stroke"
    rig.finish_motion()
    assert rig.run(0.1) == "return", "the push is over and recorded"
    history = rig.planner.get_push_history_output_port().Eval(rig.context)
    assert history.drags.tolist() == [True] and rig.planner.records(rig.context)[-1].push_contact == TOP


@pytest.mark.parametrize("stage", ["push", "stroke"])
def test_a_push_that_does_not_finish_is_a_failed_push_and_the_round_goes_on(stage):
    rig = _pushing()
    if stage == "stroke":
        rig.finish_motion()
        assert rig.run(0.1) == "stroke"
        rig.trajectory(done=False, command_id=-1)
    assert rig.run(TIMING.motion_timeout + 0.2) == "return"
    failed = rig.planner.records(rig.context)[-1]
    assert (failed.kind, failed.outcome) == ("push", "push_failed") and stage in failed.cause
    way_out = PUSH_PLAN.approach[:1] if stage == "push" else PUSH_PLAN.retreat
    np.testing.assert_array_equal(_command(rig).waypoints, np.vstack([way_out, HOME]))
    rig.finish_motion()
    assert rig.run(0.1) == "observe"
    assert rig.run(0.4) == "detect"


def test_pushes_are_bounded_per_round_and_each_breaks_a_run_of_idle_detections():
    rig = _pushing(max_pushes=1)
    rig.finish_motion()
    rig.run(0.1)
    rig.finish_motion()
    rig.run(0.1)
    rig.finish_motion()
    assert rig.run(0.1) == "observe"
    for _ in range(MAX_IDLE):
        assert rig.run(0.4) == "detect"
        rig.perceive(with_grasp=False)
        assert rig.run(0.1) == "observe", "the round's one push is spent"
    assert rig.run(0.4) == "done"
    assert [r.outcome for r in rig.planner.records(rig.context)] == ["no_grasp", "pushed"] + ["no_grasp"] * MAX_IDLE


def test_the_planner_pushes_on_the_push_after_th_detection_without_a_grasp_in_a_row_not_before():
    """The first detection without a grasp observes again without reading the push input (an offer of the
    wrong type there would raise); the second in a row pushes, and after a push the count starts again."""
    rig = Rig(max_pushes=2, push_after=2)
    rig.fix(rig.planner.get_push_input_port(), FilterResult(None, 0, 0, 0.0))
    assert _idle_detection(rig) == "observe", "the next observation's noise may give a grasp"
    rig.fix(rig.planner.get_push_input_port(), PushResult(PUSH_PLAN, 2, 1, 5.0))
    assert _idle_detection(rig) == "push"
    for _ in range(3):
        rig.finish_motion()
        rig.run(0.1)
    assert rig.state.mode == "observe"
    assert _idle_detection(rig) == "observe" and _idle_detection(rig) == "push"
    assert [r.outcome for r in rig.planner.records(rig.context)] == ["no_grasp", "no_grasp", "pushed", "no_grasp", "no_grasp"]


@pytest.mark.parametrize("push_after", [0, MAX_IDLE + 1])
def test_a_push_after_outside_one_to_max_idle_is_refused_where_pushes_are_on(push_after):
    with pytest.raises(ValueError, match=rf"push_after must be in \[1, max_idle = {MAX_IDLE}\], got {push_after}"):
        Rig(max_pushes=1, push_after=push_after)
    Rig(max_pushes=0, push_after=push_after)  # without pushes it is never read


def test_without_a_reachable_push_the_detection_says_so_and_the_planner_observes_again():
    rig = _pushing(offer=PushResult(None, 3, 3, 9.0))
    assert rig.state.mode == "observe"
    (detection,) = rig.planner.records(rig.context)
    assert detection.outcome == "no_grasp" and "no push (3 of 3" in detection.cause


def test_a_push_offer_of_the_wrong_type_is_refused_when_the_planner_means_to_push():
    with pytest.raises(TypeError, match=r"\(push\) of System .* takes a PushResult, got a FilterResult"):
        _pushing(offer=FilterResult(None, 0, 0, 0.0))  # the reachability filter's output, say, connected to `push`


def test_without_pushes_the_push_input_is_not_read():
    rig = _pushing(max_pushes=0)
    assert rig.state.mode == "observe" and [r.outcome for r in rig.planner.records(rig.context)] == ["no_grasp"]
    with pytest.raises(ValueError, match="max_pushes must be >= 0"):
        Rig(max_pushes=-1)


def test_a_simulation_failure_during_a_push_is_a_failed_push():
    rig = _pushing()
    state = after_failure(rig.state, 3.0, "RuntimeError: penetration")
    failed = state.records[-1]
    assert (failed.kind, failed.outcome, failed.cause, failed.sim_end) == ("push", "push_failed", "RuntimeError: penetration", 3.0)
    assert failed.push_start == tuple(PUSH.start) and state.mode == "observe" and state.attempt is None
    grasping = after_failure(_at_approach().state, 3.0, "RuntimeError: x").records[-1]
    assert (grasping.kind, grasping.outcome) == ("grasp", "simulation_error")
