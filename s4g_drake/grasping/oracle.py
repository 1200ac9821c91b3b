"""LabelOracle: the contact model's labels on the complete scene, proposed as a grasp method.

The network is trained to regress exactly these grasps (s4g_drake.contact.labels: each object's cached grasps
moved to its pose and kept where their robust score on the complete scene is > 0). Proposing them
directly gives the execution stack (selection, IK, the simulated grip) a perfect detector, so a
clearing trial with `--method oracle` measures the ceiling S4G can reach in this workcell, and the gap
between it and S4G is the detector's. It reads what no robot has, the objects and their true poses:
the clearing diagram passes them to `observe` before each proposal (GraspPerception's `body_poses`
input, wired when a proposer has `needs_scene`). Held-out evaluation (Table 1) has no use for it.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from s4g_drake.contact import complete_scene_judge
from s4g_drake.contact.evaluate import MAX_OCCUPANCY
from s4g_drake.contact.labels import ObjectGrasps, analyse_scene, object_grasps
from s4g_drake.grasping.proposer import DetectionTiming, DetectorError, check_cloud
from s4g_drake.world.cloud_ops import VOXEL, crop, voxel_indices
from s4g_drake.world.config import TABLE_TOP_Z, WorkcellConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_cloud import COMPLETE_SPACING, sample_complete_cloud


@dataclass
class LabelOracle:
    """The complete-scene labels as proposals (see the module docstring).

    With `robust` (the default) the grasps are the labels, scored by the robustness minimum; without it, every
    cached grasp the contact model accepts at its own pose on the complete scene (Table 1's judge: s_a·s_o·s_c
    > 0 on one object), a far larger set in clutter, where a neighbour within 5 mm of a finger rules a label out.

    `config` is the workcell (its bin, table and walls are part of the complete scene). A grasp's quality
    is its score (robust or plain) over the score's ceiling (s_a ≤ 1 times s_o ≤ MAX_OCCUPANCY), in (0, 1] like the
    network's; `min_quality` 0 keeps every viable grasp, and Algorithm 1's draw (p ∝ exp(5 s)) favours the
    robust ones. `seed` and the observed poses draw the complete cloud's sample points, so the same scene gets
    the same labels however many proposals came before it (a round rerun alone repeats its report).
    """

    config: WorkcellConfig
    seed: int = 0
    robust: bool = True
    min_quality: float = 0.0
    needs_scene: bool = True
    timing: DetectionTiming = field(default_factory=DetectionTiming)
    _objects: tuple[ObjectModel, ...] = field(default=(), init=False, repr=False)
    _poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)), init=False, repr=False)
    _caches: dict[str, ObjectGrasps] = field(default_factory=dict, init=False, repr=False)

    def observe(self, objects: Sequence[ObjectModel], poses: np.ndarray) -> None:
        """The scene the next `propose` labels: the objects and their world poses (n, 4, 4)."""
        poses = np.asarray(poses, float).reshape(-1, 4, 4)
        if len(poses) != len(objects):
            raise DetectorError(f"oracle: {len(objects)} objects but {len(poses)} poses")
        self._objects, self._poses = tuple(objects), poses

    def propose(self, points_world: np.ndarray, camera_position: np.ndarray, workspace) -> tuple[GraspArray, np.ndarray]:
        """The viable grasps of the objects inside `workspace` (world frame), and the viewed cloud cropped to
        it on the labels' voxel grid (what Algorithm 1's collision and friction-cone tests read).

        Objects whose origin lies outside `workspace` (those already in the drop-off bin, say) are
        obstacles only: a detector sees the workspace alone, and their grasps would take Algorithm 1's
        bounded checks (`selection.MAX_CHECKS`) from the objects still to pick."""
        if not self._objects:
            raise DetectorError("oracle: no scene observed; it runs inside a clearing trial, which passes the true poses")
        start = time.perf_counter()
        caches = [self._cache(o) for o in self._objects]
        cloud = sample_complete_cloud(self._objects, self._poses, self.config, self._scene_rng(), spacing=COMPLETE_SPACING)
        prepared = time.perf_counter()
        inside = None if workspace is None else _inside(self._poses, workspace)
        scene = analyse_scene(self._poses, caches, complete_scene_judge(cloud.points, cloud.normals, cloud.ids), ground_z=TABLE_TOP_Z,
                              robust=self.robust, include=inside)
        done = time.perf_counter()
        self.timing = DetectionTiming(preprocessing=1000 * (prepared - start), forward=1000 * (done - prepared))
        points = check_cloud(points_world)
        if workspace is not None:
            points = points[crop(points, np.asarray(workspace[0]), np.asarray(workspace[1]))]
        grasps = GraspArray(scene.grasps.poses, scene.grasps.scores / MAX_OCCUPANCY, scene.grasps.widths)
        return grasps, points[voxel_indices(points, VOXEL)]

    def _scene_rng(self) -> np.random.Generator:
        """A generator keyed by `seed` and the observed poses' bytes: one draw per scene state."""
        return np.random.default_rng([self.seed, zlib.crc32(np.ascontiguousarray(self._poses).tobytes())])

    def _cache(self, obj: ObjectModel) -> ObjectGrasps:
        if obj.name not in self._caches:
            self._caches[obj.name] = object_grasps(obj)
        return self._caches[obj.name]


def _inside(poses: np.ndarray, workspace) -> np.ndarray:
    """Mask of the poses (n, 4, 4) whose origin lies in the box `workspace` (lo, hi)."""
    mask = np.zeros(len(poses), bool)
    mask[crop(poses[:, :3, 3], np.asarray(workspace[0]), np.asarray(workspace[1]))] = True
    return mask
