"""ReplayRecorder: the plant's moving bodies sampled into a trial's Replay at its frame rate."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.geometry import Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import Context, InputPort, LeafSystem

from s4g_drake.world.replay import Replay


def moving_body_paths(plant: MultibodyPlant, scene_graph: SceneGraph, prefix: str) -> dict[int, str]:
    """{body index: Meshcat path} of the bodies with illustration geometry that are not welded to the
    world, at the paths a MeshcatVisualizer with `prefix` draws their frames (the frame's name, its
    "::" as "/", under /drake/`prefix`)."""
    inspector = scene_graph.model_inspector()
    fixed = {int(body.index()) for body in plant.GetBodiesWeldedTo(plant.world_body())}
    paths = {}
    for index in range(plant.num_bodies()):
        frame = plant.GetBodyFrameIdIfExists(BodyIndex(index))
        if index in fixed or frame is None or inspector.NumGeometriesForFrameWithRole(frame, Role.kIllustration) == 0:
            continue
        paths[index] = f"/drake/{prefix}/{inspector.GetName(frame).replace('::', '/')}"
    return paths


class ReplayRecorder(LeafSystem):
    """body_poses (the plant's) → `replay`, at its frame rate, for the bodies of `moving_body_paths`.

    Bodies welded to the world are left out: the visualizer's scene holds them where they stay. The input
    carries a bound C++ type, which pydrake checks itself.
    """

    def __init__(self, plant: MultibodyPlant, scene_graph: SceneGraph, replay: Replay, prefix: str):
        super().__init__()
        self._replay = replay
        self._paths = moving_body_paths(plant, scene_graph, prefix)
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclarePeriodicPublishEvent(1.0 / replay.fps, 0.0, self._record)

    def get_body_poses_input_port(self) -> InputPort:
        return self.GetInputPort("body_poses")

    def _record(self, context: Context) -> None:
        poses = self.get_body_poses_input_port().Eval(context)
        for index, path in self._paths.items():
            self._replay.record_pose(path, context.get_time(), poses[index])
