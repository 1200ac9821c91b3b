"""Bin-clearing trials end to end (CI-sized), and the trial's clear errors before any work."""

import dataclasses
import json

import numpy as np
import pytest

from s4g_drake.bench import PhaseClock
from s4g_drake.clearing import trials
from s4g_drake.clearing.planner import MAX_IDLE, MAX_PUSHES, PUSH_AFTER
from s4g_drake.clearing.records import FAILURE_KINDS, AttemptRecord
from s4g_drake.clearing.trials import TrialError, TrialOptions, run_trials
from s4g_drake.cli import main
from s4g_drake.grasping import selection
from s4g_drake.grasping.proposer import DetectionTiming, DetectorError
from s4g_drake.grasping.selection import PolicyError, SelectionPolicy
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.objects import default_library
from s4g_drake.world.replay import ANIMATION_FPS, start_meshcat
from s4g_drake.world.sleeping import SleepPolicy
from tests.conftest import animated_keys, make_box_object, replay_commands

REPORT_KEYS = {"method", "rounds", "attempts", "successes", "success_rate", "completion_rate", "failures", "detections_without_grasp",
               "timing_ms", "per_round", "seed", "git_commit", "checkpoint", "repair", "repaired", "cone_filter", "cone_tier", "workcell",
               "push_allowance", "pushing", "seen_preference", "library", "selection", "max_idle", "push", "max_pushes", "pushes",
               "push_failures"}


@pytest.fixture(scope="module")
def phase_clock():
    return PhaseClock()


@pytest.fixture(scope="module")
def one_object_trial(tmp_path_factory, phase_clock):
    """One round, one upright-cylinder object, the antipodal baseline (seed 1 delivers it), its phases timed."""
    library = [o for o in default_library() if o.name == "cylinder_001"]
    path = tmp_path_factory.mktemp("trial") / "trial.json"
    meshcat = start_meshcat()
    report = run_trials(TrialOptions(rounds=1, objects=1, max_attempts=3, seed=1, method="antipodal"),
                        library, load_workcell_config(), path, meshcat, progress=False, observe=phase_clock)
    return report, json.loads(path.read_text()), meshcat


def test_an_observer_sees_the_round_and_the_phase_clock_accounts_for_its_simulated_time(one_object_trial, phase_clock):
    report, _, _ = one_object_trial
    assert {"observe", "approach", "close", "lift", "carry", "release", "return"} <= set(phase_clock.sim)
    assert sum(phase_clock.sim.values()) == pytest.approx(report["per_round"][0]["sim_time_s"], abs=0.05)
    assert all(wall > 0 for wall in phase_clock.wall.values())


def test_the_object_ends_in_the_dropoff_bin(one_object_trial):
    report, _, _ = one_object_trial
    assert report["successes"] >= 1
    assert report["completion_rate"] == 1.0
    assert report["per_round"][0]["objects_delivered"] == report["per_round"][0]["objects_placed"] == 1
    assert report["per_round"][0]["objects_drawn"] == [{"name": "cylinder_001", "family": "cylinder", "delivered": True}]
    assert report["families"] == {"cylinder": {"placed": 1, "delivered": 1}}


def test_the_report_keys_and_counts_are_consistent(one_object_trial):
    report, written, _ = one_object_trial
    assert REPORT_KEYS <= written.keys()
    assert written["method"] == "antipodal" and written["rounds"] == 1
    assert written["workcell"] == trials.workcell_record(load_workcell_config())
    assert written["workcell"]["bin"]["inner_size"] == [0.40, 0.60]
    assert written["selection"] == selection.settings(SelectionPolicy()) and written["selection"]["seen_clearance_m"] == selection.SEEN_CLEARANCE
    assert set(report["failures"]) == set(FAILURE_KINDS)
    idle = report["failures"]["no_grasp"] + report["failures"]["unreachable"]
    assert report["detections_without_grasp"] == idle
    assert report["attempts"] + idle == report["successes"] + sum(report["failures"].values())
    assert report["attempts"] + idle + report["pushes"] == len(report["attempt_log"])
    assert report["push"] is True and report["max_pushes"] == MAX_PUSHES, "pushing is on by default"
    assert report["success_rate"] == pytest.approx(report["successes"] / report["attempts"])
    repaired = [a for a in report["attempt_log"] if a["repaired"]]
    assert report["repaired"]["attempts"] == sum(a["outcome"] not in ("no_grasp", "unreachable") for a in repaired)
    assert report["repaired"]["successes"] == sum(a["outcome"] == "success" for a in repaired) <= report["successes"]
    assert report["per_round"][0]["attempts"] == report["attempts"]
    executed = [a for a in report["attempt_log"] if a["outcome"] not in ("no_grasp", "unreachable")]
    assert all(a["in_cone"] in (True, False) for a in executed), "the cone filter is on by default"
    tiers = report["cone_tier"]
    assert tiers["inside"]["attempts"] + tiers["outside"]["attempts"] == report["attempts"]
    assert tiers["inside"]["successes"] + tiers["outside"]["successes"] == report["successes"]
    assert report["push_allowance"] == 0.0 and report["pushing"] == {"attempts": 0, "successes": 0}
    assert all(report["timing_ms"][k]["median"] >= 0 for k in ("processing", "inference", "planning", "total"))
    assert report["per_round"][0]["sim_time_s"] > 0 and report["per_round"][0]["real_time_factor"] > 0


def test_the_replay_holds_the_round_and_each_attempts_grasp(one_object_trial):
    """The round is shown in the animation, and each attempt's grasp only while the attempt runs."""
    report, _, meshcat = one_object_trial
    assert meshcat.HasPath("/drake/round_00")
    visible = animated_keys(meshcat)
    assert visible["/drake/round_00"] == [(0, True)], "the last round stays shown"
    fps = ANIMATION_FPS
    for attempt in report["attempt_log"]:
        path = f"/drake/grasps/round_00/attempt_{attempt['index']:02d}"
        assert meshcat.HasPath(path) == bool(attempt["grasp_pose"])
        if attempt["grasp_pose"]:
            assert visible[path] == [(0, False), (round(attempt["sim_start"] * fps), True), (round(attempt["sim_end"] * fps), False)]
    assert len(meshcat.StaticHtml()) > 100_000


def test_the_replay_animates_the_moving_bodies_only_where_they_move(one_object_trial):
    """Bodies welded to the world get no keys (the scene holds their pose); each moving body's keys are
    at the paths the visualizer draws, and a fraction of the frames: the object, at rest but for its
    carry, keeps fewest."""
    report, _, meshcat = one_object_trial
    moves = {path: keys for path, keys in animated_keys(meshcat, ".position").items() if keys}
    placed = {c["path"] for c in replay_commands(meshcat) if c["type"] == "set_transform"}
    for fixed in ("bin/base", "table/base", "jaco_like_7dof/base_link"):
        assert f"/drake/round_00/{fixed}" not in moves and f"/drake/round_00/{fixed}" in placed
    assert all(meshcat.HasPath(path) for path in moves)
    frames = round(report["per_round"][0]["sim_time_s"] * ANIMATION_FPS)
    hand = moves["/drake/round_00/jaco_like_7dof/link_7"]
    assert hand[0][0] == 0 and len(hand) < frames / 4
    assert len(moves["/drake/round_00/object_00_cylinder_001/body"]) < frames / 8


def _round_frames(animation_paths: dict, prefix: str) -> tuple[int, int]:
    """The first and last frame of the animated keys under `prefix`."""
    frames = [f for path, keys in animation_paths.items() if path.startswith(prefix) for f, _ in keys]
    return min(frames), max(frames)


def test_a_round_does_not_depend_on_the_rounds_before_it(one_object_trial, tmp_path):
    """Each round simulates from t = 0, so a trial's second round is the same whatever its first took,
    whatever phase of the plant's step and the planner's period it ended at. The replay holds every
    round, each after the one before, not only the last."""
    _, written, _ = one_object_trial
    longer = json.loads(json.dumps(written))
    longer["per_round"][0]["sim_time_s"] += 17.3
    (tmp_path / "longer.json").write_text(json.dumps(longer))
    cylinder = [o for o in default_library() if o.name == "cylinder_001"]
    meshcats, second = [start_meshcat(), start_meshcat()], []
    for name, resume, meshcat in (("whole", False, meshcats[0]), ("longer", True, meshcats[1])):
        report = run_trials(TrialOptions(rounds=2, objects=1, max_attempts=3, seed=1, method="antipodal"), cylinder,
                            load_workcell_config(), tmp_path / f"{name}.json", meshcat, progress=False, resume=resume)
        entries = report["attempt_log"][report["per_round"][0]["attempts"] + report["per_round"][0]["detections_without_grasp"]:]
        second.append([{k: a[k] for k in ("outcome", "sim_start", "sim_end", "grasp_pose")} for a in entries])
    assert second[0] and second[0] == second[1]
    first_end = report["per_round"][0]["sim_time_s"]
    assert second[0][0]["sim_start"] < first_end, "the round's clock starts at 0"
    whole = animated_keys(meshcats[0])
    end = round(written["per_round"][0]["sim_time_s"] * ANIMATION_FPS)
    assert whole["/drake/round_00"] == [(0, True), (end, False)] and whole["/drake/round_01"] == [(0, False), (end, True)]
    moves = animated_keys(meshcats[0], ".position")
    assert _round_frames(moves, "/drake/round_00/")[0] == 0, "the first round's own frames are kept"
    assert _round_frames(moves, "/drake/round_00/")[1] <= end <= _round_frames(moves, "/drake/round_01/")[0] + 1
    shown = animated_keys(meshcats[1])["/drake/round_01"]
    assert shown == [(0, False), (round(first_end * ANIMATION_FPS), True)], "hidden until the first round's replay ends"


def test_more_objects_than_the_set_is_refused_before_work(tmp_path):
    library = default_library()[:2]
    with pytest.raises(TrialError, match="larger than the object set"):
        run_trials(TrialOptions(objects=3, method="antipodal"), library, load_workcell_config(), tmp_path / "t.json")
    assert not (tmp_path / "t.json").exists()


def test_align_without_the_cone_filter_is_refused_before_work():
    """The policy refuses it when built, before any trial can take it."""
    with pytest.raises(PolicyError, match="needs the cone filter"):
        SelectionPolicy(cone_filter=False, align=True)


@pytest.mark.parametrize("allowance", [-0.001, 0.02])
def test_a_push_allowance_outside_the_fingers_thickness_is_refused_before_work(tmp_path, allowance, capsys):
    with pytest.raises(PolicyError, match="--push-allowance must be between 0 and 0.01 m"):
        SelectionPolicy(push_allowance=allowance)
    code = main(["clear", "--method", "antipodal", "--objects", "1", "--push-allowance", str(allowance), "--report", str(tmp_path / "t.json")])
    assert code == 2 and "--push-allowance must be between 0 and 0.01 m" in capsys.readouterr().err
    assert not (tmp_path / "t.json").exists()


def test_an_empty_object_set_is_refused(tmp_path):
    with pytest.raises(TrialError, match="no usable object"):
        run_trials(TrialOptions(method="antipodal"), [], load_workcell_config(), tmp_path / "t.json")


def test_a_missing_checkpoint_is_refused_before_work(tmp_path):
    with pytest.raises(DetectorError, match="does not exist"):
        run_trials(TrialOptions(objects=1, method="s4g", checkpoint=tmp_path / "none.pt"), default_library(),
                   load_workcell_config(), tmp_path / "t.json")


def test_cli_reports_bad_trial_input_in_one_line(tmp_path, capsys):
    code = main(["clear", "--objects", "40", "--method", "antipodal", "--report", str(tmp_path / "t.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("s4g-drake: error:") and err.count("\n") == 1


def test_cli_refuses_an_unknown_method(tmp_path, capsys):
    code = main(["clear", "--method", "magic", "--report", str(tmp_path / "t.json")])
    assert code == 2 and "unknown method" in capsys.readouterr().err


class _FindsNothing:
    """A proposer that never finds a grasp."""

    min_quality = 0.0

    def __init__(self):
        self.calls, self.timing = 0, DetectionTiming()

    def propose(self, points, camera_position, workspace):
        self.calls += 1
        return GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0)), points


class _CrashOnce(_FindsNothing):
    """A proposer whose first call raises like a solver failure, then finds nothing."""

    def propose(self, points, camera_position, workspace):
        if self.calls == 0:
            self.calls += 1
            raise RuntimeError("solver blew up")
        return super().propose(points, camera_position, workspace)


def test_a_simulation_exception_fails_one_attempt_and_the_trial_goes_on(tmp_path, monkeypatch):
    proposer = _CrashOnce()
    monkeypatch.setattr("s4g_drake.clearing.trials.make_proposer", lambda *args, **kwargs: proposer)
    library = [o for o in default_library() if o.name == "cylinder_001"]
    report = run_trials(TrialOptions(objects=1, max_attempts=3, seed=1, method="antipodal", max_pushes=0), library,
                        load_workcell_config(), tmp_path / "t.json", progress=False)
    outcomes = [a["outcome"] for a in report["attempt_log"]]
    assert outcomes == ["simulation_error"] + ["no_grasp"] * MAX_IDLE
    assert "solver blew up" in report["attempt_log"][0]["cause"]
    assert report["per_round"][0]["simulation_errors"] and json.loads((tmp_path / "t.json").read_text())["attempts"] == 1


@pytest.mark.parametrize("max_idle", [1, 4])
def test_a_round_ends_after_max_idle_detections_without_a_grasp(tmp_path, monkeypatch, max_idle):
    proposer = _FindsNothing()
    monkeypatch.setattr("s4g_drake.clearing.trials.make_proposer", lambda *args, **kwargs: proposer)
    library = [o for o in default_library() if o.name == "cylinder_001"]
    report = run_trials(TrialOptions(objects=1, max_attempts=3, seed=1, method="antipodal", max_idle=max_idle, max_pushes=0), library,
                        load_workcell_config(), tmp_path / "t.json", progress=False)
    assert [a["outcome"] for a in report["attempt_log"]] == ["no_grasp"] * max_idle
    assert proposer.calls == max_idle and report["max_idle"] == max_idle
    with pytest.raises(TrialError, match="--max-idle must be >= 1"):
        run_trials(TrialOptions(objects=1, method="antipodal", max_idle=0), library, load_workcell_config(), tmp_path / "u.json")


def test_a_failing_rebuild_is_isolated_too(tmp_path, monkeypatch):
    real, calls = trials._start, []

    def start_fails_once(*args):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("Failure at multibody_plant.h: condition 'AllFinite(q)' failed.")
        return real(*args)

    monkeypatch.setattr(trials, "_start", start_fails_once)
    library = [o for o in default_library() if o.name == "cylinder_001"]
    report = run_trials(TrialOptions(objects=1, max_attempts=3, seed=1, method="antipodal"), library,
                        load_workcell_config(), tmp_path / "t.json", progress=False)
    outcomes = [a["outcome"] for a in report["attempt_log"]]
    assert outcomes[0] == "simulation_error" and "AllFinite" in report["attempt_log"][0]["cause"]
    assert len(calls) >= 2 and len(outcomes) >= 2 and "simulation_error" not in outcomes[1:], "the rebuilt station goes on"


def _resume(tmp_path, monkeypatch, written, **changes):
    """Resume the fixture's one-round report with `changes` to its options; returns (report, rounds run)."""
    path = tmp_path / "trial.json"
    path.write_text(json.dumps(written))
    ran = []

    def fake_round(index, opts, *args):
        ran.append(index)
        return trials.RoundResult(index, 0, 1, 0, (), 1.0, 1.0, (), (), "test", (("cylinder_001", "cylinder", False),))

    monkeypatch.setattr(trials, "_run_round", fake_round)
    policy = {k: changes.pop(k) for k in list(changes) if k in SelectionPolicy.__dataclass_fields__}
    opts = TrialOptions(**({"rounds": 1, "objects": 1, "max_attempts": 3, "seed": 1, "method": "antipodal"} | changes),
                        policy=SelectionPolicy(**policy))
    library = [o for o in default_library() if o.name == "cylinder_001"]
    report = run_trials(opts, library, load_workcell_config(), path, progress=False, resume=True)
    return json.loads(json.dumps(report)), ran


def test_resume_keeps_the_finished_rounds_and_runs_the_rest(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    same, ran = _resume(tmp_path, monkeypatch, written)
    assert ran == [] and same["attempt_log"] == written["attempt_log"] and same["per_round"] == written["per_round"]
    more, ran = _resume(tmp_path, monkeypatch, written, rounds=3)
    assert ran == [1, 2] and more["rounds"] == 3 and more["per_round"][0] == written["per_round"][0]
    assert more["attempts"] == written["attempts"] and more["successes"] == written["successes"]
    assert more["families"] == {"cylinder": {"placed": 3, "delivered": 1}}, "the resumed round's draw is read back"
    assert json.loads((tmp_path / "trial.json").read_text())["rounds"] == 3


@pytest.mark.parametrize("changes, message", [({"seed": 2}, "seed 1"), ({"max_attempts": 5}, "max_attempts 3"),
                                              ({"method": "gpd12"}, "method 'antipodal'"),
                                              ({"workcell_filter": False}, "workcell_filter True"),
                                              ({"noise_sigma": 0.0}, "noise_sigma 0.003"),
                                              ({"repair": False}, "repair True"),
                                              ({"push_allowance": 0.01}, "push_allowance 0.0"),
                                              ({"seen_preference": False}, "seen_preference True"),
                                              ({"max_idle": 6}, "max_idle 3"),
                                              ({"max_pushes": 0}, f"max_pushes {MAX_PUSHES}")])
def test_resume_refuses_a_report_of_another_request(one_object_trial, tmp_path, monkeypatch, changes, message):
    _, written, _ = one_object_trial
    with pytest.raises(TrialError, match=message):
        _resume(tmp_path, monkeypatch, written, **changes)


def test_resume_refuses_a_report_from_another_workcell_and_stamps_an_older_one(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    other = json.loads(json.dumps(written))
    other["workcell"]["bin"]["inner_size"] = [0.4, 0.3]
    with pytest.raises(TrialError, match="another workcell"):
        _resume(tmp_path, monkeypatch, other)
    older = {k: v for k, v in written.items() if k != "workcell"}
    report, ran = _resume(tmp_path, monkeypatch, older)
    assert ran == [] and report["workcell"] == written["workcell"]


def test_the_report_records_the_object_set_and_resume_refuses_another(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    assert written["library"]["objects"] == 1 and written["library"]["families"] == {"cylinder": 1}
    cylinder = [o for o in default_library() if o.name == "cylinder_001"]
    assert trials.library_record(cylinder) == written["library"]
    heavier = [dataclasses.replace(cylinder[0], mass=2 * cylinder[0].mass)]
    assert trials.library_record(heavier)["digest"] != written["library"]["digest"], "a scaled or re-weighed set differs"
    other = json.loads(json.dumps(written))
    other["library"]["digest"] = "0" * 16
    with pytest.raises(TrialError, match="another object set"):
        _resume(tmp_path, monkeypatch, other)
    older = {k: v for k, v in written.items() if k != "library"}
    report, ran = _resume(tmp_path, monkeypatch, older)
    assert ran == [] and report["library"] == written["library"]


def test_resume_refuses_a_file_that_is_not_a_trial_report(tmp_path):
    path = tmp_path / "trial.json"
    path.write_text('{"rounds": 2}')
    with pytest.raises(TrialError, match="not a trial report"):
        run_trials(TrialOptions(objects=1, method="antipodal"), default_library(), load_workcell_config(), path, resume=True)


def test_a_report_from_before_the_workcell_filter_resumes_only_without_it(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    older = {k: v for k, v in written.items() if k != "workcell_filter"}
    with pytest.raises(TrialError, match="workcell_filter False"):
        _resume(tmp_path, monkeypatch, older)
    report, ran = _resume(tmp_path, monkeypatch, older, workcell_filter=False, rounds=2)
    assert ran == [1] and report["workcell_filter"] is False


def test_a_report_from_before_the_visibility_preference_resumes_only_without_it(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    assert written["seen_preference"] is True, "the preference is on by default"
    older = {k: v for k, v in written.items() if k != "seen_preference"}
    with pytest.raises(TrialError, match="seen_preference False"):
        _resume(tmp_path, monkeypatch, older)
    report, ran = _resume(tmp_path, monkeypatch, older, seen_preference=False, rounds=2)
    assert ran == [1] and report["seen_preference"] is False


def test_turns_for_a_method_other_than_s4g_are_refused(tmp_path, capsys):
    with pytest.raises(TrialError, match="--turns applies to the s4g method only"):
        run_trials(TrialOptions(objects=1, method="antipodal", turns=4), default_library(), load_workcell_config(), tmp_path / "t.json")
    code = main(["evaluate", "--scenes", "1", "--seed", "5000", "--methods", "antipodal", "--turns", "4", "--report", str(tmp_path / "e.json")])
    assert code == 2 and "--turns applies to the s4g method only" in capsys.readouterr().err


def _top_down(xyz, closing) -> tuple:
    """A grasp pose approaching straight down, closing along `closing`, as the attempt log holds it."""
    x, y = np.array([0.0, 0.0, -1.0]), np.asarray(closing, float)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    pose[:3, 3] = xyz
    return tuple(map(tuple, pose))


def test_executed_grasps_are_judged_against_the_scene_they_observed(tmp_path):
    config = load_workcell_config()
    box = make_box_object(tmp_path, (0.12, 0.038, 0.066), name="box_000")  # 12 x 3.8 x 6.6 cm
    top = config.bin.floor_z + 0.066
    lying = np.eye(4)
    lying[:3, 3] = [*config.bin.center_xy, config.bin.floor_z + 0.033]
    centre = [*config.bin.center_xy, top + 0.03]
    scene = {"scene_poses": (tuple(map(tuple, lying)),), "scene_objects": ("box_000",)}
    records = (AttemptRecord(0, "slipped", "", 0.0, 1.0, grasp_pose=_top_down(centre, (0, 1, 0)), **scene),
               AttemptRecord(1, "collision", "", 1.0, 2.0, grasp_pose=_top_down(centre, (1, 0, 0)), **scene),
               AttemptRecord(2, "no_grasp", "", 2.0, 2.5, **scene))
    across, along, idle = trials.judge_attempts(records, [box], config, seed=0)
    assert across.judged_antipodal > 0.9 and across.judged_collision_free
    assert along.judged_antipodal == 0.0 and not along.judged_collision_free  # the fingers close inside the 12 cm side
    assert idle.judged_antipodal is None and idle.judged_collision_free is None and idle.judge_seed is None
    assert trials.judged_by_outcome([across, along, idle]) == {
        "collision": {"attempts": 1, "antipodal_mean": 0.0, "judged_viable": 0},
        "slipped": {"attempts": 1, "antipodal_mean": pytest.approx(across.judged_antipodal), "judged_viable": 1}}
    with pytest.raises(TrialError, match="0 objects named 'box_000'"):
        trials.rejudge_attempt(across, [o for o in default_library() if o.name != "box_000"], config)
    with pytest.raises(TrialError, match="holds no grasp"):
        trials.rejudge_attempt(idle, [box], config)


def test_a_logged_attempt_rejudges_from_its_record_alone_to_its_logged_judgement(one_object_trial):
    """Each executed attempt of the written report, read back from JSON and judged again from nothing but
    its entry and the object set, gets the verdict and score the trial logged."""
    _, written, _ = one_object_trial
    config, library = load_workcell_config(), default_library()
    executed = [e for e in written["attempt_log"] if e["judged_antipodal"] is not None]
    assert executed
    for entry in executed:
        verdict = trials.rejudge_attempt(trials.record_from_log(json.loads(json.dumps(entry))), library, config)
        assert float(verdict.antipodal[0]) == entry["judged_antipodal"]
        assert bool(verdict.collision_free[0]) == entry["judged_collision_free"]


def test_every_logged_detection_records_the_scene_it_observed(one_object_trial):
    _, written, _ = one_object_trial
    detections = [e for e in written["attempt_log"] if e["outcome"] != "simulation_error"]
    assert detections and all(e["scene_objects"] == ["cylinder_001"] and np.array(e["scene_poses"]).shape == (1, 4, 4)
                              for e in detections)


def test_a_report_from_before_the_logged_scenes_still_resumes(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    older = json.loads(json.dumps(written))
    for entry in older["attempt_log"]:
        for key in ("scene_poses", "scene_objects", "judge_seed"):
            del entry[key]
    report, ran = _resume(tmp_path, monkeypatch, older, rounds=2)
    assert ran == [1] and report["attempt_log"][0]["scene_poses"] == []
    assert report["judged"] == written["judged"]


def test_the_trial_judges_each_executed_grasp(one_object_trial):
    report, written, _ = one_object_trial
    executed = [a for a in written["attempt_log"] if a["outcome"] not in ("no_grasp", "unreachable")]
    assert executed and all(a["judged_antipodal"] is not None for a in executed)
    assert sum(row["attempts"] for row in written["judged"].values()) == len(executed)
    closed = [a for a in executed if a["hand_error_mm"] is not None]
    assert closed and all(0 <= a["hand_error_mm"] < 50 and 0 <= a["hand_error_deg"] < 30 for a in closed)
    assert written["hand_error"]["mm"]["median"] == pytest.approx(np.median([a["hand_error_mm"] for a in closed]))
    assert written["judged"]["success"]["attempts"] == report["successes"]


def test_a_report_from_before_pushing_resumes_only_without_it(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    older = {k: v for k, v in written.items() if k not in ("push", "max_pushes")}
    with pytest.raises(TrialError, match="max_pushes 0"):
        _resume(tmp_path, monkeypatch, older)
    report, ran = _resume(tmp_path, monkeypatch, older, max_pushes=0, rounds=2)
    assert ran == [1] and report["push"] is False and report["max_pushes"] == 0


def test_a_report_from_before_sleeping_resumes_only_without_it(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    assert written["sleep"] == dataclasses.asdict(SleepPolicy())
    older = {k: v for k, v in written.items() if k != "sleep"}
    with pytest.raises(TrialError, match="sleep None"):
        _resume(tmp_path, monkeypatch, older)
    report, ran = _resume(tmp_path, monkeypatch, older, sleep=None, rounds=2)
    assert ran == [1] and report["sleep"] is None


def test_a_negative_push_bound_is_refused_before_work(tmp_path):
    with pytest.raises(TrialError, match="--max-pushes must be >= 0"):
        run_trials(TrialOptions(objects=1, method="antipodal", max_pushes=-1), default_library(), load_workcell_config(), tmp_path / "t.json")
    assert not (tmp_path / "t.json").exists()


def test_a_push_after_beyond_max_idle_is_refused_before_work(tmp_path):
    """The round would end on its max_idle-th idle detection before it pushed."""
    with pytest.raises(TrialError, match=r"--push-after must be from 1 to --max-idle \(1\), where the round would end first; got 2"):
        run_trials(TrialOptions(objects=1, method="antipodal", max_idle=1), default_library(), load_workcell_config(), tmp_path / "t.json")
    assert not (tmp_path / "t.json").exists()


def test_a_report_from_before_push_after_resumes_only_with_a_push_on_the_first_idle_detection(one_object_trial, tmp_path, monkeypatch):
    _, written, _ = one_object_trial
    assert written["push_after"] == PUSH_AFTER
    older = {k: v for k, v in written.items() if k != "push_after"}
    with pytest.raises(TrialError, match="push_after 1"):
        _resume(tmp_path, monkeypatch, older)
    report, ran = _resume(tmp_path, monkeypatch, older, push_after=1, rounds=2)
    assert ran == [1] and report["push_after"] == 1


@pytest.mark.parametrize("flags", [["--no-push", "--max-pushes", "2"], ["--max-pushes", "2", "--no-push"]])
def test_cli_refuses_no_push_with_a_push_bound_in_one_line_before_any_work(tmp_path, capsys, monkeypatch, flags):
    monkeypatch.setattr("s4g_drake.cli.load_workcell_config", lambda *a: pytest.fail("work began"))
    code = main(["clear", "--method", "antipodal", *flags, "--report", str(tmp_path / "t.json")])
    err = capsys.readouterr().err
    assert code == 2 and err == "s4g-drake: error: --no-push contradicts --max-pushes 2: give one of them\n"
    assert not (tmp_path / "t.json").exists()


def test_cli_maps_the_push_flags_onto_the_trial(tmp_path, monkeypatch):
    asked = []
    monkeypatch.setattr("s4g_drake.cli.run_trials", lambda opts, *a, **k: (asked.append((opts.max_pushes, opts.push_after)), _SUMMARY)[1])
    for flags, expected in (([], (MAX_PUSHES, PUSH_AFTER)), (["--no-push"], (0, PUSH_AFTER)), (["--max-pushes", "5"], (5, PUSH_AFTER)),
                            (["--no-push", "--max-pushes", "0"], (0, PUSH_AFTER)), (["--push-after", "1"], (MAX_PUSHES, 1)),
                            (["--max-idle", "1"], (MAX_PUSHES, 1)), (["--max-idle", "5", "--push-after", "4"], (MAX_PUSHES, 4))):
        assert main(["clear", "--method", "antipodal", *flags, "--report", str(tmp_path / "t.json")]) == 0
        assert asked[-1] == expected


_SUMMARY = {"successes": 0, "attempts": 0, "success_rate": 0.0, "completion_rate": 0.0, "detections_without_grasp": 0, "pushes": 0, "failed_rounds": [],
            "failures": {}}


def test_the_report_counts_pushes_per_round_and_in_all_and_reads_them_back(tmp_path):
    def push(index, outcome, contact="side"):
        return AttemptRecord(index, outcome, "", 1.0, 2.0, kind="push", push_start=(0.5, -0.13, 0.02), push_end=(0.5, -0.07, 0.02),
                             push_contact=contact)

    rounds = [trials.RoundResult(0, 5, 2, 1, (AttemptRecord(0, "no_grasp", "", 0.0, 1.0), push(1, "pushed"),
                                              AttemptRecord(2, "success", "", 2.0, 9.0), push(3, "push_failed", "top")),
                                 9.0, 9.0, (), (1.0,) * 4, "test"),
              trials.RoundResult(1, 6, 2, 0, (AttemptRecord(0, "no_grasp", "", 0.0, 1.0),), 1.0, 1.0, (), (1.0,), "test")]
    opts = TrialOptions(rounds=2, objects=2, method="antipodal")
    report = json.loads(json.dumps(trials.build_report(opts, rounds, None, "test", load_workcell_config(), default_library()[:2])))
    assert report["pushes"] == 2 and report["push_failures"] == 1 and [r["pushes"] for r in report["per_round"]] == [2, 0]
    assert report["drags"] == 1, "the push that pressed on the object's top is a drag"
    assert report["attempts"] == 1 and report["detections_without_grasp"] == 2 and report["successes"] == 1
    assert report["failures"]["no_grasp"] == 2 and report["push"] is True
    assert [e["kind"] for e in report["attempt_log"]] == ["grasp", "push", "grasp", "push", "grasp"]
    back = trials._rounds_from_report(report["per_round"], report["attempt_log"], "test")
    assert [len(r.records) for r in back] == [4, 1] and back[0].records[1] == rounds[0].records[1]
    assert back[0].records[3].push_contact == "top"


def test_a_round_pushes_when_detections_find_nothing_and_the_report_and_replay_hold_the_push(tmp_path, monkeypatch):
    """A proposer that never finds a grasp, one cylinder, one push a round on the first idle detection and an
    idle limit of 1: the detection finds nothing, the planner pushes the cylinder (a push is no idle detection), the next
    detection finds nothing again and ends the round."""
    proposer = _FindsNothing()
    monkeypatch.setattr("s4g_drake.clearing.trials.make_proposer", lambda *args, **kwargs: proposer)
    library = [o for o in default_library() if o.name == "cylinder_001"]
    meshcat = start_meshcat()
    report = run_trials(TrialOptions(objects=1, max_attempts=3, seed=1, method="antipodal", max_idle=1, max_pushes=1, push_after=1), library,
                        load_workcell_config(), tmp_path / "t.json", meshcat, progress=False)
    log = report["attempt_log"]
    assert [(a["kind"], a["outcome"]) for a in log] == [("grasp", "no_grasp"), ("push", "pushed"), ("grasp", "no_grasp")]
    assert report["pushes"] == report["per_round"][0]["pushes"] == 1 and report["attempts"] == 0
    assert report["detections_without_grasp"] == 2 and report["max_pushes"] == 1
    push = log[1]
    assert len(push["push_start"]) == len(push["push_end"]) == 3 and push["target"] == 0
    fps = ANIMATION_FPS
    assert animated_keys(meshcat)["/drake/pushes/round_00/attempt_01"] == [
        (0, False), (round(push["sim_start"] * fps), True), (round(push["sim_end"] * fps), False)]
