"""S4GDetector: a raw point cloud in, the executable grasp set out (one network pass, Algorithm 1).

    detector = S4GDetector.from_checkpoint("models/checkpoints/s4g_cpu.pt")
    grasps = detector.detect(points_world, camera_position)   # list[Grasp], best first

Preprocessing: points beyond the sensor's range from `camera_position` (4.5 m, a Kinect v2) are
dropped, then a workspace crop (optional box), radius outlier removal, a 5 mm voxel grid, and a draw of
the network's input size. The network gives one grasp per point; its quality is the expected score class
over the class probabilities, normalised to [0, 1]. Algorithm 1 (s4g_drake.grasping.selection) then keeps the
collision-free, mutually distinct grasps among the best under the detector's `SelectionPolicy` (by default
preferring those whose seen contacts lie inside the simulated friction cone), and `choose` draws the one to execute.

A network with a width head predicts each grasp's width, and the hand opens to it plus the pre-grasp
margin (`GripperGeometry.pregrasp_opening`). The head errs: on the household validation scenes a tenth of
its widths are over 10 mm short of the label, so the fingers would start inside the object, mostly on
its unseen back. The detector adds `width_margin` (WIDTH_MARGIN, 20 mm) to each predicted width, within
the stroke: on 40 held-out scenes it lifted the household network's first tier from 0.571 antipodal and
89.0 % collision-free to 0.692 and 98.8 % (docs/benchmarks.md). A network without a width head gets the
full opening.

`precision` "fp32" (the default) is exact. "bf16" runs the pass under bf16 autocast, and "auto" does so
only on CPUs and GPUs with native bf16 (s4g_drake.network.precision): the paper config's pass drops from
about 1.0 to 0.65 s on this project's machine, the cpu config's barely changes, and outputs move by a
median 0.8° and 0.6 mm (tests/test_precision.py bounds them).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import pickle
import re
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import open3d
import torch

from s4g_drake.grasping.proposer import DetectionTiming, DetectorError, check_cloud, check_position
from s4g_drake.grasping.selection import CANDIDATES, MAX_GRASPS, Selection, SelectionPolicy, sampling_probabilities
from s4g_drake.network.config import config_from_dict
from s4g_drake.network.model import S4GNet, centre_batch, fold_batch_norm
from s4g_drake.network.precision import autocast, resolve_precision
from s4g_drake.world.cloud_ops import VOXEL, crop, dense_points, voxel_indices
from s4g_drake.world.grasp import Grasp, GraspArray
from s4g_drake.world.gripper import GRIPPER

OUTLIER_RADIUS = 0.01
OUTLIER_NEIGHBOURS = 3
MIN_QUALITY = 0.3
MAX_RANGE = 4.5
WIDTH_MARGIN = 0.02


@dataclass
class S4GDetector:
    """The trained network with the settings it was trained with, and the `policy` that selects its
    executable set (`selection.SelectionPolicy`; its workcell filter is the caller's `environment`);
    `width_margin` (m) is added to each predicted width (see the module docstring)."""

    model: S4GNet
    thresholds: list[float]
    max_grasps: int = MAX_GRASPS
    min_quality: float = MIN_QUALITY
    seed: int = 0
    timing: DetectionTiming = field(default_factory=DetectionTiming)
    checkpoint_path: Path | None = None
    checkpoint_sha256: str | None = None
    data_seed: int | None = None
    precision: str = "fp32"
    turns: int = 1
    policy: SelectionPolicy = SelectionPolicy()
    width_margin: float = WIDTH_MARGIN

    def __post_init__(self) -> None:
        if self.turns < 1:
            raise DetectorError(f"turns must be >= 1, got {self.turns}")
        if not 0.0 <= self.width_margin <= GRIPPER.max_opening:
            raise DetectorError(f"width_margin must be between 0 and the stroke, {GRIPPER.max_opening} m; got {self.width_margin}")
        try:
            self.precision = resolve_precision(self.precision)
        except ValueError as error:
            raise DetectorError(str(error)) from None

    @classmethod
    def from_checkpoint(cls, path: Path, **kwargs) -> S4GDetector:
        """Load a checkpoint written by `s4g-drake train`; clear errors for a missing or foreign file."""
        path = Path(path)
        if not path.is_file():
            raise DetectorError(f"checkpoint {path} does not exist")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=False)
            config = config_from_dict(payload["network_config"])
            model = S4GNet(config)
            model.load_state_dict({k: v.float() for k, v in payload["model"].items()})
        except (KeyError, TypeError, RuntimeError, ValueError, OSError, pickle.UnpicklingError) as error:
            raise DetectorError(f"{path} is not an S4G checkpoint this version can load ({error})") from None
        model.eval()
        fold_batch_norm(model)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        return cls(model, list(payload["thresholds"]), checkpoint_path=path, checkpoint_sha256=digest,
                   data_seed=payload.get("data_seed"), **kwargs)

    def propose(self, points_world: np.ndarray, camera_position: np.ndarray, workspace: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[GraspArray, np.ndarray]:
        """The CANDIDATES best per-point grasps of each pass, qualities in [0, 1], and the network's distinct input points.

        The score head runs on every distinct input point (copies from the draw with replacement would
        get equal outputs) and the pose heads on the CANDIDATES best only: in eval mode the heads are
        per point, so this equals the full pass restricted to the grasps Algorithm 1 reads. With
        `turns` > 1 the pass runs on the cloud turned about the vertical through its centre by
        360°/turns steps (one batch), and the grasps of every turn, turned back, are pooled: the network
        is not invariant to that turn, so each proposes other approaches for the same points.
        """
        start = time.perf_counter()
        cloud = self._preprocess(points_world, check_position(camera_position), workspace)
        self.timing.preprocessing = 1000 * (time.perf_counter() - start)
        if cloud is None:
            return GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), np.zeros((0, 3))
        start = time.perf_counter()
        turns = vertical_turns(self.turns)
        centred, mean = centre_batch(torch.from_numpy(cloud[None].astype(np.float32)))
        points = centred @ torch.from_numpy(turns.astype(np.float32)).transpose(1, 2)  # float32, outside autocast
        with torch.inference_mode(), autocast(self.precision):
            distinct = torch.from_numpy(np.unique(cloud, axis=0, return_index=True)[1])
            features = self.model.features(points, distinct.expand(len(turns), -1))
            probabilities = torch.softmax(self.model.score_head(features).float(), dim=-1)
            quality = (probabilities * torch.arange(probabilities.shape[-1])).sum(-1) / (probabilities.shape[-1] - 1)
            best = torch.argsort(quality, dim=1, descending=True, stable=True)[:, :CANDIDATES]
            rows = torch.arange(len(turns))[:, None]
            rotation, translation = self.model.poses_at(features[rows, best], points[rows, distinct[best]])
            width = self.model.width_at(features[rows, best])
        back = turns.transpose(0, 2, 1)[:, None]
        poses = np.tile(np.eye(4), (*best.shape, 1, 1))
        poses[..., :3, :3] = _orthonormal((back @ rotation.numpy().astype(np.float64)).reshape(-1, 3, 3)).reshape(*best.shape, 3, 3)
        poses[..., :3, 3] = (back @ translation.numpy().astype(np.float64)[..., None])[..., 0] + mean[0].numpy()
        self.timing.forward = 1000 * (time.perf_counter() - start)
        scores = quality[rows, best].numpy().astype(np.float64).reshape(-1)
        widths = np.full(len(scores), GRIPPER.max_opening)
        if width is not None:
            widths = np.minimum(width.numpy().astype(np.float64).reshape(-1) + self.width_margin, GRIPPER.max_opening)
        grasps = GraspArray(poses.reshape(-1, 4, 4), scores, widths)
        return grasps, cloud[distinct.numpy()]

    def detect(self, points_world: np.ndarray, camera_position: np.ndarray, workspace: tuple[np.ndarray, np.ndarray] | None = None,
               environment: np.ndarray | None = None) -> list[Grasp]:
        """The executable set, best first (empty when no grasp is found).

        `environment` (M, 3), optional: points of the static scene the grasps must keep clear of (your
        bin or table, e.g. sampled from its model), checked also where the camera does not see it.
        """
        if environment is not None:
            environment = check_cloud(environment, "environment")
        grasps, cloud = self.propose(points_world, camera_position, workspace)
        start = time.perf_counter()
        camera = check_position(camera_position)
        executable = self.policy.executable(grasps, cloud, self.min_quality, self.max_grasps, camera, environment=environment).grasps
        self.timing.nms = 1000 * (time.perf_counter() - start)
        return executable.to_grasps()

    def choose(self, grasps: list[Grasp], rng: np.random.Generator) -> Selection | None:
        """Draw the grasp to execute, p_k ∝ exp(5 s_k) (s4g_drake.grasping.selection)."""
        if not grasps:
            return None
        executable = GraspArray.from_grasps(grasps)
        p = sampling_probabilities(executable.scores)
        return Selection(executable, p, int(rng.choice(len(grasps), p=p)))

    def _preprocess(self, points: np.ndarray, camera: np.ndarray, workspace) -> np.ndarray | None:
        """Sensor range and workspace crops, outlier removal, voxel grid, and the draw of the input size."""
        points = check_cloud(points)
        offset = points - camera
        points = points[np.einsum("ij,ij->i", offset, offset) <= MAX_RANGE**2]
        if workspace is not None:
            points = points[crop(points, np.asarray(workspace[0]), np.asarray(workspace[1]))]
        points = points[dense_points(points, OUTLIER_RADIUS, OUTLIER_NEIGHBOURS)]
        points = points[voxel_indices(points, VOXEL)]
        needed = self.model.config.sa_centroids[0]
        if len(points) < needed:
            return None
        rng = np.random.default_rng(self.seed)
        n = self.model.config.num_points
        return points[rng.choice(len(points), n, replace=len(points) < n)]


def vertical_turns(count: int) -> np.ndarray:
    """(count, 3, 3) rotations about the vertical by 360°/count steps, the identity first."""
    angles = 2 * np.pi * np.arange(count) / count
    c, s = np.cos(angles), np.sin(angles)
    turns = np.tile(np.eye(3), (count, 1, 1))
    turns[:, 0, 0], turns[:, 0, 1], turns[:, 1, 0], turns[:, 1, 1] = c, -s, s, c
    return turns


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """Nearest rotations (SVD), to remove float32 round-off before the poses are validated."""
    u, _, vt = np.linalg.svd(R)
    u[..., :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
    return u @ vt


def load_cloud(path: Path) -> np.ndarray:
    """An (N, 3) cloud of at least one finite point from a .npy, .ply or .pcd file, checked by its content: a
    file that does not parse, or parses to no points, is an error, never an empty cloud."""
    path = Path(path)
    if not path.is_file():
        raise DetectorError(f"cloud file {path} does not exist")
    kind = path.suffix.lower()
    if kind not in CLOUD_HEADERS:
        raise DetectorError(f"{path}: expected a .npy, .ply or .pcd file")
    with path.open("rb") as f:
        head = f.read(4096)
    if not CLOUD_HEADERS[kind](head):
        raise DetectorError(f"{path} is not a {kind} file: its header is missing (a text file renamed {kind}?)")
    if kind == ".npy":
        try:
            points = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise DetectorError(f"{path}: not a numeric .npy array ({error})") from None
    else:
        points, complaint = _read_with_open3d(path)
        if complaint:
            raise DetectorError(f"{path}: cannot read the {kind} file ({complaint})")
    points = check_cloud(points, str(path))
    if not len(points):
        raise DetectorError(f"{path} holds no points (an empty or corrupt {kind} file)")
    return points


def _read_with_open3d(path: Path) -> tuple[np.ndarray, str]:
    """The points Open3D reads from a .ply or .pcd file, and the first line its readers printed: they report a
    failed read (a truncated file, whose missing points come back as garbage) only there, Open3D through
    Python's sys.stdout and its PLY parser on the process's stderr."""
    printed = io.StringIO()
    with tempfile.TemporaryFile() as log, contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
        saved = os.dup(2)
        os.dup2(log.fileno(), 2)
        try:
            points = np.asarray(open3d.io.read_point_cloud(str(path)).points)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        log.seek(0)
        text = re.sub(r"\x1b\[[0-9;]*m", "", printed.getvalue() + log.read().decode(errors="replace"))
    lines = [re.sub(r"^\[Open3D \w+\]", "", line).strip() for line in text.splitlines()]
    return points, next((line for line in lines if line), "")


def _pcd_header(head: bytes) -> bool:
    """Whether `head` opens a PCD file: its header names the FIELDS and the DATA encoding."""
    keys = {line.split(b" ")[0] for line in head.splitlines()}
    return b"FIELDS" in keys and b"DATA" in keys


CLOUD_HEADERS = {".npy": lambda head: head.startswith(b"\x93NUMPY"), ".ply": lambda head: head.startswith(b"ply"),
                 ".pcd": _pcd_header}


def grasps_to_json(grasps: list[Grasp]) -> dict:
    """The executable set as plain JSON: 4×4 poses, scores and widths, best first."""
    return {"frame": "world; grasp x = approach, y = closing, z = thickness", "grasps": [g.to_json() for g in grasps]}
