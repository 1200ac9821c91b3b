"""The gripper contact model that labels grasps (paper, Section 4.1 and 4.3).

normals → antipodal pairs → candidate poses → scores (antipodal, occupancy,
collision, robustness), with :func:`sample_grasps` running the whole chain.
"""

from s4g_drake.contact.candidates import Candidates, grasp_candidates
from s4g_drake.contact.evaluate import GraspEvaluator, GraspScores, SampledGrasps, complete_scene_judge, sample_grasps
from s4g_drake.contact.normals import estimate_normals, smooth_normals
from s4g_drake.contact.pairs import ContactPairs, antipodal_pairs, antipodal_score

__all__ = [
    "Candidates",
    "ContactPairs",
    "GraspEvaluator",
    "GraspScores",
    "antipodal_pairs",
    "antipodal_score",
    "complete_scene_judge",
    "estimate_normals",
    "grasp_candidates",
    "SampledGrasps",
    "sample_grasps",
    "smooth_normals",
]
