"""Pushes on and off, from small trial reports: deliveries, times per delivered object, the plain run's delay."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from s4g_drake.cli import main
from s4g_drake.reports.push_comparison import comparison_rows, delay, load_pair
from s4g_drake.reports.results import ReportInputError


def trial(path: Path, rounds: list[list[tuple[str, float]]], max_pushes: int, wall: float = 50.0, **changes) -> Path:
    """A clearing report whose rounds log `rounds` ((outcome, sim_end) per record, in order); each round
    delivers its successes, lasts until its last record and takes `wall` seconds."""
    log = [{"index": i, "outcome": outcome, "sim_end": end, "kind": "push" if outcome == "pushed" else "grasp"}
           for records in rounds for i, (outcome, end) in enumerate(records)]
    per_round = [{"round": k, "objects_placed": 3, "objects_delivered": sum(o == "success" for o, _ in records),
                  "sim_time_s": records[-1][1], "wall_time_s": wall} for k, records in enumerate(rounds)]
    data = {"method": "oracle", "seed": 0, "rounds": len(rounds), "objects": 3, "max_attempts": 15, "noise_sigma": 0.003,
            "workcell": {"bin": {"wall_height": 0.06, "inner_size": [0.4, 0.6]}}, "max_pushes": max_pushes, "attempt_log": log, "per_round": per_round,
            "pushes": sum(o == "pushed" for records in rounds for o, _ in records)} | changes
    path.write_text(json.dumps(data))
    return path


PLAIN = [[("success", 20.0), ("success", 40.0), ("no_grasp", 40.5), ("no_grasp", 41.0), ("no_grasp", 41.5)],
         [("success", 18.0), ("slipped", 30.0), ("success", 50.0)]]
PUSHING = [[("success", 20.0), ("success", 40.0), ("no_grasp", 40.5), ("no_grasp", 41.0), ("pushed", 54.0), ("success", 74.0)],
           [("success", 18.0), ("no_grasp", 30.0), ("no_grasp", 31.0), ("pushed", 44.0), ("success", 64.0), ("success", 84.0)]]


@pytest.fixture
def pair(tmp_path: Path) -> tuple[Path, Path]:
    return trial(tmp_path / "with.json", PUSHING, 5, wall=60.0), trial(tmp_path / "without.json", PLAIN, 0)


def test_the_pair_gives_both_runs_deliveries_and_times_per_delivered_object(pair):
    (row,) = comparison_rows([load_pair(*pair)])
    assert row == ["with.json / without.json", "6 / 4", "2", "158 / 92 s (+73 %)", "26.3 / 22.9 s (+15 %)", "120 / 100 s (+20 %)",
                   "20.0 / 25.0 s (-20 %)", "14.0 s"]


def test_the_delay_is_how_much_later_the_push_run_delivered_the_plain_runs_count_each_round(pair, tmp_path):
    pushing, plain = load_pair(*pair)
    assert delay(pushing, plain) == pytest.approx(14.0), "round 0 at the same second; round 1's second object at 64 s, not 50 s"
    short = trial(tmp_path / "short.json", [PUSHING[0], [("success", 18.0), ("pushed", 30.0), ("no_grasp", 31.0)]], 5)
    assert delay(*load_pair(short, pair[1])) is None, "round 1 delivered fewer objects than the plain run"
    assert comparison_rows([load_pair(short, pair[1])])[0][-1] == "—"


def test_the_pairs_of_each_method_and_workcell_get_a_row_of_their_sums(pair, tmp_path):
    table = trial(tmp_path / "t-with.json", PUSHING, 5, workcell={"bin": {"wall_height": 0}})
    table_plain = trial(tmp_path / "t-without.json", PLAIN, 0, workcell={"bin": {"wall_height": 0}})
    rows = comparison_rows([load_pair(*pair), load_pair(table, table_plain), load_pair(*pair)])
    assert [r[0] for r in rows] == ["with.json / without.json", "t-with.json / t-without.json", "with.json / without.json",
                                    "**oracle: 2 pairs**"], "the open table's one pair gets no sum"
    assert rows[-1][1:4] == ["12 / 8", "4", "316 / 183 s (+73 %)"] and rows[-1][-1] == "28.0 s"


@pytest.mark.parametrize("changes, message", [({"seed": 1}, "their seed differs"), ({"workcell": {}}, "their workcell differs")])
def test_trials_of_other_seeds_or_workcells_are_refused(pair, tmp_path, changes, message):
    other = trial(tmp_path / "other.json", PLAIN, 0, **changes)
    with pytest.raises(ReportInputError, match=f"cannot compare with.json with other.json: {message}"):
        load_pair(pair[0], other)


def test_the_pair_must_be_a_trial_with_pushes_then_one_without(pair):
    with pytest.raises(ReportInputError, match="a trial with pushes, then one without: without.json has max_pushes 0, with.json 5"):
        load_pair(pair[1], pair[0])


def test_a_log_whose_rounds_do_not_match_its_per_round_rows_is_refused(tmp_path, pair):
    broken = trial(tmp_path / "broken.json", PLAIN, 0)
    data = json.loads(broken.read_text())
    data["per_round"] = data["per_round"][:1]
    broken.write_text(json.dumps(data))
    with pytest.raises(ReportInputError, match=r"broken.json: its attempt log holds 2 round\(s\) and \['per_round'\] 1"):
        load_pair(pair[0], broken)


def test_cli_refuses_a_push_pair_of_one_path(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["report", str(tmp_path / "eval.json"), "--push-pair", str(tmp_path / "a.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and "--push-pair: expected two comma-separated paths, got 1" in err[-1]
