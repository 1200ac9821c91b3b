"""SE(3) against top-down grasping, from a dataset's labels: the paper's Fig. 4.

For every viable grasp of every finished scene the approach angle is the angle between the
approach vector (the grasp frame's x, pose[:3, 0]) and straight down (−z): 0° is a top-down grasp,
90° a horizontal one, and more than 90° approaches from below. For each threshold θ ∈ {15°, …, 90°}
the recall is the fraction of objects that at least one viable grasp within θ of vertical can pick.

The paper's recall is a recall over the objects that can be grasped at all: its grasps are "divided
into 6 groups ... in the range of (0°, 90°)" and the curve reaches 100 % at 90°. So the denominator
here is the objects with at least one viable grasp within 90° of vertical; objects without any
(buried, too large, or graspable only from below) are counted separately in `DensityCurve.objects`
and left out of the fractions. As in the paper, the overall curve pools the objects of every
density, which is the object-weighted average of the per-density curves.

That denominator hides how many objects the labels cover at all, so `by_family` counts, per object
family, the objects and those with any viable grasp (the label coverage): an object without one is
never a positive for the network, and no grasp the labels would call viable can clear it. Scenes
whose scene.json predates `object_families` count their objects under UNRECORDED.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s4g_drake.dataset.store import DONE_MARKER, SCENES_DIR, DatasetError
from s4g_drake.outputs import write_atomic
from s4g_drake.world.scenes import DENSITIES

THRESHOLDS_DEG = (15.0, 30.0, 45.0, 60.0, 75.0, 90.0)
BIN_EDGES_DEG = np.linspace(0.0, 90.0, 7)
OVERALL = "overall"
UNRECORDED = "(not recorded)"
SCENE_ARRAYS = ("grasp_poses", "grasp_owner", "object_poses")


@dataclass(frozen=True, eq=False)
class DensityCurve:
    """The recall curve of one density class (or of all scenes pooled) and the counts behind it."""

    scenes: int
    objects: int
    viable_objects: int
    graspable: np.ndarray
    histogram: np.ndarray
    grasps: int

    @property
    def fractions(self) -> np.ndarray:
        """Per threshold: graspable objects / objects with a viable grasp within 90° of vertical."""
        if self.viable_objects == 0:
            return np.zeros(len(self.graspable))
        return self.graspable / self.viable_objects

    def as_dict(self) -> dict:
        return {"scenes": self.scenes, "objects": self.objects, "viable_objects": self.viable_objects,
                "graspable": self.graspable.tolist(), "fractions": self.fractions.tolist(),
                "histogram": self.histogram.tolist(), "grasps": self.grasps}


@dataclass(frozen=True)
class FamilyCoverage:
    """Label coverage of one object family: its objects over all scenes, and those with any viable grasp."""

    objects: int
    viable_objects: int

    @property
    def fraction(self) -> float:
        return self.viable_objects / self.objects if self.objects else 0.0

    def as_dict(self) -> dict:
        return {"objects": self.objects, "viable_objects": self.viable_objects, "fraction": self.fraction}


@dataclass(frozen=True, eq=False)
class TopDownCurve:
    """Fig. 4: recall per threshold for each density class present and for all scenes pooled."""

    thresholds_deg: tuple[float, ...]
    by_density: dict[str, DensityCurve]
    overall: DensityCurve
    by_family: dict[str, FamilyCoverage]

    def curves(self) -> dict[str, DensityCurve]:
        """Every curve by label, densities first (in the paper's order), then the overall one."""
        return {**self.by_density, OVERALL: self.overall}

    def as_dict(self) -> dict:
        return {"thresholds_deg": list(self.thresholds_deg), "bin_edges_deg": BIN_EDGES_DEG.tolist(),
                "curves": {name: curve.as_dict() for name, curve in self.curves().items()},
                "families": {name: family.as_dict() for name, family in self.by_family.items()}}


@dataclass(frozen=True, eq=False)
class _SceneAngles:
    """One scene's approach angles (degrees) and, per object, its most vertical viable grasp."""

    density: str
    angles: np.ndarray
    object_min_angles: np.ndarray
    families: list[str]
    has_grasp: np.ndarray


def approach_angles(poses: np.ndarray) -> np.ndarray:
    """Degrees between each pose's approach vector (pose[:3, 0]) and −z; poses (n, 4, 4)."""
    approach = np.asarray(poses, float).reshape(-1, 4, 4)[:, :3, 0]
    cosine = -approach[:, 2] / np.linalg.norm(approach, axis=1)
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def approach_histogram(angles_deg: np.ndarray) -> np.ndarray:
    """Grasp counts in the paper's 6 equal bins over [0°, 90°]; angles beyond 90° are not counted."""
    return np.histogram(np.asarray(angles_deg, float), bins=BIN_EDGES_DEG)[0]


def object_min_angles(angles_deg: np.ndarray, owner: np.ndarray, n_objects: int) -> np.ndarray:
    """Per object, the smallest approach angle among its grasps (inf for an object without any)."""
    smallest = np.full(n_objects, np.inf)
    np.minimum.at(smallest, np.asarray(owner, int), np.asarray(angles_deg, float))
    return smallest


def finished_scenes(data_dir: Path) -> list[Path]:
    """The dataset's finished scene folders (those with a done marker), without touching the folder.

    `DatasetStore.finished` would repair the manifest; this only reads, so it is safe on a dataset
    that another process is still generating.
    """
    folders = sorted(p.parent for p in (Path(data_dir) / SCENES_DIR).glob(f"scene_*/{DONE_MARKER}"))
    if not folders:
        raise DatasetError(f"{data_dir} holds no finished scenes (no {SCENES_DIR}/scene_*/{DONE_MARKER}); "
                           "give a folder made by `s4g-drake generate`")
    return folders


def _read_scene(folder: Path) -> _SceneAngles:
    try:
        meta = json.loads((folder / "scene.json").read_text())
        with np.load(folder / "scene.npz") as data:
            poses, owner, objects = (data[key] for key in SCENE_ARRAYS)
    except (OSError, ValueError, KeyError) as error:
        raise DatasetError(f"{folder} cannot be read as a labelled scene: {error}") from error
    if "density" not in meta:
        raise DatasetError(f"{folder / 'scene.json'} has no 'density'")
    families = meta.get("object_families", [UNRECORDED] * len(objects))
    if len(families) != len(objects):
        raise DatasetError(f"{folder / 'scene.json'} names {len(families)} object families for {len(objects)} objects")
    angles = approach_angles(poses)
    has_grasp = np.bincount(np.asarray(owner, int), minlength=len(objects)) > 0
    return _SceneAngles(meta["density"], angles, object_min_angles(angles, owner, len(objects)), list(families), has_grasp)


def _coverage(scenes: list[_SceneAngles]) -> dict[str, FamilyCoverage]:
    """Per family (sorted by name): objects and objects with any viable grasp, over `scenes`."""
    families = np.concatenate([s.families for s in scenes]) if scenes else np.zeros(0, str)
    covered = np.concatenate([s.has_grasp for s in scenes]) if scenes else np.zeros(0, bool)
    return {str(f): FamilyCoverage(int(np.sum(families == f)), int(np.sum(covered[families == f]))) for f in np.unique(families)}


def _curve(scenes: list[_SceneAngles], thresholds: np.ndarray) -> DensityCurve:
    min_angles = np.concatenate([s.object_min_angles for s in scenes])
    angles = np.concatenate([s.angles for s in scenes])
    return DensityCurve(
        scenes=len(scenes), objects=len(min_angles), viable_objects=int(np.sum(min_angles <= 90.0)),
        graspable=np.sum(min_angles[:, None] <= thresholds[None, :], axis=0),
        histogram=approach_histogram(angles), grasps=len(angles),
    )


def graspable_fractions(data_dir: Path, thresholds_deg: tuple[float, ...] = THRESHOLDS_DEG) -> TopDownCurve:
    """Fig. 4 of the dataset in `data_dir`: recall per threshold, per density and overall."""
    scenes = [_read_scene(folder) for folder in finished_scenes(data_dir)]
    thresholds = np.asarray(thresholds_deg, float)
    present = {s.density for s in scenes}
    order = [d for d in DENSITIES if d in present] + sorted(present - set(DENSITIES))
    by_density = {d: _curve([s for s in scenes if s.density == d], thresholds) for d in order}
    return TopDownCurve(tuple(float(t) for t in thresholds), by_density, _curve(scenes, thresholds), _coverage(scenes))


def format_curve(curve: TopDownCurve) -> str:
    """A plain-text table of the curve: one row per density, recall (%) per threshold, and counts."""
    header = f"{'':<12}" + "".join(f"{f'≤{t:g}°':>8}" for t in curve.thresholds_deg) + "   scenes  objects  viable"
    rows = [f"{name:<12}" + "".join(f"{100 * f:7.2f}%" for f in c.fractions) + f"{c.scenes:>9}{c.objects:>9}{c.viable_objects:>8}"
            for name, c in curve.curves().items()]
    coverage = [f"{'family':<16}{'objects':>9}{'with a viable grasp':>22}"] + [
        f"{name:<16}{c.objects:>9}{c.viable_objects:>13} ({100 * c.fraction:5.1f}%)" for name, c in curve.by_family.items()]
    return "\n".join([header, *rows, "", "label coverage:", *coverage])


def plot_top_down(curve: TopDownCurve, path: Path) -> Path:
    """A PNG of the recall curves (left) and the approach-angle histograms (right), written atomically."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 4), layout="constrained")
    recall, histogram = figure.subplots(1, 2)
    centres = 0.5 * (BIN_EDGES_DEG[:-1] + BIN_EDGES_DEG[1:])
    width = np.diff(BIN_EDGES_DEG)[0] / (len(curve.curves()) + 1)
    for i, (name, c) in enumerate(curve.curves().items()):
        recall.plot(curve.thresholds_deg, 100 * c.fractions, marker="o", label=f"{name} ({c.viable_objects} objects)")
        share = 100 * c.histogram / max(c.histogram.sum(), 1)
        histogram.bar(centres - 0.5 * np.diff(BIN_EDGES_DEG)[0] + (i + 1) * width, share, width, label=name)
    recall.set(xlabel="θ: largest angle from vertical (°)", ylabel="objects graspable within θ (%)",
               title="Recall of grasps within θ of vertical", xticks=curve.thresholds_deg, ylim=(0, 101))
    histogram.set(xlabel="approach angle from vertical (°)", ylabel="viable grasps (%)",
                  title="Approach angles of viable grasps", xticks=BIN_EDGES_DEG)
    for axes in (recall, histogram):
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    path = Path(path)
    write_atomic(path, lambda tmp: figure.savefig(tmp, format="png", dpi=120))
    return path
