"""Plug your own grasp proposer into the clearing diagram and run one round.

    .venv/bin/python examples/clear_with_your_proposer.py [--objects 5] [--seed 0]

A proposer is any object with `min_quality`, a `timing` (DetectionTiming) and
`propose(points_world, camera_position, workspace) -> (GraspArray, cloud)`; the diagram's
perception system calls it on the noisy camera cloud whenever the planner asks for a detection.
This one wraps the antipodal baseline and keeps only near-vertical grasps.
"""

import argparse

import numpy as np
from pydrake.systems.analysis import Simulator

from s4g_drake.clearing.diagram import build_clearing_diagram, dropoff_configurations
from s4g_drake.grasping.baselines import AntipodalSampler
from s4g_drake.motion.reachability import ReachabilityChecker
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library
from s4g_drake.world.scenes import synthesize_scene


class TopDownOnly:
    """The antipodal sampler's grasps whose approach is within 30° of straight down."""

    def __init__(self):
        self.inner = AntipodalSampler(seed=0)
        self.min_quality, self.timing = self.inner.min_quality, self.inner.timing

    def propose(self, points_world, camera_position, workspace):
        grasps, cloud = self.inner.propose(points_world, camera_position, workspace)
        down = grasps.poses[:, 2, 0] < -np.cos(np.radians(30))
        return grasps[np.flatnonzero(down)], cloud


parser = argparse.ArgumentParser()
parser.add_argument("--objects", type=int, default=5)
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()

config = load_workcell_config()
scene = synthesize_scene(default_library(), args.objects, args.seed, config, with_robot=True)
checker = ReachabilityChecker(config)
cell = build_clearing_diagram(config, scene.objects, TopDownOnly(), checker, dropoff_configurations(checker, config),
                              max_attempts=2 * args.objects, seed=args.seed)
simulator = Simulator(cell.diagram)
context = simulator.get_mutable_context()
cell.set_object_poses(context, scene.poses)
planner_context = cell.planner.GetMyContextFromRoot(context)
while not cell.planner.is_done(planner_context) and context.get_time() < 40.0 * args.objects:
    simulator.AdvanceTo(context.get_time() + 1.0)
for record in cell.planner.records(planner_context):
    print(f"attempt {record.index}: {record.outcome} {record.cause}")
