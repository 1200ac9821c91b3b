"""`s4g-drake report`: docs/results.md in the paper's layout, from an evaluation report and trial reports.

* Table 1 (grasp quality in simulation): one row per evaluated method, the antipodal score and the
  collision-free rate of its top-10 grasps without noise (σ = 0) and with noise (the largest other
  level evaluated), its scenes and median time per scene; then the same per density class. The
  paper's rows follow, marked "paper".
* Table 2 (bin clearing): one row per trial report, its success and completion rates, attempts and
  median processing / inference / total time per attempt, with the paper's S4G robot row. Below it,
  the executed grasps by their contacts on the complete scene (`contact_rows`): how many had contacts
  whose cosines multiply to the friction cone's bound or more, less, or collided, and how often each
  kind held.
  That separates what the detector chose from what the execution made of it.
* Figures beside the Markdown (docs/results/ for docs/results.md): per-method antipodal score
  distributions, when the evaluation report carries per-grasp values under the optional key
  "antipodal_values", and success / completion per round.
* Fig. 4 (SE(3) against top-down grasping), when given the JSON of `s4g-drake top-down`: the fraction
  of graspable objects reachable within θ of vertical per density, beside the paper's 63.38 % at 15°,
  and the plot drawn beside that JSON (same stem, .png) when there is one.
* The exact commands that produced the inputs, as given by the caller.

Inputs are validated when loaded, before anything is written; a missing key raises
`ReportInputError` naming the file and the key. Every file is written atomically. matplotlib is
imported where a figure is drawn, so importing this module (as the CLI does) stays cheap.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from s4g_drake.clearing.planner import MAX_IDLE, PUSH_AFTER
from s4g_drake.grasping.selection import friction_cone_cos
from s4g_drake.outputs import write_atomic
from s4g_drake.reports.evaluation import CROWDED
from s4g_drake.reports.push_comparison import load_pair, push_section
from s4g_drake.reports.report_pages import MISSING, JsonReader, ReportInputError, markdown_table, read_json, workcell_mark

EVAL_KEYS = ("scenes", "seed", "methods", "errors")
CELL_KEYS = ("antipodal_mean", "collision_free_rate", "scenes", "grasps", "scenes_without_grasps", "failures", "time_ms")
TRIAL_KEYS = ("method", "rounds", "attempts", "successes", "success_rate", "completion_rate", "failures", "timing_ms",
              "per_round", "seed", "git_commit", "checkpoint", "attempt_log")
TIMING_NAMES = ("processing", "inference", "selection", "planning", "total")
ROUND_KEYS = ("round", "attempts", "successes", "objects_placed", "objects_delivered")
VALUES_KEY = "antipodal_values"
UNMASKED_KEY = "antipodal_unmasked_mean"
CI_KEYS = ("antipodal_ci95", "collision_free_ci95")  # optional: scene-bootstrap 95 % intervals (s4g_drake.reports.evaluation)
TOP10_KEY = "top10"  # optional: the full top-10's cell (the policy's tiers in order)
CROWDED_KEY = "grasps_per_crowded_scene"  # optional: grasps a scene on scenes of CROWDED objects or more
SCORES_PNG, ROUNDS_PNG = "antipodal_scores.png", "success_per_round.png"
SETTING_CODES = (  # (code, what it means): the short marks of a row's selection and clearing settings
    ("W", "workcell filter: the known bins and table are obstacles"),
    ("O", "occlusion filter: no hand in the space the view hides"),
    ("C", "friction-cone preference: grasps whose seen contacts lie in the cone first"),
    ("A", "alignment: without an in-cone grasp, candidates turned into the cone"),
    ("V", "in view first: grasps whose hand stays in view first"),
    ("M", "centred: grasps centred on their seen contacts"),
    ("R", "repair fallback: colliding candidates cleared by small moves"),
    ("Tn", "S4G's n turned passes pooled"),
    ("Pn", "push allowance of n mm"),
    ("In", "a round ends after n idle detections in a row (MAX_IDLE otherwise)"),
    ("Sn", "up to n pushes a round"),
    ("Kn", "a push on the n-th idle detection in a row (PUSH_AFTER otherwise)"),
    ("N", "no repeats: grasps near a failed one left out"),
)


def setting_codes(data: dict, method: str) -> list[str]:
    """The SETTING_CODES a report's settings earn, in that order; a report from before a key existed ran
    without it."""
    flags = {"W": data.get("workcell_filter", False), "O": data.get("occlusion_filter", False),
             "C": data.get("cone_filter", False), "A": data.get("align", False), "V": data.get("seen_preference", False),
             "M": data.get("selection", {}).get("centring", False), "R": data.get("repair", False)}
    codes = [code for code, on in flags.items() if on]
    codes += [f"T{data['turns']}"] if method == "s4g" and data.get("turns", 1) > 1 else []
    codes += [f"P{1000 * data['push_allowance']:.0f}"] if data.get("push_allowance", 0.0) else []
    codes += [f"I{data['max_idle']}"] if data.get("max_idle", MAX_IDLE) != MAX_IDLE else []
    codes += [f"S{data['max_pushes']}"] if data.get("max_pushes", 0) else []
    codes += [f"K{data.get('push_after', 1)}"] if data.get("max_pushes", 0) and data.get("push_after", 1) != PUSH_AFTER else []
    return codes + (["N"] if data.get("avoid_failed", False) else [])


def filter_mark(data: dict, method: str) -> str:
    """A row label's settings mark: " [W C A]" etc. (SETTING_CODES, the legend above the tables), "" for none."""
    codes = setting_codes(data, method)
    return f" [{' '.join(codes)}]" if codes else ""


def settings_legend() -> str:
    """The legend of the row labels' setting codes, one line."""
    return "Settings in a row's label: " + "; ".join(f"**{code}** {what}" for code, what in SETTING_CODES) + "."


PAPER_TABLE1 = (  # method, antipodal w/o noise, collision-free w/o noise, antipodal w/ noise, collision-free w/ noise
    ("GPD (3 channels)", 0.5947, 0.4707, 0.5802, 0.4000),
    ("GPD (12 channels)", 0.5883, 0.4527, 0.5946, 0.4044),
    ("PointNetGPD", 0.5718, 0.4241, 0.6376, 0.4117),
    ("S4G", 0.7364, 0.4702, 0.7354, 0.5332),
)
PAPER_TABLE2 = ("S4G", 0.771, 0.925, 5804.0, 12.60, 5817.0)  # real robot: success, completion, processing, inference, total


@dataclass(frozen=True, eq=False)
class EvalCell:
    """One (method, noise level[, density]) cell of an evaluation report."""

    antipodal_mean: float
    collision_free_rate: float
    scenes: int
    grasps: int
    scenes_without_grasps: int
    failures: int
    time_ms: float
    by_density: dict[str, EvalCell]
    antipodal_values: np.ndarray | None
    antipodal_unmasked_mean: float | None = None
    antipodal_ci95: tuple[float, float] | None = None
    collision_free_ci95: tuple[float, float] | None = None
    top10: EvalCell | None = None
    grasps_per_crowded_scene: float | None = None


@dataclass(frozen=True, eq=False)
class EvalReport:
    """An `s4g-drake evaluate` report: cells by method, then by noise level σ."""

    path: Path
    scenes: int
    seed: int
    methods: dict[str, dict[float, EvalCell]]
    errors: tuple[str, ...]
    sources: dict[str, str] | None = None
    checkpoints: dict[str, str] | None = None

    def source(self, method: str) -> str:
        """The file a method's figures came from."""
        return (self.sources or {}).get(method, self.path.name)

    def noise_levels(self) -> tuple[float | None, float | None]:
        """(σ = 0 if evaluated, the largest other evaluated σ): the paper's w/o and w/ noise settings."""
        sigmas = {s for cells in self.methods.values() for s in cells}
        noisy = [s for s in sigmas if s > 0]
        return (0.0 if 0.0 in sigmas else None), (max(noisy) if noisy else None)

    def methods_with_values(self) -> list[str]:
        """The methods whose cells carry per-grasp antipodal values."""
        return [m for m, cells in self.methods.items() if any(c.antipodal_values is not None for c in cells.values())]


@dataclass(frozen=True)
class TimingStat:
    median: float
    p90: float


@dataclass(frozen=True)
class RoundRow:
    round: int
    attempts: int
    successes: int
    objects_placed: int
    objects_delivered: int


@dataclass(frozen=True, eq=False)
class TrialReport:
    """An `s4g-drake clear` report, as far as the results page needs it."""

    path: Path
    method: str
    rounds: int
    attempts: int
    successes: int
    success_rate: float
    completion_rate: float
    failures: dict[str, int]
    timing: dict[str, TimingStat]
    per_round: tuple[RoundRow, ...]
    seed: int
    git_commit: str
    checkpoint_path: str | None
    checkpoint_sha256: str | None
    mark: str = ""
    repaired: tuple[int, int] | None = None
    judged: dict[str, tuple[int, int]] = field(default_factory=dict)
    families: dict[str, tuple[int, int]] = field(default_factory=dict)
    contacts: dict[str, tuple[int, int]] = field(default_factory=dict)
    library: str = ""


def _antipodal_values(reader: JsonReader, data: dict, where: str) -> np.ndarray | None:
    """The optional per-grasp antipodal values of a cell."""
    if VALUES_KEY not in data:
        return None
    try:
        return np.asarray(data[VALUES_KEY], float).reshape(-1)
    except (TypeError, ValueError):
        raise ReportInputError(f"{reader.path}: {where}[{VALUES_KEY!r}] is not a list of numbers") from None


def _cell(reader: JsonReader, data: Any, where: str, nested: bool) -> EvalCell:
    n = {key: reader.number(data, key, where) for key in CELL_KEYS}
    by_density = reader.mapping(data, "by_density", where) if nested else {}
    return EvalCell(
        n["antipodal_mean"], n["collision_free_rate"], int(n["scenes"]), int(n["grasps"]), int(n["scenes_without_grasps"]),
        int(n["failures"]), n["time_ms"],
        {d: _cell(reader, c, f"{where}['by_density'][{d!r}]", nested=False) for d, c in by_density.items()},
        _antipodal_values(reader, data, where),
        reader.number(data, UNMASKED_KEY, where) if UNMASKED_KEY in data else None,
        *(reader.interval(data, key, where) for key in CI_KEYS),
        _cell(reader, reader.mapping(data, TOP10_KEY, where), f"{where}[{TOP10_KEY!r}]", nested=False) if TOP10_KEY in data else None,
        None if data.get(CROWDED_KEY) is None else reader.number(data, CROWDED_KEY, where),
    )


def _sigma(reader: JsonReader, text: str, method: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ReportInputError(f"{reader.path}: ['methods'][{method!r}] has a noise level that is not a number: {text!r}") from None


def load_eval(path: Path) -> EvalReport:
    """Read and validate an `s4g-drake evaluate` report."""
    reader, data = JsonReader(path), read_json(path)
    for key in EVAL_KEYS:
        reader.get(data, key)
    methods = reader.mapping(data, "methods")
    if not methods:
        raise ReportInputError(f"{reader.path}: ['methods'] holds no method")
    cells = {
        name: {_sigma(reader, s, name): _cell(reader, cell, f"['methods'][{name!r}][{s!r}]", nested=True)
               for s, cell in reader.mapping(methods, name, "['methods']").items()}
        for name in methods
    }
    stored = data.get("checkpoints", {})
    row = {name: name + filter_mark(data, name) + workcell_mark(data, unrecorded=None) for name in cells}  # variants are other rows
    checkpoints = {row[name]: str(stored[name]["sha256"]) for name in cells
                   if isinstance(stored.get(name), dict) and stored[name].get("sha256")}
    return EvalReport(reader.path, reader.integer(data, "scenes"), reader.integer(data, "seed"),
                      {row[name]: c for name, c in cells.items()}, tuple(str(e) for e in reader.sequence(data, "errors")),
                      checkpoints=checkpoints)


def merge_evals(reports: Sequence[EvalReport]) -> EvalReport:
    """One report from several evaluations of the same scenes (seed and count); each method keeps its source
    files. A later report's noise levels join an earlier one's of the same method when both ran the same
    checkpoint (or none), replacing a level evaluated twice; with another checkpoint the later method replaces
    the earlier one whole."""
    first = reports[0]
    for other in reports[1:]:
        if (other.seed, other.scenes) != (first.seed, first.scenes):
            raise ReportInputError(f"{other.path} evaluated {other.scenes} scenes of seed {other.seed}, but {first.path} "
                                   f"{first.scenes} of seed {first.seed}: only reports of the same scenes merge")
    methods, origins, checkpoints = {}, {}, {}
    for report in reports:
        for name, cells in report.methods.items():
            checkpoint = (report.checkpoints or {}).get(name)
            if name not in methods or checkpoints.get(name) != checkpoint:
                methods[name], origins[name] = {}, {}
            methods[name] |= cells
            origins[name] |= dict.fromkeys(cells, report.path.name)
            checkpoints.pop(name, None)
            if checkpoint is not None:
                checkpoints[name] = checkpoint
    sources = {name: ", ".join(dict.fromkeys(origin[sigma] for sigma in sorted(origin))) for name, origin in origins.items()}
    errors = tuple(e for report in reports for e in report.errors)
    return EvalReport(first.path, first.scenes, first.seed, methods, errors, sources, checkpoints)


def load_trial(path: Path) -> TrialReport:
    """Read and validate an `s4g-drake clear` report."""
    reader, data = JsonReader(path), read_json(path)
    for key in TRIAL_KEYS:
        reader.get(data, key)
    timing_ms = reader.mapping(data, "timing_ms")
    timing = {name: TimingStat(*(reader.number(reader.get(timing_ms, name, "['timing_ms']"), stat, f"['timing_ms'][{name!r}]")
                                 for stat in ("median", "p90")))
              for name in TIMING_NAMES}
    rounds = tuple(RoundRow(*(reader.integer(row, key, f"['per_round'][{i}]") for key in ROUND_KEYS))
                   for i, row in enumerate(reader.sequence(data, "per_round")))
    failures = reader.mapping(data, "failures")
    checkpoint = data["checkpoint"]
    return TrialReport(
        reader.path, str(data["method"]), reader.integer(data, "rounds"), reader.integer(data, "attempts"),
        reader.integer(data, "successes"), reader.number(data, "success_rate"), reader.number(data, "completion_rate"),
        {str(k): reader.integer(failures, k, "['failures']") for k in failures}, timing, rounds, reader.integer(data, "seed"),
        str(data["git_commit"]), reader.get(checkpoint, "path", "['checkpoint']"), reader.get(checkpoint, "sha256", "['checkpoint']"),
        filter_mark(data, str(data["method"])) + workcell_mark(data), _repaired(reader, data), _judged(reader, data), _families(reader, data),
        _contacts(reader, data), _library(data),
    )


def _library(data: dict) -> str:
    """The trial's object set in words ("52 objects, digest 75342ca0…"), or "" for a report from before
    trials recorded it."""
    library = data.get("library")
    if not isinstance(library, dict) or "digest" not in library:
        return ""
    return f"{library.get('objects', '?')} objects, digest {library['digest']}"


def _judged(reader: JsonReader, data: dict) -> dict[str, tuple[int, int]]:
    """Per outcome, (executed grasps, those the contact model accepts); empty for a report from before the judging."""
    if "judged" not in data:
        return {}
    rows, counts = reader.mapping(data, "judged"), {}
    for outcome in rows:
        row, where = reader.mapping(rows, outcome, "['judged']"), f"['judged'][{outcome!r}]"
        counts[str(outcome)] = reader.integer(row, "attempts", where), reader.integer(row, "judged_viable", where)
    return counts


CONTACT_BANDS = ("inside", "outside", "zero")
_ROUNDING = 1e-12  # cos²α_max is 0.8² = 0.64 up to rounding


def contact_band(antipodal: float) -> str:
    """Which kind of grasp a complete-scene antipodal score s_a (Table 1's rule: 0 when colliding or not on
    one object) marks: contacts whose cosines multiply to cos²α_max or more, as two contacts inside the
    friction cone do ("inside"), less ("outside": at least one contact is outside the cone), or s_a = 0."""
    if antipodal <= 0.0:
        return "zero"
    return "inside" if antipodal >= friction_cone_cos() ** 2 - _ROUNDING else "outside"


def _contacts(reader: JsonReader, data: dict) -> dict[str, tuple[int, int]]:
    """Per contact band (`contact_band`), (executed grasps judged, those that succeeded), from the attempt
    log; empty when no executed grasp was judged (a report from before the judging)."""
    counts = {band: [0, 0] for band in CONTACT_BANDS}
    for i, entry in enumerate(reader.sequence(data, "attempt_log") if "attempt_log" in data else []):
        where = f"['attempt_log'][{i}]"
        if reader.get(entry, "outcome", where) in NOT_EXECUTED or entry.get("judged_antipodal") is None:
            continue
        band = counts[contact_band(reader.number(entry, "judged_antipodal", where))]
        band[0] += 1
        band[1] += entry["outcome"] == "success"
    return {band: (n, held) for band, (n, held) in counts.items()} if any(n for n, _ in counts.values()) else {}


def _families(reader: JsonReader, data: dict) -> dict[str, tuple[int, int]]:
    """Per object family, (placed, delivered); empty for a report from before the count."""
    rows = reader.mapping(data, "families") if "families" in data else {}
    return {str(family): (reader.integer(reader.mapping(rows, family, "['families']"), "placed", f"['families'][{family!r}]"),
                          reader.integer(rows[family], "delivered", f"['families'][{family!r}]")) for family in rows}


def _repaired(reader: JsonReader, data: dict) -> tuple[int, int] | None:
    """(attempts, successes) with repaired grasps, for a report made with the repair fallback."""
    if not data.get("repair", False) or "repaired" not in data:
        return None
    counts = reader.mapping(data, "repaired")
    return reader.integer(counts, "attempts", "['repaired']"), reader.integer(counts, "successes", "['repaired']")


def _attempts(t: TrialReport) -> str:
    return str(t.attempts) + (f" ({t.repaired[0]} repaired, {t.repaired[1]} succeeded)" if t.repaired else "")


def _percent(value: float, digits: int) -> str:
    return f"{100 * value:.{digits}f} %"


def _ms(value: float) -> str:
    return f"{value:.0f} ms" if value >= 100 else f"{value:.2f} ms"


def _quality(cell: EvalCell | None) -> list[str]:
    """Antipodal score and collision-free rate in the paper's precision, each with its scene-bootstrap 95 %
    interval where the report has one."""
    if cell is None:
        return [MISSING, MISSING]
    a, c = cell.antipodal_ci95, cell.collision_free_ci95
    return [f"{cell.antipodal_mean:.4f}" + (f" ({a[0]:.2f}–{a[1]:.2f})" if a else ""),
            _percent(cell.collision_free_rate, 2) + (f" ({100 * c[0]:.0f}–{100 * c[1]:.0f} %)" if c else "")]


def _scenes_and_time(*cells: EvalCell | None) -> list[str]:
    """Scenes judged and median time per scene of the first cell present (the noise-free one when evaluated)."""
    cell = next((c for c in cells if c is not None), None)
    return [MISSING, MISSING] if cell is None else [str(cell.scenes), _ms(cell.time_ms)]


def _grasps(*cells: EvalCell | None) -> str:
    """Grasps judged per noise level: fewer than 10 per scene when a method's executable set runs short."""
    return " · ".join(MISSING if c is None else str(c.grasps) for c in cells)


def table1_header(report: EvalReport) -> list[str]:
    _, noisy = report.noise_levels()
    noise = f"σ = {noisy:g}" if noisy is not None else "not evaluated"
    return ["method", "source", "antipodal (w/o noise)", "collision-free (w/o noise)", f"antipodal (w/ noise, {noise})",
            "collision-free (w/ noise)", "scenes", "time / scene", "grasps judged (w/o · w/ noise)"]


def table1_rows(report: EvalReport, paper: bool = True) -> list[list[str]]:
    """Table 1: one row per evaluated method, then (if `paper`) the paper's rows."""
    clean, noisy = report.noise_levels()
    rows = []
    for name, cells in report.methods.items():
        a, b = cells.get(clean), cells.get(noisy)
        rows.append([name, report.source(name), *_quality(a), *_quality(b), *_scenes_and_time(a, b), _grasps(a, b)])
    if paper:
        rows += [[name, "paper", f"{a0:.4f}", _percent(c0, 2), f"{a1:.4f}", _percent(c1, 2), MISSING, MISSING, MISSING]
                 for name, a0, c0, a1, c1 in PAPER_TABLE1]
    return rows


def density_header(report: EvalReport) -> list[str]:
    return ["method", "density", *table1_header(report)[2:]]


def density_rows(report: EvalReport) -> list[list[str]]:
    """Table 1 per density class: one row per (method, density), densities in the report's order."""
    clean, noisy = report.noise_levels()
    rows = []
    for name, cells in report.methods.items():
        a, b = cells.get(clean), cells.get(noisy)
        densities = dict.fromkeys([*(a.by_density if a else {}), *(b.by_density if b else {})])
        for d in densities:
            da, db = (a.by_density.get(d) if a else None), (b.by_density.get(d) if b else None)
            rows.append([name, d, *_quality(da), *_quality(db), *_scenes_and_time(da, db), _grasps(da, db)])
    return rows


TOP10_HEADER = ["method", "source", "antipodal (w/o noise)", "collision-free (w/o noise)", "antipodal (w/ noise)",
                "collision-free (w/ noise)", "grasps a scene (w/o · w/ noise)", f"grasps a scene of {CROWDED}+ objects (w/o · w/ noise)"]


def top10_rows(report: EvalReport) -> list[list[str]]:
    """The full top-10 (the policy's tiers in order, up to 10 grasps) of the methods whose report has it, with
    the grasps judged per scene beside the means."""
    clean, noisy = report.noise_levels()
    rows = []
    for name, cells in report.methods.items():
        a, b = (None if c is None else c.top10 for c in (cells.get(clean), cells.get(noisy)))
        if a is not None or b is not None:
            rows.append([name, report.source(name), *_quality(a), *_quality(b), _per_scene(a, b), _per_crowded_scene(a, b)])
    return rows


def _per_scene(*cells: EvalCell | None) -> str:
    return " · ".join(MISSING if c is None or not c.scenes else f"{c.grasps / c.scenes:.1f}" for c in cells)


def _per_crowded_scene(*cells: EvalCell | None) -> str:
    return " · ".join(MISSING if c is None or c.grasps_per_crowded_scene is None else f"{c.grasps_per_crowded_scene:.1f}" for c in cells)


UNMASKED_HEADER = ["method", "source", "antipodal, collisions not zeroed (w/o noise)", "antipodal, collisions not zeroed (w/ noise)",
                   "collision-free (w/o noise)", "collision-free (w/ noise)"]


def unmasked_rows(report: EvalReport, paper: bool = True) -> list[list[str]]:
    """The antipodal score without the collision mask beside the collision-free rate, for the methods whose
    report has it, then (if `paper`) the paper's rows, whose antipodal figures this definition matches."""
    clean, noisy = report.noise_levels()
    rows = []
    for name, cells in report.methods.items():
        a, b = cells.get(clean), cells.get(noisy)
        if any(c is not None and c.antipodal_unmasked_mean is not None for c in (a, b)):
            rows.append([name, report.source(name), *(_unmasked(c) for c in (a, b)),
                         *(_percent(c.collision_free_rate, 2) if c else MISSING for c in (a, b))])
    if rows and paper:
        rows += [[name, "paper", f"{a0:.4f}", f"{a1:.4f}", _percent(c0, 2), _percent(c1, 2)] for name, a0, c0, a1, c1 in PAPER_TABLE1]
    return rows


def _unmasked(cell: EvalCell | None) -> str:
    return f"{cell.antipodal_unmasked_mean:.4f}" if cell is not None and cell.antipodal_unmasked_mean is not None else MISSING


TABLE2_HEADER = ["method", "source", "success rate", "completion rate", "attempts", "detections without a grasp",
                 "processing", "inference", "total"]
NOT_EXECUTED = ("no_grasp", "unreachable")


def pool_trials(trials: Sequence[TrialReport]) -> list[str]:
    """One Table 2 row for several trials of one configuration (the same method, marks and checkpoint):
    successes over attempts and objects delivered over placed, summed over their rounds; the times are the
    median of the trials' medians. Trials of different configurations, or fewer than two, are refused."""
    names = [t.path.name for t in trials]
    if len(trials) < 2 or len(set(names)) < len(names):
        raise ReportInputError(f"--pool needs two or more different trial reports, got {', '.join(names) or 'none'}")
    for label, key in (("method and options", lambda t: t.method + t.mark), ("checkpoint", lambda t: t.checkpoint_sha256)):
        values = {name: key(t) for name, t in zip(names, trials)}
        if len(set(values.values())) > 1:
            raise ReportInputError(f"cannot pool trials with another {label}: " + ", ".join(f"{n}: {v}" for n, v in values.items()))
    attempts, successes = sum(t.attempts for t in trials), sum(t.successes for t in trials)
    placed = sum(r.objects_placed for t in trials for r in t.per_round)
    delivered = sum(r.objects_delivered for t in trials for r in t.per_round)
    rounds = sum(len(t.per_round) for t in trials)
    return [trials[0].method + trials[0].mark, f"pooled: {', '.join(names)} ({rounds} rounds)",
            _percent(successes / attempts if attempts else 0.0, 1), _percent(delivered / placed if placed else 0.0, 1),
            str(attempts), str(sum(t.failures.get(kind, 0) for t in trials for kind in NOT_EXECUTED)),
            *(_ms(float(np.median([t.timing[name].median for t in trials]))) for name in ("processing", "inference", "total"))]


def table2_rows(trials: Sequence[TrialReport], paper: bool = True, pools: Sequence[Sequence[TrialReport]] = ()) -> list[list[str]]:
    """Table 2: a row per pool of trials (`pool_trials`), one row per trial report (median times per
    attempt), then (if `paper`) the paper's S4G row.

    Attempts are executed grasps, as the paper's; detections that found no grasp or no reachable one
    (`NOT_EXECUTED`) are counted beside them. With the repair fallback, the attempts with repaired grasps
    and how many of them succeeded follow in brackets.
    """
    rows = [pool_trials(pool) for pool in pools]
    rows += [[t.method + t.mark, t.path.name, _percent(t.success_rate, 1), _percent(t.completion_rate, 1), _attempts(t),
              str(sum(t.failures.get(kind, 0) for kind in NOT_EXECUTED)),
              _ms(t.timing["processing"].median), _ms(t.timing["inference"].median), _ms(t.timing["total"].median)]
             for t in trials]
    if paper:
        name, success, completion, processing, inference, total = PAPER_TABLE2
        rows.append([name, "paper (real robot)", _percent(success, 1), _percent(completion, 1), MISSING, MISSING,
                     _ms(processing), _ms(inference), _ms(total)])
    return rows


def contact_header() -> list[str]:
    c2 = friction_cone_cos() ** 2
    return ["method", "source", "executed grasps judged", f"s_a ≥ {c2:.2f}, as with both contacts inside the friction cone",
            f"0 < s_a < {c2:.2f}: a contact outside it", "colliding, or not on one object (s_a = 0)"]


def contact_rows(trials: Sequence[TrialReport], pools: Sequence[Sequence[TrialReport]] = ()) -> list[list[str]]:
    """The executed grasps by their contacts on the complete scene (`contact_band`), and how many of each
    band held: a row per pool (summed over its trials; `pool_trials` has checked it), then per trial with
    judged grasps."""
    def row(method: str, source: str, members: Sequence[TrialReport]) -> list[str]:
        totals = {band: [sum(t.contacts[band][k] for t in members if t.contacts) for k in (0, 1)] for band in CONTACT_BANDS}
        cells = [f"{n}: {held} held ({_percent(held / n, 0)})" if n else MISSING for n, held in totals.values()]
        return [method, source, str(sum(n for n, _ in totals.values())), *cells]

    rows = [row(pool[0].method + pool[0].mark, "pooled: " + ", ".join(t.path.name for t in pool), pool)
            for pool in pools if any(t.contacts for t in pool)]
    return rows + [row(t.method + t.mark, t.path.name, [t]) for t in trials if t.contacts]


def _save_png(figure, path: Path) -> None:
    write_atomic(path, lambda tmp: figure.savefig(tmp, format="png", dpi=120))


LEGEND_ROW_INCHES = 0.19  # the height of one legend row at fontsize 8, with its spacing


def plot_score_distributions(report: EvalReport, path: Path) -> Path:
    """Histograms of the judged top-10 grasps' antipodal scores, one panel per noise level, one line per method."""
    from matplotlib.figure import Figure

    sigmas = sorted({s for cells in report.methods.values() for s, c in cells.items() if c.antipodal_values is not None})
    if not sigmas:
        raise ReportInputError(f"{report.path}: no method carries {VALUES_KEY!r}; nothing to plot")
    figure = Figure(figsize=(5 * len(sigmas), 3.6), layout="constrained")
    bins = np.linspace(0.0, 1.0, 21)
    for axes, sigma in zip(np.atleast_1d(figure.subplots(1, len(sigmas))), sigmas):
        for name, cells in report.methods.items():
            cell = cells.get(sigma)
            if cell is not None and cell.antipodal_values is not None:
                axes.hist(cell.antipodal_values, bins=bins, histtype="step", linewidth=1.5,
                          weights=np.full(len(cell.antipodal_values), 100 / max(len(cell.antipodal_values), 1)),
                          label=f"{name} ({len(cell.antipodal_values)} grasps)")
        axes.set(title=f"σ = {sigma:g}", xlabel="antipodal score (0: colliding or not on one object)", ylabel="grasps (%)")
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    _save_png(figure, path)
    return path


def plot_rounds(trials: Sequence[TrialReport], path: Path) -> Path:
    """Success rate and completion rate per round, one line per trial report, with one legend below both
    panels (the figure grows with it, so thirty reports stay readable) and colours and dash styles
    cycled together so that no two of the first 80 lines look alike."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 3.6 + LEGEND_ROW_INCHES * len(trials)), layout="constrained")
    success, completion = figure.subplots(1, 2)
    colours, dashes = colormaps["tab20"].colors, ("-", "--", ":", "-.")
    for k, t in enumerate(trials):
        rounds = [r.round + 1 for r in t.per_round]
        style = {"marker": "o", "color": colours[k % len(colours)], "linestyle": dashes[(k // len(colours)) % len(dashes)],
                 "label": f"{t.method}{t.mark} ({t.path.name})"}
        success.plot(rounds, [100 * r.successes / r.attempts if r.attempts else 0.0 for r in t.per_round], **style)
        completion.plot(rounds, [100 * r.objects_delivered / r.objects_placed if r.objects_placed else 0.0 for r in t.per_round],
                        **style)
    for axes, what in ((success, "success rate"), (completion, "completion rate")):
        axes.set(title=f"{what} per round", xlabel="round", ylabel=f"{what} (%)", ylim=(0, 101))
        axes.xaxis.get_major_locator().set_params(integer=True)
        axes.grid(alpha=0.3)
    figure.legend(*success.get_legend_handles_labels(), loc="outside lower center", fontsize=8)
    _save_png(figure, path)
    return path


def _table1_section(report: EvalReport, figures: Path, out_md: Path) -> list[str]:
    clean, noisy = report.noise_levels()
    lines = ["## Table 1: grasp quality in simulation", "",
             f"Top-10 grasps per held-out scene, judged against the complete scene: {report.scenes} scenes from base seed "
             f"{report.seed} (`{report.path.name}`). Without noise is σ = {'0' if clean is not None else 'not evaluated'}; "
             f"with noise is σ = {f'{noisy:g}' if noisy is not None else 'not evaluated'}. Scenes and time per scene (median) "
             "are the noise-free run's (the noisy one's when σ = 0 was not evaluated). Rows marked \"paper\" are the paper's published figures, for reference.", "",
             markdown_table(table1_header(report), table1_rows(report)), "", "### By density", "",
             markdown_table(density_header(report), density_rows(report)), ""]
    top10 = top10_rows(report)
    if top10:
        lines += ["### The full top-10", "",
                  "Above, each method's set is its selection's first non-empty tier (in the friction cone and in view where any "
                  "grasp is), so a mean may be taken over a few best grasps a scene. Here the tiers follow one another, as the "
                  "clearing draws from them, up to 10 grasps a scene (the paper's count):", "",
                  markdown_table(TOP10_HEADER, top10), ""]
    unmasked = unmasked_rows(report)
    if unmasked:
        lines += ["### The antipodal score as the paper's table can have counted it", "",
                  "Above, a grasp that collides with the complete scene scores 0 (the reference evaluation's rule). The paper's "
                  "S4G row pairs an antipodal score of 0.7364 with 47.02 % collision-free grasps, which such a mean cannot reach "
                  "(it would be at most 0.4702), so its antipodal column cannot have zeroed collisions. Here the antipodal score is "
                  "kept for colliding grasps whose closing region holds exactly one object, beside the collision-free rate:", "",
                  markdown_table(UNMASKED_HEADER, unmasked), ""]
    notes = [f"- {name}, σ = {s:g}: {c.failures} scene(s) failed, {c.scenes_without_grasps} scene(s) without a grasp"
             for name, cells in report.methods.items() for s, c in sorted(cells.items()) if c.failures or c.scenes_without_grasps]
    notes += [f"- error: {e}" for e in report.errors]
    if notes:
        lines += ["Scenes that add no grasp to the means:", "", *notes, ""]
    if report.checkpoints:
        lines += ["Checkpoints (sha256) of the rows whose report records one:", "",
                  *[f"- {name} (`{report.source(name)}`): `{sha[:16]}`" for name, sha in report.checkpoints.items()], ""]
    lines += ["### Score distributions", ""]
    with_values = report.methods_with_values()
    if with_values:
        plot_score_distributions(report, figures / SCORES_PNG)
        lines.append(f"![antipodal score distributions]({_link(figures / SCORES_PNG, out_md)})")
        lacking = [m for m in report.methods if m not in with_values]
        if lacking:
            lines += ["", f"Not plotted (no `{VALUES_KEY}` in the report): {', '.join(lacking)}."]
    else:
        lines.append(f"Not plotted: the evaluation report carries no per-grasp `{VALUES_KEY}`.")
    return lines + [""]


def _table2_section(trials: Sequence[TrialReport], figures: Path, out_md: Path,
                    pools: Sequence[Sequence[TrialReport]] = ()) -> list[str]:
    lines = ["## Table 2: bin clearing", "",
             "Success rate = successful attempts / attempts; completion rate = objects delivered / objects placed. "
             "Attempts are executed grasps; detections without an executable grasp (none found, or none reachable) "
             "spend no attempt, and a few of them in a row (`MAX_IDLE`, s4g_drake.clearing.planner) end a round. "
             "Times are medians per detection. A pooled row sums its trials' rounds (its times are the median of "
             "their medians). The paper's row is its real-robot result (10 objects, at most 15 attempts, "
             "4 scenes).", "", markdown_table(TABLE2_HEADER, table2_rows(trials, pools=pools)), ""]
    lines += [f"- `{t.path.name}`: {t.rounds} round(s), seed {t.seed}, commit {t.git_commit}, "
              f"checkpoint {t.checkpoint_path or 'none'}" + (f" (sha256 {t.checkpoint_sha256})" if t.checkpoint_sha256 else "")
              + "; failures: " + (", ".join(f"{kind} {n}" for kind, n in t.failures.items() if n) or "none")
              + ("; grasps the contact model accepts, by outcome: " + ", ".join(f"{k} {v} of {n}" for k, (n, v) in t.judged.items())
                 if t.judged else "")
              + ("; delivered by family: " + ", ".join(f"{k} {d}/{n}" for k, (n, d) in t.families.items()) if t.families else "")
              for t in trials]
    contacts = contact_rows(trials, pools)
    if contacts:
        lines += ["", "### The executed grasps, by their contacts on the complete scene", "",
                  "Each executed grasp judged by Table 1's rule against the complete scene its attempt observed, banded "
                  "by its antipodal score s_a (the two contacts' cosines multiplied): at least the product of two "
                  "contacts inside the friction cone (cos α ≥ 0.8 each, `selection.friction_cone_cos`), less (a contact "
                  "outside the cone), or colliding. How often each band held tells the detector's share of the failures "
                  "from the execution's.", "",
                  markdown_table(contact_header(), contacts)]
    if trials:
        plot_rounds(trials, figures / ROUNDS_PNG)
        lines += ["", f"![success and completion per round]({_link(figures / ROUNDS_PNG, out_md)})"]
    else:
        lines.append("No trial report was given: only the paper's row is shown.")
    return lines + [""]


def _link(target: Path, out_md: Path) -> str:
    return Path(os.path.relpath(target, out_md.parent)).as_posix()


def _commands_section(commands: Sequence[str]) -> list[str]:
    if not commands:
        return ["## Commands", "", "No commands were recorded.", ""]
    return ["## Commands", "", "```sh", *commands, "```", ""]


PAPER_TOP_DOWN_15 = 0.6338


def top_down_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    """Fig. 4 as a table: header (thresholds) and one row per curve of a `s4g-drake top-down --json` file."""
    reader, data = JsonReader(path), read_json(path)
    thresholds = reader.sequence(data, "thresholds_deg")
    if not all(isinstance(t, (int, float)) for t in thresholds):
        raise ReportInputError(f"{reader.path}: ['thresholds_deg'] must hold numbers")
    header = ["objects", *(f"≤ {t:g}°" for t in thresholds), "scenes", "graspable objects", "all objects"]
    rows = []
    for name, curve in reader.mapping(data, "curves").items():
        where = f"['curves'][{name!r}]"
        fractions = reader.sequence(curve, "fractions", where)
        if len(fractions) != len(thresholds):
            raise ReportInputError(f"{reader.path}: {where}['fractions'] needs one value per threshold")
        rows.append([name, *(_percent(float(f), 1) for f in fractions), str(reader.integer(curve, "scenes", where)),
                     str(reader.integer(curve, "viable_objects", where)), str(reader.integer(curve, "objects", where))])
    rows.append(["paper (Fig. 4)", _percent(PAPER_TOP_DOWN_15, 2), *([MISSING] * (len(thresholds) + 2))])
    return header, rows


def _top_down_section(path: Path | None, out_md: Path) -> list[str]:
    if path is None:
        return []
    header, rows = top_down_rows(path)
    lines = ["## Fig. 4: SE(3) against top-down grasping", "",
             f"From the training dataset's viable grasps (`{Path(path).name}`): the fraction of the objects with a viable grasp "
             "that a grasp within θ of vertical can pick.", "", markdown_table(header, rows)]
    plot = Path(path).with_suffix(".png")
    if plot.is_file():
        lines += ["", f"![objects graspable within θ of vertical]({_link(plot, out_md)})"]
    return lines + [""]


def write_results(eval_path: Path, trial_paths: Sequence[Path], out_md: Path, commands: Sequence[str],
                  more_evals: Sequence[Path] = (), top_down: Path | None = None,
                  pools: Sequence[Sequence[Path]] = (), push_pairs: Sequence[tuple[Path, Path]] = ()) -> Path:
    """Validate every input, draw the figures into out_md's sibling folder, then write the Markdown.

    `more_evals` are further evaluations of the same scenes, merged in (`merge_evals`); `top_down` is
    the JSON of `s4g-drake top-down` for Fig. 4; each of `pools` is a list of trial reports of one
    configuration, shown as one pooled row of Table 2 (`pool_trials`); each of `push_pairs` a trial with
    pushes and one without, compared after Table 2 (s4g_drake.reports.push_comparison).
    """
    report = merge_evals([load_eval(p) for p in [eval_path, *more_evals]])
    compared = [load_pair(*pair) for pair in push_pairs]
    trials = [load_trial(p) for p in trial_paths]
    pooled = [[load_trial(p) for p in pool] for pool in pools]
    for pool in pooled:
        pool_trials(pool)
    out_md = Path(out_md)
    figures = out_md.parent / out_md.stem
    names = ", ".join(f"`{name}`" for name in dict.fromkeys(f for m in report.methods for f in report.source(m).split(", ")))
    libraries = Counter(t.library or "not recorded" for t in trials)
    sets = "; ".join(f"{name} ({count} report(s))" for name, count in libraries.items())
    lines = ["# Results", "", f"Made by `s4g-drake report` from {names} and {len(trials)} trial report(s)."
             + (f" The trials' object sets: {sets}." if trials else ""), "",
             settings_legend(), "",
             *_table1_section(report, figures, out_md), *_table2_section(trials, figures, out_md, pooled), *push_section(compared),
             *_top_down_section(top_down, out_md), *_commands_section(commands)]
    write_atomic(out_md, lambda tmp: tmp.write_text("\n".join(lines)))
    return out_md
