"""Physically plausible clutter: drop objects into the bin and simulate until they settle.

The paper drops YCB objects from random poses and heights and records them at
static equilibrium; here a Drake MultibodyPlant (SAP, point contact on convex
decompositions) does the same. Objects that start interpenetrating are
re-sampled, then dropped; objects that fall out of the bin or never settle are
removed (and the rest re-settled). Every removal is reported; a library holding
an object too big to lie on the bin's floor is an error naming it. A seed
reproduces a scene exactly.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh
from pydrake.common.eigen_geometry import Quaternion
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context

from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.replay import REPLAY_FPS, show_between
from s4g_drake.world.station import OBJECT_BODY, Station, build_station

DENSITIES = {"simple": (1, 5), "semi-dense": (6, 10), "dense": (11, 15)}
GRAVITY = 9.81


class SceneError(ValueError):
    """A scene request that cannot be met (object count, empty library)."""


def density_class(n_objects: int) -> str:
    """The paper's density label for a scene of `n_objects` objects ("empty" for none)."""
    if n_objects == 0:
        return "empty"
    for name, (low, high) in DENSITIES.items():
        if low <= n_objects <= high:
            return name
    return "dense"


def scene_seed(seed: int, index: int, attempt: int = 0) -> int:
    """The seed of scene `index`: independent streams per scene, reproducible in any order."""
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


@dataclass
class DroppedObject:
    name: str
    reason: str


@dataclass
class SettleReport:
    sim_time: float = 0.0
    max_speed: float = 0.0
    settled: bool = False
    resampled: int = 0
    dropped: list[DroppedObject] = field(default_factory=list)


@dataclass
class SettledScene:
    """The settled objects and their world poses, with the live simulation that produced them."""

    seed: int
    objects: list[ObjectModel]
    poses: np.ndarray
    report: SettleReport
    station: Station
    context: Context

    @property
    def density(self) -> str:
        return density_class(len(self.objects))


@functools.lru_cache(maxsize=512)
def _vertices(obj: ObjectModel) -> np.ndarray:
    """The object's mesh vertices in its own frame (read once per object)."""
    return np.asarray(obj.load_mesh().vertices)


@functools.lru_cache(maxsize=512)
def _extents(obj: ObjectModel) -> np.ndarray:
    """The sides of the object's tightest oriented bounding box, smallest first."""
    return np.sort(trimesh.bounds.oriented_bounds(_vertices(obj))[1])


def validate_request(library: Sequence[ObjectModel], n_objects: int, config: WorkcellConfig) -> None:
    """Raise SceneError unless 1 ≤ n_objects ≤ the bin's capacity, the library has objects, and each of them
    fits the bin's floor lying on its largest face (its two longer sides within the floor's)."""
    if not library:
        raise SceneError("the object library is empty: give at least one object")
    if isinstance(n_objects, bool) or not isinstance(n_objects, (int, np.integer)) or n_objects < 1:
        raise SceneError(f"the number of objects must be a positive integer, got {n_objects!r}")
    if n_objects > config.bin.capacity:
        raise SceneError(f"{n_objects} objects do not fit: the bin holds at most {config.bin.capacity} (bin.capacity)")
    floor = np.sort(config.bin.inner_size)
    for obj in library:
        sides = _extents(obj)
        if np.any(sides[1:] > floor):
            raise SceneError(f"object {obj.name!r} ({' x '.join(f'{100 * v:.4g}' for v in sides)} cm) is too big for the "
                             f"bin ({' x '.join(f'{100 * v:.4g}' for v in floor)} cm inside), even lying flat: "
                             f"check its units and --objects-scale")


def synthesize_scene(
    library: Sequence[ObjectModel],
    n_objects: int,
    seed: int,
    config: WorkcellConfig,
    *,
    noise_sigma: float | None = None,
    with_robot: bool = False,
    meshcat: Meshcat | None = None,
) -> SettledScene:
    """Draw `n_objects` from `library`, drop them into the bin and settle them.

    With `with_robot`, the arm and gripper stand at home in the workcell. With
    `meshcat`, every settling run is recorded and published, one after the other: each
    restart (after objects are re-sampled or removed) draws its models under its own
    prefix, /drake/settle_KK, shown only during its run (the last to the end).
    """
    validate_request(library, n_objects, config)
    rng = np.random.default_rng(seed)
    replace = n_objects > len(library)
    objects = [library[i] for i in rng.choice(len(library), size=n_objects, replace=replace)]
    report = SettleReport()
    replay = _SettleReplay(meshcat) if meshcat is not None else None
    build = functools.partial(build_station, noise_sigma=noise_sigma, noise_seed=seed, with_robot=with_robot)
    poses = _initial_poses(objects, config, rng)
    station, context = _start(config, objects, poses, build, replay)
    objects, poses, station, context = _resolve_overlaps(objects, poses, station, context, config, rng, report, build, replay)
    while True:  # each round removes at least one object, so this ends
        _settle(station, context, config, report)
        poses = object_poses(station, context)
        reasons = removal_reasons(poses, object_speeds(station, context), config)
        report.dropped += [DroppedObject(o.name, r) for o, r in zip(objects, reasons) if r]
        keep = np.array([r is None for r in reasons], bool)
        if keep.all():
            break
        objects = [o for o, k in zip(objects, keep) if k]
        station, context = _start(config, objects, poses[keep], build, replay, ended=context.get_time())
    if replay is not None:
        replay.finish(ended=None)
    return SettledScene(seed, objects, object_poses(station, context), report, station, context)


@dataclass
class _SettleReplay:
    """One Meshcat recording of every settling run of a scene, each run's frames after the runs before
    (a recording per run would keep only the last: each StartRecording begins an empty one)."""

    meshcat: Meshcat
    runs: int = 0
    elapsed: float = 0.0  # the earlier runs' simulated seconds

    def __post_init__(self) -> None:
        self.meshcat.StartRecording(REPLAY_FPS, set_visualizations_while_recording=False)

    @property
    def prefix(self) -> str:
        return f"settle_{self.runs:02d}"

    def begin(self) -> None:
        """The next run's frames (its own times, from 0) start where the earlier runs' end."""
        self.meshcat.get_mutable_recording().set_start_time(-self.elapsed)

    def finish(self, ended: float | None) -> None:
        """Show the current run's models during its span (`ended` s; None: the last run, shown to the end
        and the recording published), then move on to the next run."""
        show_between(self.meshcat, f"/drake/{self.prefix}", 0.0, ended, since=-self.elapsed)
        if ended is None:
            self.meshcat.StopRecording()
            self.meshcat.PublishRecording()
            return
        self.elapsed += ended
        self.runs += 1


def object_poses(station: Station, context: Context) -> np.ndarray:
    """(n, 4, 4) world poses X_WO of the station's objects."""
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    bodies = [plant.GetBodyByName(OBJECT_BODY, i) for i in station.object_instances]
    return np.array([plant.EvalBodyPoseInWorld(plant_context, b).GetAsMatrix4() for b in bodies]).reshape(-1, 4, 4)


def _initial_poses(objects: Sequence[ObjectModel], config: WorkcellConfig, rng: np.random.Generator) -> np.ndarray:
    """Random orientations over the bin, each dropped from just above what lies under it."""
    poses = np.zeros((len(objects), 4, 4))
    boxes = np.zeros((0, 2, 3))
    for k, obj in enumerate(objects):
        poses[k], box = _drop_pose(_vertices(obj), boxes, config, rng)
        boxes = np.concatenate([boxes, box[None]])
    return poses


def _drop_pose(vertices: np.ndarray, boxes: np.ndarray, config: WorkcellConfig, rng: np.random.Generator, tries: int = 24):
    """A random orientation, and of `tries` random xy spots one with the lowest pile under it.

    Among the spots that tie for the lowest pile, the one farthest from the
    objects placed so far wins, so that clutter spreads over the floor before
    it stacks and fewer objects end pressed against a neighbour.

    `boxes` (m, 2, 3) are the world AABBs (min, max) of the objects placed so
    far; the new object's AABB starts `drop_gap` above every box it overlaps
    in xy, so no two objects start interpenetrating and the piles stay low.
    """
    q = rng.standard_normal(4)
    R = RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()
    rotated = vertices @ R.T
    low, high = rotated.min(axis=0), rotated.max(axis=0)
    centre = np.asarray(config.bin.center_xy)
    slack = np.maximum(0.5 * np.asarray(config.bin.inner_size) - 0.5 * (high - low)[:2] - config.settle.drop_margin, 0.0)
    xy = centre - 0.5 * (low + high)[:2] + rng.uniform(-1.0, 1.0, (tries, 2)) * slack
    lo_xy, hi_xy = xy[:, None] + low[:2], xy[:, None] + high[:2]
    overlap = np.all((lo_xy < boxes[None, :, 1, :2]) & (hi_xy > boxes[None, :, 0, :2]), axis=2)
    floors = np.where(overlap, boxes[None, :, 1, 2], config.bin.floor_z).max(axis=1, initial=config.bin.floor_z)
    best = int(np.argmax(np.where(floors <= floors.min() + config.settle.drop_gap, _xy_gaps(lo_xy, hi_xy, boxes), -np.inf)))
    position = np.array([*xy[best], floors[best] + config.settle.drop_gap - low[2]])
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, position
    return X, np.stack([position + low, position + high])


def _xy_gaps(lo_xy: np.ndarray, hi_xy: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(tries,) xy clearance from each candidate footprint to the nearest placed box (inf when none)."""
    gap = np.maximum(boxes[None, :, 0, :2] - hi_xy, lo_xy - boxes[None, :, 1, :2]).max(axis=2)
    return gap.min(axis=1, initial=np.inf)


def _world_boxes(objects: Sequence[ObjectModel], poses: np.ndarray, exclude: int) -> np.ndarray:
    """World AABBs (m, 2, 3) of every posed object but one."""
    boxes = []
    for k, (obj, X) in enumerate(zip(objects, poses)):
        if k != exclude:
            world = _vertices(obj) @ X[:3, :3].T + X[:3, 3]
            boxes.append([world.min(axis=0), world.max(axis=0)])
    return np.array(boxes).reshape(-1, 2, 3)


def _start(config, objects, poses, build, replay: _SettleReplay | None, ended: float | None = None) -> tuple[Station, Context]:
    """A fresh station holding `objects` at `poses`; with a `replay`, the run before it (if it `ended`, s)
    is closed and this one drawn and recorded after it."""
    if replay is not None and ended is not None:
        replay.finish(ended)
    visual = {} if replay is None else {"meshcat": replay.meshcat, "meshcat_prefix": replay.prefix}
    station = build(config, objects, **visual)
    context = station.diagram.CreateDefaultContext()
    _set_poses(station, context, poses)
    if replay is not None:
        replay.begin()
    return station, context


def _set_poses(station: Station, context: Context, poses: np.ndarray) -> None:
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    for instance, X in zip(station.object_instances, poses):
        plant.SetFreeBodyPose(plant_context, plant.GetBodyByName(OBJECT_BODY, instance), RigidTransform(X))


def _overlapping(station: Station, context: Context) -> np.ndarray:
    """Boolean mask of objects that penetrate another object or the workcell."""
    plant, inspector = station.plant, station.scene_graph.model_inspector()
    query = plant.get_geometry_query_input_port().Eval(plant.GetMyContextFromRoot(context))
    index_of = {inst: k for k, inst in enumerate(station.object_instances)}
    mask = np.zeros(len(station.object_instances), bool)
    for pair in query.ComputePointPairPenetration():
        for gid in (pair.id_A, pair.id_B):
            k = index_of.get(plant.GetBodyFromFrameId(inspector.GetFrameId(gid)).model_instance())
            if k is not None:
                mask[k] = True
    return mask


def _resolve_overlaps(objects, poses, station, context, config, rng, report, build, replay):
    """Re-sample the poses of interpenetrating objects; drop those that never fit."""
    overlap = _overlapping(station, context)
    for _ in range(config.settle.placement_attempts):
        if not overlap.any():
            return objects, poses, station, context
        for k in np.flatnonzero(overlap):
            poses[k] = _drop_pose(_vertices(objects[k]), _world_boxes(objects, poses, exclude=k), config, rng)[0]
            report.resampled += 1
        _set_poses(station, context, poses)
        overlap = _overlapping(station, context)
    if not overlap.any():
        return objects, poses, station, context
    report.dropped += [DroppedObject(o.name, "interpenetrating at the start") for o, bad in zip(objects, overlap) if bad]
    objects = [o for o, bad in zip(objects, overlap) if not bad]
    poses = poses[~overlap]
    station, context = _start(config, objects, poses, build, replay, ended=0.0)
    return objects, poses, station, context


def object_speeds(station: Station, context: Context) -> np.ndarray:
    """Bound on the fastest surface point of each object: |v| + |ω|·r (m/s).

    Measuring points rather than raw generalized velocities keeps a resting
    round object's harmless sub-mm/s spin jitter from counting as motion.
    """
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    v = np.array([plant.GetVelocities(plant_context, i) for i in station.object_instances]).reshape(-1, 6)
    radii = np.array([np.linalg.norm(_vertices(o), axis=1).max() for o in station.objects])
    return np.linalg.norm(v[:, 3:], axis=1) + np.linalg.norm(v[:, :3], axis=1) * radii


def _settle(station: Station, context: Context, config: WorkcellConfig, report: SettleReport) -> None:
    """Simulate until every object moves slower than the threshold twice in a row, or the time cap."""
    s = config.settle
    if not station.object_instances:
        report.settled = True
        return
    start = context.get_time()
    simulator = Simulator(station.diagram, context)
    simulator.Initialize()
    top = object_poses(station, context)[:, 2, 3].max()
    min_time = context.get_time() + np.sqrt(2.0 * max(top, 0.0) / GRAVITY)
    end = context.get_time() + s.max_time
    calm = 0
    while context.get_time() < end:
        simulator.AdvanceTo(min(context.get_time() + s.check_interval, end))
        speed = object_speeds(station, context).max()
        calm = calm + 1 if speed < s.velocity_threshold and context.get_time() >= min_time else 0
        if calm >= 2:
            break
    report.sim_time += context.get_time() - start
    report.max_speed = float(object_speeds(station, context).max())
    report.settled = report.max_speed < s.velocity_threshold


def removal_reasons(poses: np.ndarray, speeds: np.ndarray, config: WorkcellConfig) -> list[str | None]:
    """Why each object must leave the scene: outside the bin, still moving, or None to keep it."""
    b = config.bin
    offset = np.abs(poses[:, :2, 3] - np.asarray(b.center_xy))
    inside = np.all(offset <= 0.5 * np.asarray(b.inner_size) + 1e-3, axis=1) & (poses[:, 2, 3] > b.floor_z - 1e-3)
    still = speeds < config.settle.velocity_threshold
    return [None if i and s else "fell out of the bin" if not i else "never settled" for i, s in zip(inside, still)]
