"""`s4g-drake` command line: thin subcommands over the library.

Every argument is validated here, at the boundary, and every output path before
the work starts (`check_outputs`); a bad value gets one line on stderr
(`s4g-drake: error: ...`) and exit status 2, never a traceback. docs/reliability.md
lists the bad inputs and what each gets.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from s4g_drake.clearing.diagram import ClearingError
from s4g_drake.clearing.planner import MAX_IDLE, MAX_PUSHES, PUSH_AFTER
from s4g_drake.clearing.trials import REPLAY_ON_RAY, TrialError, TrialOptions, git_commit, run_trials, workcell_record
from s4g_drake.contact.labels import APPROACH_RULES
from s4g_drake.dataset.generate import GenerationError, generate, prepare, scene_seed
from s4g_drake.dataset.store import DatasetError
from s4g_drake.executors import EXECUTORS, ExecutorError, ExecutorSpec, StudyIncomplete, check_executor
from s4g_drake.grasping.baselines.classifier_data import SPECS, train_classifier
from s4g_drake.grasping.detector import S4GDetector, grasps_to_json, load_cloud
from s4g_drake.grasping.methods import CHECKPOINTS, DEFAULT_CHECKPOINT, LEARNED, METHODS, ORACLES, parse_methods
from s4g_drake.grasping.proposer import DetectorError
from s4g_drake.grasping.selection import SEEN_CLEARANCE, PolicyError, SelectionPolicy, settings as selection_settings
from s4g_drake.grasping.user_cloud import CloudWarning, prepare_cloud
from s4g_drake.network.precision import PRECISIONS
from s4g_drake.network.train import DEVICES, TrainOptions, train
from s4g_drake.outputs import OutputError, check_output, write_json_atomic
from s4g_drake.reports.evaluation import CROWDED, EvaluationError, check_seed
from s4g_drake.reports.held_out import HeldOutStudy, run_study
from s4g_drake.reports.label_coverage import coverage_report, format_coverage, format_left, format_resting, left_report, resting_report
from s4g_drake.reports.results import ReportInputError, write_results
from s4g_drake.reports.show_labels import show_labels
from s4g_drake.reports.top_down import format_curve, graspable_fractions, plot_top_down
from s4g_drake.reports.training_report import ReportError, write_training_report
from s4g_drake.world.capture import capture_scene
from s4g_drake.world.config import WORKCELL_YAML, ConfigError, load_workcell_config
from s4g_drake.world.objects import ObjectError, ObjectModel, ObjectPiecesWarning, default_library, load_object_folder
from s4g_drake.world.objects.library import FAMILY_SPLITS, family_split
from s4g_drake.world.objects.model import read_json
from s4g_drake.world.objects.shapes import HELD_OUT_FAMILIES
from s4g_drake.world.replay import save_html, show_cloud, start_meshcat
from s4g_drake.world.scene_record import SceneFileError
from s4g_drake.world.scenes import SceneError, validate_request
from s4g_drake.world.sleeping import SleepPolicy

USER_ERRORS = (ConfigError, ObjectError, SceneError, SceneFileError, DatasetError, DetectorError, EvaluationError,
               TrialError, ClearingError, ReportError, ReportInputError, OutputError, CloudWarning, PolicyError,
               ExecutorError)
DEFAULT_DEMO_DIR = Path("out/demo")
OUTPUTS = {  # each command's output arguments, with whether each names a folder
    "demo": (("out", True),), "clear": (("report", False), ("html", False)), "evaluate": (("report", False),),
    "scene": (("out", True), ("html", False)), "generate": (("out", True),), "train": (("out", False),),
    "train-baseline": (("out", False),), "detect": (("out", False),), "report": (("out", False),),
    "top-down": (("plot", False), ("json", False)), "label-coverage": (("json", False),),
    "training-report": (("out", True),), "show-labels": (("html", False),),
}


def _int_at_least(minimum: int, what: str):
    """An argparse type: an integer ≥ minimum, called `what` in its error."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    return parse


_non_negative_int = _int_at_least(0, "an integer >= 0")
_positive_int = _int_at_least(1, "a positive integer")
_seed = _int_at_least(0, "a seed (an integer >= 0)")  # numpy's generators take integers >= 0 only


def _paths(text: str) -> list[Path]:
    """A comma-separated list of paths (empty items refused)."""
    parts = text.split(",")
    if not all(p.strip() for p in parts):
        raise argparse.ArgumentTypeError(f"expected comma-separated paths, got {text!r}")
    return [Path(p.strip()) for p in parts]


def _path_pair(text: str) -> tuple[Path, Path]:
    """Two comma-separated paths."""
    paths = _paths(text)
    if len(paths) != 2:
        raise argparse.ArgumentTypeError(f"expected two comma-separated paths, got {len(paths)} in {text!r}")
    return paths[0], paths[1]


def _float_at_least(minimum: float, inclusive: bool):
    """An argparse type: a finite float ≥ minimum (or > minimum)."""
    bound = f"{'>=' if inclusive else '>'} {minimum:g}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number {bound}, got {text!r}") from None
        if not np.isfinite(value) or value < minimum or (value == minimum and not inclusive):
            raise argparse.ArgumentTypeError(f"expected a finite number {bound}, got {text}")
        return value

    return parse


_positive_float = _float_at_least(0.0, inclusive=False)
_non_negative_float = _float_at_least(0.0, inclusive=True)


def _families_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--families", choices=FAMILY_SPLITS, default="all",
                        help="the default library's objects to draw: all, the families training sees (trained), or those it "
                             f"never sees (held-out: {', '.join(HELD_OUT_FAMILIES)}), to measure generalisation to novel shapes")


def _scene_arguments(parser: argparse.ArgumentParser, default_objects: int, noise: bool = True) -> None:
    parser.add_argument("--objects", type=_positive_int, default=default_objects, help="number of objects to drop")
    parser.add_argument("--seed", type=_seed, default=0, help="reproduces the scene exactly on the same machine and software (another machine may settle and render it slightly differently)")
    parser.add_argument("--objects-from", type=Path, default=None, help="a folder of your own object meshes")
    _families_argument(parser)
    parser.add_argument("--objects-scale", type=_positive_float, default=None,
                        help="scale applied to your meshes (e.g. 0.001 for mm); given, it is obeyed: without it, a mesh "
                             "whose bounding-box diagonal exceeds 3 m is taken to be in millimetres (reported per object)")
    parser.add_argument("--objects-mass", type=_positive_float, default=None, help="mass of each of your objects, kg (default: from volume)")
    if noise:
        parser.add_argument("--noise-sigma", type=_non_negative_float, default=None, help="depth noise σ (config default 0.003)")
    parser.add_argument("--config", type=Path, default=WORKCELL_YAML, help="workcell scenario YAML")


def _executor_arguments(parser: argparse.ArgumentParser, tasks: str, workers: bool = True) -> None:
    """--executor and --address (and --workers, unless the command has its own): where the study's `tasks` run."""
    parser.add_argument("--executor", choices=EXECUTORS, default="serial",
                        help=f"serial: the {tasks} run here, as they always have; ray: as Ray tasks, merged into the same "
                             "report (needs the ray extra: pip install 's4g_drake[ray]')")
    parser.add_argument("--address", default=None,
                        help="with --executor ray, an existing Ray cluster (host:port, ray://host:port or auto); "
                             "without it a local one is started")
    if workers:
        parser.add_argument("--workers", type=_positive_int, default=None,
                            help="with --executor ray, the CPUs of the local cluster, or the tasks in flight on the one at "
                                 "--address (default: all of its CPUs)")


SEEN_PREFERENCE_HELP = ("no preference for grasps whose hand stays out of the space the view left hidden and clears the seen surface by "
                        f"{SEEN_CLEARANCE * 1000:g} mm (by default each tier takes those first: selection.executable_set's seen_camera)")


NO_SLEEP_HELP = ("simulate every object at every step; by default resting objects away from the robot and from anything moving "
                 "sleep (locked, out of contact with the workcell) until something moving nears them (s4g_drake.world.sleeping)")


def _policy_arguments(parser: argparse.ArgumentParser, unit: str) -> None:
    """The SelectionPolicy's flags, shared by clear and evaluate (`unit`: what one selection is made for)."""
    parser.add_argument("--turns", type=_positive_int, default=1, help="S4G: passes on the cloud turned about the vertical, grasps pooled")
    parser.add_argument("--occlusion-filter", action="store_true",
                        help="also drop grasps whose hand reaches into the space hidden behind the observed surface")
    parser.add_argument("--no-workcell-filter", dest="workcell_filter", action="store_false",
                        help="check grasps against the observed cloud only (the paper's Algorithm 1), not also the known bins and table")
    parser.add_argument("--no-cone-filter", dest="cone_filter", action="store_false",
                        help="grasps as the paper's plain Algorithm 1: no preference for contacts inside the friction cone")
    parser.add_argument("--no-repair", dest="repair", action="store_false", default=None,
                        help=f"a {unit} without an executable grasp stays without one; by default it falls back to repaired "
                             "candidates (selection.repair)")
    parser.add_argument("--no-align", dest="align", action="store_false", default=None,
                        help=f"a {unit} without a grasp inside the friction cone does not take them from its candidates turned into it "
                             "(selection.align_to_cone)")
    parser.add_argument("--no-seen-preference", dest="seen_preference", action="store_false", help=SEEN_PREFERENCE_HELP)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="s4g-drake", description="S4G grasp detection on a simulated Drake workcell.")
    commands = parser.add_subparsers(dest="command", required=True)

    demo = commands.add_parser("demo", help="one bin-clearing round on defaults: report, replay page, summary")
    _scene_arguments(demo, default_objects=10)
    demo.add_argument("--out", type=Path, default=DEFAULT_DEMO_DIR, help="folder for trial.json and replay.html")
    demo.add_argument("--no-sleep", action="store_true", help=NO_SLEEP_HELP)

    clear = commands.add_parser("clear", help="simulated bin-clearing trials (the paper's robot protocol)")
    _scene_arguments(clear, default_objects=10)
    clear.add_argument("--rounds", type=_positive_int, default=1)
    _policy_arguments(clear, "detection")
    clear.add_argument("--push-allowance", type=float, default=0.0, metavar="M",
                       help="a detection without an executable grasp takes grasps whose fingers press observed points at most "
                            "M metres (0 to 0.01; selection.push_hand); 0, the default, keeps the hand clear of the cloud")
    clear.add_argument("--avoid-failed", action="store_true",
                       help="leave out grasps near one that closed on nothing or lifted nothing this round; by default, as the "
                            "paper's Algorithm 1, they may be drawn again")
    clear.add_argument("--max-attempts", type=_positive_int, default=15)
    clear.add_argument("--max-idle", type=_positive_int, default=MAX_IDLE,
                       help=f"end a round after this many detections in a row without an executable grasp or a push (default {MAX_IDLE})")
    clear.add_argument("--no-push", action="store_true",
                       help="never push an object aside when a detection finds no executable grasp (the paper's plain protocol)")
    clear.add_argument("--no-sleep", action="store_true", help=NO_SLEEP_HELP)
    clear.add_argument("--max-pushes", type=_non_negative_int, default=None,
                       help=f"pushes a round may make when detections find no executable grasp, drags of objects flush against "
                            f"a wall included (default {MAX_PUSHES}; 0: none)")
    clear.add_argument("--push-after", type=_positive_int, default=None,
                       help=f"push on this many detections in a row without an executable grasp, at most --max-idle (default "
                            f"{PUSH_AFTER}, or --max-idle where that is less: the next observation's sensor noise may give one)")
    clear.add_argument("--method", default="s4g", help="s4g, antipodal, gpd3, gpd12, pointnetgpd, or an oracle reading the true scene "
                       "(s4g_drake.grasping.oracle): oracle (its labels) or oracle-plain (every grasp the contact model accepts)")
    clear.add_argument("--checkpoint", type=Path, default=None, help="the method's checkpoint (default: models/checkpoints/<method>.pt; s4g_cpu.pt for s4g)")
    clear.add_argument("--report", type=Path, required=True, help="trial.json, rewritten after every round")
    clear.add_argument("--html", type=Path, default=None, help="a self-contained Meshcat replay of the whole run, its rounds one after another")
    existing = clear.add_mutually_exclusive_group()
    existing.add_argument("--resume", action="store_true",
                          help="keep the rounds already in --report (same options and checkpoint) and run the rest; "
                               "a replay then holds only the new rounds")
    existing.add_argument("--overwrite", action="store_true", help="replace an existing --report (refused otherwise)")
    _executor_arguments(clear, "rounds")

    evaluation = commands.add_parser("evaluate", help="top-10 grasp quality on held-out scenes (the paper's Table 1)")
    evaluation.add_argument("--scenes", type=_positive_int, required=True)
    evaluation.add_argument("--seed", type=_seed, required=True, help="base seed of the held-out scenes (not a training seed)")
    evaluation.add_argument("--methods", default="s4g,antipodal", help="comma-separated: s4g, antipodal, gpd3, gpd12, pointnetgpd")
    evaluation.add_argument("--noise-sigma", default="0,0.003", help="comma-separated depth-noise levels")
    evaluation.add_argument("--checkpoint", type=Path, default=None, help="the S4G checkpoint (default: the shipped one)")
    evaluation.add_argument("--baseline-dir", type=Path, default=CHECKPOINTS, help="where gpd3.pt, gpd12.pt, pointnetgpd.pt are")
    evaluation.add_argument("--objects-from", type=Path, default=None)
    _families_argument(evaluation)
    evaluation.add_argument("--objects-scale", type=_positive_float, default=None, help="as scene's --objects-scale")
    evaluation.add_argument("--objects-mass", type=_positive_float, default=None)
    evaluation.add_argument("--config", type=Path, default=WORKCELL_YAML)
    evaluation.add_argument("--report", type=Path, required=True, help="eval.json")
    _policy_arguments(evaluation, "scene")
    _executor_arguments(evaluation, "scenes")

    scene = commands.add_parser("scene", help="synthesise, settle and render one clutter scene")
    _scene_arguments(scene, default_objects=10)
    scene.add_argument("--out", type=Path, required=True, help="folder for scene.npz and scene.json")
    scene.add_argument("--html", type=Path, default=None, help="also write a Meshcat replay page")

    generate = commands.add_parser("generate", help="labelled training scenes, in parallel, resumable")
    generate.add_argument("--out", type=Path, required=True, help="dataset folder (rerun the same command to resume)")
    generate.add_argument("--scenes", type=_positive_int, required=True)
    generate.add_argument("--workers", type=_positive_int, default=2,
                          help="scenes made at once: serial, in this many worker processes; ray, the local cluster's CPUs "
                               "or the tasks in flight at --address")
    generate.add_argument("--seed", type=_seed, default=0)
    generate.add_argument("--views", type=_positive_int, default=4, help="views per scene, jittered around the head camera")
    generate.add_argument("--noise-sigma", type=_non_negative_float, default=0.003)
    generate.add_argument("--objects", type=Path, default=None, help="a folder of your own objects (default library otherwise)")
    generate.add_argument("--config", type=Path, default=WORKCELL_YAML)
    generate.add_argument("--approach-rule", choices=APPROACH_RULES, default="best",
                          help="each point's label: the best-scored grasp, or the near-best one approaching along the camera ray")
    _executor_arguments(generate, "scenes", workers=False)

    baseline = commands.add_parser("train-baseline", help="train a GPD or PointNetGPD classifier on a generated dataset (resumable)")
    baseline.add_argument("--kind", required=True, choices=sorted(SPECS), help="gpd3, gpd12 or pointnet")
    baseline.add_argument("--data", type=Path, required=True, help="a folder made by `s4g-drake generate`")
    baseline.add_argument("--out", type=Path, required=True, help="checkpoint (.pt), rewritten every epoch; examples cached beside it")
    baseline.add_argument("--epochs", type=_positive_int, default=10)
    baseline.add_argument("--scenes", type=_positive_int, default=None, help="first N training scenes (and ⌈N/9⌉ validation scenes)")
    baseline.add_argument("--batch-size", type=_positive_int, default=64)
    baseline.add_argument("--seed", type=_seed, default=0)
    baseline.add_argument("--resume", action="store_true", help="continue from <out>.state.pt")
    baseline.add_argument("--threads", type=_positive_int, default=1, help="torch CPU threads")

    training = commands.add_parser("train", help="train the S4G network on a generated dataset (resumable)")
    training.add_argument("--data", type=Path, required=True, help="a folder made by `s4g-drake generate`")
    training.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt), rewritten every epoch")
    training.add_argument("--config", default="cpu", help="network config: cpu, paper, or a YAML path")
    training.add_argument("--epochs", type=_positive_int, default=40)
    training.add_argument("--batch-size", type=_positive_int, default=4)
    training.add_argument("--seed", type=_seed, default=0)
    training.add_argument("--resume", action="store_true", help="continue from <out>.state.pt")
    training.add_argument("--threads", type=_positive_int, default=1,
                          help="torch CPU threads (a second is no faster on a 2-vCPU machine, where the loader worker takes the other)")
    training.add_argument("--workers", type=_non_negative_int, default=1,
                          help="DataLoader worker processes that load batches and search their neighbourhoods (0: in the step)")
    training.add_argument("--device", choices=DEVICES, default="auto", help="auto: the CUDA GPU when torch sees one, else the CPU")
    training.add_argument("--save-every", type=_positive_int, default=TrainOptions.save_every,
                          help="batches between saves of the training state within an epoch (a stopped run loses at most these)")
    training.add_argument("--lr", type=_positive_float, default=1e-3, help="Adam's initial learning rate")
    training.add_argument("--halve-every", type=_positive_int, default=None,
                          help="epochs between learning-rate halvings (default: epochs / 5)")
    training.add_argument("--targets", type=_positive_int, default=1,
                          help="target-set size: each point's label and up to K-1 other viable grasps near it, the pose loss taking the nearest (1: the paper's loss)")
    training.add_argument("--init", type=Path, default=None,
                          help="start from this checkpoint's weights (fine-tuning; same network config)")

    report = commands.add_parser("training-report", help="curves and a README beside a trained checkpoint")
    report.add_argument("--checkpoint", type=Path, required=True)
    report.add_argument("--runs", type=Path, required=True, help="the TensorBoard folder of that run (<out dir>/runs/<stem>)")
    report.add_argument("--data", type=Path, default=None, help="the dataset folder it was trained on")
    report.add_argument("--out", type=Path, required=True, help="folder for README.md and curves.png")
    report.add_argument("--command", dest="commands", action="append", default=[], help="a command that reproduces it (repeatable)")

    results = commands.add_parser("report", help="docs/results.md from an eval report and trial reports (the paper's Tables 1-2)")
    results.add_argument("eval", type=Path, help="eval.json from `s4g-drake evaluate`")
    results.add_argument("trials", type=Path, nargs="*", help="trial.json files from `s4g-drake clear`")
    results.add_argument("--eval", dest="more_evals", type=Path, action="append", default=[],
                         help="another eval.json of the same scenes, its methods merged in (repeatable)")
    results.add_argument("--top-down", type=Path, default=None, help="the JSON of `s4g-drake top-down --json` (Fig. 4)")
    results.add_argument("--out", type=Path, default=Path("docs/results.md"), help="Markdown; its figures go to the sibling folder <stem>/")
    results.add_argument("--command", dest="commands", action="append", default=[], help="a command that made the inputs (repeatable)")
    results.add_argument("--pool", dest="pools", type=_paths, action="append", default=[],
                         help="A.json,B.json,...: trial reports of one configuration (e.g. several seeds), shown as one "
                              "pooled row of Table 2 (repeatable)")
    results.add_argument("--push-pair", dest="push_pairs", type=_path_pair, action="append", default=[], metavar="WITH,WITHOUT",
                         help="WITH.json,WITHOUT.json: a trial with pushes and one without (--no-push) on the same seed, "
                              "their deliveries and times side by side after Table 2 (repeatable)")

    top_down = commands.add_parser("top-down", help="objects graspable within θ of vertical, from a dataset's labels (the paper's Fig. 4)")
    top_down.add_argument("dataset", type=Path, help="a folder made by `s4g-drake generate`")
    top_down.add_argument("--plot", type=Path, default=None, help="PNG of the curve and the approach-angle histogram")
    top_down.add_argument("--json", type=Path, default=None, help="the curve and its counts as JSON")

    coverage = commands.add_parser("label-coverage", help="per object family, the objects whose labels survive each test, "
                                   "in the starting clutter of a trial's rounds (s4g_drake.reports.label_coverage)")
    coverage.add_argument("--rounds", type=_positive_int, default=4, help="the rounds of `clear --seed SEED` to probe")
    _scene_arguments(coverage, default_objects=10, noise=False)
    coverage.add_argument("--json", type=Path, default=None, help="the counts per stage, family and object as JSON")
    coverage.add_argument("--resting", action="store_true",
                          help="instead, each object alone in the bin in its common stable resting poses: the share of "
                               "them (by probability) that keep a label (label_coverage.resting_coverage)")
    coverage.add_argument("--left", type=Path, default=None, metavar="TRIAL_JSON",
                          help="instead, the objects each round of this `clear` report left, at the round's last "
                               "detection: their grasps per stage, and whether they lie outside the clutter area "
                               "(label_coverage.left_report; --config must be the trial's)")

    detect = commands.add_parser("detect", help="S4G grasps on a point cloud (.npy, .ply, .pcd)")
    detect.add_argument("cloud", type=Path)
    detect.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    detect.add_argument("--out", type=Path, required=True, help="grasps.json")
    detect.add_argument("--camera-position", type=float, nargs=3, default=None, help="default: the workcell camera")
    detect.add_argument("--workspace", type=float, nargs=6, default=None, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                        help="crop to this box (default: the region above the cloud's support plane, over its extent, "
                             "up to 0.35 m; the whole cloud when it has none)")
    detect.add_argument("--keep-plane", action="store_true",
                        help="keep the dominant support plane (by default its points, found by RANSAC, are removed)")
    detect.add_argument("--strict", action="store_true",
                        help="refuse, rather than warn about, a cloud implausible for a tabletop: metres across, in "
                             "millimetres, far from the camera, on a tilted plane, or with nothing in the workspace")
    detect.add_argument("--precision", choices=PRECISIONS, default="fp32",
                        help="bf16 runs the network under bf16 autocast (faster on CPUs with AMX/AVX512-BF16)")
    detect.add_argument("--turns", type=_positive_int, default=1, help="passes on the cloud turned about the vertical, grasps pooled")
    detect.add_argument("--environment", type=Path, default=None,
                        help="a cloud (.npy, .ply, .pcd) of the static scene (bin, table) the grasps must keep clear of")
    detect.add_argument("--no-cone-filter", dest="cone_filter", action="store_false", help="grasps as the paper's plain Algorithm 1: no preference for contacts inside the friction cone")
    detect.add_argument("--no-seen-preference", dest="seen_preference", action="store_false",
                        help=SEEN_PREFERENCE_HELP)
    detect.add_argument("--repair", action="store_true",
                        help="when Algorithm 1 accepts no grasp, return repaired candidates (selection.repair), not an empty set")
    detect.add_argument("--align", action="store_true",
                        help="when no grasp lies in the friction cone, try the candidates turned into it first (selection.align_to_cone)")

    labels = commands.add_parser("show-labels", help="draw a dataset scene's labels in Meshcat")
    labels.add_argument("dataset", type=Path)
    labels.add_argument("--scene", type=int, default=0)
    labels.add_argument("--view", type=int, default=0)
    labels.add_argument("--top", type=_positive_int, default=10)
    labels.add_argument("--html", type=Path, default=None)
    return parser


def run_detect(args: argparse.Namespace) -> str:
    """S4G grasps on the user's cloud, its support plane removed and cropped to its workspace (s4g_drake.grasping.user_cloud)."""
    workspace = None if args.workspace is None else _workspace(args.workspace)
    camera = np.asarray(args.camera_position or load_workcell_config().camera.position, float)
    cloud, workspace = prepare_cloud(load_cloud(args.cloud), camera, workspace, keep_plane=args.keep_plane)
    environment = None if args.environment is None else load_cloud(args.environment)
    detector = S4GDetector.from_checkpoint(args.checkpoint, precision=args.precision, turns=args.turns, policy=selection_policy(args))
    grasps = detector.detect(cloud, camera, workspace, environment)
    write_json_atomic(args.out, grasps_to_json(grasps))
    t = detector.timing
    return f"{len(grasps)} grasps -> {args.out} ({t.preprocessing:.0f} + {t.forward:.0f} + {t.nms:.0f} ms)"


def selection_policy(args: argparse.Namespace) -> SelectionPolicy:
    """The selection policy of a command's flags. A flag the command lacks, or leaves unset, keeps the
    default, except that the alignment, which turns grasps into the friction cone, is on by default only
    with the cone filter (`clear --no-cone-filter` is the paper's plain Algorithm 1)."""
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(SelectionPolicy) if getattr(args, f.name, None) is not None}
    return SelectionPolicy(**{"align": given.get("cone_filter", True)} | given)


def _max_pushes(args: argparse.Namespace) -> int:
    """The pushes a round may make, from --no-push and --max-pushes; the two contradicting each other is refused."""
    no_push, max_pushes = getattr(args, "no_push", False), getattr(args, "max_pushes", None)
    if no_push and max_pushes:
        raise TrialError(f"--no-push contradicts --max-pushes {max_pushes}: give one of them")
    return 0 if no_push else MAX_PUSHES if max_pushes is None else max_pushes


def _workspace(values: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """--workspace XMIN YMIN ZMIN XMAX YMAX ZMAX as (lo, hi); an inverted or empty box is refused."""
    lo, hi = np.array(values[:3]), np.array(values[3:])
    if not np.isfinite(values).all() or np.any(lo >= hi):
        axes = ", ".join(f"{a}MIN {l:g} >= {a}MAX {h:g}" for a, l, h in zip("XYZ", lo, hi) if not l < h)
        raise DetectorError(f"--workspace is inverted or empty: {axes or 'values must be finite'}")
    return lo, hi


def _executor(args: argparse.Namespace) -> ExecutorSpec:
    """The study's executor, from --executor, --address and --workers, checked before any work (--workers
    also sizes generate's serial pool; elsewhere it is Ray's alone)."""
    spec = ExecutorSpec(getattr(args, "executor", "serial"), getattr(args, "workers", None), getattr(args, "address", None))
    if spec.kind == "serial" and spec.workers is not None and args.command != "generate":
        raise ExecutorError(f"--workers {spec.workers} sets how many Ray tasks run at once: it needs --executor ray")
    check_executor(spec)
    return spec


def _push_after(args: argparse.Namespace) -> int:
    """--push-after, or by default PUSH_AFTER within --max-idle (a round ends on its max_idle-th idle detection)."""
    given = getattr(args, "push_after", None)
    return given if given is not None else min(PUSH_AFTER, getattr(args, "max_idle", MAX_IDLE))


def run_clear(args: argparse.Namespace, *, method: str, report: Path, html: Path | None, rounds: int, max_attempts: int) -> str:
    """Clearing trials; returns the summary line."""
    max_pushes = _max_pushes(args)
    executor = _executor(args)
    if html is not None and executor.kind != "serial":
        raise TrialError(REPLAY_ON_RAY)
    config = load_workcell_config(args.config)
    library = _library(args)
    noise = config.camera.noise_sigma if args.noise_sigma is None else args.noise_sigma
    options = TrialOptions(rounds, args.objects, max_attempts, args.seed, method, noise, getattr(args, "checkpoint", None),
                           selection_policy(args), getattr(args, "turns", 1), getattr(args, "avoid_failed", False),
                           getattr(args, "max_idle", MAX_IDLE), max_pushes, None if getattr(args, "no_sleep", False) else SleepPolicy(),
                           _push_after(args))
    meshcat = start_meshcat() if html is not None else None
    start = time.perf_counter()
    result = run_trials(options, library, config, report, meshcat, resume=getattr(args, "resume", False), executor=executor)
    if result["failed_rounds"]:
        died = "; ".join(f"round {f['round']}: {f['error']}" for f in result["failed_rounds"])
        raise StudyIncomplete(f"{len(result['failed_rounds'])} round(s) died on every try ({died}); {report} holds the other "
                              f"{result['rounds']}: run the same command with --resume to run the rest")
    if meshcat is not None:
        save_html(meshcat, html)
    failures = ", ".join(f"{k} {v}" for k, v in result["failures"].items() if v) or "none"
    return (f"{method}: {result['successes']}/{result['attempts']} attempts succeeded ({result['success_rate']:.0%}), "
            f"completion {result['completion_rate']:.0%}, {result['detections_without_grasp']} detections without an "
            f"executable grasp, {result['pushes']} pushes; failures: {failures}; "
            f"{time.perf_counter() - start:.0f} s wall -> {report}" + (f", replay {html}" if html else ""))


def run_evaluate(args: argparse.Namespace) -> str:
    """Held-out grasp-quality evaluation of the named methods; returns the summary lines."""
    methods = parse_methods(args.methods)
    if args.turns != 1 and "s4g" not in methods:
        raise EvaluationError("--turns applies to the s4g method only; add s4g to --methods")
    sigmas = _sigmas(args.noise_sigma)
    policy = selection_policy(args)
    executor = _executor(args)
    config = load_workcell_config(args.config)
    library = _library(args)
    validate_request(library, 1, config)
    study = HeldOutStudy(args.seed, tuple(methods), tuple(sigmas), tuple(library), config, args.checkpoint, args.baseline_dir,
                         args.turns, policy)
    proposers = study.proposers()
    for name in methods:
        if name in LEARNED:
            check_seed(args.seed, [proposers[name].data_seed])
    commit = git_commit()  # read before the scenes run: HEAD may move meanwhile
    figures, errors, failures = run_study(study, proposers, args.scenes, executor)
    checkpoints = {name: {"path": str(p.checkpoint_path), "sha256": p.checkpoint_sha256}
                   for name, p in proposers.items() if getattr(p, "checkpoint_sha256", None)}
    report = {"scenes": args.scenes, "seed": args.seed, **dataclasses.asdict(policy), "turns": args.turns,
              "selection": selection_settings(policy), "methods": figures, "errors": errors,
              "failed_scenes": [{"scene": f.key, "seed": scene_seed(args.seed, f.key), "error": f.error} for f in failures],
              "checkpoints": checkpoints, "workcell": workcell_record(config), "git_commit": commit}
    write_json_atomic(args.report, report)
    if failures:
        died = "; ".join(f"scene {f.key}: {f.error}" for f in failures)
        raise StudyIncomplete(f"{len(failures)} scene(s) died on every try ({died}); {args.report} holds the other "
                              f"{args.scenes - len(failures)}")
    lines = [f"{name} σ={sigma}: {_eval_figures(r)}, antipodal without the collision mask {r['antipodal_unmasked_mean']:.3f}, "
             f"{r['time_ms']:.0f} ms/scene; full top-10: {_eval_figures(r['top10']) if 'top10' in r else 'not judged'}"
             for name, by in report["methods"].items() for sigma, r in by.items()]
    return "\n".join(lines + [f"-> {args.report}"])


def _eval_figures(cell: dict) -> str:
    """A cell's means with the grasps they are taken over (per scene, and per scene of CROWDED objects or more)."""
    crowded = cell["grasps_per_crowded_scene"]
    per_crowded = "" if crowded is None else f", {crowded:.1f} on scenes of {CROWDED}+ objects"
    return (f"antipodal {cell['antipodal_mean']:.3f}, collision-free {cell['collision_free_rate']:.1%} "
            f"({cell['grasps_per_scene']:.1f} grasps a scene{per_crowded})")


def _sigmas(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise EvaluationError(f"--noise-sigma expects comma-separated numbers, got {text!r}") from None
    if not values or any(not np.isfinite(v) or v < 0 for v in values):
        raise EvaluationError(f"--noise-sigma expects numbers >= 0, got {text!r}")
    return values


def run_top_down(args: argparse.Namespace) -> str:
    curve = graspable_fractions(args.dataset)
    if args.plot is not None:
        plot_top_down(curve, args.plot)
    if args.json is not None:
        write_json_atomic(args.json, curve.as_dict())
    return format_curve(curve)


def run_label_coverage(args: argparse.Namespace) -> str:
    config = load_workcell_config(args.config)
    if args.resting and args.left is not None:
        raise TrialError("--resting and --left are two different reports: give one of them")
    if args.left is not None:
        report = left_report(read_json(args.left), _library(args), config, str(args.left))
        text = format_left(report)
    elif args.resting:
        report = resting_report(_library(args), config, args.seed)
        text = format_resting(report)
    else:
        report = coverage_report(_library(args), args.objects, args.rounds, args.seed, config)
        text = format_coverage(report)
    if args.json is not None:
        write_json_atomic(args.json, report)
    return text


def run_generate(args: argparse.Namespace) -> str:
    executor = _executor(args)
    config = load_workcell_config(args.config)
    objects = "default" if args.objects is None else str(args.objects.resolve())
    store, params = prepare(args.out, args.seed, args.views, args.noise_sigma, objects, config, args.approach_rule)
    card = generate(store, params, config, args.scenes, args.workers, executor)
    return f"{card['scenes']} scenes, {card['viewed_points']} labelled points, classes {card['class_histogram']} -> {args.out}"


def _library(args: argparse.Namespace) -> list[ObjectModel]:
    """The object set of `--objects-from`, or the default library's `--families` (all, trained or held-out)."""
    if args.objects_from is None:
        return family_split(default_library(), getattr(args, "families", "all"))
    return load_object_folder(args.objects_from, scale=args.objects_scale, mass=args.objects_mass)


def run_scene(args: argparse.Namespace, *, with_robot: bool, html: Path | None) -> str:
    """Capture one scene (and its replay) in memory, then write it; returns the summary line."""
    config = load_workcell_config(args.config)
    library = _library(args)
    meshcat = start_meshcat() if html is not None else None
    start = time.perf_counter()
    record = capture_scene(
        library, args.objects, args.seed, config, noise_sigma=args.noise_sigma, with_robot=with_robot, meshcat=meshcat
    )
    elapsed = time.perf_counter() - start
    record.save(args.out)
    if meshcat is not None:
        show_cloud(meshcat, "viewed_cloud", record.viewed_points, rgb=_id_colours(record.viewed_ids))
        save_html(meshcat, html)
    return f"{record.summary()}; {elapsed:.1f} s wall -> {args.out}" + (f", replay {html}" if html else "")


def _id_colours(ids: np.ndarray) -> np.ndarray:
    """A stable colour per object id; workcell points grey."""
    palette = np.random.default_rng(7).uniform(0.2, 1.0, (64, 3))
    colours = palette[np.mod(ids, 64)]
    colours[ids < 0] = 0.55
    return colours


def check_outputs(args: argparse.Namespace) -> None:
    """Every output path of the command, checked before its work (s4g_drake.outputs.check_output); `clear`
    also refuses to replace an existing report unless told to resume or overwrite it."""
    for name, folder in OUTPUTS[args.command]:
        if getattr(args, name) is not None:
            check_output(getattr(args, name), f"--{name}", folder=folder)
    if args.command == "clear" and args.report.exists() and not (args.resume or args.overwrite):
        raise OutputError(f"--report {args.report} exists: pass --resume to continue it or --overwrite to replace it")


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line each, as the errors are; the object loader's piece counts as a note."""
    label = "note" if issubclass(category, ObjectPiecesWarning) else "warning"
    print(f"s4g-drake: {label}: {message}", file=sys.stderr)


def _report_command(argv: list[str]) -> str:
    """The `report` invocation as its Commands section lists it: its `--command` lines stand above it, so
    they are left out of it and its line stays readable."""
    kept, skip = [], False
    for arg in argv:
        if skip or arg == "--command":
            skip = not skip
        elif not arg.startswith("--command="):
            kept.append(arg)
    return shlex.join(["s4g-drake", *kept]) + ("   # with each line above as --command" if len(kept) < len(argv) else "")


def main(argv: list[str] | None = None) -> int:
    """Run one command: exit status 0; a bad input gets one line and 2, a run stopped or left incomplete by
    dead workers 1, and Ctrl-C 130."""
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        if getattr(args, "strict", False):
            warnings.simplefilter("error", CloudWarning)
        try:
            check_outputs(args)
            _run(args, argv)
        except USER_ERRORS as error:
            print(f"s4g-drake: error: {error}", file=sys.stderr)
            return 2
        except (GenerationError, StudyIncomplete) as error:
            print(f"s4g-drake: error: {error}", file=sys.stderr)
            return 1
        except KeyboardInterrupt as interruption:
            print(f"s4g-drake: interrupted{f': {interruption}' if str(interruption) else ''}", file=sys.stderr)
            return 130
    return 0


def _run(args: argparse.Namespace, argv: list[str] | None) -> None:
    """The command's work, its summary printed."""
    if args.command == "demo":
        method = "s4g" if DEFAULT_CHECKPOINT.is_file() else "antipodal"
        print(run_clear(args, method=method, report=args.out / "trial.json", html=args.out / "replay.html", rounds=1, max_attempts=15))
    elif args.command == "clear":
        print(run_clear(args, method=parse_methods(args.method, METHODS + ORACLES)[0], report=args.report, html=args.html, rounds=args.rounds, max_attempts=args.max_attempts))
    elif args.command == "evaluate":
        print(run_evaluate(args))
    elif args.command == "scene":
        print(run_scene(args, with_robot=False, html=args.html))
    elif args.command == "generate":
        print(run_generate(args))
    elif args.command == "train":
        options = TrainOptions(
            args.data, args.out, args.config, args.epochs, args.batch_size, lr=args.lr, seed=args.seed,
            resume=args.resume, threads=args.threads, init=args.init, halve_every=args.halve_every, targets=args.targets,
            device=args.device, workers=args.workers, save_every=args.save_every,
        )
        print(json.dumps(train(options), indent=1))
    elif args.command == "detect":
        print(run_detect(args))
    elif args.command == "train-baseline":
        print(json.dumps(train_classifier(args.kind, args.data, args.out, args.epochs, args.seed, scenes=args.scenes,
                                          batch_size=args.batch_size, resume=args.resume, threads=args.threads), indent=1))
    elif args.command == "report":
        line = _report_command(argv if argv is not None else sys.argv[1:])
        written = write_results(args.eval, args.trials, args.out, [*args.commands, line], args.more_evals, args.top_down, args.pools,
                                args.push_pairs)
        print(f"-> {written}")
    elif args.command == "top-down":
        print(run_top_down(args))
    elif args.command == "label-coverage":
        print(run_label_coverage(args))
    elif args.command == "training-report":
        print(write_training_report(args.checkpoint, args.runs, args.data, args.out, args.commands))
    elif args.command == "show-labels":
        print(show_labels(args.dataset, args.scene, args.view, args.top, args.html))


if __name__ == "__main__":
    sys.exit(main())
