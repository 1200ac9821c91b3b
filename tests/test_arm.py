"""The arm: generated SDF, limits, kinematics against Kinova's DH table, collisions, IK, PD hold."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.geometry import Box, QueryObject, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import ModelInstanceIndex, SpatialInertia
from pydrake.solvers import Solve
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from s4g_drake.world.arm import ARM, ARM_SDF_PATH

# The workcell the arm is laid out for (see sims/workcell.yaml).
BIN_CENTER = np.array([0.5, 0.0, 0.0])
BIN_INNER = (0.40, 0.30)
BIN_WALL_HEIGHT = 0.10
CAMERA = np.array([-0.25, 0.0, 0.95])
MIN_DISTANCE = 0.005
HOME = np.array(ARM.home)
# IK seed and regulariser: the arm reaching forward over the bin. Home is tucked away from the
# workspace, and seeding from it lets the solver wander to contorted (or no) solutions.
REACHING = np.radians([0.0, 30.0, 0.0, 90.0, 0.0, 60.0, 0.0])


@dataclass
class Rig:
    """The arm welded at the world origin on a table top, a stand-in gripper at its flange."""

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    arm: ModelInstanceIndex
    context: Context

    @property
    def plant_context(self) -> Context:
        return self.plant.GetMyMutableContextFromRoot(self.context)

    def place(self, q: np.ndarray) -> None:
        self.plant.SetPositions(self.plant_context, self.arm, q)

    def pose(self, frame: str) -> RigidTransform:
        return self.plant.GetFrameByName(frame, self.arm).CalcPoseInWorld(self.plant_context)

    def point(self, frame: str, p: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
        return self.pose(frame).multiply(np.asarray(p, dtype=float))

    def distances(self) -> list[float]:
        """Signed distances of all unfiltered geometry pairs closer than 0.1 m."""
        return [pair.distance for pair in self.query().ComputeSignedDistancePairwiseClosestPoints(0.1)]

    def query(self) -> QueryObject:
        scene_graph_context = self.scene_graph.GetMyContextFromRoot(self.context)
        return self.scene_graph.get_query_output_port().Eval(scene_graph_context)


def _add_payload(plant: MultibodyPlant) -> None:
    """Weld the design payload at the flange: a 0.6 kg ball at its centre of mass inside a
    collision box the size of the open gripper."""
    instance = plant.AddModelInstance("payload")
    inertia = SpatialInertia.SolidSphereWithMass(ARM.design_payload_mass, 0.04)
    body = plant.AddRigidBody("payload", instance, inertia)
    centre = RigidTransform([0.0, 0.0, ARM.design_payload_offset])
    plant.WeldFrames(plant.GetFrameByName("flange"), body.body_frame(), centre)
    extent = ARM.design_payload_extent
    box_pose = RigidTransform([0.0, 0.0, extent[2] / 2 - ARM.design_payload_offset])
    plant.RegisterCollisionGeometry(body, box_pose, Box(*extent), "payload", CoulombFriction(0.5, 0.5))


def _build() -> Rig:
    """Arm on the table top at the origin, payload at the flange, PD targets at home."""
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="sap")
    plant, scene_graph = AddMultibodyPlant(config, builder)
    (arm,) = Parser(plant).AddModels(str(ARM_SDF_PATH))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm))
    _add_payload(plant)
    table = (RigidTransform([0.3, 0.0, -0.02]), Box(1.4, 1.2, 0.04))
    plant.RegisterCollisionGeometry(plant.world_body(), *table, "table", CoulombFriction(0.5, 0.5))
    plant.Finalize()
    home_state = builder.AddSystem(ConstantVectorSource(np.concatenate([HOME, np.zeros(7)])))
    builder.Connect(home_state.get_output_port(), plant.get_desired_state_input_port(arm))
    diagram = builder.Build()
    return Rig(diagram, plant, scene_graph, arm, diagram.CreateDefaultContext())


@pytest.fixture(scope="module")
def rig() -> Rig:
    return _build()


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(ARM.joint_lower, ARM.joint_upper)


def _within_limits(q: np.ndarray) -> bool:
    return bool(np.all(q >= ARM.joint_lower) and np.all(q <= ARM.joint_upper))


def test_committed_sdf_is_generated_from_spec():
    text = ARM_SDF_PATH.read_text()
    assert text == ARM.sdf(), "run `python -m s4g_drake.world.arm` to regenerate the SDF"
    assert "package://" not in text


def test_base_is_left_for_the_user_to_weld():
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(str(ARM_SDF_PATH))
    plant.Finalize()
    assert plant.GetBodyByName("base_link").is_floating_base_body()


def test_plant_carries_the_spec_limits_and_gains(rig: Rig):
    plant = rig.plant
    assert plant.num_positions() == 7
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(rig.arm)]
    assert [j.name() for j in joints if j.num_positions() == 1] == list(ARM.joint_names)
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), ARM.joint_lower)
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), ARM.joint_upper)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), ARM.velocity_limits)
    np.testing.assert_allclose(plant.GetAccelerationUpperLimits(), ARM.acceleration_limits)
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), ARM.effort_limits)
    actuators = [plant.get_joint_actuator(a) for a in plant.GetJointActuatorIndices(rig.arm)]
    np.testing.assert_allclose([a.get_controller_gains().p for a in actuators], ARM.kp)
    np.testing.assert_allclose([a.get_controller_gains().d for a in actuators], ARM.kd)
    assert 4.0 <= plant.CalcTotalMass(rig.plant_context, [rig.arm]) <= 5.0


def test_straight_up_kinematics(rig: Rig):
    rig.place(np.zeros(7))
    wrist = rig.point("link_6")
    np.testing.assert_allclose(wrist, [0.0, ARM.e2, ARM.wrist_center_height], atol=1e-12)
    np.testing.assert_allclose(rig.point("flange"), wrist + [0, 0, ARM.d6], atol=1e-12)
    tool = rig.point("tool_center")
    np.testing.assert_allclose(tool, wrist + [0, 0, ARM.d6 + ARM.d7], atol=1e-12)
    assert tool[2] == pytest.approx(ARM.d1 + ARM.d2 + ARM.d3 + ARM.d4 + ARM.d5 + ARM.d6 + ARM.d7)
    assert tool[2] == pytest.approx(ARM.reach)
    assert np.linalg.norm(tool) == pytest.approx(np.hypot(ARM.reach, ARM.e2))
    np.testing.assert_allclose(rig.pose("flange").rotation().col(2), [0, 0, 1], atol=1e-12)


def _joint_axes(rig: Rig) -> list[tuple[np.ndarray, np.ndarray]]:
    """(point, unit direction) in world of each joint's axis line, joint_1..joint_7."""
    axes = []
    for name in ARM.joint_names:
        joint = rig.plant.GetJointByName(name, rig.arm)
        pose = joint.frame_on_child().CalcPoseInWorld(rig.plant_context)
        axes.append((pose.translation(), pose.rotation().multiply(joint.revolute_axis())))
    return axes


def _meeting_point(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Where two axis lines meet, asserting that they do (DH a = 0) at a right angle (α = π/2)."""
    (p, u), (q, v) = a, b
    assert abs(u @ v) < 1e-9
    s, t = np.linalg.lstsq(np.stack([u, -v], axis=1), q - p, rcond=None)[0]
    assert np.linalg.norm(p + s * u - (q + t * v)) < 1e-9
    return p + s * u


@pytest.mark.parametrize("seed", range(4))
def test_axes_match_kinova_dh_table(rig: Rig, seed: int):
    """Frame-free DH check at random q. With every a_i = 0, |d_i| is the spacing along joint i's
    axis between where it meets the axes of joints i−1 and i+1 (the base origin for i = 1, the
    tool centre for i = 7). So shoulder to elbow is D2+D3 and, the forearm axis being e2 along
    the elbow axis from the upper arm's, elbow to wrist centre is hypot(D4+D5, e2)."""
    rig.place(_random_q(np.random.default_rng(seed)))
    axes = _joint_axes(rig)
    inner = [_meeting_point(axes[i], axes[i + 1]) for i in range(6)]
    meets = [np.zeros(3), *inner, rig.point("tool_center")]
    for i, (point, direction) in enumerate(axes):
        for end in (meets[i], meets[i + 1]):
            assert np.linalg.norm(np.cross(end - point, direction)) < 1e-9
    spacings = [np.linalg.norm(meets[i + 1] - meets[i]) for i in range(7)]
    dh_d = [ARM.d1, 0.0, ARM.d2 + ARM.d3, ARM.e2, ARM.d4 + ARM.d5, 0.0, ARM.d6 + ARM.d7]
    np.testing.assert_allclose(spacings, dh_d, atol=1e-9)
    shoulder, elbow, wrist = meets[1], meets[3], meets[5]
    assert np.linalg.norm(elbow - shoulder) == pytest.approx(ARM.d2 + ARM.d3)
    assert np.linalg.norm(wrist - elbow) == pytest.approx(np.hypot(ARM.d4 + ARM.d5, ARM.e2))


@pytest.mark.parametrize("q", [np.zeros(7), HOME], ids=["zero", "home"])
def test_no_collisions(rig: Rig, q: np.ndarray):
    """Links, payload and table keep 1 cm apart (the payload sits 1.5 cm past link_6, across the
    flange disc)."""
    assert _within_limits(q)
    rig.place(q)
    assert not rig.query().HasCollisions()
    assert min(rig.distances()) > 0.01


def _view_pyramid(samples: int = 20) -> np.ndarray:
    """Points filling the camera's lines of sight into the bin (apex to the wall-top opening)."""
    half = np.array(BIN_INNER) / 2
    u, v, t = np.meshgrid(
        np.linspace(-half[0], half[0], samples),
        np.linspace(-half[1], half[1], samples),
        np.linspace(0.0, 1.0, 2 * samples),
        indexing="ij",
    )
    opening = BIN_CENTER + np.stack([u, v, np.full_like(u, BIN_WALL_HEIGHT)], axis=-1)
    return (CAMERA + (opening - CAMERA) * t[..., None]).reshape(-1, 3)


def _arm_axis_points(rig: Rig) -> np.ndarray:
    """Points along the arm's axis from the shoulder to the flange, through the e2 jog."""
    joints = [rig.point(name) for name in ("link_2", "link_3", "link_4", "link_5", "link_6", "flange")]
    joints.insert(3, rig.point("link_4", (0.0, ARM.e2, 0.0)))
    return np.concatenate([np.linspace(a, b, 12) for a, b in zip(joints[:-1], joints[1:])])


def _payload_points(rig: Rig) -> np.ndarray:
    """Points filling the payload box in world."""
    x, y, z = (np.linspace(-e / 2, e / 2, 5) for e in ARM.design_payload_extent)
    z = z + ARM.design_payload_extent[2] / 2
    box = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1).reshape(-1, 3)
    return rig.pose("flange").multiply(box.T).T


def _clearance(points: np.ndarray, others: np.ndarray) -> float:
    return float(np.linalg.norm(points[:, None] - others[None], axis=-1).min())


def test_home_is_out_of_the_camera_view_of_the_bin(rig: Rig):
    rig.place(HOME)
    view = _view_pyramid()
    assert _clearance(_arm_axis_points(rig), view) > max(ARM.link_radii) + 0.02
    assert _clearance(_payload_points(rig), view) > 0.03
    assert np.hypot(*rig.point("tool_center")[:2]) < 0.1, "the hand waits above the base"
    approach = rig.pose("flange").rotation().col(2)
    assert approach[0] > 0.5 and approach[2] < -0.7, "the hand looks forward and down"


def _pregrasp(tilt: RotationMatrix) -> RigidTransform:
    """Flange pose 0.25 m back from the bin centre along its approach (flange +z): straight
    down, then tilted by ``tilt`` (in world)."""
    rotation = tilt.multiply(RotationMatrix.MakeXRotation(np.pi))
    return RigidTransform(rotation, BIN_CENTER - 0.25 * rotation.col(2))


@pytest.mark.parametrize(
    "target",
    [
        _pregrasp(RotationMatrix()),
        _pregrasp(RotationMatrix.MakeYRotation(-np.pi / 4)),
        _pregrasp(RotationMatrix.MakeXRotation(np.pi / 4)),
    ],
    ids=["top_down", "tilted_forward_45", "tilted_sideways_45"],
)
def test_ik_reaches_pregrasp(rig: Rig, target: RigidTransform):
    flange = rig.plant.GetFrameByName("flange", rig.arm)
    world = rig.plant.world_frame()
    ik = InverseKinematics(rig.plant, rig.plant_context)
    p = target.translation()
    ik.AddPositionConstraint(flange, np.zeros(3), world, p - 1e-4, p + 1e-4)
    ik.AddOrientationConstraint(flange, RotationMatrix(), world, target.rotation(), 1e-3)
    ik.AddMinimumDistanceLowerBoundConstraint(MIN_DISTANCE)
    ik.prog().AddQuadraticErrorCost(np.eye(7), REACHING, ik.q())
    result = Solve(ik.prog(), REACHING)
    assert result.is_success()
    q = result.GetSolution(ik.q())
    assert _within_limits(q)
    rig.place(q)
    reached = rig.pose("flange")
    assert np.linalg.norm(reached.translation() - p) < 1e-3
    assert reached.rotation().col(2) @ target.rotation().col(2) > np.cos(2e-3)
    assert min(rig.distances()) >= MIN_DISTANCE - 1e-6


def test_actuators_hold_the_payload_anywhere(rig: Rig):
    """Worst static gravity torques (payload on) fit the effort limits with 20 % to spare, and
    the PD stiffness alone holds them within 1°."""
    rng = np.random.default_rng(0)
    stretched = np.radians([[0, 90, 0, 0, 0, 0, 0], [0, 0, 90, 90, 0, 0, 0], [0, 0, 0, 0, 90, 90, 0]])
    worst = np.zeros(7)
    for q in list(stretched) + [_random_q(rng) for _ in range(500)]:
        rig.place(q)
        worst = np.maximum(worst, np.abs(rig.plant.CalcGravityGeneralizedForces(rig.plant_context)))
    assert np.all(worst < 0.8 * np.array(ARM.effort_limits))
    assert np.all(worst / np.array(ARM.kp) < np.radians(1.0))


def test_pd_actuators_hold_home_under_gravity():
    rig = _build()
    rig.place(HOME)
    Simulator(rig.diagram, rig.context).AdvanceTo(1.0)
    assert np.max(np.abs(rig.plant.GetPositions(rig.plant_context, rig.arm) - HOME)) < np.radians(1.0)
    assert np.max(np.abs(rig.plant.GetVelocities(rig.plant_context, rig.arm))) < 1e-2
