"""GraspPerception: a point cloud in, a proposer's ranked grasps out, computed only on request.

The proposer (S4G's detector or a baseline, see s4g_drake.grasping.methods) runs inside an unrestricted update
when the `request` input carries a new id, not at every step: evaluating the cloud input renders the
camera, and the network is the expensive part of an attempt. The result is held in state and read by
the `proposal` output until the next request.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.perception import PointCloud
from pydrake.systems.framework import Context, InputPort, LeafSystem, OutputPort, State

from s4g_drake.world.cloud_ops import workspace_box
from s4g_drake.world.config import BinConfig
from s4g_drake.world.grasp import GraspArray

POLL_PERIOD = 0.02


@dataclass(frozen=True, eq=False)
class Proposal:
    """One perception result: the ranked grasps, the cloud they came from and the camera position it was
    seen from, and what they cost (ms)."""

    request_id: int = -1
    grasps: GraspArray = field(default_factory=lambda: GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)))
    cloud: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    processing_ms: float = 0.0
    inference_ms: float = 0.0
    error: str = ""
    viewpoint: np.ndarray | None = None


def finite_points(cloud: PointCloud) -> np.ndarray:
    """(N, 3) world points of a Drake PointCloud without the invalid (non-finite) pixels."""
    xyz = cloud.xyzs().T
    return xyz[np.isfinite(xyz).all(axis=1)].astype(np.float64)


class GraspPerception(LeafSystem):
    """point_cloud (PointCloud), camera_pose (RigidTransform), request (1) → proposal (Proposal).

    Request ids start at 1 (0, the planner's initial value, asks for nothing). A proposer error (a bad cloud, say) gives an empty Proposal whose `error` says why, so the planner
    can count a failure instead of the simulation dying.

    A proposer with `needs_scene` (s4g_drake.grasping.oracle.LabelOracle) also reads the true scene: give
    `scene_objects` (the ObjectModels) and `object_bodies` (their bodies' indices in the plant), and a
    fourth input, `body_poses` (the plant's body poses), is declared; the objects' poses go to
    `proposer.observe` before each proposal. The inputs carry bound C++ types, which pydrake checks itself.
    """

    def __init__(self, proposer, bin_config: BinConfig, scene_objects: Sequence | None = None,
                 object_bodies: Sequence[int] | None = None):
        super().__init__()
        self.proposer = proposer
        self.workspace = workspace_box(bin_config)
        self._scene = None
        if getattr(proposer, "needs_scene", False):
            if scene_objects is None or object_bodies is None or len(scene_objects) != len(object_bodies):
                raise ValueError("this proposer reads the true scene: give GraspPerception scene_objects and as many object_bodies")
            self._scene = (tuple(scene_objects), [int(b) for b in object_bodies])
        self.DeclareAbstractInputPort("point_cloud", AbstractValue.Make(PointCloud()))
        self.DeclareAbstractInputPort("camera_pose", AbstractValue.Make(RigidTransform()))
        self.DeclareVectorInputPort("request", 1)
        if self.reads_scene:
            self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._state = self.DeclareAbstractState(AbstractValue.Make(Proposal()))
        self.DeclareStateOutputPort("proposal", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(POLL_PERIOD, 0.0, self._update)

    @property
    def reads_scene(self) -> bool:
        """Whether the proposer reads the true scene, through the `body_poses` input."""
        return self._scene is not None

    def get_point_cloud_input_port(self) -> InputPort:
        return self.GetInputPort("point_cloud")

    def get_camera_pose_input_port(self) -> InputPort:
        return self.GetInputPort("camera_pose")

    def get_request_input_port(self) -> InputPort:
        return self.GetInputPort("request")

    def get_body_poses_input_port(self) -> InputPort:
        """The plant's body poses; declared only when the system `reads_scene`."""
        return self.GetInputPort("body_poses")

    def get_proposal_output_port(self) -> OutputPort:
        return self.GetOutputPort("proposal")

    def _update(self, context: Context, state: State) -> None:
        request = int(self.get_request_input_port().Eval(context)[0])
        if request <= 0 or request == context.get_abstract_state(self._state).get_value().request_id:
            return
        state.get_mutable_abstract_state(self._state).set_value(self.propose(context, request))

    def propose(self, context: Context, request: int) -> Proposal:
        """Run the proposer on the current cloud (also usable directly, outside a simulation)."""
        start = time.perf_counter()
        points = finite_points(self.get_point_cloud_input_port().Eval(context))
        camera = self.get_camera_pose_input_port().Eval(context).translation()
        convert_ms = 1000 * (time.perf_counter() - start)
        try:
            if self.reads_scene:
                objects, bodies = self._scene
                poses = self.get_body_poses_input_port().Eval(context)
                self.proposer.observe(objects, np.array([poses[b].GetAsMatrix4() for b in bodies]).reshape(-1, 4, 4))
            grasps, cloud = self.proposer.propose(points, camera, self.workspace)
        except ValueError as error:
            return Proposal(request, error=str(error))
        timing = self.proposer.timing
        return Proposal(request, grasps, cloud, convert_ms + timing.preprocessing, timing.forward, viewpoint=camera)
