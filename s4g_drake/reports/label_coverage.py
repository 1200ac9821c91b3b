"""Where a clutter's labels go: per object, the cached grasps that survive each test of the labels.

A clearing round ends when three detections in a row find no executable grasp; for the label oracle,
and for a network that regresses the labels, that is when no object left keeps a label. This breaks
the labels of a trial round's starting clutter (`trials.round_clutter`) down by stage, each stage
applied to the survivors of the one before, in the order s4g_drake.contact.labels applies them:

1. `above_ground`: the object's cached grasps whose hand stays above the table (GROUND_MARGIN);
2. `alone`: accepted by the contact model on the object's own points (s_a · s_o · s_c > 0, one object);
3. `workcell`: also with the bin and the table;
4. `clutter`: also with every other object (the plain score on the complete scene, Table 1's judge);
5. `robust`: also at every perturbed pose (the labels);
6. `admissible`: those the arm can come at (`ApproachLimit`, as the clearing's selector).

An object is covered at a stage when it keeps at least one grasp there. An object that the cached grasps
leave without a `robust` one is run through the stages again on its swept candidates (every cached pair
at every approach and depth, `ObjectGrasps.swept`), as the labels do (`labels.analyse_scene`); its
counts are then the sweep's, and its row says `swept`.

`left_report` applies the same stages to the objects a trial's rounds left, in the scene of each round's
last detection (its logged `scene_poses`), and says which of them lie outside the clutter area (dropped
there by a slip): why each round ended with objects in it.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from tqdm import tqdm

from s4g_drake.clearing.trials import TrialError, round_clutter, workcell_record
from s4g_drake.contact import GraspEvaluator, complete_scene_judge
from s4g_drake.contact.evaluate import lowest_hand_point
from s4g_drake.contact.labels import GROUND_MARGIN, analyse_scene, object_grasps
from s4g_drake.motion.reachability import ApproachLimit
from s4g_drake.world.cloud_ops import bin_interior
from s4g_drake.world.config import TABLE_TOP_Z, WorkcellConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.objects.fit import COMMON_POSE, stable_poses
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.scene_cloud import COMPLETE_SPACING, CompleteCloud, sample_complete_cloud, sample_workcell_cloud
from s4g_drake.world.scenes import scene_seed

STAGES = ("above_ground", "alone", "workcell", "clutter", "robust", "admissible")


@dataclass(frozen=True)
class ObjectCoverage:
    """One object of a clutter: how many of its cached grasps each stage keeps (STAGES order), or of its
    swept candidates where the cached ones keep no robust grasp (`swept`)."""

    name: str
    family: str
    kept: tuple[int, ...]
    swept: bool = False

    def covered(self, stage: str) -> bool:
        return self.kept[STAGES.index(stage)] > 0


def clutter_coverage(objects: Sequence[ObjectModel], poses: np.ndarray, config: WorkcellConfig,
                     rng: np.random.Generator) -> list[ObjectCoverage]:
    """Each object's grasps kept at each stage, on a complete cloud of the scene sampled with `rng`."""
    cloud = sample_complete_cloud(objects, poses, config, rng, spacing=COMPLETE_SPACING)
    scene = complete_scene_judge(cloud.points, cloud.normals, cloud.ids)
    limit = ApproachLimit(tuple(config.arm_base_xyz[:2]))
    rows = []
    for k, (obj, X) in enumerate(zip(objects, poses)):
        evaluators = (_subset(cloud, cloud.ids == k), _subset(cloud, (cloud.ids == k) | (cloud.ids < 0)), scene)
        cache = object_grasps(obj)
        kept = _stages(cache.grasps, X, k, evaluators, limit)
        swept = kept[STAGES.index("robust")] == 0
        if swept:
            kept = _stages(cache.swept().grasps, X, k, evaluators, limit)
        rows.append(ObjectCoverage(obj.name, obj.family, kept, swept))
    return rows


def _stages(cached: GraspArray, X: np.ndarray, owner: int, evaluators: tuple[GraspEvaluator, ...], limit: ApproachLimit) -> tuple[int, ...]:
    """How many of `cached` (object frame) posed at `X` each stage keeps; `evaluators`: the object alone, with
    the workcell, the complete scene."""
    grasps = GraspArray(X @ cached.poses, cached.scores, cached.widths)
    kept = [grasps[lowest_hand_point(grasps.poses, GRIPPER, grasps.widths) >= TABLE_TOP_Z - GROUND_MARGIN]]
    for evaluator, robust in ((evaluators[0], False), (evaluators[1], False), (evaluators[2], False), (evaluators[2], True)):
        kept.append(_accepted(evaluator, kept[-1], owner, robust))
    last = kept[-1]
    kept.append(last[limit.admissible(last)] if len(last) else last)
    return tuple(len(g) for g in kept)


def _subset(cloud: CompleteCloud, mask: np.ndarray) -> GraspEvaluator:
    return GraspEvaluator(cloud.points[mask], cloud.normals[mask], cloud.ids[mask])


def _accepted(evaluator: GraspEvaluator, grasps: GraspArray, owner: int, robust: bool) -> GraspArray:
    """The grasps whose (robust) score is > 0 with the closing region on `owner` alone, each hand at its
    pre-grasp opening."""
    if not len(grasps):
        return grasps
    scores = (evaluator.evaluate_robust(grasps.poses, widths=grasps.widths) if robust
              else evaluator.evaluate(grasps.poses, grasps.widths, skip_collided=True))
    return grasps[(scores.score > 0) & (scores.object_id == owner)]


def coverage_report(library: list[ObjectModel], n_objects: int, rounds: int, seed: int, config: WorkcellConfig) -> dict:
    """The stages over the starting clutter of a trial's `rounds` rounds (`clear --seed seed`): per object, and
    per family the objects covered at each stage."""
    if rounds < 1 or n_objects < 1:
        raise TrialError(f"--rounds and --objects must be >= 1, got {rounds} and {n_objects}")
    per_object = []
    for r in range(rounds):
        objects, poses = round_clutter(library, n_objects, config, scene_seed(seed, r))
        per_object += [(r, row) for row in clutter_coverage(objects, poses, config, np.random.default_rng([seed, r]))]
    families = {}
    for family in sorted({row.family for _, row in per_object}):
        rows = [row for _, row in per_object if row.family == family]
        families[family] = ({"objects": len(rows)} | {stage: sum(row.covered(stage) for row in rows) for stage in STAGES}
                            | {"swept": sum(row.swept for row in rows)})
    total = Counter({"objects": len(per_object)} | {stage: sum(row.covered(stage) for _, row in per_object) for stage in STAGES}
                    | {"swept": sum(row.swept for _, row in per_object)})
    return {"rounds": rounds, "objects": n_objects, "seed": seed, "stages": list(STAGES), "workcell": workcell_record(config),
            "covered": dict(total), "families": families,
            "per_object": [{"round": r, "name": row.name, "family": row.family, "kept": dict(zip(STAGES, row.kept)), "swept": row.swept}
                           for r, row in per_object]}


def format_coverage(report: dict) -> str:
    """A table of the objects covered per family and stage, and of those judged on their swept candidates."""
    header = f"{'family':<12}{'objects':>8}" + "".join(f"{stage:>14}" for stage in STAGES) + f"{'swept':>8}"
    lines = [f"objects with a grasp left after each stage ({report['rounds']} round(s) of {report['objects']} objects, seed {report['seed']}):",
             header]
    for name, row in [*report["families"].items(), ("all", report["covered"])]:
        lines.append(f"{name:<12}{row['objects']:>8}" + "".join(f"{row[stage]:>14}" for stage in STAGES) + f"{row['swept']:>8}")
    return "\n".join(lines)


def left_report(trial: dict, library: Sequence[ObjectModel], config: WorkcellConfig, source: str = "trial") -> dict:
    """Per round of a `clear` report (`trial`, its JSON) that ended with objects in it: each left object's
    grasps at each stage, on the objects left, posed as the round's last detection logged them, and whether
    it lies inside the clutter area's footprint. `library` must hold the trial's objects and `config` be
    its workcell; TrialError otherwise, before any work."""
    names = {obj.name: obj for obj in library}
    rounds = _left_objects(trial, source)
    missing = sorted({name for _, _, left in rounds for name in left} - names.keys())
    if missing:
        raise TrialError(f"{source}: objects {missing} are not in the object set given (--objects-from, --families)")
    if trial.get("workcell") != workcell_record(config):
        raise TrialError(f"{source}: the trial ran in another workcell than --config's; pass the trial's scenario YAML")
    rows = []
    for r, record, left in tqdm(rounds, desc="rounds", unit="round", leave=False):
        keep = [i for i, name in enumerate(record["scene_objects"]) if name in left]
        objects, poses = [names[record["scene_objects"][i]] for i in keep], np.asarray(record["scene_poses"], float)[keep]
        inside = _inside_area(poses[:, :2, 3], config)
        for row, within in zip(clutter_coverage(objects, poses, config, np.random.default_rng([r, record["index"]])), inside):
            rows.append({"round": r, "detection": record["index"], "name": row.name, "family": row.family,
                         "inside": bool(within), "kept": dict(zip(STAGES, row.kept)), "swept": row.swept})
    return {"seed": trial.get("seed"), "method": trial.get("method"), "stages": list(STAGES), "left": rows}


def _left_objects(trial: dict, source: str) -> list[tuple[int, dict, set[str]]]:
    """(round, its last record with a logged scene, the names it left) for each round that left objects. A
    report's `attempt_log` holds each round's records in turn, each round's numbered from 0."""
    try:
        log, per_round = trial["attempt_log"], trial["per_round"]
        starts = [k for k, record in enumerate(log) if record["index"] == 0] + [len(log)]
        rounds = [[record for record in log[a:b] if record["scene_poses"]] for a, b in zip(starts, starts[1:])]
        left = [{o["name"] for o in round_["objects_drawn"] if not o["delivered"]} for round_ in per_round]
    except (KeyError, TypeError) as error:
        raise TrialError(f"{source}: not a `clear` report with an attempt log ({error!r} missing or malformed)") from None
    if len(rounds) != len(left):
        raise TrialError(f"{source}: its attempt log holds {len(rounds)} round(s), its per_round {len(left)}")
    return [(r, records[-1], names) for r, (records, names) in enumerate(zip(rounds, left)) if names and records]


def _inside_area(xy: np.ndarray, config: WorkcellConfig) -> np.ndarray:
    """Mask of the xy positions inside the clutter bin's (or table area's) inner footprint."""
    lo, hi = bin_interior(config.bin, margin=0.0)
    return np.all((xy >= lo[:2]) & (xy <= hi[:2]), axis=1)


def format_left(report: dict) -> str:
    """One line per object a round left: its round, whether it is in the clutter area, its grasps per stage
    (swept: of its swept candidates)."""
    header = f"{'round':>5}  {'object':<16}{'family':<11}{'area':<9}" + "".join(f"{stage:>13}" for stage in STAGES) + f"{'swept':>7}"
    lines = [f"objects the rounds left ({report['method']}, seed {report['seed']}), at each round's last detection:", header]
    for row in report["left"]:
        area = "inside" if row["inside"] else "outside"
        lines.append(f"{row['round']:>5}  {row['name']:<16}{row['family']:<11}{area:<9}"
                     + "".join(f"{row['kept'][stage]:>13}" for stage in STAGES) + f"{'yes' if row.get('swept') else '':>7}")
    return "\n".join(lines)


RESTING_COVERAGE = 0.9  # the share of its common resting probability in which every default object keeps a label


@dataclass(frozen=True)
class RestingCoverage:
    """One object alone on the bin's floor, in each of its common stable resting poses: the pose's
    probability and how many labels it keeps (`labels.analyse_scene` on the object alone with the bin and
    the table)."""

    name: str
    family: str
    probabilities: tuple[float, ...]
    labels: tuple[int, ...]

    @property
    def fraction(self) -> float:
        """The probability-weighted share of the common resting poses that keep at least one label."""
        p = np.asarray(self.probabilities)
        return float(p[np.asarray(self.labels) > 0].sum() / p.sum()) if len(p) else 0.0


def resting_poses(obj: ObjectModel, config: WorkcellConfig) -> tuple[np.ndarray, np.ndarray]:
    """World poses (P, 4, 4) of `obj` resting on the bin's floor at its centre in each of its common stable
    poses (`objects.fit.stable_poses`, probability ≥ COMMON_POSE, the rule the library is sized by), and
    their probabilities."""
    transforms, probabilities = stable_poses(obj.load_mesh(), obj.com, min_probability=COMMON_POSE)
    place = np.eye(4)
    place[:3, 3] = [*config.bin.center_xy, config.bin.floor_z]
    return place @ transforms, probabilities


def resting_coverage(obj: ObjectModel, config: WorkcellConfig, seed: int = 0) -> RestingCoverage:
    """The labels `obj` keeps alone in the bin, in each of its common resting poses (`resting_poses`)."""
    poses, probabilities = resting_poses(obj, config)
    workcell = sample_workcell_cloud(config, spacing=COMPLETE_SPACING, seed=seed)
    cache = object_grasps(obj)
    counts = []
    for k, X in enumerate(poses):
        cloud = sample_complete_cloud([obj], X[None], config, np.random.default_rng([seed, k]), spacing=COMPLETE_SPACING)
        near = np.linalg.norm(workcell.points[:, :2] - X[:2, 3], axis=1) < 0.25
        mine = cloud.ids >= 0
        judge = GraspEvaluator(np.concatenate([cloud.points[mine], workcell.points[near]]),
                               np.concatenate([cloud.normals[mine], workcell.normals[near]]),
                               np.concatenate([cloud.ids[mine], workcell.ids[near]]))
        counts.append(len(analyse_scene(X[None], [cache], judge, ground_z=TABLE_TOP_Z).grasps))
    return RestingCoverage(obj.name, obj.family, tuple(float(p) for p in probabilities), tuple(counts))


def resting_report(library: Sequence[ObjectModel], config: WorkcellConfig, seed: int = 0) -> dict:
    """`resting_coverage` of every object, with those below RESTING_COVERAGE listed."""
    rows = [resting_coverage(obj, config, seed) for obj in tqdm(library, desc="objects", unit="object", leave=False)]
    return {"seed": seed, "rule": {"min_pose_probability": COMMON_POSE, "min_fraction": RESTING_COVERAGE},
            "workcell": workcell_record(config), "objects": [asdict(row) | {"fraction": row.fraction} for row in rows],
            "below_rule": [row.name for row in rows if row.fraction < RESTING_COVERAGE]}


def format_resting(report: dict) -> str:
    """One line per object: its resting poses' probabilities and labels, and its covered share."""
    lines = [f"{'object':<16}{'family':<12}{'covered':>8}  poses (probability: labels)"]
    for row in report["objects"]:
        poses = ", ".join(f"{p:.2f}: {n}" for p, n in zip(row["probabilities"], row["labels"]))
        lines.append(f"{row['name']:<16}{row['family']:<12}{row['fraction']:>8.2f}  {poses}")
    below = report["below_rule"]
    lines.append(f"{len(report['objects']) - len(below)} of {len(report['objects'])} objects keep a label in at least "
                 f"{report['rule']['min_fraction']:.0%} of their resting poses" + (f"; below: {', '.join(below)}" if below else ""))
    return "\n".join(lines)
