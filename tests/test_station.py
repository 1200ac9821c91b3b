"""The full workcell with the robot: it builds, holds home, and reaches into the bin by IK."""

import numpy as np
import pytest
from pydrake.math import RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve
from pydrake.systems.analysis import Simulator

from s4g_drake.world.arm import ARM
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.station import build_station


@pytest.fixture(scope="module")
def station():
    return build_station(WorkcellConfig(), with_robot=True)


def _min_distance(station, context) -> float:
    query = station.scene_graph.get_query_output_port().Eval(station.scene_graph.GetMyContextFromRoot(context))
    pairs = query.ComputeSignedDistancePairwiseClosestPoints(max_distance=0.1)
    return min((p.distance for p in pairs), default=np.inf)


def test_robot_holds_home_without_touching_anything(station):
    context = station.diagram.CreateDefaultContext()
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetPositions(plant_context, station.robot.arm, ARM.home)
    Simulator(station.diagram, context).AdvanceTo(0.5)
    q = plant.GetPositions(plant_context, station.robot.arm)
    assert np.degrees(np.abs(q - ARM.home)).max() < 1.0
    assert _min_distance(station, context) > 0.0


def test_ik_reaches_a_top_down_pre_grasp_above_the_bin(station):
    config = WorkcellConfig()
    plant = station.plant
    context = station.diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    grasp_frame = plant.GetFrameByName("grasp_frame", station.robot.gripper)
    target = np.array([*config.bin.center_xy, config.bin.floor_z + config.bin.wall_height + 0.10])
    R_down = RotationMatrix.MakeYRotation(np.pi / 2)
    ik = InverseKinematics(plant, plant_context)
    ik.AddPositionConstraint(grasp_frame, np.zeros(3), plant.world_frame(), target - 1e-3, target + 1e-3)
    ik.AddOrientationConstraint(grasp_frame, RotationMatrix(), plant.world_frame(), R_down, np.radians(2))
    ik.AddMinimumDistanceLowerBoundConstraint(0.01)
    prog = ik.get_mutable_prog()
    q_arm = ik.q()[plant.GetJointByName("joint_1", station.robot.arm).position_start() + np.arange(7)]
    prog.AddQuadraticErrorCost(np.eye(7), np.asarray(ARM.home), q_arm)
    prog.SetInitialGuess(ik.q(), plant.GetPositions(plant_context))
    prog.SetInitialGuess(q_arm, ARM.home)
    result = Solve(prog)
    assert result.is_success()
    plant.SetPositions(plant_context, result.GetSolution(ik.q()))
    X_WG = plant.CalcRelativeTransform(plant_context, plant.world_frame(), grasp_frame)
    np.testing.assert_allclose(X_WG.translation(), target, atol=2e-3)
    np.testing.assert_allclose(X_WG.rotation().col(0), [0, 0, -1], atol=0.05)
    q = plant.GetPositions(plant_context, station.robot.arm)
    assert np.all(q >= np.asarray(ARM.joint_lower) - 1e-6) and np.all(q <= np.asarray(ARM.joint_upper) + 1e-6)
    assert _min_distance(station, context) > 0.005


def test_an_object_knocked_off_the_table_comes_to_rest_on_the_floor_unseen_by_the_camera():
    """Objects used to fall without end until their poses overflowed (6 of 136 reported rounds)."""
    from pydrake.geometry import RenderLabel
    from pydrake.math import RigidTransform

    from s4g_drake.world.objects import default_library
    from s4g_drake.world.station import OBJECT_BODY
    from s4g_drake.world.workcell import FLOOR_DEPTH

    config = WorkcellConfig()
    station = build_station(config, default_library()[:1])
    plant = station.plant
    context = station.diagram.CreateDefaultContext()
    beside = np.array([config.table.center_xy[0], config.table.center_xy[1] - config.table.size[1] / 2 - 0.2, 0.1])
    body = plant.GetBodyByName(OBJECT_BODY, station.object_instances[0])
    plant.SetFreeBodyPose(plant.GetMyMutableContextFromRoot(context), body, RigidTransform(beside))
    Simulator(station.diagram, context).AdvanceTo(1.5)
    X = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(context), body)
    assert -FLOOR_DEPTH - 0.01 < X.translation()[2] < -FLOOR_DEPTH + 0.1
    assert np.linalg.norm(plant.EvalBodySpatialVelocityInWorld(plant.GetMyContextFromRoot(context), body).translational()) < 0.05
    labels = station.diagram.GetOutputPort("label_image").Eval(context).data[:, :, 0]
    floor = plant.GetBodyByName("base", station.workcell_instances["floor"]).index()
    assert (labels == int(RenderLabel.kEmpty)).any(), "the camera sees past the table, where the floor lies"
    assert not (labels == int(floor)).any()
