"""What every report page shares: reading a report's JSON with errors that name the file and the key,
the Markdown table, and the mark of the workcell a trial or an evaluation ran in
(s4g_drake.reports.results, s4g_drake.reports.push_comparison)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from s4g_drake.world.config import WorkcellConfig

MISSING = "—"


class ReportInputError(ValueError):
    """An evaluation or trial report that cannot be read: missing file, bad JSON, missing or bad key."""


def read_json(path: Path) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as error:
        raise ReportInputError(f"{path}: cannot be read ({error.strerror or error})") from error
    except json.JSONDecodeError as error:
        raise ReportInputError(f"{path}: not JSON ({error})") from error
    if not isinstance(data, dict):
        raise ReportInputError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


class JsonReader:
    """Key look-ups into one file's JSON that fail with the file and the key's full path."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def get(self, data: Any, key: str, where: str = "") -> Any:
        if not isinstance(data, dict) or key not in data:
            raise ReportInputError(f"{self.path}: missing key {where}[{key!r}]")
        return data[key]

    def number(self, data: Any, key: str, where: str = "") -> float:
        value = self.get(data, key, where)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ReportInputError(f"{self.path}: {where}[{key!r}] is not a number: {value!r}")
        return float(value)

    def integer(self, data: Any, key: str, where: str = "") -> int:
        return int(self.number(data, key, where))

    def mapping(self, data: Any, key: str, where: str = "") -> dict:
        value = self.get(data, key, where)
        if not isinstance(value, dict):
            raise ReportInputError(f"{self.path}: {where}[{key!r}] is not a JSON object")
        return value

    def sequence(self, data: Any, key: str, where: str = "") -> list:
        value = self.get(data, key, where)
        if not isinstance(value, list):
            raise ReportInputError(f"{self.path}: {where}[{key!r}] is not a JSON list")
        return value

    def interval(self, data: dict, key: str, where: str) -> tuple[float, float] | None:
        """An optional [low, high] pair (None when absent or null: a cell without grasps)."""
        value = data.get(key)
        if value is None:
            return None
        if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                    for v in value)):
            raise ReportInputError(f"{self.path}: {where}[{key!r}] is not a [low, high] pair of numbers: {value!r}")
        return float(value[0]), float(value[1])


FORMER_BIN = [0.40, 0.30]  # m: the clutter bin of the reports written before trials recorded their workcell


def workcell_mark(data: dict, unrecorded: list[float] | None = FORMER_BIN) -> str:
    """" (open table)" for a report on the paper's protocol (a clutter area without walls, e.g.
    sims/workcell_table.yaml), " (bin 0.50 × 0.40 m)" for one whose clutter bin is not the reference
    workcell's. A report without a workcell record ran in the `unrecorded` bin (a trial from before
    trials recorded theirs: FORMER_BIN), or, with None, is marked " (workcell not recorded)"."""
    workcell = data.get("workcell")
    bin_record = workcell.get("bin", {}) if isinstance(workcell, dict) else {}
    if bin_record.get("wall_height") == 0:
        return " (open table)"
    size = bin_record.get("inner_size")
    if size is None and unrecorded is None:
        return " (workcell not recorded)"
    size = unrecorded if size is None else size
    if [float(v) for v in size] == WorkcellConfig().bin.inner_size:
        return ""
    return f" (bin {float(size[0]):.2f} × {float(size[1]):.2f} m)"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])
