"""Training data: resumable parallel generation of labelled scenes, and its on-disk format.

A dataset folder holds `params.json`, `manifest.jsonl`, `card.json` and
`scenes/scene_NNNNNN/` folders, each with

* `scene.npz`: object_poses (n,4,4), complete_points/normals (N,3), complete_ids (N,),
  grasp_poses (G,4,4), grasp_scores (G,), grasp_owner (G,) — the scene's viable grasps;
* `view_V.npz` per view: points (M,3) (workspace crop, 5 mm voxel grid), ids (M,),
  score (M,), score_class (M,), rotation (M,3,3), translation (M,3) (world frame),
  camera_pose (4,4);
* `scene.json`: seed, density, object names and families, intrinsics, the settle report.
"""
