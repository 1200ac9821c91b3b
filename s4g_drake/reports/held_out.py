"""`s4g-drake evaluate` as a study: each held-out scene one task on an executor (s4g_drake.executors).

A task makes its scene and tallies every method on it (`evaluation.tally`); the cells of all the scenes,
merged in scene order, are those one pass over the scenes gives, so the report is the same on any
executor. A scene whose worker died on every try is left out of the figures and named in the report.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from s4g_drake.executors import ExecutorSpec, Failure, Work, open_executor
from s4g_drake.grasping.methods import make_proposer
from s4g_drake.grasping.selection import SelectionPolicy
from s4g_drake.reports.evaluation import Proposer, make_scene, merge_cells, summarise, tally
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects.model import ObjectModel

SceneTally = tuple[dict, list[str]]  # a scene's cells (evaluation.tally) and its methods' errors


@dataclass(frozen=True, eq=False)
class HeldOutStudy:
    """What an evaluation asks for, picklable, so that any process rebuilds its scenes and methods;
    `policy` selects every method's grasps."""

    seed: int
    methods: tuple[str, ...]
    sigmas: tuple[float, ...]
    library: tuple[ObjectModel, ...]
    config: WorkcellConfig
    checkpoint: Path | None
    baseline_dir: Path
    turns: int
    policy: SelectionPolicy = SelectionPolicy()

    def proposers(self) -> dict[str, Proposer]:
        """Each method's proposer: the S4G checkpoint for s4g, `<baseline_dir>/<name>.pt` for a learned baseline."""
        return {name: make_proposer(name, self.checkpoint if name == "s4g" else None, baseline_dir=self.baseline_dir,
                                    turns=self.turns) for name in self.methods}


def scene_tally(index: int, study: HeldOutStudy, proposers: dict[str, Proposer]) -> SceneTally:
    """Held-out scene `index` made and judged for every method and noise level."""
    errors: list[str] = []
    scene = make_scene(index, study.seed, study.library, study.config, study.sigmas)
    cells = tally(proposers, iter([scene]), study.sigmas, study.config,
                  on_error=lambda name, seed, e: errors.append(f"{name} on scene {seed}: {e}"), policy=study.policy)
    return cells, errors


def remote_scene_tally(index: int, study: HeldOutStudy) -> SceneTally:
    """`scene_tally` in another process, with proposers of its own."""
    return scene_tally(index, study, study.proposers())


def run_study(study: HeldOutStudy, proposers: dict[str, Proposer], scenes: int, executor: ExecutorSpec,
              progress: bool = True) -> tuple[dict, list[str], list[Failure]]:
    """Scenes 0..scenes-1 on `executor`: the methods' report (`evaluation.summarise`), their errors in
    scene order, and the scenes that died on every try."""
    finished: dict[int, SceneTally] = {}
    bar = tqdm(total=scenes, desc="held-out scenes", unit="scene", disable=not progress)

    def keep(index: int, result: SceneTally) -> None:
        finished[index] = result
        bar.update()

    try:
        with open_executor(executor) as run:
            work = Work(remote_scene_tally, (study,), lambda index: scene_tally(index, study, proposers))
            failures = run.map(work, range(scenes), keep)
    finally:
        bar.close()
    cells: dict = {}
    for index in sorted(finished):
        merge_cells(cells, finished[index][0])
    errors = [error for index in sorted(finished) for error in finished[index][1]]
    return summarise(cells, study.methods, study.sigmas), errors, failures
