"""`s4g-drake clear`: simulated bin-clearing trials (the paper's robot protocol) and their report.

Each round draws `objects` objects at random from the object set, drops and settles them in the bin
(with the arm at home), and runs the clearing diagram (s4g_drake.clearing.diagram) until the bin is empty,
`max_attempts` executed attempts are spent, or MAX_IDLE detections in a row found no executable grasp
(the report's `attempts` are executed grasps, as the paper's; `detections_without_grasp` counts the rest). The simulation advances in CHUNK-second pieces; after each piece
the object poses and the planner's log are kept, so a simulation exception (a solver failure, a
penetration blow-up, a planner input a system refuses) ends only the attempt in progress: it is logged as `simulation_error` with its
cause, the diagram is rebuilt from the last good poses, and the round goes on. The report is
rewritten atomically after every round, so a killed trial leaves what it completed, and
`run_trials(resume=True)` (`clear --resume`) runs the rounds missing from a report made with the same
options and checkpoint. Each round records the commit that ran it. The rounds run on an executor
(s4g_drake.executors): here, one after another, or as Ray tasks (`play_round`), merged into the report as
they finish; a round whose worker died twice is listed in the report's `failed_rounds`.

With `max_pushes` > 0 (the default; `clear --no-push` sets 0, the paper's protocol), a detection without
an executable grasp may push an object aside (s4g_drake.motion.push) before the next observation, at
most `max_pushes` times a round, on the `push_after`-th such detection in a row; the pushes are records
of their own (`kind` "push"), counted per round and in all (`pushes`, `push_failures`, and `drags`:
those that pressed on an object's top), and spend no attempt.

With `sleep` (the default policy; `clear --no-sleep` sets None), resting objects away from the robot and
from anything moving are put to sleep between simulator advances (s4g_drake.world.sleeping): locked and out
of contact with the workcell, so the resting pile costs little simulation while the arm works elsewhere.

After a round every executed grasp is judged against the complete scene its attempt observed, by
Table 1's rule (`judge_attempts`): the report's `judged` counts, per outcome, the grasps the contact
model accepts, so a slip of a grasp the labels call good (the simulated grip is stricter than the
model) is told from a slip of a bad one. Each logged record holds the objects' names and poses it
observed and the judge's seed, so `rejudge_attempt` rebuilds that complete scene offline, from the
report alone, and gives the same judgement. `hand_error` gives how far the hand stood from its planned
grasp when the approach ended (median and p90, mm and degrees).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from tqdm import tqdm

from s4g_drake import REPO_ROOT
from s4g_drake.clearing.diagram import ClearingCell, build_clearing_diagram, dropoff_configurations
from s4g_drake.clearing.planner import MAX_IDLE, MAX_PUSHES, PUSH_AFTER, PlannerState, after_failure
from s4g_drake.clearing.records import FAILURE_KINDS, GRASP, PUSH_FAILED, PUSH_KIND, AttemptRecord, executed_count, push_count, trailing_idle
from s4g_drake.contact.judge import Judgement, judge_grasps, scene_judge
from s4g_drake.executors import ExecutorSpec, Failure, Work, open_executor
from s4g_drake.grasping.methods import ORACLES, make_proposer
from s4g_drake.grasping.selection import SelectionPolicy, settings as selection_settings
from s4g_drake.motion.push import TOP
from s4g_drake.motion.reachability import ReachabilityChecker
from s4g_drake.outputs import write_json_atomic
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.replay import Replay, add_grasp_marker, add_push_marker
from s4g_drake.world.scenes import SceneError, scene_seed, synthesize_scene, validate_request
from s4g_drake.world.sleeping import Sleeper, SleepPolicy, station_sleeper

Observer = Callable[[ClearingCell, Simulator], None]
CHUNK = 1.0
SIM_SECONDS_PER_ATTEMPT = 40.0
REPLAY_ON_RAY = "--html records the rounds in this process: it needs --executor serial"


class TrialError(ValueError):
    """A trial request that cannot run (sizes, object set)."""


@dataclass(frozen=True)
class TrialOptions:
    """A trial request; `policy` selects the grasps (a report records its options at its top level)."""

    rounds: int = 1
    objects: int = 10
    max_attempts: int = 15
    seed: int = 0
    method: str = "s4g"
    noise_sigma: float = 0.003
    checkpoint: Path | None = None
    policy: SelectionPolicy = SelectionPolicy()
    turns: int = 1
    avoid_failed: bool = False
    max_idle: int = MAX_IDLE
    max_pushes: int = MAX_PUSHES
    sleep: SleepPolicy | None = SleepPolicy()
    push_after: int = PUSH_AFTER


@dataclass(frozen=True)
class RoundResult:
    index: int
    seed: int
    placed: int
    delivered: int
    records: tuple[AttemptRecord, ...]
    sim_time: float
    wall_time: float
    errors: tuple[str, ...]
    attempt_walls: tuple[float, ...]
    git_commit: str
    drawn: tuple[tuple[str, str, bool], ...] = ()  # (name, family, delivered) of each object; () in reports that predate it


def attempt_wall_seconds(records: tuple[AttemptRecord, ...], clock: list[tuple[float, float]]) -> tuple[float, ...]:
    """Wall seconds each attempt took, interpolated from the round's (sim time, wall time) samples."""
    if len(clock) < 2:
        return (0.0,) * len(records)
    sim, wall = np.array(clock).T
    return tuple(float(np.interp(r.sim_end, sim, wall) - np.interp(r.sim_start, sim, wall)) for r in records)


def validate(opts: TrialOptions, library: list[ObjectModel]) -> None:
    """Clear errors before any work: sizes, and an object set big enough for one draw."""
    for name in ("rounds", "objects", "max_attempts", "max_idle"):
        if getattr(opts, name) < 1:
            raise TrialError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(opts, name)}")
    if opts.turns != 1 and opts.method != "s4g":
        raise TrialError(f"--turns applies to the s4g method only, not {opts.method}")
    if opts.method in ORACLES and opts.checkpoint is not None:
        raise TrialError(f"{opts.method} proposes the contact model's grasps on the true scene; it takes no --checkpoint")
    if opts.max_pushes < 0:
        raise TrialError(f"--max-pushes must be >= 0, got {opts.max_pushes}")
    if opts.max_pushes > 0 and not 1 <= opts.push_after <= opts.max_idle:
        raise TrialError(f"--push-after must be from 1 to --max-idle ({opts.max_idle}), where the round would end first; "
                         f"got {opts.push_after}")
    if not library:
        raise TrialError("the object set holds no usable object")
    if opts.objects > len(library):
        raise TrialError(f"--objects {opts.objects} is larger than the object set ({len(library)} objects)")


def run_trials(opts: TrialOptions, library: list[ObjectModel], config: WorkcellConfig, report_path: Path,
               meshcat: Meshcat | None = None, progress: bool = True, resume: bool = False,
               observe: Observer | None = None, executor: ExecutorSpec = ExecutorSpec()) -> dict:
    """Run every round on `executor`, rewriting the report after each; returns the final report.

    With `resume`, the rounds already in `report_path` (written by the same request, on any executor) are
    kept and only the missing ones run; a report from other options or another checkpoint is refused. A
    replay (`meshcat`) records the rounds in this process, one after another, and is published to it at
    the end (Replay): it needs the serial executor. `observe(cell, simulator)`, when given, is called on
    each round's simulator before it runs in this process (to attach a monitor, as `python -m
    s4g_drake.bench clear` does to time the planner's phases).
    """
    validate(opts, library)
    if meshcat is not None and executor.kind != "serial":
        raise TrialError(REPLAY_ON_RAY)
    validate_request(library, opts.objects, config)
    commit = git_commit()  # the code that runs, read before the rounds (HEAD may move while they run)
    proposer = make_proposer(opts.method, opts.checkpoint, seed=opts.seed, turns=opts.turns, config=config)
    results = load_rounds(report_path, opts, proposer, config, library) if resume and Path(report_path).exists() else []
    checker = ReachabilityChecker(config)
    q_dropoff = dropoff_configurations(checker, config)
    todo = [r for r in range(opts.rounds) if r not in {result.index for result in results}]
    bar = tqdm(total=opts.rounds, initial=len(results), desc="rounds", unit="round", disable=not progress)
    replay = Replay(meshcat) if meshcat is not None else None

    def here(index: int) -> RoundResult:
        if replay is not None:
            replay.offset = sum(r.sim_time for r in results)  # this round's replay follows the earlier rounds'
        return _run_round(index, opts, library, config, proposer, checker, q_dropoff, replay, progress, commit, observe)

    def merge(index: int, result: RoundResult) -> None:
        results.append(result)
        results.sort(key=lambda r: r.index)
        write_json_atomic(report_path, build_report(opts, results, proposer, commit, config, library), indent=1)
        bar.update()

    try:
        with open_executor(executor) as run:
            failures = run.map(Work(play_round, (opts, library, config, commit), here), todo, merge)
    finally:
        bar.close()
        if replay is not None:
            replay.publish()
    report = build_report(opts, results, proposer, commit, config, library, failures)
    if failures:
        write_json_atomic(report_path, report, indent=1)
    return report


def play_round(index: int, opts: TrialOptions, library: list[ObjectModel], config: WorkcellConfig, commit: str) -> RoundResult:
    """Round `index` as a task in another process runs it: with its own proposer and arm checker, no replay
    and no progress bar (a round depends only on its seed, so it comes out as it does here)."""
    proposer = make_proposer(opts.method, opts.checkpoint, seed=opts.seed, turns=opts.turns, config=config)
    checker = ReachabilityChecker(config)
    return _run_round(index, opts, library, config, proposer, checker, dropoff_configurations(checker, config), None, False,
                      commit)


def round_clutter(library: list[ObjectModel], n_objects: int, config: WorkcellConfig, seed: int) -> tuple[list[ObjectModel], np.ndarray]:
    """A round's settled clutter and its objects' poses: `n_objects` drawn without replacement (re-drawn
    once if settling fails). A trial's round `r` starts from `round_clutter(..., scene_seed(opts.seed, r))`."""
    if n_objects > len(library):
        raise TrialError(f"{n_objects} objects asked for but the set holds {len(library)}")
    for attempt in range(2):
        draw = scene_seed(seed, attempt)
        rng = np.random.default_rng(draw)
        chosen = [library[i] for i in rng.choice(len(library), n_objects, replace=False)]
        try:
            scene = synthesize_scene(chosen, n_objects, draw, config, with_robot=True)
            return scene.objects, scene.poses
        except (SceneError, RuntimeError) as error:
            last = error
    raise TrialError(f"round seed {seed}: the clutter could not be settled ({last})")


@dataclass
class _Progress:
    """The round's last good point: the planner's state, finite object poses and the simulated time, kept
    after every CHUNK so that a failure loses only the stretch since."""

    state: PlannerState
    poses: np.ndarray
    time: float


def _run_round(index, opts, library, config, proposer, checker, q_dropoff, replay: Replay | None, progress, commit: str,
               observe: Observer | None = None) -> RoundResult:
    """One round, simulated from t = 0: its outcome depends only on its seed, never on the rounds before it
    (their length would otherwise set the phase of the plant's step and the planner's period). Its replay
    is placed at the `replay`'s offset, after the earlier rounds'."""
    seed = scene_seed(opts.seed, index)
    objects, poses = round_clutter(library, opts.objects, config, seed)
    wall = time.perf_counter()
    good, errors, clock = _Progress(PlannerState(), poses, 0.0), [], []
    bar = tqdm(total=opts.max_attempts, desc=f"round {index + 1}/{opts.rounds}", disable=not progress, leave=False)
    prefix = f"round_{index:02d}"
    budget = SIM_SECONDS_PER_ATTEMPT * opts.max_attempts
    while True:
        cell = build_clearing_diagram(config, objects, proposer, checker, q_dropoff, max_attempts=opts.max_attempts,
                                      seed=seed, noise_sigma=opts.noise_sigma, meshcat=None if replay is None else replay.meshcat,
                                      meshcat_prefix=prefix, replay=replay, policy=opts.policy,
                                      avoid_failed=opts.avoid_failed, max_idle=opts.max_idle, max_pushes=opts.max_pushes,
                                      push_after=opts.push_after)
        try:
            simulator, context = _start(cell, good.poses, good.state)
            if observe is not None:
                observe(cell, simulator)
            sleeper = None if opts.sleep is None else station_sleeper(cell.parts, objects, opts.sleep)
            _advance(cell, simulator, context, budget, bar, clock, good, sleeper)
            break
        except (RuntimeError, ValueError) as error:
            errors.append(f"{type(error).__name__}: {str(error).splitlines()[0]}")
            good.state = after_failure(good.state, good.time, errors[-1])
        records = good.state.records
        if executed_count(records) >= opts.max_attempts or trailing_idle(records) >= opts.max_idle or good.time >= budget:
            break
    bar.close()
    if replay is not None:
        _finish_replay(replay, prefix, good.time, good.state.records, last=index == opts.rounds - 1)
    delivered = _in_dropoff(good.poses, config)
    records = judge_attempts(good.state.records, library, config, seed)
    return RoundResult(index, seed, len(objects), int(delivered.sum()), records, good.time, time.perf_counter() - wall,
                       tuple(errors), attempt_wall_seconds(records, clock), commit,
                       tuple((o.name, o.family, bool(d)) for o, d in zip(objects, delivered)))


def judge_attempts(records: tuple[AttemptRecord, ...], library: list[ObjectModel], config: WorkcellConfig,
                   seed: int) -> tuple[AttemptRecord, ...]:
    """Each executed grasp judged by Table 1's rule against the complete scene its attempt observed, as its
    record logged it (`rejudge_attempt`; the complete cloud drawn from the round's `seed` and the
    attempt's index, kept as the record's `judge_seed`).

    A slipped grasp the judge scores > 0 is a gap between the contact model and the simulated grip; one
    it scores 0 (colliding, empty, or spanning two objects) was a bad grasp.
    """
    judged = []
    for record in records:
        if record.executed and record.grasp_pose and record.scene_poses:
            record = replace(record, judge_seed=scene_seed(seed, record.index))
            verdict = rejudge_attempt(record, library, config)
            record = replace(record, judged_antipodal=float(verdict.antipodal[0]),
                             judged_collision_free=bool(verdict.collision_free[0]))
        judged.append(record)
    return tuple(judged)


def rejudge_attempt(record: AttemptRecord, library: list[ObjectModel], config: WorkcellConfig) -> Judgement:
    """The Table 1 judgement of a logged grasp, from its record alone: the complete scene rebuilt from the
    record's object names (looked up in `library`, the trial's object set) and poses, its cloud drawn from
    the record's `judge_seed`, the hand at the grasp's pre-grasp opening (fully open for records without a
    width). A record of the trial's report gives back its own `judged_*`."""
    if not record.grasp_pose or not record.scene_poses or record.judge_seed is None:
        raise TrialError(f"attempt {record.index} cannot be judged: its record holds no "
                         f"{'grasp' if not record.grasp_pose else 'scene poses' if not record.scene_poses else 'judge seed'}")
    objects = objects_named(library, record.scene_objects)
    if len(objects) != len(record.scene_poses):
        raise TrialError(f"attempt {record.index} logs {len(objects)} object names for {len(record.scene_poses)} poses")
    judge = scene_judge(objects, np.array(record.scene_poses, float), config, record.judge_seed)
    width = GRIPPER.max_opening if record.grasp_width is None else record.grasp_width
    return judge_grasps(judge, GraspArray(np.array(record.grasp_pose, float)[None], [record.grasp_score], [width]))


def objects_named(library: list[ObjectModel], names: tuple[str, ...]) -> list[ObjectModel]:
    """The objects of `library` called `names`, in that order; a name it lacks, or holds twice, is refused."""
    objects = []
    for name in names:
        found = [o for o in library if o.name == name]
        if len(found) != 1:
            raise TrialError(f"the object set holds {len(found)} objects named {name!r} (pass the trial's --objects-from)")
        objects.append(found[0])
    return objects


def judged_by_outcome(records: list[AttemptRecord]) -> dict:
    """Per outcome of the judged attempts: how many, their mean judged antipodal score, and how many the judge accepts."""
    rows = {}
    for outcome in sorted({r.outcome for r in records if r.judged_antipodal is not None}):
        scores = [r.judged_antipodal for r in records if r.outcome == outcome and r.judged_antipodal is not None]
        rows[outcome] = {"attempts": len(scores), "antipodal_mean": float(np.mean(scores)),
                         "judged_viable": sum(s > 0 for s in scores)}
    return rows


def _start(cell: ClearingCell, poses: np.ndarray, state: PlannerState):
    """A simulator at the planner state's time."""
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    context.SetTime(state.entered)
    cell.set_object_poses(context, poses)
    cell.planner.set_planner_state(cell.planner.GetMyMutableContextFromRoot(context), state)
    simulator.Initialize()
    return simulator, context


def _advance(cell: ClearingCell, simulator: Simulator, context, budget: float, bar, clock: list, good: _Progress,
             sleeper: Sleeper | None = None) -> None:
    """Simulate until the planner is done (or the sim-time budget is spent), CHUNK by CHUNK, updating `good`;
    with a `sleeper`, each chunk in pieces of its check interval, the sleeper updated after each.

    A chunk that leaves non-finite object poses (a blown-up simulation) raises, so `good` keeps the last
    finite ones. `clock` gets a (sim time, wall time) sample per chunk, for the per-attempt wall times.
    """
    planner_context = cell.planner.GetMyContextFromRoot(context)
    clock.append((context.get_time(), time.perf_counter()))
    while not cell.planner.is_done(planner_context) and context.get_time() < budget:
        _advance_chunk(simulator, context, sleeper)
        poses = cell.object_poses(context)
        if not np.isfinite(poses).all():
            raise RuntimeError(f"the simulation left non-finite object poses at t = {context.get_time():.2f} s")
        good.state, good.poses, good.time = cell.planner.planner_state(planner_context), poses, context.get_time()
        clock.append((context.get_time(), time.perf_counter()))
        bar.n = executed_count(good.state.records)
        bar.refresh()


def _advance_chunk(simulator: Simulator, context, sleeper: Sleeper | None) -> None:
    """CHUNK seconds more, in the sleeper's check intervals when there is one."""
    end = context.get_time() + CHUNK
    if sleeper is None:
        simulator.AdvanceTo(end)
        return
    while context.get_time() < end - 1e-9:
        simulator.AdvanceTo(min(end, context.get_time() + sleeper.policy.interval))
        sleeper.update(context)


def _in_dropoff(poses: np.ndarray, config: WorkcellConfig) -> np.ndarray:
    b = config.dropoff_bin
    half = 0.5 * np.asarray(b.inner_size) + b.wall_thickness
    xyz = poses[:, :3, 3]
    return np.all(np.abs(xyz[:, :2] - np.asarray(b.center_xy)) <= half, axis=1) & (xyz[:, 2] < b.contents_top_z)


def _finish_replay(replay: Replay, prefix: str, end: float, records, last: bool) -> None:
    """Drop the round's poses after its `end` (a simulation that failed after its last good chunk), and
    show its models only during its span of the replay (the last round's stay to the end), and each
    attempt's grasp or push while it runs."""
    replay.truncate(end)
    replay.show_between(f"/drake/{prefix}", 0.0, None if last else end)
    for record in records:
        if record.grasp_pose:
            add_grasp_marker(replay, f"/drake/grasps/{prefix}/attempt_{record.index:02d}", np.array(record.grasp_pose),
                             record.sim_start, record.sim_end, success=record.outcome == "success")
        if record.push_start:
            add_push_marker(replay, f"/drake/pushes/{prefix}/attempt_{record.index:02d}", np.array(record.push_start),
                            np.array(record.push_end), record.sim_start, record.sim_end)


def _stats(values: list[float]) -> dict:
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))} if values else {"median": 0.0, "p90": 0.0}


def workcell_record(config: WorkcellConfig) -> dict:
    """The workcell as a report records it (the config's fields, as JSON reads them back)."""
    return json.loads(json.dumps(asdict(config)))


def library_record(library: list[ObjectModel]) -> dict:
    """The object set as a report records it: its size, its families and a digest of its objects' names,
    families and masses (the default library and one loaded with --objects-from, or scaled, differ)."""
    entries = sorted((o.name, o.family, round(float(o.mass), 6)) for o in library)
    digest = hashlib.sha256(json.dumps(entries).encode()).hexdigest()[:16]
    families = {f: sum(o.family == f for o in library) for f in sorted({o.family for o in library})}
    return {"objects": len(library), "families": families, "digest": digest}


def build_report(opts: TrialOptions, results: list[RoundResult], proposer, commit: str, config: WorkcellConfig,
                 library: list[ObjectModel], died: Sequence[Failure] = ()) -> dict:
    """The trial report; its key names are fixed (scripts read them). `workcell` is the scenario it ran in,
    `library` the object set its rounds drew from (`library_record`), `failed_rounds` the rounds whose
    worker died on every try (`died`; a resume runs them)."""
    records = [r for result in results for r in result.records]
    walls = [w for result in results for w in result.attempt_walls]
    successes = sum(r.outcome == "success" for r in records)
    attempts = sum(r.executed for r in records)
    placed, delivered = sum(r.placed for r in results), sum(r.delivered for r in results)
    failures = {kind: sum(r.outcome == kind for r in records) for kind in FAILURE_KINDS}
    perceived = [r for r in records if r.processing_ms > 0]
    checkpoint = getattr(proposer, "checkpoint_path", None)
    return {
        "method": opts.method, "rounds": len(results), "attempts": attempts, "successes": successes,
        "success_rate": successes / attempts if attempts else 0.0,
        "detections_without_grasp": _idle_count(records),
        "completion_rate": delivered / placed if placed else 0.0,
        "failures": failures,
        "repaired": {"attempts": sum(r.executed and r.repaired for r in records),
                     "successes": sum(r.outcome == "success" and r.repaired for r in records)},
        "cone_tier": {tier: {"attempts": sum(r.executed and r.in_cone is inside for r in records),
                             "successes": sum(r.outcome == "success" and r.in_cone is inside for r in records)}
                      for tier, inside in (("inside", True), ("outside", False))},
        "pushing": {"attempts": sum(r.executed and r.allowance > 0 for r in records),
                    "successes": sum(r.outcome == "success" and r.allowance > 0 for r in records)},
        "pushes": push_count(tuple(records)), "push_failures": sum(r.kind == PUSH_KIND and r.outcome == PUSH_FAILED for r in records),
        "drags": sum(r.kind == PUSH_KIND and r.push_contact == TOP for r in records),
        "timing_ms": {name: _stats([getattr(r, f"{name}_ms") for r in perceived])
                      for name in ("processing", "inference", "selection", "planning", "total")},
        "wall_per_attempt_s": _stats([w for w, r in zip(walls, records) if r.executed]),
        "simulation_per_attempt_s": _stats([w - r.total_ms / 1000 for w, r in zip(walls, records) if r.executed]),
        "per_round": [_round_row(r) for r in results],
        "failed_rounds": [{"round": f.key, "seed": scene_seed(opts.seed, f.key), "error": f.error} for f in died],
        "seed": opts.seed, "objects": opts.objects, "max_attempts": opts.max_attempts, "noise_sigma": opts.noise_sigma,
        **asdict(opts.policy),
        "turns": opts.turns,
        "avoid_failed": opts.avoid_failed,
        "max_idle": opts.max_idle,
        "push": opts.max_pushes > 0,
        "max_pushes": opts.max_pushes,
        "push_after": opts.push_after,
        "sleep": None if opts.sleep is None else asdict(opts.sleep),
        "selection": selection_settings(opts.policy),
        "git_commit": commit,
        "workcell": workcell_record(config),
        "library": library_record(library),
        "checkpoint": {"path": str(checkpoint) if checkpoint else None, "sha256": getattr(proposer, "checkpoint_sha256", None)},
        "judged": judged_by_outcome(records),
        "families": delivered_by_family(results),
        "hand_error": {unit: _stats([getattr(r, f"hand_error_{unit}") for r in records if getattr(r, f"hand_error_{unit}") is not None])
                       for unit in ("mm", "deg")},
        "attempt_log": [_log_entry(r) | {"total_ms": r.total_ms, "wall_s": w} for r, w in zip(records, walls)],
    }


def delivered_by_family(results: list[RoundResult]) -> dict:
    """Per object family, over the rounds that recorded their draw: objects placed and delivered (what the
    method can clear, e.g. the families the labels cannot grasp)."""
    drawn = [o for r in results for o in r.drawn]
    return {family: {"placed": sum(f == family for _, f, _ in drawn), "delivered": sum(f == family and d for _, f, d in drawn)}
            for family in sorted({f for _, f, _ in drawn})}


def _log_entry(record: AttemptRecord) -> dict:
    """An attempt as the report logs it: every field, the scene it observed included (`rejudge_attempt`)."""
    return asdict(record)


def _idle_count(records) -> int:
    """Detections without an executable grasp: the records that are neither an executed grasp nor a push."""
    return sum(r.kind == GRASP and not r.executed for r in records)


def _round_row(r: RoundResult) -> dict:
    successes = sum(a.outcome == "success" for a in r.records)
    return {"round": r.index, "seed": r.seed, "objects_placed": r.placed, "objects_delivered": r.delivered,
            "attempts": executed_count(r.records), "detections_without_grasp": _idle_count(r.records),
            "pushes": push_count(r.records), "successes": successes, "sim_time_s": r.sim_time, "wall_time_s": r.wall_time,
            "real_time_factor": r.sim_time / r.wall_time if r.wall_time else 0.0, "simulation_errors": list(r.errors),
            "git_commit": r.git_commit,
            "objects_drawn": [{"name": n, "family": f, "delivered": d} for n, f, d in r.drawn]}


RESUME_KEYS = ("method", "seed", "objects", "max_attempts", "noise_sigma", "workcell_filter", "occlusion_filter", "turns", "repair", "cone_filter", "align",
               "push_allowance", "avoid_failed", "seen_preference", "max_idle", "max_pushes", "push_after", "sleep")
PREDATES = {"workcell_filter": False, "occlusion_filter": False, "turns": 1, "repair": False, "cone_filter": False, "align": False,
            "push_allowance": 0.0, "avoid_failed": False, "seen_preference": False, "max_idle": MAX_IDLE,
            "max_pushes": 0, "push_after": 1, "sleep": None}  # what a report made before a key existed ran with


def _requested(opts: TrialOptions) -> dict:
    """The request as a report's top level records it: its options, its policy's flattened among them."""
    return asdict(opts) | asdict(opts.policy)


def load_rounds(report_path: Path, opts: TrialOptions, proposer, config: WorkcellConfig,
                library: list[ObjectModel]) -> list[RoundResult]:
    """The finished rounds of an earlier report of the same request (`run_trials(resume=True)`); a report
    that records another workcell or object set is refused (one from before reports recorded them is taken
    as this one's), and so is one whose rounds are not this request's (`_check_round_set`)."""
    try:
        report = json.loads(Path(report_path).read_text())
        rows, log = report["per_round"], report["attempt_log"]
        drawn = [(int(row["round"]), int(row["seed"])) for row in rows]
        report = PREDATES | report
        requested = _requested(opts)
        mismatched = [k for k in RESUME_KEYS if report[k] != requested[k]]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise TrialError(f"cannot resume from {report_path}: not a trial report ({error})") from error
    if mismatched:
        theirs = ", ".join(f"{k} {report[k]!r} (asked {requested[k]!r})" for k in mismatched)
        raise TrialError(f"cannot resume from {report_path}: it was run with {theirs}")
    sha = getattr(proposer, "checkpoint_sha256", None)
    if report.get("checkpoint", {}).get("sha256") != sha:
        raise TrialError(f"cannot resume from {report_path}: it was run with another checkpoint "
                         f"(sha256 {report.get('checkpoint', {}).get('sha256')}, this one {sha})")
    if report.get("workcell", workcell_record(config)) != workcell_record(config):
        raise TrialError(f"cannot resume from {report_path}: it was run in another workcell (pass its --config)")
    if report.get("library", library_record(library)) != library_record(library):
        raise TrialError(f"cannot resume from {report_path}: it drew from another object set "
                         f"({report['library']['objects']} objects, digest {report['library']['digest']}; pass its --objects-from)")
    _check_round_set(report_path, drawn, opts)
    return _rounds_from_report(rows, log, report.get("git_commit", "unknown"))


def _check_round_set(report_path: Path, drawn: list[tuple[int, int]], opts: TrialOptions) -> None:
    """Refuse a report's rounds, (index, seed) each, unless each is a distinct round below `opts.rounds`
    drawn from its seed of `opts.seed` (rounds may be missing: a resume runs them)."""
    indices = [index for index, _ in drawn]
    if any(i >= opts.rounds for i in indices):
        raise TrialError(f"cannot resume from {report_path}: it already holds round {max(indices)}, beyond --rounds {opts.rounds} "
                         f"(rounds 0 to {opts.rounds - 1})")
    if len(set(indices)) < len(indices):
        raise TrialError(f"cannot resume from {report_path}: it holds round {next(i for i in indices if indices.count(i) > 1)} twice")
    foreign = [(i, seed) for i, seed in drawn if seed != scene_seed(opts.seed, i)]
    if foreign:
        index, seed = foreign[0]
        raise TrialError(f"cannot resume from {report_path}: its round {index} was drawn from seed {seed}, not from "
                         f"{scene_seed(opts.seed, index)}, that round's seed under --seed {opts.seed}")


def _rounds_from_report(rows: list[dict], log: list[dict], commit: str) -> list[RoundResult]:
    """RoundResults from a report's per-round rows and its attempt log (each round's entries in order)."""
    results, start = [], 0
    for row in rows:
        count = row["attempts"] + row["detections_without_grasp"] + row.get("pushes", 0)
        entries = log[start:start + count]
        start += count
        records = tuple(record_from_log(e) for e in entries)
        results.append(RoundResult(row["round"], row["seed"], row["objects_placed"], row["objects_delivered"], records,
                                   row["sim_time_s"], row["wall_time_s"], tuple(row["simulation_errors"]),
                                   tuple(e["wall_s"] for e in entries), row.get("git_commit", commit),
                                   tuple((o["name"], o["family"], bool(o["delivered"])) for o in row.get("objects_drawn", []))))
    if start != len(log):
        raise TrialError(f"the report's attempt log holds {len(log)} entries, its rounds {start}")
    return results


def record_from_log(entry: dict) -> AttemptRecord:
    """The AttemptRecord of a report's attempt-log entry, its nested lists as tuples; fields an older
    report lacks (the scene, its names and judge seed before they were logged) keep their defaults."""
    values = {k: v for k, v in entry.items() if k in AttemptRecord.__dataclass_fields__}
    values["grasp_pose"] = tuple(map(tuple, entry["grasp_pose"]))
    values["scene_poses"] = tuple(tuple(map(tuple, pose)) for pose in entry.get("scene_poses", ()))
    values["scene_objects"] = tuple(entry.get("scene_objects", ()))
    values.update({key: tuple(entry.get(key, ())) for key in ("push_start", "push_end")})
    return AttemptRecord(**values)


def git_commit() -> str:
    """The commit of the running code (HEAD of the repository), or "unknown" outside a git checkout."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
