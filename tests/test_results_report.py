"""The results page from a small fixed evaluation report and trial report."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from s4g_drake.clearing.planner import PUSH_AFTER
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.reports.results import (
    LEGEND_ROW_INCHES,
    ReportInputError,
    contact_band,
    contact_rows,
    density_rows,
    filter_mark,
    load_eval,
    load_trial,
    merge_evals,
    plot_rounds,
    pool_trials,
    setting_codes,
    settings_legend,
    table1_header,
    table1_rows,
    table2_rows,
    top10_rows,
    top_down_rows,
    unmasked_rows,
    write_results,
)


def cell(antipodal: float, collision_free: float, scenes: int, time_ms: float, **extra) -> dict:
    return {"antipodal_mean": antipodal, "collision_free_rate": collision_free, "scenes": scenes, "grasps": 10 * scenes,
            "scenes_without_grasps": 0, "failures": 0, "time_ms": time_ms, **extra}


DEFAULT_BIN = WorkcellConfig().bin.inner_size
EVAL = {
    "scenes": 3, "seed": 1000, "errors": [], "workcell": {"bin": {"inner_size": DEFAULT_BIN}},
    "methods": {
        "s4g": {
            "0": cell(0.71234, 0.5, 3, 812.4, by_density={"simple": cell(0.8, 0.6, 2, 700.0), "dense": cell(0.5, 0.3, 1, 990.0)}),
            "0.003": cell(0.69, 0.456789, 3, 820.0, by_density={"simple": cell(0.75, 0.55, 2, 701.0)}),
        },
        "antipodal": {
            "0": cell(0.4, 0.25, 3, 95.5, by_density={"simple": cell(0.4, 0.25, 3, 95.5)}),
        },
    },
}

TIMING = {"processing": {"median": 2500.0, "p90": 3000.0}, "inference": {"median": 40.123, "p90": 50.0},
          "selection": {"median": 5.0, "p90": 6.0}, "planning": {"median": 300.0, "p90": 400.0},
          "total": {"median": 2845.6, "p90": 3500.0}}
TRIAL = {
    "method": "s4g", "rounds": 2, "attempts": 8, "successes": 6, "success_rate": 0.75, "completion_rate": 0.6,
    "failures": {"empty_grasp": 1, "unreachable": 1}, "timing_ms": TIMING,
    "per_round": [{"round": 0, "seed": 1, "objects_placed": 5, "objects_delivered": 4, "attempts": 5, "successes": 4},
                  {"round": 1, "seed": 2, "objects_placed": 5, "objects_delivered": 2, "attempts": 3, "successes": 2}],
    "seed": 0, "git_commit": "abc123", "checkpoint": {"path": "models/s4g.pt", "sha256": "ff00"}, "attempt_log": [],
    "workcell": {"bin": {"inner_size": DEFAULT_BIN}},
}

PAPER_ROWS = [
    ["GPD (3 channels)", "paper", "0.5947", "47.07 %", "0.5802", "40.00 %", "—", "—", "—"],
    ["GPD (12 channels)", "paper", "0.5883", "45.27 %", "0.5946", "40.44 %", "—", "—", "—"],
    ["PointNetGPD", "paper", "0.5718", "42.41 %", "0.6376", "41.17 %", "—", "—", "—"],
    ["S4G", "paper", "0.7364", "47.02 %", "0.7354", "53.32 %", "—", "—", "—"],
]


def write(path: Path, data: dict) -> Path:
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def inputs(tmp_path: Path) -> tuple[Path, Path]:
    return write(tmp_path / "eval.json", EVAL), write(tmp_path / "trial-s4g.json", TRIAL)


def test_table1_rows(inputs):
    report = load_eval(inputs[0])
    assert table1_header(report)[4] == "antipodal (w/ noise, σ = 0.003)"
    assert table1_rows(report) == [
        ["s4g", "eval.json", "0.7123", "50.00 %", "0.6900", "45.68 %", "3", "812 ms", "30 · 30"],
        ["antipodal", "eval.json", "0.4000", "25.00 %", "—", "—", "3", "95.50 ms", "30 · —"],
        *PAPER_ROWS,
    ]
    assert len(table1_rows(report, paper=False)) == 2
    assert density_rows(report) == [
        ["s4g", "simple", "0.8000", "60.00 %", "0.7500", "55.00 %", "2", "700 ms", "20 · 20"],
        ["s4g", "dense", "0.5000", "30.00 %", "—", "—", "1", "990 ms", "10 · —"],
        ["antipodal", "simple", "0.4000", "25.00 %", "—", "—", "3", "95.50 ms", "30 · —"],
    ]


def test_table2_rows(inputs):
    assert table2_rows([load_trial(inputs[1])]) == [
        ["s4g", "trial-s4g.json", "75.0 %", "60.0 %", "8", "1", "2500 ms", "40.12 ms", "2846 ms"],
        ["S4G", "paper (real robot)", "77.1 %", "92.5 %", "—", "—", "5804 ms", "12.60 ms", "5817 ms"],
    ]


def test_a_trial_with_another_idle_limit_is_marked(tmp_path: Path):
    longer = table2_rows([load_trial(write(tmp_path / "trial-i.json", TRIAL | {"max_idle": 6}))], paper=False)[0]
    default = table2_rows([load_trial(write(tmp_path / "trial-d.json", TRIAL | {"max_idle": 3}))], paper=False)[0]
    assert longer[0] == "s4g [I6]" and default[0] == "s4g"


def test_a_trial_that_could_push_is_marked_and_pools_only_with_its_kind(tmp_path: Path):
    pushing = load_trial(write(tmp_path / "trial-p.json", TRIAL | {"max_pushes": 3, "pushes": 4, "push_after": PUSH_AFTER}))
    assert table2_rows([pushing], paper=False)[0][0] == "s4g [S3]"
    plain = load_trial(write(tmp_path / "trial-n.json", TRIAL | {"max_pushes": 0}))
    assert table2_rows([plain], paper=False)[0][0] == "s4g"
    with pytest.raises(ReportInputError, match="another method and options"):
        pool_trials([pushing, plain])


def test_a_trial_that_pushed_on_the_first_idle_detection_is_marked_and_pools_apart(tmp_path: Path):
    """Reports from before `push_after` pushed on the first idle detection; the default, PUSH_AFTER, is unmarked."""
    older = load_trial(write(tmp_path / "trial-k1.json", TRIAL | {"max_pushes": 5, "pushes": 4}))
    default = load_trial(write(tmp_path / "trial-k2.json", TRIAL | {"max_pushes": 5, "pushes": 4, "push_after": PUSH_AFTER}))
    assert [table2_rows([t], paper=False)[0][0] for t in (older, default)] == ["s4g [S5 K1]", "s4g [S5]"]
    with pytest.raises(ReportInputError, match="another method and options"):
        pool_trials([older, default])


def test_trials_of_one_configuration_pool_into_one_row(inputs, tmp_path: Path):
    other = TRIAL | {"attempts": 4, "successes": 1, "failures": {"no_grasp": 3}, "seed": 1,
                     "timing_ms": TIMING | {"total": {"median": 1000.0, "p90": 1200.0}},
                     "per_round": [{"round": 0, "seed": 3, "objects_placed": 10, "objects_delivered": 1, "attempts": 4, "successes": 1}]}
    pool = [load_trial(inputs[1]), load_trial(write(tmp_path / "trial-s4g-seed1.json", other))]
    rows = table2_rows(pool[:1], paper=False, pools=[pool])
    assert rows[0] == ["s4g", "pooled: trial-s4g.json, trial-s4g-seed1.json (3 rounds)", "58.3 %", "35.0 %", "12", "4",
                       "2500 ms", "40.12 ms", "1923 ms"]
    assert rows[1][1] == "trial-s4g.json", "the trials' own rows follow"
    with pytest.raises(ReportInputError, match="another method and options"):
        pool_trials([pool[0], load_trial(write(tmp_path / "trial-rep.json", TRIAL | {"repair": True, "repaired": {"attempts": 1, "successes": 0}}))])
    with pytest.raises(ReportInputError, match="another checkpoint"):
        pool_trials([pool[0], load_trial(write(tmp_path / "trial-ck.json", TRIAL | {"checkpoint": {"path": "x.pt", "sha256": "00ff"}}))])
    with pytest.raises(ReportInputError, match="two or more different"):
        pool_trials([pool[0], pool[0]])


def test_the_cli_writes_a_pooled_row_and_refuses_a_bad_pool(inputs, tmp_path: Path, capsys):
    from s4g_drake.cli import main
    second = write(tmp_path / "trial-b.json", TRIAL | {"seed": 1})
    out = tmp_path / "results.md"
    assert main(["report", str(inputs[0]), str(inputs[1]), "--pool", f"{inputs[1]},{second}", "--out", str(out)]) == 0
    assert "| s4g | pooled: trial-s4g.json, trial-b.json (4 rounds) | 75.0 % | 60.0 % | 16 | 2 |" in out.read_text()
    assert main(["report", str(inputs[0]), "--pool", str(inputs[1]), "--out", str(out)]) == 2
    assert "--pool needs two or more" in capsys.readouterr().err


def test_the_commands_section_lists_each_command_once(inputs, tmp_path: Path):
    from s4g_drake.cli import main
    out = tmp_path / "results.md"
    assert main(["report", str(inputs[0]), "--out", str(out), "--command", "s4g-drake evaluate --seed 5", "--command=s4g-drake clear"]) == 0
    commands = out.read_text().split("## Commands")[1].split("```")[1].strip().splitlines()
    assert commands[:3] == ["sh", "s4g-drake evaluate --seed 5", "s4g-drake clear"]
    assert commands[3] == f"s4g-drake report {inputs[0]} --out {out}   # with each line above as --command"


def test_a_trial_with_the_repair_fallback_is_marked_and_counts_its_repaired_attempts(tmp_path: Path):
    trial = load_trial(write(tmp_path / "trial-r.json", TRIAL | {"repair": True, "repaired": {"attempts": 3, "successes": 1}}))
    row = table2_rows([trial], paper=False)[0]
    assert row[0] == "s4g [R]" and row[4] == "8 (3 repaired, 1 succeeded)"
    with pytest.raises(ReportInputError, match="successes"):
        load_trial(write(tmp_path / "trial-bad.json", TRIAL | {"repair": True, "repaired": {"attempts": 3}}))


def test_a_cell_with_scene_bootstrap_intervals_shows_them_beside_its_means(tmp_path: Path):
    data = copy.deepcopy(EVAL)
    data["methods"]["s4g"]["0.003"] |= {"antipodal_ci95": [0.6123, 0.7456], "collision_free_ci95": [0.3, 0.6]}
    data["methods"]["antipodal"]["0"]["antipodal_ci95"] = None  # a cell without grasps has no interval
    rows = table1_rows(load_eval(write(tmp_path / "eval-ci.json", data)), paper=False)
    assert rows[0][2:6] == ["0.7123", "50.00 %", "0.6900 (0.61–0.75)", "45.68 % (30–60 %)"]
    assert rows[1][2:4] == ["0.4000", "25.00 %"]
    data["methods"]["s4g"]["0.003"]["antipodal_ci95"] = [0.6]
    with pytest.raises(ReportInputError, match="antipodal_ci95.*pair"):
        load_eval(write(tmp_path / "eval-bad.json", data))


def test_the_unmasked_antipodal_score_gets_its_own_table_beside_the_papers_rows(tmp_path: Path):
    data = json.loads(json.dumps(EVAL))
    data["methods"]["s4g"]["0"]["antipodal_unmasked_mean"] = 0.81
    data["methods"]["s4g"]["0.003"]["antipodal_unmasked_mean"] = 0.7777
    rows = unmasked_rows(load_eval(write(tmp_path / "eval-u.json", data)))
    assert rows[0] == ["s4g", "eval-u.json", "0.8100", "0.7777", "50.00 %", "45.68 %"]
    assert rows[-1] == ["S4G", "paper", "0.7364", "0.7354", "47.02 %", "53.32 %"] and len(rows) == 1 + 4  # antipodal has no such figure
    assert unmasked_rows(load_eval(write(tmp_path / "eval.json", EVAL))) == []
    text = write_results(tmp_path / "eval-u.json", [], tmp_path / "results.md", []).read_text()
    assert "cannot have zeroed collisions" in text and "| s4g | eval-u.json | 0.8100 | 0.7777 |" in text
    assert "cannot have zeroed" not in write_results(tmp_path / "eval.json", [], tmp_path / "r2.md", []).read_text()


def test_the_full_top_10_gets_its_own_table_with_the_grasps_per_scene(tmp_path: Path):
    data = copy.deepcopy(EVAL)
    data["methods"]["s4g"]["0.003"]["top10"] = cell(0.6, 0.8, 3, 820.0, grasps_per_crowded_scene=9.5) | {"grasps": 25}
    rows = top10_rows(load_eval(write(tmp_path / "eval-t.json", data)))
    assert rows == [["s4g", "eval-t.json", "—", "—", "0.6000", "80.00 %", "— · 8.3", "— · 9.5"]]  # antipodal has none
    assert top10_rows(load_eval(write(tmp_path / "eval.json", EVAL))) == []
    text = write_results(tmp_path / "eval-t.json", [], tmp_path / "results.md", []).read_text()
    assert "### The full top-10" in text and "| s4g | eval-t.json | — | — | 0.6000 | 80.00 % | — · 8.3 | — · 9.5 |" in text
    assert "### The full top-10" not in write_results(tmp_path / "eval.json", [], tmp_path / "r2.md", []).read_text()


def test_a_trial_that_left_out_its_failed_grasps_is_marked(tmp_path: Path):
    marked = table2_rows([load_trial(write(tmp_path / "trial-a.json", TRIAL | {"avoid_failed": True}))], paper=False)[0]
    plain = table2_rows([load_trial(write(tmp_path / "trial-b.json", TRIAL | {"avoid_failed": False}))], paper=False)[0]
    assert marked[0] == "s4g [N]" and plain[0] == "s4g"


def test_reports_that_preferred_grasps_in_view_are_marked(tmp_path: Path):
    trial = table2_rows([load_trial(write(tmp_path / "trial-a.json", TRIAL | {"seen_preference": True}))], paper=False)[0]
    assert trial[0] == "s4g [V]"
    data = json.loads(json.dumps(EVAL)) | {"seen_preference": True}
    rows = table1_rows(load_eval(write(tmp_path / "eval-v.json", data)))
    assert rows[0][0].endswith(" [V]") and not table1_rows(load_eval(write(tmp_path / "eval.json", EVAL)))[0][0].endswith("]")


def test_reports_whose_selection_centred_its_grasps_are_marked(tmp_path: Path):
    centred = {"seen_preference": True, "selection": {"centring": True, "seen_clearance_m": 0.003}}
    trial = table2_rows([load_trial(write(tmp_path / "trial-c.json", TRIAL | centred))], paper=False)[0]
    assert trial[0] == "s4g [V M]"
    rows = table1_rows(load_eval(write(tmp_path / "eval-c.json", json.loads(json.dumps(EVAL)) | centred)))
    assert rows[0][0].endswith(" [V M]")
    assert not table1_rows(load_eval(write(tmp_path / "eval.json", EVAL)))[0][0].endswith("centred)")


def test_a_trial_lists_the_grasps_the_contact_model_accepts_per_outcome(tmp_path: Path):
    judged = {"success": {"attempts": 6, "antipodal_mean": 0.71, "judged_viable": 5},
              "slipped": {"attempts": 2, "antipodal_mean": 0.0, "judged_viable": 0}}
    trial = write(tmp_path / "trial-j.json", TRIAL | {"judged": judged})
    assert load_trial(trial).judged == {"success": (6, 5), "slipped": (2, 0)}
    text = write_results(write(tmp_path / "eval.json", EVAL), [trial], tmp_path / "results.md", []).read_text()
    assert "grasps the contact model accepts, by outcome: success 5 of 6, slipped 0 of 2" in text
    assert load_trial(write(tmp_path / "trial-old.json", TRIAL)).judged == {}
    with pytest.raises(ReportInputError, match=r"\['judged'\]\['slipped'\]"):
        load_trial(write(tmp_path / "trial-bad.json", TRIAL | {"judged": {"slipped": {"attempts": 2}}}))


def judged_attempt(outcome: str, antipodal: float | None) -> dict:
    return {"outcome": outcome, "judged_antipodal": antipodal}


def test_executed_grasps_are_banded_by_their_contacts_on_the_complete_scene(tmp_path: Path):
    assert [contact_band(s) for s in (0.0, 0.3, 0.6399, 0.64, 0.95)] == ["zero", "outside", "outside", "inside", "inside"]
    log = [judged_attempt("success", 0.9), judged_attempt("slipped", 0.7), judged_attempt("success", 0.66),
           judged_attempt("empty_grasp", 0.3), judged_attempt("success", 0.0), judged_attempt("no_grasp", None),
           judged_attempt("unreachable", None), judged_attempt("slipped", None)]
    trial = write(tmp_path / "trial-c.json", TRIAL | {"attempt_log": log})
    assert load_trial(trial).contacts == {"inside": (3, 2), "outside": (1, 0), "zero": (1, 1)}
    second = write(tmp_path / "trial-d.json", TRIAL | {"attempt_log": [judged_attempt("slipped", 0.2)]})
    trials = [load_trial(trial), load_trial(second)]
    assert contact_rows(trials, pools=[trials]) == [
        ["s4g", "pooled: trial-c.json, trial-d.json", "6", "3: 2 held (67 %)", "2: 0 held (0 %)", "1: 1 held (100 %)"],
        ["s4g", "trial-c.json", "5", "3: 2 held (67 %)", "1: 0 held (0 %)", "1: 1 held (100 %)"],
        ["s4g", "trial-d.json", "1", "—", "1: 0 held (0 %)", "—"],
    ]
    text = write_results(write(tmp_path / "eval.json", EVAL), [trial], tmp_path / "results.md", []).read_text()
    assert "### The executed grasps, by their contacts on the complete scene" in text
    assert "| s4g | trial-c.json | 5 | 3: 2 held (67 %) | 1: 0 held (0 %) | 1: 1 held (100 %) |" in text
    old = write(tmp_path / "trial-old.json", TRIAL)
    assert load_trial(old).contacts == {} and contact_rows([load_trial(old)]) == []
    assert "by their contacts" not in write_results(tmp_path / "eval.json", [old], tmp_path / "old.md", []).read_text()
    with pytest.raises(ReportInputError, match=r"\['attempt_log'\]\[0\]"):
        load_trial(write(tmp_path / "trial-bad.json", TRIAL | {"attempt_log": [{"judged_antipodal": 0.5}]}))


def test_a_trial_lists_the_objects_delivered_per_family(tmp_path: Path):
    families = {"box": {"placed": 4, "delivered": 4}, "fruit": {"placed": 3, "delivered": 1}}
    trial = write(tmp_path / "trial-f.json", TRIAL | {"families": families})
    assert load_trial(trial).families == {"box": (4, 4), "fruit": (3, 1)}
    text = write_results(write(tmp_path / "eval.json", EVAL), [trial], tmp_path / "results.md", []).read_text()
    assert "delivered by family: box 4/4, fruit 1/3" in text
    assert load_trial(write(tmp_path / "trial-old.json", TRIAL)).families == {}
    with pytest.raises(ReportInputError, match=r"\['families'\]\['fruit'\]"):
        load_trial(write(tmp_path / "trial-bad.json", TRIAL | {"families": {"fruit": {"placed": 3}}}))


def test_the_page_names_the_trials_object_sets(tmp_path: Path):
    """The world a trial ran in is its object set: the page names each set's digest, and reports from before
    trials recorded it as such."""
    household = write(tmp_path / "trial-h.json", TRIAL | {"library": {"objects": 52, "digest": "75342ca0e0cd4fb4"}})
    old = write(tmp_path / "trial-old.json", TRIAL)
    text = write_results(write(tmp_path / "eval.json", EVAL), [household, household, old], tmp_path / "results.md", []).read_text()
    assert "The trials' object sets: 52 objects, digest 75342ca0e0cd4fb4 (2 report(s)); not recorded (1 report(s))." in text


def test_write_results_without_score_values(inputs, tmp_path: Path):
    out = write_results(inputs[0], [inputs[1]], tmp_path / "docs" / "results.md", ["s4g-drake evaluate --scenes 3 --seed 1000"])
    text = out.read_text()
    assert "| s4g | eval.json | 0.7123 | 50.00 % | 0.6900 | 45.68 % | 3 | 812 ms | 30 · 30 |" in text
    assert "| s4g | trial-s4g.json | 75.0 % | 60.0 % | 8 | 1 | 2500 ms | 40.12 ms | 2846 ms |" in text
    assert "failures: empty_grasp 1, unreachable 1" in text
    assert "Not plotted: the evaluation report carries no per-grasp `antipodal_values`." in text
    assert "![success and completion per round](results/success_per_round.png)" in text
    assert "```sh\ns4g-drake evaluate --scenes 3 --seed 1000\n```" in text
    figures = tmp_path / "docs" / "results"
    assert (figures / "success_per_round.png").read_bytes()[:4] == b"\x89PNG"
    assert not (figures / "antipodal_scores.png").exists()
    assert sorted(p.name for p in (tmp_path / "docs").rglob(".*")) == []


def test_write_results_with_score_values(tmp_path: Path):
    data = copy.deepcopy(EVAL)
    data["methods"]["s4g"]["0"]["antipodal_values"] = [0.0, 0.5, 0.9, 0.95]
    out = write_results(write(tmp_path / "eval.json", data), [], tmp_path / "results.md", [])
    text = out.read_text()
    assert "![antipodal score distributions](results/antipodal_scores.png)" in text
    assert "Not plotted (no `antipodal_values` in the report): antipodal." in text
    assert "No trial report was given" in text and "No commands were recorded." in text
    assert (tmp_path / "results" / "antipodal_scores.png").read_bytes()[:4] == b"\x89PNG"


def test_missing_trial_key_names_file_and_key(tmp_path: Path):
    data = copy.deepcopy(TRIAL)
    del data["completion_rate"]
    path = write(tmp_path / "trial-bad.json", data)
    with pytest.raises(ReportInputError, match=r"trial-bad\.json: missing key \['completion_rate'\]"):
        load_trial(path)
    del data["timing_ms"]["inference"]["median"]
    data["completion_rate"] = 0.5
    with pytest.raises(ReportInputError, match=r"missing key \['timing_ms'\]\['inference'\]\['median'\]"):
        load_trial(write(path, data))


def test_missing_eval_key_names_file_and_key(tmp_path: Path):
    data = copy.deepcopy(EVAL)
    del data["methods"]["s4g"]["0"]["by_density"]["dense"]["time_ms"]
    path = write(tmp_path / "eval.json", data)
    with pytest.raises(ReportInputError, match=r"eval\.json: missing key \['methods'\]\['s4g'\]\['0'\]\['by_density'\]\['dense'\]\['time_ms'\]"):
        load_eval(path)
    with pytest.raises(ReportInputError, match="trial-none.json: cannot be read"):
        write_results(write(path, EVAL), [tmp_path / "trial-none.json"], tmp_path / "results.md", [])
    assert not (tmp_path / "results.md").exists()


def test_evaluations_of_the_same_scenes_merge_and_keep_their_sources(inputs, tmp_path: Path):
    newer = write(tmp_path / "eval-new.json", {**EVAL, "methods": {"antipodal": {"0": cell(0.5, 0.75, 3, 90.0, by_density={})}}})
    report = merge_evals([load_eval(inputs[0]), load_eval(newer)])
    rows = table1_rows(report, paper=False)
    assert rows == [["s4g", "eval.json", "0.7123", "50.00 %", "0.6900", "45.68 %", "3", "812 ms", "30 · 30"],
                    ["antipodal", "eval-new.json", "0.5000", "75.00 %", "—", "—", "3", "90.00 ms", "30 · —"]]
    other = write(tmp_path / "eval-other.json", {**EVAL, "seed": 42})
    with pytest.raises(ReportInputError, match="only reports of the same scenes merge"):
        merge_evals([load_eval(inputs[0]), load_eval(other)])
    text = write_results(inputs[0], [], tmp_path / "r.md", [], more_evals=[newer]).read_text()
    assert "from `eval.json`, `eval-new.json` and 0 trial report(s)" in text


def test_noise_levels_of_one_checkpoint_join_across_reports_and_another_checkpoint_replaces(tmp_path: Path):
    noisy = {**EVAL, "methods": {"antipodal": {"0.003": cell(0.3, 0.4, 3, 80.0, by_density={})}}}
    report = merge_evals([load_eval(write(tmp_path / "eval-a.json", EVAL)), load_eval(write(tmp_path / "eval-b.json", noisy))])
    row = next(r for r in table1_rows(report, paper=False) if r[0] == "antipodal")
    assert row[1] == "eval-a.json, eval-b.json" and row[2:6] == ["0.4000", "25.00 %", "0.3000", "40.00 %"]
    text = write_results(tmp_path / "eval-a.json", [], tmp_path / "r.md", [], more_evals=[tmp_path / "eval-b.json"]).read_text()
    assert "from `eval-a.json`, `eval-b.json` and 0 trial report(s)" in text
    retrained = {**noisy, "checkpoints": {"antipodal": {"path": "x.pt", "sha256": "beef"}}}
    report = merge_evals([load_eval(tmp_path / "eval-a.json"), load_eval(write(tmp_path / "eval-c.json", retrained))])
    row = next(r for r in table1_rows(report, paper=False) if r[0] == "antipodal")
    assert row[1] == "eval-c.json" and row[2:4] == ["—", "—"]


def test_fig4_table_from_a_top_down_json(tmp_path: Path):
    curve = {"scenes": 2, "objects": 9, "viable_objects": 4, "fractions": [0.5, 0.75, 1.0]}
    path = write(tmp_path / "top_down.json", {"thresholds_deg": [30, 60, 90], "curves": {"simple": curve, "overall": curve}})
    header, rows = top_down_rows(path)
    assert header == ["objects", "≤ 30°", "≤ 60°", "≤ 90°", "scenes", "graspable objects", "all objects"]
    assert rows[0] == ["simple", "50.0 %", "75.0 %", "100.0 %", "2", "4", "9"]
    assert rows[-1] == ["paper (Fig. 4)", "63.38 %", "—", "—", "—", "—", "—"]
    (tmp_path / "top_down.png").write_bytes(b"\x89PNG")
    text = write_results(write(tmp_path / "eval.json", EVAL), [], tmp_path / "r.md", [], top_down=path).read_text()
    assert "## Fig. 4: SE(3) against top-down grasping" in text and "![objects graspable within θ of vertical](top_down.png)" in text
    write(path, {"thresholds_deg": [30, 60], "curves": {"simple": curve}})
    with pytest.raises(ReportInputError, match="one value per threshold"):
        top_down_rows(path)


def test_rows_checked_against_the_workcell_are_other_rows(inputs, tmp_path: Path):
    filtered = write(tmp_path / "eval-wf.json", {**EVAL, "workcell_filter": True,
                                                  "methods": {"s4g": {"0": cell(0.5, 0.75, 3, 90.0, by_density={})}}})
    rows = table1_rows(merge_evals([load_eval(inputs[0]), load_eval(filtered)]), paper=False)
    assert [r[:2] for r in rows] == [["s4g", "eval.json"], ["antipodal", "eval.json"], ["s4g [W]", "eval-wf.json"]]
    trial = write(tmp_path / "trial-wf.json", {**TRIAL, "workcell_filter": True, "occlusion_filter": True, "turns": 4})
    assert [r[0] for r in table2_rows([load_trial(inputs[1]), load_trial(trial)], paper=False)] == [
        "s4g", "s4g [W O T4]"]
    coned = write(tmp_path / "trial-cone.json", {**TRIAL, "workcell_filter": True, "cone_filter": True})
    assert table2_rows([load_trial(coned)], paper=False)[0][0] == "s4g [W C]"
    aligned = write(tmp_path / "trial-align.json", {**TRIAL, "cone_filter": True, "align": True})
    assert table2_rows([load_trial(aligned)], paper=False)[0][0] == "s4g [C A]"
    pushing = write(tmp_path / "trial-push.json", {**TRIAL, "cone_filter": True, "align": True, "push_allowance": 0.01})
    assert table2_rows([load_trial(pushing)], paper=False)[0][0] == "s4g [C A P10]"
    turned = write(tmp_path / "eval-turns.json", {**EVAL, "turns": 4})
    assert [r[0] for r in table1_rows(load_eval(turned), paper=False)] == ["s4g [T4]", "antipodal"]


def test_a_trial_in_another_clutter_bin_says_so_in_its_row(tmp_path: Path):
    def row(workcell: dict | None) -> str:
        data = {k: v for k, v in TRIAL.items() if k != "workcell"} if workcell is None else TRIAL | {"workcell": workcell}
        return table2_rows([load_trial(write(tmp_path / "trial.json", data))], paper=False)[0][0]

    assert row(None) == "s4g (bin 0.40 × 0.30 m)", "a report from before trials recorded their workcell ran in the former bin"
    assert row({"bin": {"inner_size": [0.4, 0.3]}}) == "s4g (bin 0.40 × 0.30 m)"
    assert row({"bin": {"inner_size": [0.5, 0.4]}}) == "s4g (bin 0.50 × 0.40 m)"
    assert row({"bin": {"inner_size": DEFAULT_BIN}}) == "s4g"
    assert row({"bin": {"inner_size": [0.5, 0.4], "wall_height": 0.0}}) == "s4g (open table)", "the paper's table protocol"


def test_an_evaluation_in_another_clutter_bin_or_without_a_workcell_record_says_so_in_its_rows(tmp_path: Path):
    def rows(workcell: dict | None) -> list[str]:
        data = {k: v for k, v in EVAL.items() if k != "workcell"} if workcell is None else EVAL | {"workcell": workcell}
        return [r[0] for r in table1_rows(load_eval(write(tmp_path / "eval.json", data)), paper=False)]

    assert rows({"bin": {"inner_size": DEFAULT_BIN}}) == ["s4g", "antipodal"]
    assert rows({"bin": {"inner_size": [0.5, 0.4]}}) == ["s4g (bin 0.50 × 0.40 m)", "antipodal (bin 0.50 × 0.40 m)"]
    assert rows(None) == ["s4g (workcell not recorded)", "antipodal (workcell not recorded)"], "evaluations ran in several bins before"


def test_the_checkpoint_of_each_row_is_listed_and_a_later_report_replaces_it(inputs, tmp_path: Path):
    first = write(tmp_path / "eval-a.json", {**EVAL, "checkpoints": {"s4g": {"path": "a.pt", "sha256": "aa" * 32}}})
    later = write(tmp_path / "eval-b.json", {**EVAL, "methods": {"s4g": EVAL["methods"]["s4g"]}, "checkpoints": {"s4g": {"path": "b.pt", "sha256": "bb" * 32}}})
    assert merge_evals([load_eval(first), load_eval(later)]).checkpoints == {"s4g": "bb" * 32}
    assert merge_evals([load_eval(first), load_eval(inputs[0])]).checkpoints == {}
    text = write_results(first, [], tmp_path / "r.md", [], more_evals=[later]).read_text()
    assert f"- s4g (`eval-b.json`): `{'bb' * 8}`" in text and "aa" * 8 not in text


def _png_size(path: Path) -> tuple[int, int]:
    header = path.read_bytes()[16:24]
    return int.from_bytes(header[:4], "big"), int.from_bytes(header[4:], "big")


def test_the_round_plot_keeps_many_reports_readable(tmp_path: Path):
    trials = [load_trial(write(tmp_path / f"trial-{k}.json", TRIAL)) for k in range(30)]
    few, many = plot_rounds(trials[:3], tmp_path / "few.png"), plot_rounds(trials, tmp_path / "many.png")
    (width_few, height_few), (width_many, height_many) = _png_size(few), _png_size(many)
    assert width_few == width_many and height_many - height_few >= 0.9 * 120 * LEGEND_ROW_INCHES * 27


def test_every_setting_code_is_in_the_legend_and_a_full_label_stays_short():
    data = {"workcell_filter": True, "occlusion_filter": True, "cone_filter": True, "align": True, "seen_preference": True,
            "selection": {"centring": True}, "repair": True, "turns": 4, "push_allowance": 0.01, "max_idle": 6,
            "max_pushes": 3, "push_after": 3, "avoid_failed": True}
    codes = setting_codes(data, "s4g")
    assert codes == ["W", "O", "C", "A", "V", "M", "R", "T4", "P10", "I6", "S3", "K3", "N"]
    legend = settings_legend()
    assert all(f"**{code.rstrip('0123456789') + ('n' if code[-1].isdigit() else '')}**" in legend for code in codes)
    assert len("pointnetgpd" + filter_mark(data, "s4g")) < 50
