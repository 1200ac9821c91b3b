"""`s4g-drake show-labels`: a dataset scene's viewed cloud coloured by grasp score, and its top grasps."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Meshcat, Rgba
from pydrake.math import RigidTransform

from s4g_drake.dataset.store import DatasetError, DatasetStore, scene_name
from s4g_drake.world.gripper import GRIPPER, GripperGeometry
from s4g_drake.world.replay import save_html, show_cloud, start_meshcat


def score_colours(scores: np.ndarray) -> np.ndarray:
    """Grey for no grasp; red (low) through yellow to green (high) for viable scores."""
    top = scores.max() if scores.size and scores.max() > 0 else 1.0
    t = np.clip(scores / top, 0.0, 1.0)[:, None]
    colours = (1 - t) * np.array([0.9, 0.1, 0.1]) + t * np.array([0.1, 0.85, 0.2])
    colours[scores <= 0] = 0.55
    return colours


def draw_gripper(meshcat: Meshcat, path: str, pose: np.ndarray, rgba: Rgba, gripper: GripperGeometry = GRIPPER) -> None:
    """The gripper's fingers and palm (the contact model's boxes) at a grasp pose."""
    centres, halves = gripper.finger_boxes()
    palm_centre, palm_half = gripper.palm_box()
    X = RigidTransform(pose)
    for name, c, h in (("left", centres[0], halves[0]), ("right", centres[1], halves[1]), ("palm", palm_centre, palm_half)):
        meshcat.SetObject(f"{path}/{name}", Box(*(2 * h)), rgba)
        meshcat.SetTransform(f"{path}/{name}", X.multiply(RigidTransform(c)))


def show_labels(dataset: Path, scene: int, view: int = 0, top: int = 10, html: Path | None = None) -> str:
    """Draw one labelled view; returns a one-line summary (and writes `html` if given)."""
    folder = DatasetStore(dataset).scenes / scene_name(scene)
    view_file = folder / f"view_{view}.npz"
    if not view_file.is_file():
        raise DatasetError(f"{dataset}: no view {view} of scene {scene} ({view_file} is missing)")
    meta = json.loads((folder / "scene.json").read_text())
    with np.load(view_file) as v:
        points, scores = v["points"], v["score"]
        rotation, translation = v["rotation"], v["translation"]
    meshcat = start_meshcat()
    show_cloud(meshcat, "labels/viewed_cloud", points, score_colours(scores))
    best = np.argsort(-scores)[:top]
    best = best[scores[best] > 0]
    for rank, k in enumerate(best):
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rotation[k], translation[k]
        draw_gripper(meshcat, f"labels/grasps/{rank:02d}", pose, Rgba(0.2, 0.4, 1.0, 0.6))
    if html is not None:
        save_html(meshcat, html)
    positive = int((scores > 0).sum())
    return f"scene {scene} view {view}: {len(meta['object_names'])} objects, {len(points)} points, {positive} with a viable grasp, {len(best)} grasps drawn"
