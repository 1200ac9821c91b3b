"""Meshcat: live view of a run, point-cloud overlays, and self-contained HTML replays."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.geometry import Box, Meshcat, MeshcatAnimation, MeshcatVisualizerParams, Rgba
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud

from s4g_drake.outputs import write_atomic
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.keyframes import PoseSample, PoseTrack


WORKCELL_VIEW = ((-0.6, -0.9, 1.0), (0.45, 0.0, 0.1))
REPLAY_FPS = 1.0 / MeshcatVisualizerParams().publish_period  # the stations' visualizers publish at this rate
ANIMATION_FPS = 30.0  # a trial's replay: smooth playback, of which it keeps only the frames motion needs (Replay)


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


@dataclass
class Replay:
    """A trial's animation, kept here and handed to meshcat whole (`publish`): each moving body's pose
    thinned to the keyframes playback needs (keyframes.PoseTrack), and shown/hidden switches. Times are
    the current round's; `offset` (s) places its t = 0 after the rounds before it."""

    meshcat: Meshcat
    fps: float = ANIMATION_FPS
    offset: float = 0.0
    _poses: dict[str, PoseTrack] = field(default_factory=dict)
    _visible: dict[str, dict[int, bool]] = field(default_factory=dict)

    def frame(self, t: float) -> int:
        """The animation frame at the current round's time `t`."""
        return int(round((t + self.offset) * self.fps))

    def record_pose(self, path: str, t: float, X: RigidTransform) -> None:
        """The pose of the object at `path` at time `t`; one at or before the path's latest replaces the
        poses from there on (a simulation rerun after a failure)."""
        sample = PoseSample(self.frame(t), np.array(X.translation()), X.rotation().ToQuaternion().wxyz())
        self._poses.setdefault(path, PoseTrack()).add(sample)

    def truncate(self, t: float) -> None:
        """Forget the poses recorded after time `t` (the stretch of a simulation that failed after it)."""
        for track in self._poses.values():
            track.truncate(self.frame(t))

    def show_between(self, path: str, start: float, end: float | None) -> None:
        """`path` hidden from the replay's start until `start`, shown from `start`, hidden again from `end`
        (None: shown to the end)."""
        keys = self._visible.setdefault(path, {})
        if self.frame(start) > 0:
            keys[0] = False
        keys[self.frame(start)] = True
        if end is not None:
            keys[self.frame(end)] = False

    def publish(self) -> None:
        """Set the animation meshcat plays and its static HTML holds."""
        animation = MeshcatAnimation(self.fps)
        for path, track in self._poses.items():
            for key in track.keys():
                animation.SetTransform(key.frame, path, RigidTransform(Quaternion(key.quaternion), key.position))
        for path, keys in self._visible.items():
            for frame, shown in keys.items():
                animation.SetProperty(frame, path, "visible", shown)
        self.meshcat.SetAnimation(animation)


def add_grasp_marker(replay: Replay, path: str, pose: np.ndarray, start: float, end: float, success: bool) -> None:
    """The gripper's fingers and palm at a grasp pose, shown in the replay from `start` to `end`: green
    for a successful attempt, red otherwise."""
    meshcat = replay.meshcat
    colour = Rgba(0.1, 0.8, 0.2, 0.6) if success else Rgba(0.9, 0.2, 0.1, 0.6)
    centres, halves = GRIPPER.finger_boxes()
    palm_centre, palm_half = GRIPPER.palm_box()
    for name, centre, half in (("left", centres[0], halves[0]), ("right", centres[1], halves[1]), ("palm", palm_centre, palm_half)):
        meshcat.SetObject(f"{path}/{name}", Box(*(2 * half)), colour)
        meshcat.SetTransform(f"{path}/{name}", RigidTransform(centre))
    meshcat.SetTransform(path, RigidTransform(pose))
    replay.show_between(path, start, end)


def add_push_marker(replay: Replay, path: str, start: np.ndarray, end: np.ndarray, t_start: float, t_end: float) -> None:
    """A push in the replay from `t_start` to `t_end`: the closed fingers (blue) where the push starts,
    fingertips at `start`, and a bar along the fingertips' way to `end`."""
    meshcat = replay.meshcat
    colour = Rgba(0.15, 0.35, 0.95, 0.6)
    direction = (end - start) / max(float(np.linalg.norm(end - start)), 1e-9)
    fingers = np.array([GRIPPER.finger_length, 2 * GRIPPER.finger_width, GRIPPER.thickness])
    meshcat.SetObject(f"{path}/fingers", Box(*fingers), colour)
    meshcat.SetTransform(f"{path}/fingers", RigidTransform([GRIPPER.finger_length / 2, 0.0, 0.0]))
    meshcat.SetTransform(path, RigidTransform(GRIPPER.pointing_down(start, direction)))
    length = float(np.linalg.norm(end - start))
    meshcat.SetObject(f"{path}/travel", Box(0.004, 0.004, length), colour)
    meshcat.SetTransform(f"{path}/travel", RigidTransform([GRIPPER.finger_length, 0.0, length / 2]))
    replay.show_between(path, t_start, t_end)


def show_between(meshcat: Meshcat, path: str, start: float, end: float | None, since: float = 0.0) -> None:
    """Animate `path` hidden from `since` to `start`, shown from `start`, hidden again from `end` (None:
    shown to the end), in meshcat's recording (the scenes' settling replays); a trial's replay has
    `Replay.show_between`. Recording times; meshcat must be recording."""
    if start > since:
        meshcat.SetProperty(path, "visible", False, since)
    meshcat.SetProperty(path, "visible", True, start)
    if end is not None:
        meshcat.SetProperty(path, "visible", False, end)


def save_html(meshcat: Meshcat, path: Path) -> Path:
    """Write meshcat's current scene and animation as one HTML file, atomically."""
    html = meshcat.StaticHtml()
    write_atomic(Path(path), lambda tmp: tmp.write_text(html))
    return Path(path)
