"""Meshcat: live view of a run, point-cloud overlays, and self-contained HTML replays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Meshcat, MeshcatVisualizerParams, Rgba
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud

from s4g_drake.gripper import GRIPPER
from s4g_drake.motion.push import hand_pose
from s4g_drake.outputs import write_atomic


WORKCELL_VIEW = ((-0.6, -0.9, 1.0), (0.45, 0.0, 0.1))
REPLAY_FPS = 1.0 / MeshcatVisualizerParams().publish_period  # the stations' visualizers publish at this rate


def start_meshcat() -> Meshcat:
    """A Meshcat server on a free local port (no browser needed), looking at the workcell's bin."""
    meshcat = Meshcat()
    eye, target = WORKCELL_VIEW
    meshcat.SetCameraPose(list(eye), list(target))
    return meshcat


def show_cloud(meshcat: Meshcat, path: str, points: np.ndarray, rgb: np.ndarray | None = None, size: float = 0.003) -> None:
    """Draw an (N, 3) cloud; `rgb` is (N, 3) in [0, 1], or one grey if None."""
    cloud = PointCloud(len(points), Fields(BaseField.kXYZs | BaseField.kRGBs))
    cloud.mutable_xyzs()[:] = np.asarray(points, float).T
    colors = np.full((len(points), 3), 0.6) if rgb is None else np.asarray(rgb)
    cloud.mutable_rgbs()[:] = (np.clip(colors, 0, 1) * 255).astype(np.uint8).T
    meshcat.SetObject(path, cloud, size, Rgba(1, 1, 1, 1))


def add_grasp_marker(meshcat: Meshcat, path: str, pose: np.ndarray, start: float, end: float, success: bool,
                     since: float = 0.0) -> None:
    """The gripper's fingers and palm at a grasp pose, shown in the recording from `start` to `end`.

    Green for a successful attempt, red otherwise. Call it while meshcat records: the visibility is
    animated (hidden from `since`, the recording's earliest time, until `start`); after StopRecording
    a timed SetProperty is applied at once instead, and the last one would hide the marker for good.
    """
    colour = Rgba(0.1, 0.8, 0.2, 0.6) if success else Rgba(0.9, 0.2, 0.1, 0.6)
    centres, halves = GRIPPER.finger_boxes()
    palm_centre, palm_half = GRIPPER.palm_box()
    for name, centre, half in (("left", centres[0], halves[0]), ("right", centres[1], halves[1]), ("palm", palm_centre, palm_half)):
        meshcat.SetObject(f"{path}/{name}", Box(*(2 * half)), colour)
        meshcat.SetTransform(f"{path}/{name}", RigidTransform(centre))
    meshcat.SetTransform(path, RigidTransform(pose))
    show_between(meshcat, path, start, end, since)


def add_push_marker(meshcat: Meshcat, path: str, start: np.ndarray, end: np.ndarray, t_start: float, t_end: float,
                    since: float = 0.0) -> None:
    """A push in the recording from `t_start` to `t_end`: the closed fingers (blue) where the push starts,
    fingertips at `start`, and a bar along the fingertips' way to `end`. Call it while meshcat records
    (as `add_grasp_marker`)."""
    colour = Rgba(0.15, 0.35, 0.95, 0.6)
    direction = (end - start) / max(float(np.linalg.norm(end - start)), 1e-9)
    fingers = np.array([GRIPPER.finger_length, 2 * GRIPPER.finger_width, GRIPPER.thickness])
    meshcat.SetObject(f"{path}/fingers", Box(*fingers), colour)
    meshcat.SetTransform(f"{path}/fingers", RigidTransform([GRIPPER.finger_length / 2, 0.0, 0.0]))
    meshcat.SetTransform(path, RigidTransform(hand_pose(start, direction)))
    length = float(np.linalg.norm(end - start))
    meshcat.SetObject(f"{path}/travel", Box(0.004, 0.004, length), colour)
    meshcat.SetTransform(f"{path}/travel", RigidTransform([GRIPPER.finger_length, 0.0, length / 2]))
    show_between(meshcat, path, t_start, t_end, since)


def show_between(meshcat: Meshcat, path: str, start: float, end: float | None, since: float = 0.0) -> None:
    """Animate `path` hidden from `since` to `start`, shown from `start`, hidden again from `end` (None:
    shown to the end). Recording times; meshcat must be recording."""
    if start > since:
        meshcat.SetProperty(path, "visible", False, since)
    meshcat.SetProperty(path, "visible", True, start)
    if end is not None:
        meshcat.SetProperty(path, "visible", False, end)


def save_html(meshcat: Meshcat, path: Path) -> Path:
    """Write meshcat's current scene (and any published recording) as one HTML file, atomically."""
    html = meshcat.StaticHtml()
    write_atomic(Path(path), lambda tmp: tmp.write_text(html))
    return Path(path)
