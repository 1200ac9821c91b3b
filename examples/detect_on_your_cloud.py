"""Run the S4G detector on your own point cloud and print the executable grasps.

    .venv/bin/python examples/detect_on_your_cloud.py CLOUD.npy|.ply|.pcd --checkpoint PATH \
        [--camera-position X Y Z] [--environment BIN_CLOUD]

The cloud is in your world frame with z up; the camera position is where the sensor sat. The
environment, if you have it, samples your bin or table (e.g. from its CAD model): grasps whose
fingers or closing region reach into it are dropped, also where the camera does not see it.
"""

import argparse
from pathlib import Path

import numpy as np

from s4g_drake.grasping.detector import S4GDetector, load_cloud
from s4g_drake.grasping.selection import SelectionPolicy

parser = argparse.ArgumentParser()
parser.add_argument("cloud", type=Path)
parser.add_argument("--checkpoint", type=Path, required=True)
parser.add_argument("--camera-position", type=float, nargs=3, default=[-0.15, 0.0, 0.85])
parser.add_argument("--environment", type=Path, default=None)
args = parser.parse_args()

detector = S4GDetector.from_checkpoint(args.checkpoint, policy=SelectionPolicy(align=False))  # as `s4g-drake detect`
environment = load_cloud(args.environment) if args.environment else None
grasps = detector.detect(load_cloud(args.cloud), np.array(args.camera_position), environment=environment)
print(f"{len(grasps)} grasps in {sum(vars(detector.timing).values()):.0f} ms")
for g in grasps:
    print(f"  score {g.score:.2f}  at {np.round(g.translation, 3)}  approach {np.round(g.approach, 2)}")
choice = detector.choose(grasps, np.random.default_rng(0))
if choice is not None:
    print(f"execute grasp {choice.chosen} (p = {choice.probabilities[choice.chosen]:.2f})")
