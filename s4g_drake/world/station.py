"""Builds the workcell diagram: plant, scene graph, VTK renderer, noisy depth camera, Meshcat.

One plain builder function, `build_station`, returns a `Station` holding the
diagram and handles to its parts. Its exported ports:

* `depth_image` (ImageDepth32F): the RgbdSensor's noiseless depth;
* `noisy_depth_image` (ImageDepth32F): after the DepthNoise system;
* `label_image` (ImageLabel16I): per-pixel render labels (body indices);
* `point_cloud` (PointCloud): the noisy depth back-projected in the world frame;
* `camera_pose` (RigidTransform): X_WC of the camera.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from pydrake.geometry import MakeRenderEngineVtk, Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, RenderEngineVtkParams, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.perception import BaseField, DepthImageToPointCloud
import numpy as np
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.sensors import RgbdSensor

from s4g_drake.world.arm import ARM, ARM_SDF_PATH
from s4g_drake.world.camera import RENDERER_NAME, apply_depth_noise, cloud_camera_info, color_camera, depth_camera, depth_to_points
from s4g_drake.world.config import CameraConfig, CameraIntrinsics, WorkcellConfig
from s4g_drake.world.depth_noise import DepthNoise
from s4g_drake.world.gripper import GRIPPER, GRIPPER_SDF_PATH
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_record import BIN_ID, OTHER_ID, TABLE_ID
from s4g_drake.world.workcell import add_workcell, camera_pose

OBJECT_BODY = "body"


@dataclass
class RobotInstances:
    arm: ModelInstanceIndex
    gripper: ModelInstanceIndex


@dataclass
class Station:
    """A built workcell diagram and handles to the parts callers need."""

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    camera: RgbdSensor
    noise: DepthNoise
    objects: list[ObjectModel]
    object_instances: list[ModelInstanceIndex]
    workcell_instances: dict[str, ModelInstanceIndex]
    robot: RobotInstances | None = None
    visualizer: MeshcatVisualizer | None = None
    X_WC: RigidTransform = field(default_factory=RigidTransform)


def object_model_name(index: int, obj: ObjectModel) -> str:
    """Unique model-instance name of the index-th object of a scene."""
    return f"object_{index:02d}_{obj.name}"


@dataclass
class StationParts:
    """What `add_station` put into a builder; `build_station` turns it into a `Station`."""

    plant: MultibodyPlant
    scene_graph: SceneGraph
    camera: RgbdSensor
    noise: DepthNoise
    to_cloud: DepthImageToPointCloud
    instances: list[ModelInstanceIndex]
    workcell_instances: dict[str, ModelInstanceIndex]
    robot: RobotInstances | None
    visualizer: MeshcatVisualizer | None


def add_station(
    builder: DiagramBuilder,
    config: WorkcellConfig,
    objects: Sequence[ObjectModel] = (),
    *,
    with_robot: bool = False,
    hold_robot: bool = True,
    noise_sigma: float | None = None,
    noise_seed: int = 0,
    meshcat: Meshcat | None = None,
    meshcat_prefix: str = "workcell",
) -> StationParts:
    """Add the workcell's plant, camera chain and (optionally) Meshcat to `builder`.

    With `with_robot` and `hold_robot`, constant sources hold the arm at home and the gripper open;
    with `hold_robot=False` the caller must connect both desired-state ports (SAP needs them). The depth
    noise is keyed on (`noise_seed`, simulated time) (DepthNoise).
    """
    plant_config = MultibodyPlantConfig(
        time_step=config.settle.time_step, discrete_contact_approximation="sap", contact_model="hydroelastic_with_fallback"
    )
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    workcell_instances = add_workcell(plant, config)
    parser = Parser(plant)
    instances = [parser.AddModelsFromString(obj.sdf(object_model_name(i, obj)), "sdf")[0] for i, obj in enumerate(objects)]
    robot = add_robot(plant, config) if with_robot else None
    plant.Finalize()
    if robot is not None:
        if hold_robot:
            _hold_robot(builder, plant, robot)
        plant.SetDefaultPositions(robot.arm, ARM.home)
        plant.SetDefaultPositions(robot.gripper, [GRIPPER.max_opening / 2] * 2)
    sigma = config.camera.noise_sigma if noise_sigma is None else noise_sigma
    camera, noise, to_cloud = _add_camera(builder, plant, scene_graph, config, DepthNoise(sigma, noise_seed))
    visualizer = None
    if meshcat is not None:
        params = MeshcatVisualizerParams(role=Role.kIllustration, prefix=meshcat_prefix)
        visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    return StationParts(plant, scene_graph, camera, noise, to_cloud, instances, workcell_instances, robot, visualizer)


def build_station(
    config: WorkcellConfig,
    objects: Sequence[ObjectModel] = (),
    *,
    with_robot: bool = False,
    noise_sigma: float | None = None,
    noise_seed: int = 0,
    meshcat: Meshcat | None = None,
    meshcat_prefix: str = "workcell",
) -> Station:
    """Build the workcell diagram with free-floating `objects` (posed later in the context).

    `noise_sigma` overrides the config's camera noise. With `with_robot`, the
    arm (welded at `arm_base_xyz`) and the gripper (welded to its flange) hold
    the arm's home pose and an open gripper through their PD actuators. With
    `meshcat`, a visualizer draws the models under /drake/`meshcat_prefix`.
    """
    builder = DiagramBuilder()
    parts = add_station(builder, config, objects, with_robot=with_robot, noise_sigma=noise_sigma, noise_seed=noise_seed, meshcat=meshcat,
                        meshcat_prefix=meshcat_prefix)
    diagram = builder.Build()
    diagram.set_name("s4g_workcell")
    return Station(
        diagram, parts.plant, parts.scene_graph, parts.camera, parts.noise, list(objects), parts.instances,
        parts.workcell_instances, parts.robot, parts.visualizer, camera_pose(config.camera),
    )


def _add_camera(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph: SceneGraph, config: WorkcellConfig, noise: DepthNoise) -> tuple[RgbdSensor, DepthNoise, DepthImageToPointCloud]:
    """RgbdSensor (VTK) → DepthNoise → DepthImageToPointCloud, with the camera's ports exported."""
    scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))
    world_id = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
    camera = builder.AddNamedSystem(
        "camera", RgbdSensor(world_id, camera_pose(config.camera), color_camera(config.camera), depth_camera(config.camera))
    )
    builder.Connect(scene_graph.get_query_output_port(), camera.query_object_input_port())
    builder.AddNamedSystem("depth_noise", noise)
    builder.Connect(camera.depth_image_32F_output_port(), noise.get_depth_image_input_port())
    to_cloud = builder.AddNamedSystem(
        "depth_to_cloud", DepthImageToPointCloud(cloud_camera_info(config.camera.intrinsics), fields=BaseField.kXYZs)
    )
    builder.Connect(noise.get_noisy_depth_image_output_port(), to_cloud.depth_image_input_port())
    builder.Connect(camera.body_pose_in_world_output_port(), to_cloud.camera_pose_input_port())
    builder.ExportOutput(camera.depth_image_32F_output_port(), "depth_image")
    builder.ExportOutput(noise.get_noisy_depth_image_output_port(), "noisy_depth_image")
    builder.ExportOutput(camera.label_image_output_port(), "label_image")
    builder.ExportOutput(to_cloud.point_cloud_output_port(), "point_cloud")
    builder.ExportOutput(camera.body_pose_in_world_output_port(), "camera_pose")
    return camera, noise, to_cloud


def add_robot(plant: MultibodyPlant, config: WorkcellConfig) -> RobotInstances:
    """Weld the arm to the table and the gripper's mount to the arm's flange."""
    parser = Parser(plant)
    (arm,) = parser.AddModels(str(ARM_SDF_PATH))
    (gripper,) = parser.AddModels(str(GRIPPER_SDF_PATH))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm), RigidTransform(config.arm_base_xyz))
    plant.WeldFrames(plant.GetFrameByName("flange", arm), plant.GetFrameByName("mount", gripper), RigidTransform())
    return RobotInstances(arm, gripper)


def _hold_robot(builder: DiagramBuilder, plant: MultibodyPlant, robot: RobotInstances) -> None:
    """Drive the PD actuators to the home pose with the gripper open."""
    arm_state = [*ARM.home, *([0.0] * len(ARM.home))]
    half_open = GRIPPER.max_opening / 2
    gripper_state = [half_open, half_open, 0.0, 0.0]
    for instance, state in ((robot.arm, arm_state), (robot.gripper, gripper_state)):
        source = builder.AddSystem(ConstantVectorSource(state))
        builder.Connect(source.get_output_port(), plant.get_desired_state_input_port(instance))


@dataclass
class View:
    """One camera frame: clean and noisy depth, and the noisy cloud with per-point ids."""

    depth: np.ndarray
    noisy_depth: np.ndarray
    points: np.ndarray
    ids: np.ndarray
    X_WC: np.ndarray


def capture_view(station: Station, context: Context, intrinsics: CameraIntrinsics) -> View:
    """Read the station camera's ports at the context's state: the head camera's view.

    Point ids come from the label image: the object's index in the scene,
    TABLE_ID, BIN_ID, or OTHER_ID for anything else.
    """
    diagram = station.diagram
    depth = diagram.GetOutputPort("depth_image").Eval(context).data[:, :, 0].copy()
    noisy = diagram.GetOutputPort("noisy_depth_image").Eval(context).data[:, :, 0].copy()
    labels = diagram.GetOutputPort("label_image").Eval(context).data[:, :, 0]
    X_WC = diagram.GetOutputPort("camera_pose").Eval(context)
    return _view(station, depth, noisy, labels, X_WC, intrinsics)


def render_view(station: Station, context: Context, camera: CameraConfig, X_WC: RigidTransform, rng: np.random.Generator) -> View:
    """Render the scene from any camera pose (extra views), with the camera's depth noise."""
    query = station.scene_graph.get_query_output_port().Eval(station.scene_graph.GetMyContextFromRoot(context))
    world = station.scene_graph.model_inspector().world_frame_id()
    depth = query.RenderDepthImage(depth_camera(camera), world, X_WC).data[:, :, 0].copy()
    labels = query.RenderLabelImage(color_camera(camera), world, X_WC).data[:, :, 0]
    noisy = apply_depth_noise(depth, station.noise.sigma, rng)
    return _view(station, depth, noisy, labels, X_WC, camera.intrinsics)


def _view(station: Station, depth, noisy, labels, X_WC: RigidTransform, intrinsics: CameraIntrinsics) -> View:
    points, pixels = depth_to_points(noisy, intrinsics, X_WC)
    ids = _point_ids(station, labels.ravel()[pixels])
    return View(depth, noisy, points.astype(np.float32), ids, X_WC.GetAsMatrix4())


def _point_ids(station: Station, labels: np.ndarray) -> np.ndarray:
    """Map render labels (body indices) to scene point ids."""
    plant = station.plant
    lut = np.full(plant.num_bodies(), OTHER_ID, np.int32)
    for name, ident in (("table", TABLE_ID), ("bin", BIN_ID)):
        lut[int(plant.GetBodyByName("base", station.workcell_instances[name]).index())] = ident
    for k, instance in enumerate(station.object_instances):
        lut[int(plant.GetBodyByName(OBJECT_BODY, instance).index())] = k
    labels = labels.astype(np.int64)
    valid = (labels >= 0) & (labels < len(lut))
    return np.where(valid, lut[np.where(valid, labels, 0)], OTHER_ID).astype(np.int32)
