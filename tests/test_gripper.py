"""The gripper: one geometry definition, its generated model, force-limited closing."""

import numpy as np
import pytest
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    ProximityProperties,
    Role,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from s4g_drake.world.gripper import GRIPPER, GRIPPER_SDF_PATH, GripperGeometry, named_gripper


def test_reference_dimensions():
    assert GRIPPER.max_opening == pytest.approx(0.085)
    centres, half = GRIPPER.finger_boxes()
    inner = np.abs(centres[:, 1]) - half[:, 1]
    outer = np.abs(centres[:, 1]) + half[:, 1]
    np.testing.assert_allclose(inner, 0.0425)
    np.testing.assert_allclose(outer, 0.0655)
    centre, half = GRIPPER.closing_region()
    np.testing.assert_allclose(centre - half, [0.0, -0.0425, -0.012])
    np.testing.assert_allclose(centre + half, [0.09, 0.0425, 0.012])
    centre, half = GRIPPER.palm_box()
    assert centre[0] + half[0] == pytest.approx(0.0) and centre[0] - half[0] == pytest.approx(-0.08)


def test_the_s4g_papers_hand_is_a_named_configuration():
    paper = named_gripper("s4g")
    assert paper.max_opening == pytest.approx(0.068) and paper.finger_width == GRIPPER.finger_width
    np.testing.assert_allclose(paper.pregrasp_opening([0.01, 0.05]), 0.068)
    with pytest.raises(ValueError, match="household, s4g"):
        named_gripper("robotiq")


def test_the_pregrasp_opening_is_the_width_plus_the_margin_within_the_stroke():
    np.testing.assert_allclose(GRIPPER.pregrasp_opening([0.0, 0.03, 0.07, 0.085]), [0.02, 0.05, 0.085, 0.085])
    GRIPPER.check_widths(np.array([0.0, 0.085]))
    with pytest.raises(ValueError, match="outside the hand's range"):
        GRIPPER.check_widths(np.array([0.03, 0.09]), "grasps.json")


@pytest.mark.parametrize("kwargs, message", [
    ({"finger_width": 0.07}, "must be > 0 and narrower than the outer width"),
    ({"half_outer_width": -0.01}, "must be > 0"),
    ({"pad_thickness": 0.03}, "pad_thickness"),
    ({"finger_length": 0.0}, "finger length"),
    ({"pregrasp_margin": 0.05}, "pregrasp_margin"),
])
def test_inconsistent_geometry_is_rejected(kwargs, message):
    with pytest.raises(ValueError, match=f"GripperGeometry.*{message}"):
        GripperGeometry(**kwargs)


def test_committed_model_is_generated_from_the_geometry():
    assert GRIPPER_SDF_PATH.read_text() == GRIPPER.sdf()


def test_opening_outside_range_is_rejected():
    with pytest.raises(ValueError, match="outside"):
        GRIPPER.finger_boxes(0.1)


def _welded_gripper(with_block: float | None):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="sap"), builder)
    (gripper,) = Parser(plant).AddModels(str(GRIPPER_SDF_PATH))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("palm", gripper))
    if with_block is not None:
        X = RigidTransform([0.06, 0.0, 0.0])
        plant.RegisterCollisionGeometry(plant.world_body(), X, Box(0.04, with_block, 0.04), "block", _friction())
    plant.Finalize()
    return builder.Build(), plant, scene_graph, gripper


def _friction() -> ProximityProperties:
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.8, 0.8), properties=props)
    AddCompliantHydroelasticProperties(resolution_hint=0.01, hydroelastic_modulus=5e6, properties=props)
    return props


def test_pad_faces_in_the_model_match_the_geometry():
    diagram, plant, scene_graph, gripper = _welded_gripper(None)
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    q = 0.021
    plant.SetPositions(plant_context, gripper, [q, q])
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    faces = []
    for gid in inspector.GetAllGeometryIds(Role.kProximity):
        name = inspector.GetName(gid)
        if name.endswith("_pad_collision"):
            shape, X_WG = inspector.GetShape(gid), query.GetPoseInWorld(gid)
            faces.append(abs(X_WG.translation()[1]) - shape.depth() / 2)
    np.testing.assert_allclose(sorted(faces), [q, q], atol=1e-9)


def test_closing_on_a_block_stops_at_its_faces_with_the_force_limit():
    width = 0.04
    diagram, plant, _, gripper = _welded_gripper(width)
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetPositions(plant_context, gripper, [0.034, 0.034])
    plant.get_desired_state_input_port(gripper).FixValue(plant_context, [0.0, 0.0, 0.0, 0.0])
    Simulator(diagram, context).AdvanceTo(1.0)
    q = plant.GetPositions(plant_context, gripper)
    np.testing.assert_allclose(q, width / 2, atol=1.5e-3)
    actuation = plant.get_net_actuation_output_port(gripper).Eval(plant_context)
    np.testing.assert_allclose(np.abs(actuation), GRIPPER.grip_force, rtol=0.02)


def test_closing_on_nothing_closes_fully():
    diagram, plant, _, gripper = _welded_gripper(None)
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetPositions(plant_context, gripper, [0.034, 0.034])
    plant.get_desired_state_input_port(gripper).FixValue(plant_context, [0.0, 0.0, 0.0, 0.0])
    Simulator(diagram, context).AdvanceTo(1.0)
    np.testing.assert_allclose(plant.GetPositions(plant_context, gripper), 0.0, atol=1e-3)


def test_a_plate_pinched_near_its_edge_hangs_on_the_pads_without_pivoting():
    """The compliant pads give a contact patch with torsional friction; rigid pads met a rigid plate
    in one point per pad, about which the pinched plate swung down and slid out."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.006, discrete_contact_approximation="sap"), builder)
    (gripper,) = Parser(plant).AddModels(str(GRIPPER_SDF_PATH))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("palm", gripper))
    thickness, size, mass = 0.004, 0.12, 0.3
    plate = plant.AddRigidBody("plate", plant.AddModelInstance("plate"), SpatialInertia.SolidBoxWithMass(mass, size, thickness, size))
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
    AddRigidHydroelasticProperties(properties=props)
    plant.RegisterCollisionGeometry(plate, RigidTransform(), Box(size, thickness, size), "plate", props)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    start = RigidTransform([GRIPPER.finger_length - 0.015 + size / 2, 0.0, 0.0])  # 15 mm of plate between the pads
    plant.SetFreeBodyPose(plant_context, plate, start)
    plant.SetPositions(plant_context, gripper, [thickness / 2 + 0.001] * 2)
    plant.get_desired_state_input_port(gripper).FixValue(plant_context, [0.0, 0.0, 0.0, 0.0])
    Simulator(diagram, context).AdvanceTo(1.5)
    X = plant.EvalBodyPoseInWorld(plant_context, plate)
    tilt = np.degrees(RotationMatrix(start.rotation().inverse() @ X.rotation()).ToAngleAxis().angle())
    assert tilt < 5.0
    assert np.linalg.norm(X.translation() - start.translation()) < 0.005


def test_coupled_fingers_centre_an_off_centre_object_and_stay_symmetric():
    """The right finger mimics the left, as a parallel-jaw linkage does: closing on a free box 12 mm off
    the centre line pushes it onto the centre line, and the fingers stay equal while they squeeze."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.006, discrete_contact_approximation="sap"), builder)
    (gripper,) = Parser(plant).AddModels(str(GRIPPER_SDF_PATH))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("palm", gripper))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    width = 0.03
    box = plant.AddRigidBody("box", plant.AddModelInstance("box"), SpatialInertia.SolidBoxWithMass(0.2, 0.04, width, 0.04))
    plant.RegisterCollisionGeometry(box, RigidTransform(), Box(0.04, width, 0.04), "box", _friction())
    plant.Finalize()
    assert plant.num_constraints() == 1
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetFreeBodyPose(plant_context, box, RigidTransform([0.05, 0.012, 0.0]))
    plant.SetPositions(plant_context, gripper, [0.034, 0.034])
    plant.get_desired_state_input_port(gripper).FixValue(plant_context, [0.0, 0.0, 0.0, 0.0])
    Simulator(diagram, context).AdvanceTo(1.5)
    left, right = plant.GetPositions(plant_context, gripper)
    assert left == pytest.approx(right, abs=5e-4)
    assert left + right == pytest.approx(width, abs=2e-3)
    assert abs(plant.EvalBodyPoseInWorld(plant_context, box).translation()[1]) < 2e-3
