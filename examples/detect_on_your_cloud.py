"""Run the S4G detector on your own point cloud and print the executable grasps.

    .venv/bin/python examples/detect_on_your_cloud.py CLOUD.npy|.ply|.pcd --checkpoint PATH \
        [--camera-position X Y Z]

The cloud is in your world frame with z up; the camera position is where the sensor sat.
"""

import argparse
from pathlib import Path

import numpy as np

from s4g_drake.detector import S4GDetector, load_cloud

parser = argparse.ArgumentParser()
parser.add_argument("cloud", type=Path)
parser.add_argument("--checkpoint", type=Path, required=True)
parser.add_argument("--camera-position", type=float, nargs=3, default=[-0.15, 0.0, 0.85])
args = parser.parse_args()

detector = S4GDetector.from_checkpoint(args.checkpoint)
grasps = detector.detect(load_cloud(args.cloud), np.array(args.camera_position))
print(f"{len(grasps)} grasps in {sum(vars(detector.timing).values()):.0f} ms")
for g in grasps:
    print(f"  score {g.score:.2f}  at {np.round(g.translation, 3)}  approach {np.round(g.approach, 2)}")
choice = detector.choose(grasps, np.random.default_rng(0))
if choice is not None:
    print(f"execute grasp {choice.chosen} (p = {choice.probabilities[choice.chosen]:.2f})")
