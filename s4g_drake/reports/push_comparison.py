"""Pushes on and off: a clearing trial with pushes beside one without, on the same seed and rounds.

A push gains objects at a price in time: the push, its way home, and then the pick of what it freed. So
for each pair this gives both runs' deliveries and their simulated and wall time, the time per delivered
object, and how much later than the plain run the push run had delivered the plain run's objects (its
`delay`, summed over the rounds): what the pushes cost the picks the plain protocol makes, apart from
what they add after them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from s4g_drake.reports.report_pages import MISSING, JsonReader, ReportInputError, markdown_table, read_json, workcell_mark

SAME_KEYS = ("method", "seed", "rounds", "objects", "max_attempts", "noise_sigma")  # what a pair must share
HEADER = ["trials (with / without pushes)", "delivered", "pushes", "simulated time", "s a delivered object", "wall time",
          "wall s a delivered object", "delay of the plain run's deliveries"]


@dataclass(frozen=True)
class ClearingTimes:
    """One trial's deliveries and times: `successes` holds, per round, the simulated times at which its
    successful attempts ended; `label`, its method and workcell (" (open table)")."""

    path: Path
    label: str
    delivered: int
    pushes: int
    sim_time: float
    wall_time: float
    successes: tuple[tuple[float, ...], ...]


def load_times(path: Path) -> tuple[ClearingTimes, dict]:
    """A trial report's ClearingTimes and its JSON."""
    reader, data = JsonReader(path), read_json(path)
    rows = reader.sequence(data, "per_round")
    successes = _successes(reader, reader.sequence(data, "attempt_log"))
    if len(successes) != len(rows):
        raise ReportInputError(f"{reader.path}: its attempt log holds {len(successes)} round(s) and ['per_round'] {len(rows)}")
    delivered, sim, wall = (sum(reader.number(row, key, f"['per_round'][{i}]") for i, row in enumerate(rows))
                            for key in ("objects_delivered", "sim_time_s", "wall_time_s"))
    label = str(reader.get(data, "method")) + workcell_mark(data)
    return ClearingTimes(reader.path, label, int(delivered), reader.integer(data, "pushes"), sim, wall, successes), data


def _successes(reader: JsonReader, log: list) -> tuple[tuple[float, ...], ...]:
    """Per round, the simulated end times of the log's successes. A round's records start where their
    `index` returns to 0, so a round without a record (none in these reports) cannot be told apart."""
    rounds: list[list[float]] = []
    for i, entry in enumerate(log):
        where = f"['attempt_log'][{i}]"
        if reader.integer(entry, "index", where) == 0:
            rounds.append([])
        if not rounds:
            raise ReportInputError(f"{reader.path}: {where} comes before any record of index 0")
        if reader.get(entry, "outcome", where) == "success":
            rounds[-1].append(reader.number(entry, "sim_end", where))
    return tuple(map(tuple, rounds))


def load_pair(with_push: Path, without: Path) -> tuple[ClearingTimes, ClearingTimes]:
    """The two trials of a pair, checked: the first pushed (max_pushes > 0), the second did not, and they
    share SAME_KEYS and the workcell."""
    (pushing, a), (plain, b) = load_times(with_push), load_times(without)
    if not a.get("max_pushes", 0) or b.get("max_pushes", 0):
        raise ReportInputError(f"a push pair is a trial with pushes, then one without: {pushing.path.name} has max_pushes "
                               f"{a.get('max_pushes', 0)}, {plain.path.name} {b.get('max_pushes', 0)}")
    for key in (*SAME_KEYS, "workcell"):
        if a.get(key) != b.get(key):
            raise ReportInputError(f"cannot compare {pushing.path.name} with {plain.path.name}: their {key} differs "
                                   f"({a.get(key)!r} against {b.get(key)!r})")
    return pushing, plain


def delay(pushing: ClearingTimes, plain: ClearingTimes) -> float | None:
    """Simulated seconds by which the push run delivered each round's plain-run count later than the plain
    run did (never less than 0 a round), summed; None where in some round it delivered fewer."""
    total = 0.0
    for ours, theirs in zip(pushing.successes, plain.successes):
        if len(ours) < len(theirs):
            return None
        if theirs:
            total += max(0.0, ours[len(theirs) - 1] - theirs[-1])
    return total


def _per_object(seconds: float, delivered: int) -> float:
    return seconds / delivered if delivered else float("nan")


def _versus(ours: float, theirs: float, unit: str, digits: int) -> str:
    change = f" ({100 * (ours / theirs - 1):+.0f} %)" if theirs else ""
    return f"{ours:,.{digits}f} / {theirs:,.{digits}f} {unit}{change}"


def _row(label: str, pairs: Sequence[tuple[ClearingTimes, ClearingTimes]]) -> list[str]:
    delivered = [sum(p[k].delivered for p in pairs) for k in (0, 1)]
    sim, wall = ([sum(getattr(p[k], name) for p in pairs) for k in (0, 1)] for name in ("sim_time", "wall_time"))
    delays = [delay(*p) for p in pairs]
    late = MISSING if any(d is None for d in delays) else f"{sum(delays):.1f} s"
    return [label, f"{delivered[0]} / {delivered[1]}", str(sum(p[0].pushes for p in pairs)), _versus(*sim, "s", 0),
            _versus(*(_per_object(s, d) for s, d in zip(sim, delivered)), "s", 1), _versus(*wall, "s", 0),
            _versus(*(_per_object(s, d) for s, d in zip(wall, delivered)), "s", 1), late]


def comparison_rows(pairs: Sequence[tuple[ClearingTimes, ClearingTimes]]) -> list[list[str]]:
    """A row per pair, then, for each method and workcell with two or more pairs, their sums."""
    groups: dict[str, list] = {}
    for pair in pairs:
        groups.setdefault(pair[0].label, []).append(pair)
    rows = [_row(f"{a.path.name} / {b.path.name}", [(a, b)]) for a, b in pairs]
    return rows + [_row(f"**{label}: {len(group)} pairs**", group) for label, group in groups.items() if len(group) > 1]


def push_section(pairs: Sequence[tuple[ClearingTimes, ClearingTimes]]) -> list[str]:
    """The results page's section on the pairs (none: no section)."""
    if not pairs:
        return []
    return ["### Pushes on and off", "",
            "Each pair: a trial with pushes, then one without (`clear --no-push`) on the same seed and rounds. The times are "
            "the rounds' sums. A gained object costs at least a push and a pick, so the time per delivered object grows "
            "unless the pushes are free; the delay is how much later, in simulated time, the push run had delivered as many "
            "objects as the plain run in each round (— where it delivered fewer).", "",
            markdown_table(HEADER, comparison_rows(pairs)), ""]
