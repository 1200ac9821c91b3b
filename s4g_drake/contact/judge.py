"""The complete-scene judge: the contact model run on the scene's complete cloud, the ground truth Table 1
and the trials score a method's grasps against (paper, Section 6.1).

Kept out of `s4g_drake.contact`'s namespace: it samples the simulated workcell's cloud, which a detector on
a user's cloud never needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from s4g_drake.contact.evaluate import GraspEvaluator, complete_scene_judge
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_cloud import COMPLETE_SPACING, sample_complete_cloud


@dataclass(frozen=True, eq=False)
class Judgement:
    """Per judged grasp: antipodal score (0 if colliding or not on one object), collision-free flag, and
    the antipodal score on one object without the collision mask."""

    antipodal: np.ndarray
    collision_free: np.ndarray
    unmasked: np.ndarray


def scene_judge(objects: Sequence[ObjectModel], poses: np.ndarray, config: WorkcellConfig,
                seed: int | np.random.Generator) -> GraspEvaluator:
    """The complete-scene judge of objects at poses (N, 4, 4) in the workcell, its cloud drawn from `seed` (a
    seed, or a generator that goes on drawing)."""
    cloud = sample_complete_cloud(objects, poses, config, np.random.default_rng(seed), spacing=COMPLETE_SPACING)
    return complete_scene_judge(cloud.points, cloud.normals, cloud.ids)


def judge_grasps(judge: GraspEvaluator, grasps: GraspArray) -> Judgement:
    """The Table 1 figures of each grasp against the complete scene."""
    if len(grasps) == 0:
        return Judgement(np.zeros(0), np.zeros(0, bool), np.zeros(0))
    scores = judge.evaluate(grasps.poses, grasps.widths)
    one_object = scores.object_id >= 0
    return Judgement(np.where(scores.collision_free, scores.antipodal, 0.0), ~scores.collided,
                     np.where(one_object, scores.antipodal, 0.0))
