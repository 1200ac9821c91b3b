"""Use the workcell's systems in your own code: read the noisy world-frame cloud from the diagram.

    .venv/bin/python examples/noisy_camera_in_your_diagram.py

`build_station` returns the diagram and its parts; its exported ports are
depth_image, noisy_depth_image, label_image, point_cloud and camera_pose.
The DepthNoise system alone is `s4g_drake.world.depth_noise.DepthNoise`.
"""

import numpy as np

from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library
from s4g_drake.world.scenes import synthesize_scene

config = load_workcell_config()
scene = synthesize_scene(default_library(), n_objects=5, seed=1, config=config, noise_sigma=0.003)
cloud = scene.station.diagram.GetOutputPort("point_cloud").Eval(scene.context).xyzs()
points = cloud[:, np.isfinite(cloud).all(axis=0)].T
in_bin = np.abs(points[:, :2] - config.bin.center_xy).max(axis=1) < 0.2
print(f"{len(points)} viewed points in the world frame, {in_bin.sum()} of them over the bin")
print("camera pose X_WC:\n", scene.station.diagram.GetOutputPort("camera_pose").Eval(scene.context).GetAsMatrix4().round(3))
