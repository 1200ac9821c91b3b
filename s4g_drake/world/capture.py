"""One scene end to end: drop and settle the clutter, render the camera, sample the complete cloud."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from pydrake.geometry import Meshcat

from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_cloud import sample_complete_cloud
from s4g_drake.world.scene_record import SceneRecord
from s4g_drake.world.scenes import SceneError, synthesize_scene
from s4g_drake.world.station import capture_view


def capture_scene(
    library: Sequence[ObjectModel],
    n_objects: int,
    seed: int,
    config: WorkcellConfig,
    *,
    noise_sigma: float | None = None,
    with_robot: bool = False,
    meshcat: Meshcat | None = None,
) -> SceneRecord:
    """Synthesise, settle and render one scene; returns its record (nothing is written). A scene that lost
    every object is an error naming them, not an empty record."""
    scene = synthesize_scene(
        library, n_objects, seed, config, noise_sigma=noise_sigma, with_robot=with_robot, meshcat=meshcat
    )
    if not scene.objects:
        raise SceneError("no object stayed in the bin: " + "; ".join(f"{d.name} {d.reason}" for d in scene.report.dropped))
    view = capture_view(scene.station, scene.context, config.camera.intrinsics)
    cloud = sample_complete_cloud(scene.objects, scene.poses, config, np.random.default_rng([seed, 1]))
    return SceneRecord(
        seed=seed,
        density=scene.density,
        object_names=[o.name for o in scene.objects],
        object_families=[o.family for o in scene.objects],
        object_poses=scene.poses,
        complete_points=cloud.points,
        complete_normals=cloud.normals,
        complete_ids=cloud.ids,
        viewed_points=view.points,
        viewed_ids=view.ids,
        depth=view.depth,
        noisy_depth=view.noisy_depth,
        camera_pose=view.X_WC,
        intrinsics=config.camera.intrinsics,
        noise_sigma=scene.station.noise.sigma,
        settle_report=dataclasses.asdict(scene.report),
    )
